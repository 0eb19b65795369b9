"""A simulated armband world: a subject with two degrees of freedom of intent, an 8-channel
Myo-like EMG armband with its IMU, and a screen showing a cursor and targets.

The subject's intent ``(d1, d2)`` in [-1, 1]^2 drives four movements (two directions per DoF,
order [DoF1+, DoF2+, DoF1-, DoF2-]); each movement activates a few of the eight channels
through a synergy matrix with crosstalk. At high intensity the antagonist co-activates — the
reason plain NMF cannot reach the range limits in paper 004. The forearm angle gamma adds a
gravity-load rest activity to some channels (what posture compensation removes). EMG is
synthesised at 200 Hz as band-limited noise scaled by the activations, quantised to the Myo's
int8 range; the IMU reports the forearm orientation as a quaternion at 50 Hz.

Cohort (:data:`COHORT_SPREADS`): the posture load (extra rest activity at gamma = pi/2 on
three channels) is drawn from uniform(0.08, 0.16). Against paper 004's Table II a population of
12 held the cursor 0.18 from the origin with the forearm horizontal and compensation off, where
the paper has 0.25 ± 0.05; the paper explains that drift by the rest activity a sensor picks up
when the forearm is held against gravity (section II-A, Fig. 5), which is what the load is.
A load of uniform(0.12, 0.22) brought the hold to 0.26, but the target-acquisition study runs
with the forearm horizontal too, and there NMF+LR's acquisition rate fell from 90.5 % (paper:
92.08 ± 5.39) to 83.0 %, so the load was left as it was (``handlab power
sessions/examples/{balance,target-acquisition}-dry-run.toml --population 12``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .myo_emg import MyoEmgStream
from .spreads import Spread, spread_table

__all__ = ["ArmbandProfile", "COHORT_SPREADS", "armband_cohort", "ArmbandWorld", "MOVEMENTS"]

MOVEMENTS = ("dof1+", "dof2+", "dof1-", "dof2-")


@dataclass(frozen=True)
class ArmbandProfile:
    """Traits of one simulated armband user."""

    subject: str
    synergies: tuple[tuple[float, ...], ...]     # (8, 4): channel weight per movement
    coactivation: float        # antagonist activation per unit of intensity above the knee
    coactivation_knee: float   # intensity from which the antagonist joins in
    rest_level: tuple[float, ...]                # (8,) rest activity at gamma = 0
    posture_load: tuple[float, ...]              # (8,) extra rest activity at gamma = pi/2
    gain: float                # EMG amplitude (int8 units) at full activation
    reaction_time_s: float
    visual_gain: float         # how hard the intent is corrected per unit of cursor error (1/s)
    motor_noise: float         # relative SD of each movement's drive (signal-dependent)
    max_effort: float          # most intensity the subject produces
    fatigue_per_h: float

    def to_dict(self) -> dict:
        return asdict(self)


#: Between-subject spreads of the armband (Myo) users of paper 004 (which gives none: 5
#: subjects), in draw order. ``synergies``: each movement loads the channel ``centre`` (2 m +
#: ``synergy_shift``) and its neighbours with ``synergy_amplitudes`` times a ``synergy_scale``
#: draw, plus ``crosstalk`` on every channel.
COHORT_SPREADS = spread_table({
    "synergy_shift": Spread("integers", (0, 2), reason="the armband sits at one of two "
                            "rotations over the muscles of each movement"),
    "synergy_scale": Spread("uniform", (0.7, 1.0), reason="how strongly each of the three "
                            "neighbouring channels picks up a movement (x 0.35, 1, 0.5)"),
    "crosstalk": Spread("uniform", (0.0, 0.12), size=(8, 4), reason="volume conduction: every "
                        "channel sees a little of every movement"),
    "posture_channels": Spread("choice", (8, False), size=3, reason="channels over the muscles "
                               "that hold the forearm horizontal"),
    "posture_load": Spread("uniform", (0.08, 0.16), size=3, reason="extra rest activity of "
                           "those channels at gamma = pi/2 (what the compensation removes); "
                           "checked against paper 004's Table II (see the module notes)"),
    "coactivation": Spread("uniform", (0.15, 0.3), reason="antagonist activation per unit of "
                           "intensity above the knee"),
    "coactivation_knee": Spread("uniform", (0.5, 0.65), reason="intensity from which the "
                                "antagonist joins in"),
    "rest_level": Spread("uniform", (0.02, 0.05), size=8, reason="rest activity per channel "
                         "at gamma = 0 (fraction of full activation)"),
    "gain": Spread("uniform", (70.0, 100.0), reason="EMG amplitude at full activation, Myo "
                   "int8 units"),
    "reaction_time_s": Spread("uniform", (0.2, 0.35), reason="reaction to a target's onset"),
    "visual_gain": Spread("uniform", (1.0, 1.6), reason="correction of the intent per unit of "
                          "cursor error (1/s)"),
    "motor_noise": Spread("uniform", (0.03, 0.08), reason="relative SD of each movement's "
                          "drive (signal-dependent)"),
    "max_effort": Spread("uniform", (0.95, 1.0), reason="most intensity the subject produces"),
    "fatigue_per_h": Spread("uniform", (0.03, 0.1), reason="EMG amplitude increase per hour"),
})
_SYNERGY_AMPLITUDES = ((-1, 0.35), (0, 1.0), (1, 0.5))   # (channel offset, share of the centre)


def armband_cohort(subjects: list[str], seed: int) -> list[ArmbandProfile]:
    """One profile per subject, drawn from :data:`COHORT_SPREADS`; person ``i`` depends only
    on ``seed`` and ``i``."""
    S = COHORT_SPREADS
    out = []
    for i, sid in enumerate(subjects):
        r = np.random.default_rng([seed, 4049, i])
        w = np.zeros((8, 4))
        for m in range(4):  # each movement loads two or three neighbouring channels
            centre = (2 * m + S["synergy_shift"].draw(r)) % 8
            for off, amp in _SYNERGY_AMPLITUDES:
                w[(centre + off) % 8, m] += amp * S["synergy_scale"].draw(r)
        w += S["crosstalk"].draw(r)
        load = np.zeros(8)
        loaded = S["posture_channels"].draw(r)
        load[loaded] = S["posture_load"].draw(r)
        out.append(ArmbandProfile(
            subject=sid,
            synergies=tuple(tuple(float(v) for v in row) for row in w),
            coactivation=S["coactivation"].draw(r),
            coactivation_knee=S["coactivation_knee"].draw(r),
            rest_level=tuple(float(v) for v in S["rest_level"].draw(r)),
            posture_load=tuple(float(v) for v in load),
            gain=S["gain"].draw(r),
            reaction_time_s=S["reaction_time_s"].draw(r),
            visual_gain=S["visual_gain"].draw(r),
            motor_noise=S["motor_noise"].draw(r),
            max_effort=S["max_effort"].draw(r),
            fatigue_per_h=S["fatigue_per_h"].draw(r),
        ))
    return out


def quaternion_about_x(angle_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle_rad`` about the x axis."""
    return (math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0)


class ArmbandWorld:
    """One subject's armband world, stepped at ``step_rate_hz`` (a divisor of the EMG rate).

    Parameters
    ----------
    profile : ArmbandProfile
    seed : list of int
    origin_s : float
        Session time at which this world starts.
    """

    def __init__(self, profile: ArmbandProfile, seed: list[int], *, step_rate_hz: float = 50.0,
                 emg_rate_hz: float = 200.0, imu_rate_hz: float = 50.0,
                 origin_s: float = 0.0) -> None:
        self.profile = profile
        self.rng = np.random.default_rng(seed)
        self.dt = 1.0 / step_rate_hz
        self.origin_s = float(origin_s)
        self.t = self.origin_s
        self._n_steps = 0
        self.emg_rate_hz = emg_rate_hz
        self._emg_per_step = int(round(emg_rate_hz / step_rate_hz))
        self._imu_every = max(1, int(round(step_rate_hz / imu_rate_hz)))
        self._w = np.asarray(profile.synergies)                    # (8, 4)
        self._rest = np.asarray(profile.rest_level)
        self._load = np.asarray(profile.posture_load)
        self.emg = MyoEmgStream(self.rng, emg_rate_hz, self.origin_s)
        # subject state
        self.gamma = 0.0                   # forearm angle from the vertical (rad)
        self.cue: tuple[str, float] = ("rest", -1e9)
        self.prompt_levels = np.zeros(4)   # prompted activation (calibration)
        self.target: tuple[float, float] | None = None
        self.cursor_visible = True
        self.cursor = (0.0, 0.0)           # what the screen shows
        self._seen: list[tuple[float, tuple[float, float]]] = [(-1e9, (0.0, 0.0))]
        self.intent = [0.0, 0.0]
        self._act = [0.0, 0.0, 0.0, 0.0]
        self._act_alpha = min(1.0, self.dt / 0.05)
        self._gbuf: list[float] = []
        self._gi = 0
        self._imu_buf: list[list[float]] = []
        self._imu_t: list[float] = []

    # -- what the devices and the experimenter do to the world ---------------------------------

    def show(self, **state: object) -> None:
        if "cue" in state:
            self.cue = (str(state["cue"]), self.t)
        if "prompt_levels" in state:
            self.prompt_levels = np.asarray(state["prompt_levels"], dtype=float)
        if "target" in state:
            tgt = state["target"]
            self.target = None if tgt is None else (float(tgt[0]), float(tgt[1]))  # type: ignore[index]
        if "cursor" in state:
            self.cursor = tuple(state["cursor"])  # type: ignore[assignment]
            self._seen.append((self.t, self.cursor))
            if len(self._seen) > 64:
                del self._seen[:32]
        if "cursor_visible" in state:
            self.cursor_visible = bool(state["cursor_visible"])

    def vibrate(self, on_s: float) -> None:
        """The Myo can buzz; the simulated subject ignores it."""

    def set_posture(self, gamma_rad: float) -> None:
        """The subject holds the forearm at ``gamma_rad`` from the vertical."""
        self.gamma = float(gamma_rad)

    # -- behaviour -----------------------------------------------------------------------------

    def _cursor_seen(self) -> tuple[float, float]:
        when = self.t - self.profile.reaction_time_s
        for ts, c in reversed(self._seen):
            if ts <= when:
                return c
        return (0.0, 0.0)

    def _intended_activations(self) -> list[float]:
        p = self.profile
        cue, since = self.cue
        if cue == "follow-prompt":        # calibration: follow the prompted levels
            noise = self._gauss4()
            return [a * p.max_effort * (1.0 + 0.5 * p.motor_noise * n)
                    for a, n in zip(self.prompt_levels.tolist(), noise)]
        if cue == "reach" and self.target is not None and self.t - since > p.reaction_time_s:
            d1, d2 = self.intent
            if self.cursor_visible:   # integrate the seen error (delayed by the reaction time)
                cx, cy = self._cursor_seen()
                k = p.visual_gain * self.dt
                d1 += k * (self.target[0] - cx)
                d2 += k * (self.target[1] - cy)
            lim = p.max_effort
            d1 = -lim if d1 < -lim else (lim if d1 > lim else d1)
            d2 = -lim if d2 < -lim else (lim if d2 > lim else d2)
            self.intent = [d1, d2]
            a = (d1 if d1 > 0 else 0.0, d2 if d2 > 0 else 0.0,
                 -d1 if d1 < 0 else 0.0, -d2 if d2 < 0 else 0.0)
            # signal-dependent motor noise on each movement's drive
            return [ai * (1.0 + p.motor_noise * n) for ai, n in zip(a, self._gauss4())]
        # relax (rest, hold with the hand relaxed, or before reacting)
        self.intent = [0.0, 0.0]
        return [0.0, 0.0, 0.0, 0.0]

    def _gauss4(self) -> list[float]:
        if self._gi + 4 > len(self._gbuf):
            self._gbuf = self.rng.standard_normal(4096).tolist()
            self._gi = 0
        self._gi += 4
        return self._gbuf[self._gi - 4:self._gi]

    def advance(self, t_s: float) -> None:
        while self.origin_s + (self._n_steps + 1) * self.dt <= t_s + 1e-9:
            self._step()

    def _step(self) -> None:
        p = self.profile
        self._n_steps += 1
        self.t = self.origin_s + self._n_steps * self.dt
        a = self._intended_activations()
        # antagonist co-activation at high intensity: movement k recruits its opposite k +- 2
        knee, co = p.coactivation_knee, p.coactivation
        ex = [(v - knee) * co if v > knee else 0.0 for v in a]
        alpha = self._act_alpha
        act = self._act
        for k, opp in ((0, 2), (1, 3), (2, 0), (3, 1)):
            v = a[k] + ex[opp]
            v = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
            act[k] += (v - act[k]) * alpha
        fatigue = 1.0 + p.fatigue_per_h * self.t / 3600.0
        posture = self._load * (1.0 - math.cos(self.gamma)) if self.gamma else 0.0
        level = np.dot(self._w, act) * (fatigue * p.gain) + (self._rest + posture) * p.gain
        self.emg.emit(level, self._emg_per_step)
        if self._n_steps % self._imu_every == 0:
            q = quaternion_about_x(self.gamma + 0.01 * self._gauss4()[0])
            self._imu_buf.append([*q, 0.0, math.sin(self.gamma), math.cos(self.gamma),
                                  0.0, 0.0, 0.0])
            self._imu_t.append(self.t)

    # -- sensors -------------------------------------------------------------------------------

    def drain_emg(self) -> tuple[np.ndarray, np.ndarray]:
        return self.emg.drain()

    def drain_imu(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._imu_buf:
            return np.empty((0, 10)), np.empty(0)
        data, t = np.array(self._imu_buf), np.array(self._imu_t)
        self._imu_buf.clear()
        self._imu_t.clear()
        return data, t
