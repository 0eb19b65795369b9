"""Assist-as-needed force controller of the soft glove (paper 000, eqs. 5-7).

The glove supplies what the subject's own grip lacks::

    F_assist = clip(F_ref - F_EMG, 0, F_max)          (eq. 5, clipped to what the glove can do)

and the total is split over the three actuated fingers by grasp type:

==========  ==============  ==============  ==============
grasp       thumb           index           middle
==========  ==============  ==============  ==============
palmar      F_assist / 2    F_assist / 4    F_assist / 4     (eq. 6; the paper's trials)
pincer      F_assist / 2    F_assist / 2    0                (eq. 7)
==========  ==============  ==============  ==============

Optional per-finger caps clip each finger after the split; the command's total is then the
sum of what the fingers actually get. All forces are in newtons and never negative: the glove
can only pull.

Pure computation, no I/O and no clock: the caller feeds one F_EMG per control tick (the
force estimate of :class:`handlab.models.rbf.RBFNetworkRegressor` from the EMG RMS) and sends the
command to the glove. The per-device safety caps at the device boundary apply on top of this.

Non-finite F_EMG
----------------
A NaN or infinite F_EMG (an EMG dropout, a diverged estimator) gives the **zero command**
(``AssistCommand.emg_valid`` False) rather than an exception, and a warning is logged at the
first one of each run of invalid values. Zero force is the safe choice for a glove on a weak
hand: with no valid estimate the right assistance is unknown, and

- raising would stop the control loop while the glove's control box keeps its last setpoint,
  possibly a large force, with nothing left to update it;
- holding the last command keeps a force computed for a grip that no longer exists (and a
  stuck estimator would hold it forever);
- treating the estimate as 0 N of effort commands the *largest* assistance, F_ref, exactly
  when the controller knows least;
- 0 N stops the glove pulling; the worst outcome is that the subject's own grip has to hold
  the object, which may slip. No force is applied that nobody asked for.

Assistance resumes with the next finite estimate. Values that are not real numbers at all
(a string, None) are programming errors and raise :class:`~handlab.models.errors.ModelError`.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .checks import check_option
from .errors import ModelError

__all__ = ["GRASPS", "AssistCommand", "AssistController", "split_assist"]

logger = logging.getLogger(__name__)

#: Grasp types and the (thumb, index, middle) shares of the total assistive force.
_SHARES: dict[str, tuple[float, float, float]] = {
    "palmar": (0.5, 0.25, 0.25),  # eq. (6)
    "pincer": (0.5, 0.5, 0.0),  # eq. (7)
}
#: Grasp types accepted by :func:`split_assist` and :class:`AssistController`.
GRASPS: tuple[str, ...] = tuple(_SHARES)

_FINGERS = ("thumb", "index", "middle")


# --------------------------------------------------------------------------- validation


def _check_grasp(grasp: Any) -> str:
    return check_option("grasp", grasp, GRASPS)


def _check_force(name: str, value: Any, *, positive: bool = False) -> float:
    """Return ``value`` as a finite float >= 0 (> 0 if ``positive``) or raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ModelError(f"{name} must be a real number of newtons, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out < 0 or (positive and out == 0):
        bound = "> 0" if positive else ">= 0"
        raise ModelError(f"{name} must be a finite force {bound} N, got {value!r}")
    return out


def _check_caps(caps: Any) -> tuple[float, float, float] | None:
    if caps is None:
        return None
    if isinstance(caps, numbers.Real) and not isinstance(caps, bool):
        cap = _check_force("per_finger_cap_n", caps)
        return (cap, cap, cap)
    if isinstance(caps, (str, bytes)) or not isinstance(caps, Sequence) or len(caps) != 3:
        raise ModelError(
            "per_finger_cap_n must be None, one force for every finger or a sequence of 3 "
            f"forces (thumb, index, middle) in N, got {caps!r}"
        )
    return tuple(  # type: ignore[return-value]
        _check_force(f"per_finger_cap_n[{i}] ({finger})", c)
        for i, (finger, c) in enumerate(zip(_FINGERS, caps))
    )


# --------------------------------------------------------------------------- split


def split_assist(f_assist_n: float, grasp: str = "palmar") -> tuple[float, float, float]:
    """Split a total assistive force over thumb, index and middle finger (eqs. 6-7).

    Parameters
    ----------
    f_assist_n : float
        Total assistive force, N, finite and >= 0.
    grasp : {"palmar", "pincer"}, default="palmar"
        Palmar: thumb F/2, index F/4, middle F/4. Pincer: thumb F/2, index F/2, middle 0.

    Returns
    -------
    (thumb_n, index_n, middle_n) : tuple of float
        N; they add up to ``f_assist_n`` (exactly: the shares are powers of two).

    Raises
    ------
    ModelError
        For a negative or non-finite force, or an unknown grasp.

    Examples
    --------
    >>> split_assist(8.18, "palmar")
    (4.09, 2.045, 2.045)
    >>> split_assist(8.18, "pincer")
    (4.09, 4.09, 0.0)
    """
    f = _check_force("f_assist_n", f_assist_n)
    thumb, index, middle = _SHARES[_check_grasp(grasp)]
    return (f * thumb, f * index, f * middle)


# --------------------------------------------------------------------------- controller


@dataclass(frozen=True, slots=True)
class AssistCommand:
    """One force command for the glove, newtons.

    Attributes
    ----------
    f_assist_n : float
        Total assistive force the fingers get, ``thumb_n + (index_n + middle_n)``, in
        ``[0, f_max_n]``; without per-finger caps exactly ``clip(F_ref - F_EMG, 0, f_max)``
        (to the last bit for any force above 1e-307 N, where F/4 is exact).
    thumb_n, index_n, middle_n : float
        Per-finger force commands, >= 0, each <= its cap.
    emg_valid : bool
        False when F_EMG was NaN or infinite and the command is therefore zero.
    """

    f_assist_n: float
    thumb_n: float
    index_n: float
    middle_n: float
    emg_valid: bool = True

    @property
    def fingers_n(self) -> tuple[float, float, float]:
        """``(thumb_n, index_n, middle_n)``."""
        return (self.thumb_n, self.index_n, self.middle_n)


_ZERO = AssistCommand(0.0, 0.0, 0.0, 0.0, emg_valid=False)


class AssistController:
    """Assist-as-needed control: ``F_assist = clip(F_ref - F_EMG, 0, f_max_n)``, then split.

    Parameters
    ----------
    f_ref_n : float
        Reference grasp force for the object, N, finite, >= 0 (paper: wood block 14.18 N,
        screwdriver 10.6 N, measured by FSR on a healthy subject).
    f_max_n : float
        Largest total force the glove may apply, N, finite, > 0.
    per_finger_cap_n : float, sequence of 3 floats or None, default=None
        Extra limit per finger after the split, N (one value for all fingers, or
        ``(thumb, index, middle)``); None = no per-finger limit.
    grasp : {"palmar", "pincer"}, default="palmar"
        Force split (see :func:`split_assist`).

    Attributes
    ----------
    n_invalid : int
        How many non-finite F_EMG values :meth:`step` has received (each gave a zero command).

    Notes
    -----
    With caps, a finger that hits its cap does not pass the excess to the others: the split
    ratios of the paper are kept for the fingers below their caps and the total is what the
    fingers get (less than ``F_ref - F_EMG``). See the module docstring for non-finite F_EMG.

    Examples
    --------
    >>> ctl = AssistController(f_ref_n=14.18, f_max_n=20.0)
    >>> cmd = ctl.step(6.0)
    >>> print(f"{cmd.f_assist_n:.3f} {cmd.thumb_n:.3f} {cmd.index_n:.3f} {cmd.middle_n:.3f}")
    8.180 4.090 2.045 2.045
    >>> ctl.step(16.0).f_assist_n     # the subject grips harder than needed: no assistance
    0.0
    >>> ctl.step(float("nan")).emg_valid
    False
    """

    def __init__(
        self,
        f_ref_n: float,
        f_max_n: float,
        per_finger_cap_n: float | Sequence[float] | None = None,
        grasp: str = "palmar",
    ) -> None:
        self._f_ref = _check_force("f_ref_n", f_ref_n)
        self._f_max = _check_force("f_max_n", f_max_n, positive=True)
        self._caps = _check_caps(per_finger_cap_n)
        self._grasp = _check_grasp(grasp)
        self._shares = _SHARES[self._grasp]
        self.n_invalid = 0
        self._in_invalid_run = False
        if self._f_ref > self._f_max:
            logger.info(
                "AssistController: f_ref_n=%g N exceeds f_max_n=%g N; the glove alone cannot "
                "supply the reference force", self._f_ref, self._f_max,
            )

    @property
    def f_ref_n(self) -> float:
        return self._f_ref

    @property
    def f_max_n(self) -> float:
        return self._f_max

    @property
    def per_finger_cap_n(self) -> tuple[float, float, float] | None:
        """``(thumb, index, middle)`` caps in N, or None."""
        return self._caps

    @property
    def grasp(self) -> str:
        return self._grasp

    def step(self, f_emg_n: float) -> AssistCommand:
        """Command for the current force estimate.

        Parameters
        ----------
        f_emg_n : float
            Subject's grasp force estimated from EMG, N (may be negative: the estimator is
            unclipped, and a negative estimate means no effort).

        Returns
        -------
        AssistCommand
            The zero command with ``emg_valid=False`` if ``f_emg_n`` is NaN or infinite.

        Raises
        ------
        ModelError
            If ``f_emg_n`` is not a real number.
        """
        if type(f_emg_n) is not float:
            if isinstance(f_emg_n, bool) or not isinstance(f_emg_n, numbers.Real):
                raise ModelError(f"f_emg_n must be a real number of newtons, got {f_emg_n!r}")
            f_emg_n = float(f_emg_n)
        if not math.isfinite(f_emg_n):
            self.n_invalid += 1
            if not self._in_invalid_run:
                self._in_invalid_run = True
                logger.warning(
                    "AssistController: F_EMG is %r; commanding 0 N until a finite estimate "
                    "arrives", f_emg_n,
                )
            return _ZERO
        if self._in_invalid_run:
            self._in_invalid_run = False
            logger.info("AssistController: finite F_EMG again; assistance resumed")
        demand = self._f_ref - f_emg_n  # may overflow to +-inf for huge estimates: clipped
        total = min(max(demand, 0.0), self._f_max)
        s_thumb, s_index, s_middle = self._shares
        thumb, index, middle = total * s_thumb, total * s_index, total * s_middle
        caps = self._caps
        if caps is not None:
            thumb = min(thumb, caps[0])
            index = min(index, caps[1])
            middle = min(middle, caps[2])
        # thumb + (index + middle): without caps this is 0.5 F + 0.5 F (palmar) or
        # 0.5 F + (0.5 F + 0) (pincer), exact in floating point, so the total is F itself; with
        # caps, rounded addition is monotonic, so the total still cannot exceed F <= f_max.
        return AssistCommand(thumb + (index + middle), thumb, index, middle)

    def reset(self) -> None:
        """Forget the invalid-input history (``n_invalid`` back to 0)."""
        self.n_invalid = 0
        self._in_invalid_run = False
