"""Objects handed to the subject or the hand (``[objects.<name>]``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..bounds import MAX_ITEMS
from .base import Frozen, PositiveFloat

__all__ = ["ObjectSpec"]


class ObjectSpec(Frozen):
    """An object handed to the subject or the hand. Sizes in millimetres."""

    shape: Literal["box", "cylinder", "sphere", "other"]
    size_mm: list[PositiveFloat] | None = Field(None, max_length=MAX_ITEMS)
    radius_mm: PositiveFloat | None = None
    weight_g: PositiveFloat | None = None
    material: str | None = None
    description: str = ""
    size_text: str | None = None
    diameter_mm: PositiveFloat | None = None
    grasp_type: Literal["grasp", "hook", "pinch"] | None = None
    target_grade: Annotated[int, Field(ge=1, le=6)] | None = None
    friction: PositiveFloat | None = None

    @model_validator(mode="after")
    def _dimensions(self) -> "ObjectSpec":
        if self.shape == "sphere" and self.radius_mm is None:
            raise ValueError("a sphere needs radius_mm")
        if self.shape in ("box", "cylinder") and (self.size_mm is None or len(self.size_mm) != 3):
            raise ValueError(f"a {self.shape} needs size_mm with 3 values (length, width, depth)")
        return self

    @property
    def grasp_width_mm(self) -> float:
        """Width across which a tripod grasp closes (smallest side, or the diameter)."""
        if self.radius_mm is not None:
            return 2.0 * self.radius_mm
        if self.diameter_mm is not None:
            return self.diameter_mm
        if self.size_mm:
            return min(self.size_mm)
        raise ValueError("object has no dimensions")


