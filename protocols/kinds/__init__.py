"""Trial kinds: the few reusable pieces of code that execute a protocol's trials.

Each kind's module is imported when a trial of that kind first runs, so that running one study
does not load the models of the others.
"""

from __future__ import annotations

import importlib

from .base import TrialKind, TrialOutcome

__all__ = ["TrialKind", "TrialOutcome", "KINDS", "kind_for"]

#: trial kind -> "module:Class" (relative to this package)
KINDS: dict[str, str] = {
    "instruct": "basic:InstructKind",
    "rest": "basic:RestKind",
    "synergy-calibration": "force:SynergyCalibrationKind",
    "track-force-levels": "force:TrackForceLevelsKind",
    "screen-guided-calibration": "cursor:ScreenGuidedCalibrationKind",
    "reach-target": "cursor:ReachTargetKind",
    "hold-posture": "cursor:HoldPostureKind",
    "estimator-calibration": "glove:EstimatorCalibrationKind",
    "grasp-estimate": "glove:GraspEstimateKind",
    "reference-force": "glove:ReferenceForceKind",
    "aan-grasp": "glove:AssistGraspKind",
    "motion-pattern-calibration": "patterns:MotionPatternCalibrationKind",
    "motion-pattern-svm": "patterns:MotionPatternSvmKind",
    "gesture-calibration": "gesture:GestureCalibrationKind",
    "gesture": "gesture:GestureKind",
    "esf-grasp": "esf:EsfGraspKind",
}


def kind_for(name: str) -> type[TrialKind]:
    """The class that runs trials of kind ``name``."""
    try:
        target = KINDS[name]
    except KeyError:
        raise ValueError(f"unknown trial kind {name!r}; expected one of {', '.join(KINDS)}") from None
    module, cls = target.split(":")
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)
