"""A simulated soft robotic glove world (paper 000): a subject grasping objects with thumb,
index and middle fingers, the glove adding force per finger, fingertip FSRs reported by the
control box at 2 Hz, and an 8-channel Myo-like armband whose EMG reflects the human force only.

The human grip force follows the cue: ``press-varying`` (the estimator calibration: slowly
varying strength on a rigid object), ``grasp-hold`` (a comfortable hold), ``grasp-reference``
(what a healthy person uses to hold the object), ``grasp-weak`` (the AAN trials: intent as a
hold, but strength falls with fatigue over the session, so the glove has to give more). FSR
contact quality depends on the object: good on wide objects, poor on thin ones such as the
screwdriver, where the FSRs read far less than the true force.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .myo_emg import MyoEmgStream
from .spreads import Spread, spread_table

__all__ = ["GloveProfile", "COHORT_SPREADS", "glove_cohort", "GloveWorld", "contact_quality"]

SHARE = (0.5, 0.25, 0.25)            # how a palmar grip spreads over thumb, index, middle


@dataclass(frozen=True)
class GloveProfile:
    """Traits of one simulated glove user."""

    subject: str
    max_force_n: float                   # strongest three-finger grip
    emg_weights: tuple[float, ...]       # (8,) channel gain per unit of activation
    rest_level: tuple[float, ...]        # (8,)
    gain: float                          # EMG amplitude (int8 units)
    exponent: float                      # activation = (F / F_max) ** exponent
    hold_force_n: float                  # comfortable holding force
    fatigue_per_h: float                 # loss of strength per hour of grasping (fraction)
    tremor_n: float                      # force fluctuation (N RMS)

    def to_dict(self) -> dict:
        return asdict(self)


#: Between-subject spreads of the glove users of paper 000 (which gives none: one healthy
#: subject), in draw order.
COHORT_SPREADS = spread_table({
    "emg_weights": Spread("uniform", (0.3, 1.0), size=8, reason="gain of each armband channel "
                          "per unit of grip activation"),
    "strongest_channel": Spread("integers", (0, 8), reason="the channel over the finger "
                                "flexors, whose weight is set to 1"),
    "max_force_n": Spread("uniform", (25.0, 35.0), reason="strongest three-finger grip (N); "
                          "the reference holds of 10.6-14.18 N (paper 000) are about 40 % of it"),
    "rest_level": Spread("uniform", (0.02, 0.05), size=8, reason="rest activity per channel"),
    "gain": Spread("uniform", (70.0, 100.0), reason="EMG amplitude, Myo int8 units"),
    "exponent": Spread("uniform", (0.8, 1.0), reason="activation = (F / F_max) ** exponent: "
                       "EMG grows a little faster than linearly at low force"),
    "hold_force_n": Spread("uniform", (10.0, 14.0), reason="comfortable holding force (N), "
                           "around the paper's reference forces 10.6 and 14.18 N"),
    "fatigue_per_h": Spread("uniform", (0.6, 1.0), reason="loss of strength per hour of "
                            "grasping (fraction): the AAN trials' weak grasps"),
    "tremor_n": Spread("uniform", (0.3, 0.6), reason="force fluctuation (N RMS)"),
})


def glove_cohort(subjects: list[str], seed: int) -> list[GloveProfile]:
    """One profile per subject, drawn from :data:`COHORT_SPREADS`; person ``i`` depends only
    on ``seed`` and ``i``."""
    S = COHORT_SPREADS
    out = []
    for i, sid in enumerate(subjects):
        r = np.random.default_rng([seed, 2718, i])
        w = S["emg_weights"].draw(r)
        w[S["strongest_channel"].draw(r)] = 1.0
        out.append(GloveProfile(
            subject=sid, max_force_n=S["max_force_n"].draw(r),
            emg_weights=tuple(float(v) for v in w),
            rest_level=tuple(float(v) for v in S["rest_level"].draw(r)),
            gain=S["gain"].draw(r), exponent=S["exponent"].draw(r),
            hold_force_n=S["hold_force_n"].draw(r), fatigue_per_h=S["fatigue_per_h"].draw(r),
            tremor_n=S["tremor_n"].draw(r)))
    return out


def contact_quality(width_mm: float) -> float:
    """Fraction of the true fingertip force the FSRs see: full from 30 mm, poor under 20 mm."""
    return float(min(1.0, max(0.05, (width_mm - 15.0) / 15.0)))


class GloveWorld:
    """One subject's glove world, stepped at ``step_rate_hz``."""

    def __init__(self, profile: GloveProfile, seed: list[int], *, step_rate_hz: float = 10.0,
                 emg_rate_hz: float = 200.0, fsr_rate_hz: float = 2.0,
                 fsr_range_n: float = 20.0, origin_s: float = 0.0) -> None:
        self.profile = profile
        self.rng = np.random.default_rng(seed)
        self.dt = 1.0 / step_rate_hz
        self.origin_s = float(origin_s)
        self.t = self.origin_s
        self._n = 0
        self.emg_rate_hz = emg_rate_hz
        self._emg_per_step = int(round(emg_rate_hz / step_rate_hz))
        self._fsr_every = max(1, int(round(step_rate_hz / fsr_rate_hz)))
        self.fsr_range_n = fsr_range_n
        self.emg = MyoEmgStream(self.rng, emg_rate_hz, self.origin_s)
        self.cue: tuple[str, float] = ("rest", -1e9)
        self.object_width_mm: float | None = None
        self.human_n = 0.0
        self.glove_cmd = [0.0, 0.0, 0.0]
        self.glove_n = [0.0, 0.0, 0.0]
        self._phase = float(self.rng.uniform(0, 2 * math.pi, ))
        self._fsr_buf: list[list[float]] = []
        self._fsr_t: list[float] = []
        self._w = np.asarray(profile.emg_weights)
        self._rest = np.asarray(profile.rest_level)

    # -- what devices and the experimenter do --------------------------------------------------

    def show(self, **state: object) -> None:
        if "cue" in state:
            self.cue = (str(state["cue"]), self.t)

    def vibrate(self, on_s: float) -> None:
        """The armband's buzz; the subject ignores it."""

    def hand_object(self, width_mm: float | None) -> None:
        self.object_width_mm = width_mm

    def command_glove(self, forces_n: list[float]) -> None:
        self.glove_cmd = list(forces_n)

    # -- behaviour -----------------------------------------------------------------------------

    def _target_force(self) -> float:
        p = self.profile
        cue, since = self.cue
        s = self.t - since
        if self.object_width_mm is None or cue in ("rest", "release"):
            return 0.0
        if cue == "press-varying":      # slow waves of effort, 0 .. 70 % of the strongest grip
            w = 0.5 - 0.5 * math.cos(2 * math.pi * s / 23.0 + self._phase)
            v = 0.5 - 0.5 * math.cos(2 * math.pi * s / 61.0)
            return 0.7 * p.max_force_n * (0.6 * w + 0.4 * v)
        ramp = min(1.0, s / 1.5)
        if cue == "grasp-hold":
            return ramp * p.hold_force_n
        if cue == "grasp-reference":
            return ramp * (p.hold_force_n + 1.5)
        if cue == "grasp-weak":         # strength lost to fatigue over the session
            hours = self.t / 3600.0
            strength = max(0.25, 0.75 - p.fatigue_per_h * hours)
            return ramp * p.hold_force_n * strength
        return 0.0

    def advance(self, t_s: float) -> None:
        while self.origin_s + (self._n + 1) * self.dt <= t_s + 1e-9:
            self._step()

    def _step(self) -> None:
        p = self.profile
        self._n += 1
        self.t = self.origin_s + self._n * self.dt
        target = self._target_force()
        noise = p.tremor_n * float(self.rng.standard_normal()) if target > 0 else 0.0
        self.human_n += (max(target + noise, 0.0) - self.human_n) * min(1.0, self.dt / 0.15)
        for i in range(3):   # the glove's cable actuators follow their commands (tau 0.3 s)
            self.glove_n[i] += (self.glove_cmd[i] - self.glove_n[i]) * min(1.0, self.dt / 0.3)
        act = min(1.0, self.human_n / p.max_force_n) ** p.exponent
        level = (self._w * act + self._rest) * p.gain
        self.emg.emit(level, self._emg_per_step)
        if self._n % self._fsr_every == 0:
            q = contact_quality(self.object_width_mm) if self.object_width_mm else 0.0
            fsr = []
            for i, share in enumerate(SHARE):
                true = (self.human_n * share + self.glove_n[i]) if self.object_width_mm else 0.0
                v = true * q + 0.1 * float(self.rng.standard_normal())
                fsr.append(min(max(v, 0.0), self.fsr_range_n))
            self._fsr_buf.append(fsr)
            self._fsr_t.append(self.t)

    # -- sensors -------------------------------------------------------------------------------

    def drain_emg(self) -> tuple[np.ndarray, np.ndarray]:
        return self.emg.drain()

    def drain_fsr(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._fsr_buf:
            return np.empty((0, 3)), np.empty(0)
        data, t = np.array(self._fsr_buf), np.array(self._fsr_t)
        self._fsr_buf.clear()
        self._fsr_t.clear()
        return data, t
