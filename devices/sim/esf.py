"""A simulated world of the ESF grasp study (paper 001): a subject wearing the HIT/DLR
Prosthetic Hand II, six EMG envelope electrodes, three electrotactile electrodes on the upper
arm (A thumb, B index, C the other three fingers) and three vibration motors beside them.

The hand
    Three motors (thumb, index, other three fingers). Preshape drives each motor to the
    posture of the grasp type; closing moves a motor at :data:`MOTOR_SPEED_RAD_S` until its
    fingers touch the object, after which its base-joint torque follows the commanded closing
    force with a first-order lag (``motor_tau_s``). Torques are in the unit of the paper's
    Table 1 (printed as N m); the slip model reads them as the fingertip normal force of each
    finger the motor drives.
The slip model
    When the subject lifts, the object stays in the hand if friction can carry its weight,
    ``friction * sum_m(c_m * tau_m) >= m g``, with ``c_m`` the fingers a motor drives
    (:data:`CONTACTS`: 1, 1, 3) and ``friction`` the object's effective friction coefficient
    (surface friction and the form closure of the grasp). Otherwise it slips out: the fingers
    close on nothing and the torques fall to zero, which the trial sees on the sensors. None
    of the paper's objects is fragile, so too much force does no harm here.
The subject
    Closes the hand by contracting the flexor (its EMG envelope crosses the trial's activity
    threshold) and stops when satisfied; lifts and releases on the cues. One strategy serves
    every condition:

    * It always anticipates the closing force by eye: a log-normal draw around the middle of
      the band of the object's target grade (``visual_sd``, wider for objects of no stated
      size, and ``visual_bias``), and stops contracting when the hand's commanded force
      reaches it (as timing the contraction does: the hand closes at a constant rate). This
      is all there is under ``NESF``.
    * Under ``WESF`` it attends to the electrodes, under ``WVM`` to the vibration motors (the
      condition decides only what it attends to). What it feels is what those devices
      delivered in the world (stimulation after the stimulator's latency, vibration
      frequencies), turned into a grade by the frequency -> grade mapping it learned from the
      protocol's grade table, then through its per-grasp perception: each true grade ``g`` is
      felt as itself with probability ``esf_correct[g - 1]`` (``vib_correct`` for vibration),
      else as a neighbouring grade, drawn once per grasp. The grade felt on the strongest
      active channel corrects the visual estimate: while it is below the object's target
      grade (Table 4, as the subject has learned it) the subject keeps closing past the
      estimate; when it reaches the target grade the subject stops after its reaction time,
      early if that comes before the estimate. When nothing is felt the subject stops at the
      visual estimate, exactly as under ``NESF``.
    * It gives up after ``give_up_s`` of contraction (it stops where the closure is then).

    Healthy subjects distinguish the high vibration frequencies (power grasps) better than the
    electrotactile grades and the low ones (hook and pinch) worse; the amputee feels vibration
    worse throughout ("skin stimulation may work better than vibration feelings", section
    4.4).

    Calibration (paper 001, section 4.2, Fig. 9: with feedback the healthy subject was more
    successful in power grasp, hook and pinch; ESF worked better in hook and pinch, "because
    skin is more sensitive to stimulation", vibration better in power grasp, "because higher
    vibration frequency is easier to distinguish"). The healthy vibration accuracies were
    (0.55, 0.6, 0.7, 0.85, 0.95, 0.97) per grade, so grades 3 and 4 — the targets of the small
    cylinder, the small bottle and the complex shape, power grasps — were felt worse by
    vibration than by ESF, and a population of 12 was less successful with vibration than with
    ESF in power grasp (-5.5 points) and no more successful in pinch than without feedback
    (-1.7 points). Grades 3-5 are now felt by vibration with 0.93, 0.95, 0.96 (grades 3-6 at
    least as well as by ESF, 0.9-0.95); grade 2 (the pen, the coin) stays at 0.6, felt worse
    than ESF (raising it to 0.75 changed neither the pinch nor the hook). With it, 12 users
    succeeded in power grasp in 94.5 % with vibration against 95.7 % with ESF (was 90.2 %):
    both near the ceiling, so vibration cannot come out ahead there by much; in the hook
    vibration now matches ESF (90.0 against 89.6 %: the steel stick is a hook with a grade-5
    target, and perception here is per grade, not per grasp type); the pinch stays at
    79.2 % with vibration, no better than without feedback (``handlab power
    sessions/examples/esf-grasp-dry-run.toml --population 12``).

Every random draw of a grasp is made when the world is built, so a grasp depends only on the
subject's profile and the world's seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from handlab.models.esf import GRADES, GRASP_SPLITS, StimulationGrade

from ..errors import DeviceValueError
from .spreads import Spread, spread_table

__all__ = ["EsfObject", "EsfProfile", "EsfWorld", "COHORT_SPREADS", "esf_cohort", "holds",
           "normal_force", "holding_closure", "band_centres", "grade_of_frequency", "CONTACTS",
           "G_M_S2", "AMPUTEE_PREFIX"]

G_M_S2 = 9.81
#: Fingers driven by each motor (thumb, index, the other three).
CONTACTS = (1.0, 1.0, 3.0)
#: Grasp type -> share of the closure force per motor (eq. 8 for the pinch).
SPLITS = GRASP_SPLITS
OPEN_RAD = 0.0
CLOSED_RAD = 1.6
MOTOR_SPEED_RAD_S = 2.0
PRESHAPE_RAD = {"grasp": (0.2, 0.2, 0.2), "hook": (0.0, 0.3, 0.3), "pinch": (0.3, 0.3, 1.4)}
DEFAULT_DIAMETER_MM = 60.0
#: Subject ids starting with this (any case) get the amputee profile.
AMPUTEE_PREFIX = "amp"


def band_centres(grades: "tuple[StimulationGrade, ...]") -> tuple[float, ...]:
    """The middle of each grade's force band; the open top band (``force_high`` infinite) is
    taken as wide as the band below it (Table 1: > 0.85 -> 0.85-1.05, middle 0.95)."""
    out = []
    for i, g in enumerate(grades):
        hi = g.force_high
        if not math.isfinite(hi):
            width = (grades[i - 1].force_high - grades[i - 1].force_low) if i else 2 * g.force_low
            hi = g.force_low + (width if width > 0 else 0.1)
        out.append(0.5 * (g.force_low + hi))
    return tuple(out)


@dataclass(frozen=True)
class EsfObject:
    """An object of Table 4: grasp type, weight (g), effective friction coefficient, target
    grade (1..6) and size D (mm; None where the paper gives none)."""

    name: str
    grasp_type: str
    weight_g: float
    friction: float
    target_grade: int
    diameter_mm: float | None = None

    def contact_rad(self, motor: int) -> float:
        """Position at which motor ``motor``'s fingers touch the object."""
        if self.grasp_type == "pinch":
            return 0.9
        if self.grasp_type == "hook":
            return 1.2
        d = self.diameter_mm if self.diameter_mm is not None else DEFAULT_DIAMETER_MM
        return float(min(1.4, max(0.25, 1.45 - d / 80.0)))


def normal_force(torques: "list[float] | tuple[float, ...]") -> float:
    """Total grip force on the object: ``sum_m(c_m * tau_m)``."""
    return float(sum(c * max(t, 0.0) for c, t in zip(CONTACTS, torques)))


def holds(obj: EsfObject, torques: "list[float] | tuple[float, ...]") -> bool:
    """True if the grasp carries the object: ``friction * normal_force >= m g``."""
    return obj.friction * normal_force(torques) >= obj.weight_g / 1000.0 * G_M_S2


def holding_closure(obj: EsfObject) -> float:
    """The per-motor closing force (on the motors the grasp type loads fully, half of it on
    each for a pinch: the force a felt grade codes) at which the object just holds."""
    w = SPLITS[obj.grasp_type]
    per_unit = sum(c * s for c, s in zip(CONTACTS, w))
    return obj.weight_g / 1000.0 * G_M_S2 / (obj.friction * per_unit) * max(w)


@dataclass(frozen=True)
class EsfProfile:
    """Traits of one simulated prosthesis user."""

    subject: str
    amputee: bool
    reaction_time_s: float
    effort: float                        # flexor activation while closing (0..1)
    emg_gain_v: float                    # envelope at full activation (V)
    emg_rest_v: float
    emg_noise_v: float
    visual_sd: float                     # log SD of the force anticipated by eye
    visual_bias: float                   # log bias of that anticipation
    esf_correct: tuple[float, ...]       # P(grade g felt as g), electrotactile, g = 1..6
    vib_correct: tuple[float, ...]       # the same for vibration
    give_up_s: float                     # stops contracting after this long, whatever is felt

    def to_dict(self) -> dict:
        return asdict(self)


#: P(grade g felt as g) by vibration, g = 1..6, for a healthy subject (before ``vib_offset``).
_VIB_HEALTHY = (0.55, 0.6, 0.93, 0.95, 0.96, 0.97)


def _u(low: float, high: float, reason: str, size: int | None = None) -> Spread:
    return Spread("uniform", (low, high), size=size, reason=reason)


#: Between-subject spreads of the ESF grasp study (paper 001, sections 4.2 and 4.4), in draw
#: order: the group's (``healthy``, ``amputee``) perception and reaction spreads, and those
#: every subject draws alike (``all``). The vibration accuracy per grade is
#: :data:`_VIB_HEALTHY` plus ``vib_offset`` (minus ``vib_loss`` for the amputee, at least
#: ``vib_floor``), at most 0.99.
COHORT_SPREADS = spread_table({
    "healthy": {
        "esf_correct": _u(0.9, 0.95, "P(grade g felt as g), electrotactile, g = 1..6", size=6),
        "reaction_time_s": _u(0.25, 0.33, "reaction to a felt grade"),
    },
    "amputee": {
        "esf_correct": _u(0.86, 0.9, "ESF felt almost as well as by healthy subjects: 'skin "
                          "stimulation may work better than vibration feelings' (4.4)", size=6),
        "reaction_time_s": _u(0.3, 0.4, "a longer reaction time"),
        "vib_loss": Spread("fixed", (0.3,), reason="vibration felt much worse: nerve damage "
                           "and suture (section 4.4)"),
        "vib_floor": Spread("fixed", (0.3,), reason="at least chance-like recognition"),
    },
    "all": {
        "vib_offset": _u(-0.03, 0.02, "per-grade spread around the healthy vibration "
                         "accuracies (high frequencies felt best)", size=6),
        "effort": _u(0.5, 0.8, "flexor activation while closing (0..1)"),
        "emg_gain_v": _u(2.0, 3.0, "envelope at full activation (V)"),
        "emg_rest_v": _u(0.05, 0.1, "envelope at rest (V)"),
        "emg_noise_v": _u(0.02, 0.04, "envelope noise (V)"),
        "visual_sd": _u(0.35, 0.45, "log SD of the closing force anticipated by eye"),
        "visual_bias": _u(-0.12, -0.02, "log bias of that anticipation (a little short)"),
        "give_up_s": _u(4.0, 5.0, "stops contracting after this long"),
    },
})


def esf_cohort(subjects: list[str], seed: int) -> list[EsfProfile]:
    """One profile per subject, drawn from :data:`COHORT_SPREADS`; person ``i`` depends only
    on ``seed`` and ``i``.

    Ids starting with ``amp`` (e.g. ``amp-01``) get the amputee profile: a longer reaction
    time, ESF felt almost as well as by healthy subjects, vibration felt much worse.
    """
    out = []
    a = COHORT_SPREADS["all"]
    for i, sid in enumerate(subjects):
        r = np.random.default_rng([seed, 1001, i])
        amp = sid.lower().startswith(AMPUTEE_PREFIX)
        g = COHORT_SPREADS["amputee" if amp else "healthy"]
        esf_p = g["esf_correct"].draw(r)
        vib_p = np.asarray(_VIB_HEALTHY) + a["vib_offset"].draw(r)
        if amp:
            vib_p = np.maximum(g["vib_floor"].draw(r), vib_p - g["vib_loss"].draw(r))
        out.append(EsfProfile(
            subject=sid, amputee=amp, reaction_time_s=g["reaction_time_s"].draw(r),
            effort=a["effort"].draw(r), emg_gain_v=a["emg_gain_v"].draw(r),
            emg_rest_v=a["emg_rest_v"].draw(r), emg_noise_v=a["emg_noise_v"].draw(r),
            visual_sd=a["visual_sd"].draw(r), visual_bias=a["visual_bias"].draw(r),
            esf_correct=tuple(float(v) for v in esf_p),
            vib_correct=tuple(float(min(v, 0.99)) for v in vib_p),
            give_up_s=a["give_up_s"].draw(r)))
    return out


def grade_of_frequency(frequency_hz: float, frequencies_hz: "tuple[float, ...]") -> int:
    """The grade (1-based index into ``frequencies_hz``) whose frequency is nearest (log scale)
    to ``frequency_hz``; 0 when off (not positive)."""
    if not frequency_hz > 0.0:
        return 0
    lf = math.log(frequency_hz)
    return 1 + min(range(len(frequencies_hz)),
                   key=lambda k: abs(math.log(frequencies_hz[k]) - lf))


class EsfWorld:
    """One grasp's world, stepped at ``step_rate_hz``.

    Parameters
    ----------
    profile : EsfProfile
    seed : sequence of int
    step_rate_hz, emg_rate_hz : float
        Physics rate and the EMG envelope's sampling rate (a multiple of it).
    emg_channels, flexor_channel : int
        Electrodes, and the one over the flexor that closes the hand.
    latency_s : float
        Delay from a stimulation command to what the skin feels (paper: 50 ms).
    motor_tau_s : float
        Time constant of a motor's torque following its command.
    origin_s : float
        Session time at which the world starts.
    grades : tuple of models.esf.StimulationGrade, optional
        The protocol's grade table, as the subject has learned it: which frequency codes which
        grade, and the force band of each grade (default: Table 1 of paper 001).
    """

    def __init__(self, profile: EsfProfile, seed: list[int], *, step_rate_hz: float = 50.0,
                 emg_rate_hz: float = 100.0, emg_channels: int = 6, flexor_channel: int = 0,
                 latency_s: float = 0.05, motor_tau_s: float = 0.15,
                 origin_s: float = 0.0,
                 grades: "tuple[StimulationGrade, ...] | None" = None) -> None:
        self.profile = profile
        self.grades = tuple(grades) if grades is not None else GRADES
        if len(self.grades) != 6:
            raise DeviceValueError(f"grades: the ESF subject learns a table of 6 grades; got "
                                   f"{len(self.grades)}")
        self._frequencies_hz = tuple(g.frequency_hz for g in self.grades)
        self._band_centre = band_centres(self.grades)
        self.rng = np.random.default_rng(seed)
        self.dt = 1.0 / step_rate_hz
        self.origin_s = self.t = float(origin_s)
        self._n = 0
        per = emg_rate_hz / step_rate_hz
        if abs(per - round(per)) > 1e-9 or per < 1:
            raise DeviceValueError(f"emg_rate_hz ({emg_rate_hz}) must be a multiple of the step "
                                   f"rate ({step_rate_hz})")
        self._emg_per_step = int(round(per))
        self._emg_dt = 1.0 / emg_rate_hz
        self._emg_w = np.full(emg_channels, 0.1)
        self._emg_w[flexor_channel] = 1.0
        self._emg_buf: list[np.ndarray] = []
        self._emg_t: list[np.ndarray] = []
        self.latency_s = latency_s
        self.motor_tau_s = motor_tau_s
        # hand
        self.q = [OPEN_RAD] * 3
        self.q_target = [OPEN_RAD] * 3
        self.tau = [0.0] * 3
        self.cmd = [0.0] * 3
        self.mode = "open"               # open | preshape | close
        self.obj: EsfObject | None = None
        self.lifted = False
        self.slipped = False
        # feedback on the skin (after the latency)
        self._stim_queue: list[tuple[float, int, float]] = []
        self.stim_hz = [0.0] * 3
        self.vib_hz = [0.0] * 3
        # subject
        self.cue, self.cue_t, self.condition = "rest", -1e9, "NESF"
        self.activation = 0.0
        self._target_act = 0.0
        self._contract_from: float | None = None
        self._relax_at: float | None = None
        self._estimate: float | None = None
        self._lift_at: float | None = None
        p = profile
        self._eps_visual = float(self.rng.standard_normal())
        self._felt_esf = self._felt_map(p.esf_correct)
        self._felt_vib = self._felt_map(p.vib_correct)
        self._noise = self.rng.standard_normal((4096, emg_channels)) * p.emg_noise_v
        self._k = 0

    def _felt_map(self, correct: tuple[float, ...]) -> list[int]:
        """How each true grade (index 1..6) is felt during this grasp; index 0 is off."""
        out = [0]
        u = self.rng.random(6)
        for g in range(1, 7):
            p = correct[g - 1]
            if u[g - 1] < p:
                out.append(g)
            elif u[g - 1] < p + (1 - p) / 2:
                out.append(max(1, g - 1))
            else:
                out.append(min(6, g + 1))
        return out

    # -- what devices and the experimenter do --------------------------------------------------

    def show(self, **state: object) -> None:
        if "cue" in state:
            self.cue, self.cue_t = str(state["cue"]), self.t
            if self.cue == "close":
                self._contract_from = self.t + self.profile.reaction_time_s
                self._relax_at = self._estimate = None
            elif self.cue == "lift":
                self._lift_at = self.t + self.profile.reaction_time_s
            elif self.cue in ("release", "rest"):
                self._contract_from = None
                self._target_act = 0.0
        if "condition" in state:
            self.condition = str(state["condition"])

    def hand_object(self, obj: EsfObject | None) -> None:
        self.obj = obj
        self.lifted = self.slipped = False

    def preshape(self, grasp_type: str) -> None:
        self.mode = "preshape"
        self.q_target = list(PRESHAPE_RAD[grasp_type])
        self.cmd = [0.0] * 3

    def close(self, torques_nm: list[float]) -> None:
        self.mode = "close"
        self.cmd = list(torques_nm)

    def open_hand(self) -> None:
        self.mode = "open"
        self.cmd = [0.0] * 3
        self.q_target = [OPEN_RAD] * 3

    def stimulate(self, channel: int, frequency_hz: float) -> None:
        self._stim_queue.append((self.t + self.latency_s, channel, frequency_hz))

    def vibrate_motor(self, motor: int, frequency_hz: float) -> None:
        self.vib_hz[motor] = frequency_hz

    # -- behaviour -----------------------------------------------------------------------------

    def anticipated_force(self) -> float:
        """The per-motor closing force this grasp's subject anticipates by eye."""
        obj, p = self.obj, self.profile
        if obj is None:
            return 0.0
        sd = p.visual_sd * (1.3 if obj.diameter_mm is None else 1.0)
        return self._band_centre[obj.target_grade - 1] * math.exp(
            p.visual_bias + sd * self._eps_visual)

    def attended(self) -> str | None:
        """The feedback the subject attends to: ``"esf"`` under WESF, ``"vibration"`` under
        WVM, None under NESF (vision only)."""
        return {"WESF": "esf", "WVM": "vibration"}.get(self.condition)

    def felt_grade(self) -> int:
        """The grade the subject feels now on the strongest channel of the fingers the grasp
        loads, from what the attended devices delivered in the world; 0 when nothing is felt
        (nothing delivered, or no feedback attended)."""
        which = self.attended()
        if self.obj is None or which is None:
            return 0
        delivered, felt = ((self.stim_hz, self._felt_esf) if which == "esf"
                           else (self.vib_hz, self._felt_vib))
        active = [m for m in range(3) if SPLITS[self.obj.grasp_type][m] > 0]
        return max(felt[grade_of_frequency(delivered[m], self._frequencies_hz)]
                   for m in active)

    def _subject(self) -> None:
        p, t = self.profile, self.t
        if self._contract_from is not None and t >= self._contract_from:
            if self._relax_at is None:
                self._target_act = p.effort
                obj = self.obj
                if obj is None:
                    self._relax_at = t
                else:
                    if self._estimate is None:
                        self._estimate = self.anticipated_force()
                    felt = self.felt_grade()
                    if felt >= obj.target_grade:          # the target grade is felt: stop
                        self._relax_at = t + p.reaction_time_s
                    elif felt == 0 and max(self.cmd) >= self._estimate:
                        self._relax_at = t                # nothing felt: the eye decides
                    # felt below the target grade: keep closing past the visual estimate
                if self._relax_at is None and t - self._contract_from > p.give_up_s:
                    self._relax_at = t
            if self._relax_at is not None and t >= self._relax_at:
                self._target_act = 0.0
                self._contract_from = None
        self.activation += (self._target_act - self.activation) * min(1.0, self.dt / 0.05)
        if self._lift_at is not None and t >= self._lift_at:
            self._lift_at = None
            if self.obj is not None and not self.lifted:
                self.lifted = True
                if not holds(self.obj, self.tau):
                    self.slipped = True

    def _hand(self) -> None:
        dt, step = self.dt, MOTOR_SPEED_RAD_S * self.dt
        k = min(1.0, dt / self.motor_tau_s)
        holding = self.obj is not None and not self.slipped
        for m in range(3):
            if self.mode == "close" and self.cmd[m] > 0.0:
                contact = self.obj.contact_rad(m) if holding else CLOSED_RAD
                if self.q[m] < contact - 1e-9:
                    self.q[m] = min(contact, self.q[m] + step)
                    self.tau[m] += (0.0 - self.tau[m]) * k
                elif holding:
                    self.tau[m] += (self.cmd[m] - self.tau[m]) * k
                else:
                    self.tau[m] += (0.0 - self.tau[m]) * k
            else:
                target = self.q_target[m] if self.mode != "close" else self.q[m]
                if self.mode == "close" and self.slipped:
                    target = self.q[m]
                d = target - self.q[m]
                self.q[m] += max(-step, min(step, d))
                in_contact = holding and self.mode == "close"
                goal = self.cmd[m] if in_contact else 0.0
                self.tau[m] += (goal - self.tau[m]) * k

    def advance(self, t_s: float) -> None:
        while self.origin_s + (self._n + 1) * self.dt <= t_s + 1e-9:
            self._step()

    def _step(self) -> None:
        self._n += 1
        self.t = self.origin_s + self._n * self.dt
        if self._stim_queue:
            keep = []
            for item in self._stim_queue:
                if item[0] <= self.t + 1e-12:
                    self.stim_hz[item[1]] = item[2]
                else:
                    keep.append(item)
            self._stim_queue = keep
        self._subject()
        self._hand()
        p = self.profile
        n = self._emg_per_step
        level = p.emg_rest_v + self._emg_w * (self.activation * p.emg_gain_v)
        if self._k + n > len(self._noise):
            self._k = 0
        block = np.maximum(level + self._noise[self._k:self._k + n], 0.0)
        self._k += n
        self._emg_buf.append(block)
        self._emg_t.append(self.t - self._emg_dt * np.arange(n - 1, -1, -1))

    # -- sensors -------------------------------------------------------------------------------

    def drain_emg(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._emg_buf:
            return np.empty((0, len(self._emg_w))), np.empty(0)
        data, t = np.concatenate(self._emg_buf), np.concatenate(self._emg_t)
        self._emg_buf.clear()
        self._emg_t.clear()
        return data, t

    def positions(self) -> np.ndarray:
        return np.array(self.q)

    def torques(self) -> np.ndarray:
        return np.array(self.tau)
