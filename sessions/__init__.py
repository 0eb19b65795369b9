"""handlab sessions package."""

from pathlib import Path

__all__ = ["EXAMPLES_DIR"]

#: The folder of the ready session scripts (``<session id>.toml``).
EXAMPLES_DIR: Path = Path(__file__).resolve().parent / "examples"
