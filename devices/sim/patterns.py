"""A simulated motion-pattern world (paper 001, section 4.1): a subject who performs the hand
motion pattern shown on a display, and six Otto Bock 13E200-like electrodes.

The electrodes sit over the six muscle groups of the paper's Table 2, in this order: thumb
extensor (extensor pollicis), thumb flexor (flexor pollicis longus), index extensor (extensor
indicis proprius), index flexor (flexor digitorum superficialis, index), extensor of the other
three fingers (extensor digitorum communis and extensor digiti quinti proprius), flexor of the
other three fingers (flexor digitorum superficialis, three fingers). Like the 13E200 they give
the rectified, smoothed EMG amplitude, 0..5 V, here sampled at 100 Hz.

A pattern's state (thumb, index, others; -1 extended, 1 flexed) activates the extensor or the
flexor of each moving degree of freedom. The activations reach the channels through a mixing
matrix (the diagonal plus crosstalk), scaled by each channel's gain. The subject answers the
``go`` cue after a reaction time that varies from recording to recording, contracts over a
rise time, holds (more than half of the 5-s recording), releases and relaxes. On top:

* signal-dependent noise (smoothed, relative to the amplitude) and a small noise floor;
* effort that varies between recordings, and unintended co-activation of the muscles that
  should stay relaxed, both shrinking with the subject's skill;
* a learning effect: skill grows over sessions from ``skill0`` towards 1 with time constant
  ``learning_sessions`` (the display tells the subject the session number);
* fatigue: amplitude and noise grow with each contraction of the session (the display tells
  the repetition group; a session starts rested after the half-hour pause);
* electrode placement: each session's channel gains vary a little (the electrodes are put on
  again), the same for every recording of that session.

Cohort (:func:`pattern_cohort`): ids starting with ``amp`` are amputees (more crosstalk, and
the thumb flexor and index extensor signals largely shared, so patterns 2 and 10 mix up, as in
the paper's section 4.4); the other subjects alternate by their index among the healthy ones
between a trained profile (testee M: skilled from the first session) and an untrained one
(testee F: lower skill that improves over the sessions).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import signal

from ..errors import DeviceValueError
from .spreads import Spread, spread_table

__all__ = ["MUSCLES", "PatternProfile", "COHORT_SPREADS", "pattern_cohort", "PatternWorld",
           "muscle_activation"]

#: Muscle groups under the six electrodes, in channel order (paper Table 2).
MUSCLES: tuple[str, ...] = ("thumb_extensor", "thumb_flexor", "index_extensor", "index_flexor",
                            "others_extensor", "others_flexor")
_MAX_V = 5.0
_CHUNK = 64
_MERGE = 64


def muscle_activation(state: tuple[int, int, int]) -> np.ndarray:
    """Which of the six muscles a state (thumb, index, others) contracts: (6,) of 0/1."""
    a = np.zeros(6)
    for dof, s in enumerate(state):
        if s == -1:
            a[2 * dof] = 1.0
        elif s == 1:
            a[2 * dof + 1] = 1.0
        elif s != 0:
            raise DeviceValueError(f"state {tuple(state)}: each value must be -1, 0 or 1")
    return a


@dataclass(frozen=True)
class PatternProfile:
    """Traits of one simulated subject of the motion-pattern study."""

    subject: str
    group: str                          # "trained", "untrained" or "amputee"
    seed: int                           # draws that must agree across attempts (placement)
    mixing: tuple[tuple[float, ...], ...]   # (6 channels, 6 muscles)
    gain_v: tuple[float, ...]           # (6,) channel amplitude at full activation (V)
    rest_v: tuple[float, ...]           # (6,) amplitude of the relaxed muscles (V)
    effort: float                       # mean contraction level (fraction of the maximum)
    effort_sd: float                    # relative SD of the level between recordings, skill 1
    noise: float                        # relative SD of the amplitude within a recording
    noise_floor_v: float
    spill: float                        # co-activation of relaxed muscles at skill 0
    skill0: float                       # skill in the first session (0..1)
    learning_sessions: float            # time constant of the learning effect (sessions)
    reaction_time_s: float
    reaction_sd_s: float
    rise_s: float
    hold_s: float
    fall_s: float
    fatigue_per_contraction: float      # relative amplitude increase per contraction
    placement_sd: float                 # relative SD of a channel's gain between sessions

    def to_dict(self) -> dict:
        return asdict(self)

    def skill(self, session: int) -> float:
        """Skill in session ``session`` (1-based)."""
        k = max(0, int(session) - 1)
        return 1.0 - (1.0 - self.skill0) * math.exp(-k / self.learning_sessions)


def _u(low: float, high: float, reason: str, size: int | None = None) -> Spread:
    return Spread("uniform", (low, high), size=size, reason=reason)


def _fixed(value: float, reason: str) -> Spread:
    return Spread("fixed", (value,), reason=reason)


_SHARED = ("the paper's testees, healthy or amputee, are not described beyond their group; "
           "the spread is what the simulation needs")
#: Between-subject spreads of the motion-pattern study (paper 001, section 4), per group, in
#: draw order: first the group's crosstalk and learning traits, then the traits every group
#: draws alike (``all``). ``mixing_diagonal`` and ``crosstalk`` build the (6, 6) mixing matrix
#: (neighbouring electrodes at the full crosstalk draw, others at 0.4 of it).
COHORT_SPREADS = spread_table({
    "amputee": {
        "crosstalk": _u(0.12, 0.28, "incomplete forearm musculature, electrode "
                        "positions affected; signals 'crossing and uncertain' (section 4.4)"),
        "thumb_index_share": _u(0.45, 0.47, "thumb bending and index extension share much "
                                "information, so patterns 2 and 10 mix up (section 4.4)"),
        "skill0": _fixed(0.9, "a long-time Otto Bock Sensor Hand user, trained (section 4.4)"),
        "learning_sessions": _fixed(2.0, "slow further learning"),
        "spill": _fixed(0.25, "co-activation of relaxed muscles at skill 0"),
        "effort_sd": _fixed(0.10, "effort varies more between recordings"),
        "noise": _fixed(0.08, "noisier residual-limb signals"),
    },
    "trained": {
        "crosstalk": _u(0.04, 0.12, "healthy forearm, electrodes over distinct muscles"),
        "skill0": _fixed(0.95, "testee M: over a year of muscular training (section 4.1)"),
        "learning_sessions": _fixed(1.0, "little left to learn"),
        "spill": _fixed(0.3, "co-activation of relaxed muscles at skill 0"),
        "effort_sd": _fixed(0.06, "steady effort"),
        "noise": _fixed(0.05, "within-recording amplitude noise"),
    },
    "untrained": {
        "crosstalk": _u(0.05, 0.14, "healthy forearm, electrodes over distinct muscles"),
        "skill0": _fixed(0.15, "testee F: no experience; her ratios reach M's in sessions "
                         "4-5 (section 4.1)"),
        "learning_sessions": _fixed(1.4, "learning time constant (sessions)"),
        "spill": _fixed(0.45, "more co-activation of the muscles that should stay relaxed"),
        "effort_sd": _fixed(0.07, "effort varies between recordings"),
        "noise": _fixed(0.06, "within-recording amplitude noise"),
    },
    "all": {
        "mixing_diagonal": _u(0.9, 1.0, "each electrode's gain for the muscle under it",
                              size=6),
        "placement_seed": Spread("integers", (0, 2**31 - 1), reason="seeds the per-session "
                                 "electrode placement draws, the same in every attempt"),
        "gain_v": _u(2.6, 3.6, "13E200 envelope at full activation (V, range 0-5 V)", size=6),
        "rest_v": _u(0.05, 0.12, "envelope of a relaxed muscle (V), below the paper's 0.5 V "
                     "activity threshold", size=6),
        "effort": _u(0.65, 0.8, "mean contraction level (fraction of maximum); " + _SHARED),
        "noise_floor_v": _fixed(0.015, "electrode noise floor (V)"),
        "reaction_time_s": _u(0.35, 0.55, "reaction to the go cue; " + _SHARED),
        "reaction_sd_s": _fixed(0.12, "its variation between recordings"),
        "rise_s": _u(0.3, 0.45, "relax -> contract"),
        "hold_s": _u(2.8, 3.1, "hold at least half of the 5-s recording (section 4.1)"),
        "fall_s": _u(0.25, 0.4, "hold -> relax"),
        "fatigue_per_contraction": _u(0.002, 0.004, "relative amplitude increase per "
                                      "contraction"),
        "placement_sd": _fixed(0.04, "relative SD of a channel's gain between sessions (the "
                               "electrodes are put on again)"),
    },
})


def _mixing(r: np.random.Generator, crosstalk: Spread) -> np.ndarray:
    m = np.eye(6) * COHORT_SPREADS["all"]["mixing_diagonal"].draw(r)
    for c in range(6):
        for k in range(6):
            if c != k:   # neighbouring electrodes pick up more
                near = 1.0 if abs(c - k) == 1 or {c, k} in ({0, 2}, {1, 3}, {2, 4}, {3, 5}) \
                    else 0.4
                m[c, k] = near * crosstalk.draw(r)
    return m


def pattern_cohort(subjects: list[str], seed: int) -> list[PatternProfile]:
    """One profile per subject, drawn from :data:`COHORT_SPREADS`: person ``i``'s draws depend
    only on ``seed`` and ``i``; the group on whether the id starts with ``amp`` and, for a
    healthy subject, on how many healthy subjects come before it (even: trained, odd:
    untrained; see the module notes)."""
    out = []
    healthy = 0
    for i, sid in enumerate(subjects):
        r = np.random.default_rng([seed, 1001, i])
        amputee = sid.lower().startswith("amp")
        if amputee:
            group = "amputee"
        else:
            group = "trained" if healthy % 2 == 0 else "untrained"
            healthy += 1
        g, a = COHORT_SPREADS[group], COHORT_SPREADS["all"]
        m = _mixing(r, g["crosstalk"])
        if group == "amputee":
            # thumb bending and index extension: much shared information (section 4.4)
            share = g["thumb_index_share"].draw(r)
            b1, b2 = m[:, 1].copy(), m[:, 2].copy()
            m[:, 1] = (1 - share) * b1 + share * b2
            m[:, 2] = share * b1 + (1 - share) * b2
        out.append(PatternProfile(
            subject=sid, group=group, seed=a["placement_seed"].draw(r),
            mixing=tuple(tuple(float(v) for v in row) for row in m),
            gain_v=tuple(float(v) for v in a["gain_v"].draw(r)),
            rest_v=tuple(float(v) for v in a["rest_v"].draw(r)),
            effort=a["effort"].draw(r), effort_sd=g["effort_sd"].draw(r),
            noise=g["noise"].draw(r), noise_floor_v=a["noise_floor_v"].draw(r),
            spill=g["spill"].draw(r), skill0=g["skill0"].draw(r),
            learning_sessions=g["learning_sessions"].draw(r),
            reaction_time_s=a["reaction_time_s"].draw(r),
            reaction_sd_s=a["reaction_sd_s"].draw(r),
            rise_s=a["rise_s"].draw(r), hold_s=a["hold_s"].draw(r),
            fall_s=a["fall_s"].draw(r),
            fatigue_per_contraction=a["fatigue_per_contraction"].draw(r),
            placement_sd=a["placement_sd"].draw(r)))
    return out


def _envelope(s: np.ndarray, on: float, rise: float, hold: float, fall: float) -> np.ndarray:
    """0 -> 1 (raised cosine over ``rise``) -> 1 for ``hold`` -> 0 (over ``fall``), at times
    ``s`` since the go cue."""
    e = np.zeros_like(s)
    up = (s >= on) & (s < on + rise)
    e[up] = 0.5 - 0.5 * np.cos(np.pi * (s[up] - on) / rise)
    e[(s >= on + rise) & (s < on + rise + hold)] = 1.0
    t_dn = on + rise + hold
    dn = (s >= t_dn) & (s < t_dn + fall)
    e[dn] = 0.5 + 0.5 * np.cos(np.pi * (s[dn] - t_dn) / fall)
    return e


class PatternWorld:
    """One subject's motion-pattern world for one attempt, stepped at ``step_rate_hz``.

    Parameters
    ----------
    profile : PatternProfile
    seed : list of int
        Seeds this attempt's random generator.
    step_rate_hz : float
        Control rate; the electrodes give ``emg_rate_hz / step_rate_hz`` samples per step.
    origin_s : float
        Session time at which this world starts.
    """

    def __init__(self, profile: PatternProfile, seed: list[int], *,
                 step_rate_hz: float = 100.0, emg_rate_hz: float = 100.0,
                 origin_s: float = 0.0) -> None:
        self.profile = profile
        self.rng = np.random.default_rng(seed)
        self.origin_s = float(origin_s)
        self.t = self.origin_s
        self.emg_rate_hz = float(emg_rate_hz)
        self._per_step = max(1, int(round(emg_rate_hz / step_rate_hz)))
        self.dt = 1.0 / step_rate_hz
        self._n_steps = 0
        self._n_emitted = 0
        self._drained = 0
        self._mix = np.asarray(profile.mixing)
        self._rest = np.asarray(profile.rest_v)
        self.session = 1
        self.group = 1
        self._contractions = 0
        self._gain = self._session_gain(1)
        # the smoothing of the electrodes' amplitude output applies to the noise (5 Hz)
        self._sos = signal.butter(1, 5.0, fs=emg_rate_hz, output="sos")
        _, h = signal.sosfreqz(self._sos, worN=1024, fs=emg_rate_hz)
        self._noise_gain = 1.0 / math.sqrt(float(np.mean(np.abs(h) ** 2)))
        self._zi = np.zeros((self._sos.shape[0], 2, 12))
        self._noise = np.empty((0, 12))
        self._nbase = 1                       # absolute number of the noise buffer's first row
        self._cache = np.empty((0, 6))        # samples computed ahead under the current plan
        self._cache_t = np.empty(0)           # and their times
        self._cache_k0: int | None = None
        self._plan: tuple | None = None       # (go_s, on, rise, hold, fall, level (6,))
        # emitted and not yet drained, in order: (data, t_s) of each emit since the last drain
        # (fewer than _MERGE), after blocks of _MERGE emits each merged into one (_merged)
        self._ready: list[tuple[np.ndarray, np.ndarray]] = []
        self._merged: list[tuple[np.ndarray, np.ndarray]] = []

    # -- what the display and the experimenter do ----------------------------------------------

    def _session_gain(self, session: int) -> np.ndarray:
        p = self.profile
        r = np.random.default_rng([p.seed, 77, int(session)])
        return np.asarray(p.gain_v) * (1.0 + p.placement_sd * r.standard_normal(6))

    def show(self, **state: object) -> None:
        """The display's state: ``session``, ``group``, ``pattern_state`` and ``cue``
        (``go`` starts the prompted pattern; anything else relaxes)."""
        if "session" in state and int(state["session"]) != self.session:  # type: ignore[arg-type]
            self.session = int(state["session"])  # type: ignore[arg-type]
            self._gain = self._session_gain(self.session)
        if "group" in state:
            self.group = int(state["group"])  # type: ignore[arg-type]
        self._cache_k0 = None                 # the subject reacts to what is shown from now on
        if "cue" not in state:
            return
        cue = str(state["cue"])
        pstate = state.get("pattern_state")
        if cue != "go" or pstate is None:
            self._plan = None
            return
        act = muscle_activation(tuple(int(v) for v in pstate))  # type: ignore[arg-type]
        if not act.any():          # relaxation: nothing to contract
            self._plan = None
            return
        p, r = self.profile, self.rng
        skill = p.skill(self.session)
        on = max(0.1, p.reaction_time_s + p.reaction_sd_s * (1.5 - 0.5 * skill)
                 * float(r.standard_normal()))
        rise = p.rise_s * float(r.uniform(0.85, 1.2))
        fall = p.fall_s * float(r.uniform(0.85, 1.2))
        hold = p.hold_s * float(r.uniform(0.92, 1.05))
        hold = min(hold, 4.8 - on - rise - fall)        # relaxed again before the end
        sd = p.effort_sd * (1.0 + 2.0 * (1.0 - skill))
        level = act * p.effort * (1.0 + sd * r.standard_normal(6))
        spill = p.spill * (1.0 - skill) * r.uniform(0.0, 1.0, size=6) * (1.0 - act)
        n_before = (self.group - 1) * 10 + self._contractions
        fatigue = 1.0 + p.fatigue_per_contraction * n_before
        self._contractions += 1
        level = np.clip(level + spill, 0.0, 1.0) * fatigue
        self._plan = (self.t, on, rise, max(hold, 0.5), fall, level)

    # -- time ----------------------------------------------------------------------------------

    def advance(self, t_s: float) -> None:
        n = int(math.floor((t_s - self.origin_s) / self.dt + 1e-9)) - self._n_steps
        if n > 0:
            self._emit(n * self._per_step)
            self._n_steps += n
            self.t = self.origin_s + self._n_steps * self.dt

    def _noise_rows(self, k0: int, n: int) -> np.ndarray:
        """Noise of samples ``k0 .. k0 + n - 1`` (1-based absolute sample numbers); the same
        rows whenever they are asked for again."""
        if k0 < self._nbase:
            raise RuntimeError("noise of past samples was already discarded")
        while k0 + n > self._nbase + len(self._noise):
            white = self.rng.standard_normal((_CHUNK * 16, 12))
            c, self._zi = signal.sosfilt(self._sos, white, axis=0, zi=self._zi)
            drop = k0 - self._nbase
            self._noise = np.concatenate([self._noise[drop:], c * self._noise_gain])
            self._nbase = k0
        i = k0 - self._nbase
        return self._noise[i:i + n]

    def _compute(self, k0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Electrode samples ``k0 .. k0 + n - 1`` under the current plan, (n, 6) V, and their
        session times (n,) s."""
        p = self.profile
        t = self.origin_s + (k0 + np.arange(n)) / self.emg_rate_hz
        noise = self._noise_rows(k0, n)
        if self._plan is None:
            amp = np.broadcast_to(self._rest, (n, 6))
        else:
            go, on, rise, hold, fall, level = self._plan
            env = _envelope(t - go, on, rise, hold, fall)
            amp = self._rest + np.outer(env, self._mix @ level) * self._gain
        fat = 1.0 + 2.0 * p.fatigue_per_contraction * ((self.group - 1) * 10 + self._contractions)
        v = amp * (1.0 + p.noise * fat * noise[:, :6]) + p.noise_floor_v * noise[:, 6:]
        return np.clip(v, 0.0, _MAX_V), t

    def _emit(self, n: int) -> None:
        k0 = self._n_emitted + 1
        c0 = self._cache_k0
        if c0 is None or not (c0 <= k0 and k0 + n <= c0 + len(self._cache)):
            self._cache, self._cache_t = self._compute(k0, max(n, _CHUNK))  # look ahead
            c0 = self._cache_k0 = k0
        i = k0 - c0
        # the drain's block is cut here, with the samples (the drain only hands it out)
        ready = self._ready
        ready.append((self._cache[i:i + n].copy(), self._cache_t[i:i + n].copy()))
        if len(ready) >= _MERGE:              # stepped long without a drain: keep it compact
            self._merged.append((np.concatenate([v for v, _ in ready]),
                                 np.concatenate([t for _, t in ready])))
            ready.clear()
        self._n_emitted += n

    # -- sensors -------------------------------------------------------------------------------

    def drain_emg(self) -> tuple[np.ndarray, np.ndarray]:
        """Every electrode sample since the last drain: ``(data (n, 6) V, t_s (n,))``."""
        ready = self._ready
        if len(ready) == 1 and not self._merged:
            return ready.pop()
        blocks = self._merged + ready
        self._merged, self._ready = [], []
        if not blocks:
            return np.empty((0, 6)), np.empty(0)
        return (np.concatenate([v for v, _ in blocks]),
                np.concatenate([t for _, t in blocks]))
