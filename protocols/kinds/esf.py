"""The grasp trial of the ESF study (paper 001, sections 3.2 and 4.2): one grasp of one object
with the HIT/DLR Prosthetic Hand II under one condition.

NESF
    Vision only: stimulator and vibration motors stay off.
WESF
    Each motor's base-joint torque drives its electrode (A thumb, B index, C the other three
    fingers) with the grade whose band holds it (models.esf, the protocol's table); off below
    ``[esf] contact_torque_nm``.
WVM
    The same grades on the three vibration motors; the stimulator stays off.

Phases: the experimenter places the object; the hand preshapes for the object's grasp type;
the subject closes the hand by contracting the flexor (the closure force F_C rises at
``close_rate_per_s`` while the envelope on the flexor channel exceeds the threshold and is
held when it falls; F_C is split over the motors by grasp type, the pinch as eq. 8); the
subject lifts and holds for ``lift_hold_s``; the hand opens. A slip is seen on the hand's
sensors: a loaded motor closing further than ``slip_position_rad`` past where it held the
object, or the total torque falling below half its value at the lift.

Counting. One trial is one grasp and one result row: ``success`` is 1 when the object was
lifted with no slip, 0 otherwise: ``outcome`` "slipped", "no-contact" (the fingers closed on
too little to touch), or "no-close" (the flexor envelope never crossed the threshold within
``close_timeout_s``: the subject did not close the hand; nothing is lifted).
``closed_by_subject`` says whether the subject ended the closing (the envelope quiet for
``stop_after_s``) rather than the close timeout. A failed grasp is not repeated inside
its slot: the paper's subject "grasped all the objects 10 times in an hour no matter whether
the grasp was successful or not", so the subject's next try is the next planned grasp of the
same object, and the success ratio of an object under a condition is successes / grasps over
its rows. The grasp and the rest after it fill ``slot_s`` (the study's pacing); the row's
``duration_s`` is the grasp's own. Stimulator and vibration motors are off and the hand
without closing force at the end of every trial.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any, Literal

from pydantic import model_validator

from handlab.models.esf import grade_for_force, grade_table, split_force

from ..context import TrialContext
from ..errors import did_you_mean
from ..loop import tick_loop
from ..schema.base import Frozen, PositiveFloat, Seconds
from ..schema.sections import ESF_CONDITIONS, EsfSpec
from .base import Metric, TrialKind, TrialOutcome, check_named, register_kind

__all__ = ["EsfGraspTrial", "EsfGraspKind", "HAND_CHANNELS", "protocol_grades",
           "esf_grade_table"]


class EsfGraspTrial(Frozen):
    """One grasp of one object under one condition (paper 001, section 4.2): preshape by the
    object's grasp type, close by flexor contraction, lift, hold, release. Success: lifted with
    no slip. ``slot_s`` paces the study: the grasp and the rest after it fill the slot
    (paper: 10 grasps an hour, a 360 s slot)."""

    kind: Literal["esf-grasp"]
    object: str | None = None
    condition: Literal["NESF", "WESF", "WVM"] | None = None
    slot_s: Seconds = 360.0
    preshape_s: Seconds = 1.0
    close_timeout_s: Seconds = 8.0
    close_rate_per_s: PositiveFloat = 0.25
    max_closure: PositiveFloat = 1.2
    stop_after_s: Seconds = 0.3
    lift_hold_s: Seconds = 2.0
    release_s: Seconds = 1.0
    slip_position_rad: PositiveFloat = 0.15

    @model_validator(mode="after")
    def _slot(self) -> "EsfGraspTrial":
        need = self.preshape_s + self.close_timeout_s + self.lift_hold_s + self.release_s + 1.0
        if self.slot_s < need:
            raise ValueError(f"slot_s ({self.slot_s:g}) is shorter than the longest grasp "
                             f"({need:g} s: preshape_s + close_timeout_s + lift_hold_s + "
                             "release_s + 1 s to take the object)")
        return self


_ESF_OBJECT_KEYS = ("grasp_type", "target_grade", "weight_g", "friction")

#: Channels of the ``hand`` stream, in order: motor positions (rad), base-joint torques (N m
#: as printed), the closure force F_C, the grade each torque codes (0: below contact), the
#: flexor envelope (V), and what was delivered: stimulation and vibration frequencies (Hz, 0
#: off) per channel A, B, C.
HAND_CHANNELS = ["q_thumb_rad", "q_index_rad", "q_others_rad", "tau_thumb_nm", "tau_index_nm",
                 "tau_others_nm", "closure", "grade_a", "grade_b", "grade_c", "flexor_v",
                 "stim_a_hz", "stim_b_hz", "stim_c_hz", "vib_a_hz", "vib_b_hz", "vib_c_hz"]


def esf_grade_table(esf: "EsfSpec | None") -> "tuple | None":
    """The ``[[esf.grades]]`` table of a protocol's ``[esf]`` section as
    :class:`handlab.models.esf.StimulationGrade` rows (the open top band ends at infinity); None
    without an ``[esf]`` section. The trial, every device that codes grades (stimulator,
    vibration motors) and the simulated subject's learned mapping all use this one table."""
    if esf is None:
        return None
    return grade_table([(g.frequency_hz, g.duty, g.force_low,
                         math.inf if g.force_high is None else g.force_high)
                        for g in esf.grades])


def protocol_grades(ctx: TrialContext) -> tuple:
    """The protocol's grade table as :class:`handlab.models.esf.StimulationGrade` rows."""
    return esf_grade_table(ctx.protocol.esf)


class _Grasp:
    """Devices, streams and the per-tick sensing and feedback of one grasp."""

    def __init__(self, ctx: TrialContext, condition: str, grasp_type: str,
                 expected_s: float) -> None:
        e = ctx.protocol.esf
        self.ctx, self.condition, self.grasp_type = ctx, condition, grasp_type
        self.hand = ctx.device(e.hand)
        self.stim = ctx.device(e.stimulator)
        self.vib = ctx.device(e.vibration)
        self.emg = ctx.device(e.emg)
        self.screen = ctx.device(e.display)   # the loader requires it: the cues go there
        self.flexor = e.flexor_channel
        self.threshold = e.flexor_threshold_v
        self.contact = e.contact_torque_nm
        self.table = protocol_grades(ctx)
        self.r_emg = ctx.emg_stream(e.emg, expected_s=expected_s)
        self.r_hand = ctx.recorder.stream("hand", HAND_CHANNELS, "rad|Nm|grade|V",
                                          ctx.control_rate_hz, expected_s=expected_s)
        self.grades = [0, 0, 0]
        self.closure = 0.0
        self.flex_v = 0.0
        self.q = [0.0, 0.0, 0.0]
        self.tau = [0.0, 0.0, 0.0]
        self.peak_tau = 0.0
        self.stim.off()
        self.vib.off()
        self.emg.read()

    def cue(self, cue: str, text: str) -> None:
        self.screen.show(cue=cue, text=text, condition=self.condition)
        self.ctx.recorder.event(self.ctx.clock.now(), "cue", cue, {"text": text})

    def sense(self, t: float) -> None:
        blk = self.emg.read()
        if len(blk.t_s):
            self.r_emg.append_block(blk.t_s, blk.data)
            self.flex_v = float(blk.data[-1, self.flexor])
        self.q = self.hand.positions().tolist()
        self.tau = self.hand.torques().tolist()
        self.peak_tau = max(self.peak_tau, max(self.tau))
        grades = [0 if x < self.contact else grade_for_force(x, self.table) for x in self.tau]
        if grades != self.grades:
            self.grades = grades
            if self.condition == "WESF":
                self.stim.set_grades(grades)
            elif self.condition == "WVM":
                self.vib.set_grades(grades)
        st = self.stim.state
        self.r_hand.append_row(t, (*self.q, *self.tau, self.closure, *grades, self.flex_v,
                                   st[0].frequency_hz, st[1].frequency_hz, st[2].frequency_hz,
                                   *self.vib.frequencies_hz))

    def feedback_off(self) -> None:
        self.stim.off()
        self.vib.off()
        self.grades = [0, 0, 0]


@register_kind
class EsfGraspKind(TrialKind):
    """One grasp of one object under NESF, WESF or WVM; one result row (see the module)."""

    name = "esf-grasp"

    @classmethod
    def planned_s(cls, spec: Any, protocol: Any) -> float:
        return spec.slot_s
    spec_model = EsfGraspTrial
    metrics = {
        "success-ratio": Metric(("success", "outcome", "slip_after_s"),
                                "grasp lifted with no slip (0/1), the outcome, and the time "
                                "from the lift cue to a slip (s)"),
        "grasp-force": Metric(("closure", "hold_torque_nm", "peak_torque_nm", "coded_grade",
                               "closed_by_subject"),
                              "closure force reached, base-joint torques at the lift and at "
                              "the peak (N m), the grade they code, and whether the subject "
                              "ended the closing"),
    }

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        if protocol.esf is None:
            yield f"{key}: an esf-grasp trial needs an [esf] section"
            return
        yield from check_named(key, spec.kind, "object", spec.object, block.factors,
                               protocol.objects)
        if spec.condition is None and "condition" not in block.factors:
            yield (f"{key}.condition: an esf-grasp trial needs a condition "
                   f"({', '.join(ESF_CONDITIONS)}), either as its 'condition' key or as a "
                   "block factor 'condition'")
        factors = key.rsplit(".trials", 1)[0] + ".factors"
        for k, level in enumerate(block.factors.get("condition", [])):
            if level not in ESF_CONDITIONS:
                yield (f"{factors}.condition[{k}]: unknown condition {level!r}; expected one "
                       f"of {', '.join(ESF_CONDITIONS)}."
                       f"{did_you_mean(str(level), ESF_CONDITIONS)}")
        names = ([spec.object] if spec.object is not None
                 else [str(o) for o in block.factors.get("object", [])])
        for name in names:
            obj = protocol.objects.get(name)
            for attr in _ESF_OBJECT_KEYS:
                if obj is not None and getattr(obj, attr) is None:
                    yield (f"objects.{name}.{attr}: required for the esf-grasp trial at {key} "
                           f"(an esf-grasp object needs {', '.join(_ESF_OBJECT_KEYS)})")

    def run(self) -> TrialOutcome:
        ctx, s = self.ctx, self.spec
        p = ctx.protocol
        name = s.object or str(ctx.entry.conditions["object"])
        condition = s.condition or str(ctx.entry.conditions["condition"])
        obj = p.objects[name]
        start = ctx.clock.now()
        ctx.prompter.prompt(start, f"Place the {name} in front of the subject.",
                            action="hand-object", object=name, grasp_type=obj.grasp_type,
                            weight_g=obj.weight_g, friction=obj.friction,
                            target_grade=obj.target_grade, diameter_mm=obj.diameter_mm)
        longest = s.preshape_s + s.close_timeout_s + s.lift_hold_s + s.release_s + 1.0
        g = _Grasp(ctx, condition, obj.grasp_type, longest)
        try:
            row = self._grasp(g, name, obj, condition)
        finally:
            g.feedback_off()
            ctx.rig.safe_state()
        grasp_end = ctx.clock.now()
        ctx.prompter.prompt(grasp_end, f"Take the {name} away.", action="take-object")
        row["duration_s"] = grasp_end - start
        rest_s = start + s.slot_s - ctx.clock.now()
        if rest_s > 0:
            g.cue("rest", "Rest until the next grasp.")
            ctx.recorder.event(ctx.clock.now(), "rest", f"rest {rest_s:.3f} s to the end of "
                               f"the {s.slot_s:g} s slot")
            ctx.clock.advance(rest_s)
        return TrialOutcome(summary=dict(row), results=[row])

    def _grasp(self, g: _Grasp, name: str, obj, condition: str) -> dict:
        ctx, s = self.ctx, self.spec
        dt = 1.0 / ctx.control_rate_hz
        g.cue("preshape", f"Look at the {name}; the hand takes the {obj.grasp_type} posture.")
        g.hand.preshape(obj.grasp_type)
        tick_loop(ctx, lambda t: (g.sense(t), False)[1], max_duration_s=s.preshape_s)

        g.cue("close", f"Close the hand on the {name}.")
        state = {"active_seen": False, "quiet_s": 0.0}

        def on_close(t: float) -> bool:
            g.sense(t)
            if g.flex_v > g.threshold:
                state["active_seen"], state["quiet_s"] = True, 0.0
                if g.closure < s.max_closure:
                    g.closure = min(s.max_closure, g.closure + s.close_rate_per_s * dt)
                    g.hand.close_fingers(split_force(obj.grasp_type, g.closure))
            elif state["active_seen"]:
                state["quiet_s"] += dt
                return state["quiet_s"] >= s.stop_after_s
            return False

        _, closed = tick_loop(ctx, on_close, max_duration_s=s.close_timeout_s)
        weights = split_force(obj.grasp_type, 1.0)
        loaded = [m for m in range(3) if weights[m] > 0]
        q0 = list(g.q)
        tau0 = sum(g.tau)
        coded = max(g.grades[m] for m in loaded)
        hold_tau = max(g.tau[m] for m in loaded)
        if state["active_seen"]:
            g.cue("lift", f"Lift the {name} and hold it.")
        lift_t = ctx.clock.now()
        slip = {"t": None}

        def on_lift(t: float) -> bool:
            g.sense(t)
            moved = any(g.q[m] > q0[m] + s.slip_position_rad for m in loaded)
            if moved or sum(g.tau) < 0.5 * tau0:
                slip["t"] = t
                return True
            return False

        if not state["active_seen"]:
            # the subject never closed the hand: a failed grasp like any other, counted
            ctx.recorder.event(ctx.clock.now(), "no-close", f"the flexor envelope never "
                               f"exceeded {g.threshold:g} V in {s.close_timeout_s:g} s")
            outcome = "no-close"
        elif tau0 >= g.contact:
            tick_loop(ctx, on_lift, max_duration_s=s.lift_hold_s)
            outcome = "slipped" if slip["t"] is not None else "lifted"
        else:
            outcome = "no-contact"
        g.feedback_off()
        g.cue("release", "Open the hand.")
        g.hand.open_hand()
        tick_loop(ctx, lambda t: (g.sense(t), False)[1], max_duration_s=s.release_s)
        return {"object": name, "condition": condition, "repetition": ctx.entry.repetition,
                "grasp_type": obj.grasp_type, "target_grade": obj.target_grade,
                "weight_g": obj.weight_g, "success": int(outcome == "lifted"),
                "outcome": outcome, "closure": g.closure, "hold_torque_nm": hold_tau,
                "peak_torque_nm": g.peak_tau, "coded_grade": coded,
                "closed_by_subject": bool(closed and state["active_seen"]),
                "slip_after_s": None if slip["t"] is None else slip["t"] - lift_t}
