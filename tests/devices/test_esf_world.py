"""The simulated world of the ESF study: the slip model against values computed by hand, the
hand's motor lag and slip on its sensors, the seeded cohort with its amputee profile, and the
library protocol's friction values against Table 4's target grades."""

from __future__ import annotations

from pathlib import Path

import pytest

from handlab.devices.sim.esf import (CLOSED_RAD, EsfObject, EsfWorld, band_centres, esf_cohort,
                             holding_closure, holds, normal_force)
from handlab.models.esf import GRADES, grade_for_force
from handlab.protocols.loader import load_protocol

# weight g, friction: m g = weight / 1000 * 9.81
G1 = EsfObject("G1", "grasp", 200, 0.8, 4, 50.0)     # m g = 1.962 N
H1 = EsfObject("H1", "hook", 60, 1.5, 2, 18.0)       # m g = 0.5886 N
P1 = EsfObject("P1", "pinch", 80, 4.0, 2, 40.0)      # m g = 0.7848 N


@pytest.mark.parametrize("obj, torques, normal, held", [
    # grasp: N = 1*0.5 + 1*0.5 + 3*0.5 = 2.5; 0.8 * 2.5 = 2.0 >= 1.962
    (G1, (0.5, 0.5, 0.5), 2.5, True),
    # N = 2.45; 0.8 * 2.45 = 1.96 < 1.962
    (G1, (0.49, 0.49, 0.49), 2.45, False),
    # hook, thumb open: N = 0.1 + 3*0.1 = 0.4; 1.5 * 0.4 = 0.6 >= 0.5886
    (H1, (0.0, 0.1, 0.1), 0.4, True),
    # N = 0.36; 1.5 * 0.36 = 0.54 < 0.5886
    (H1, (0.0, 0.09, 0.09), 0.36, False),
    # pinch F_C = 0.2 split 0.1 / 0.1 / 0: N = 0.2; 4 * 0.2 = 0.8 >= 0.7848
    (P1, (0.1, 0.1, 0.0), 0.2, True),
    # N = 0.18; 4 * 0.18 = 0.72 < 0.7848
    (P1, (0.09, 0.09, 0.0), 0.18, False),
    # a negative torque reading pushes nothing
    (P1, (-1.0, 0.1, 0.0), 0.1, False),
])
def test_slip_model_by_hand(obj: EsfObject, torques: tuple, normal: float, held: bool) -> None:
    assert normal_force(torques) == pytest.approx(normal)
    assert holds(obj, torques) is held


def test_holding_closure_by_hand() -> None:
    assert holding_closure(G1) == pytest.approx(1.962 / (0.8 * 5))          # 0.4905
    assert holding_closure(H1) == pytest.approx(0.5886 / (1.5 * 4))         # 0.0981
    # pinch: per unit F_C the normal force is 0.5 + 0.5 = 1; per motor it is half of F_C
    assert holding_closure(P1) == pytest.approx(0.7848 / 4.0 * 0.5)         # 0.0981


def test_library_frictions_put_the_holding_force_in_the_target_band(library_dir: Path) -> None:
    p = load_protocol(library_dir / "esf-grasp-sets.toml").model
    assert sorted(p.objects) == ["G1", "G2", "G3", "G4", "G5", "G6", "G7", "H1", "H2", "P1"]
    for name, o in p.objects.items():
        obj = EsfObject(name, o.grasp_type, o.weight_g, o.friction, o.target_grade,
                        o.diameter_mm)
        band = GRADES[o.target_grade - 1]
        assert band.force_low <= holding_closure(obj) < band.force_high, name


def _grasp(obj: EsfObject, torque: float, seed: int = 0) -> EsfWorld:
    prof = esf_cohort(["sim-01"], 3)[0]
    w = EsfWorld(prof, [seed], step_rate_hz=50.0, emg_rate_hz=100.0)
    w.hand_object(obj)
    w.preshape(obj.grasp_type)
    w.advance(1.0)
    w.close([torque] * 3)
    w.advance(3.0)
    return w


def test_torque_follows_the_command_with_a_lag_once_in_contact() -> None:
    w = _grasp(G1, 0.6)
    assert w.torques() == pytest.approx([0.6] * 3, abs=1e-3)
    assert w.positions() == pytest.approx([G1.contact_rad(m) for m in range(3)])
    prof = esf_cohort(["sim-01"], 3)[0]
    w2 = EsfWorld(prof, [0])
    w2.hand_object(G1)
    w2.preshape("grasp")
    w2.advance(1.0)
    w2.close([0.6] * 3)
    w2.advance(1.0 + 0.5)   # 0.3 s to reach the bottle, then 0.2 s of a 0.15 s lag
    assert 0.3 < w2.torques()[0] < 0.55


@pytest.mark.parametrize("torque, slipped", [(0.45, True), (0.6, False)])
def test_lift_slips_when_the_grip_is_too_weak(torque: float, slipped: bool) -> None:
    w = _grasp(G1, torque)
    w.show(cue="lift")
    w.advance(w.t + 1.5)
    assert w.lifted and w.slipped is slipped
    if slipped:   # the fingers close on nothing: what the trial sees on the sensors
        assert w.positions() == pytest.approx([CLOSED_RAD] * 3)
        assert max(w.torques()) < 0.01
    else:
        assert w.torques() == pytest.approx([torque] * 3, abs=1e-3)


def test_cohort_is_seeded_per_subject_and_marks_the_amputee() -> None:
    a = esf_cohort(["sim-01", "sim-02", "amp-01"], 7)
    b = esf_cohort(["sim-01", "sim-02", "amp-01"], 7)
    assert a == b
    assert esf_cohort(["sim-01"], 8)[0] != a[0]
    assert [p.amputee for p in a] == [False, False, True]
    healthy, amp = a[0], a[2]
    assert min(amp.esf_correct) > max(amp.vib_correct[:4])    # skin better than vibration
    assert amp.vib_correct[-1] < healthy.vib_correct[-1] - 0.2
    # healthy: vibration better than ESF at the highest grade, worse at the lowest
    assert healthy.vib_correct[-1] > healthy.esf_correct[-1]
    assert healthy.vib_correct[0] < healthy.esf_correct[0]


def _touching(obj: EsfObject, condition: str, grades=None, seed: int = 0) -> EsfWorld:
    """A world whose hand holds ``obj`` and whose display shows ``condition``."""
    prof = esf_cohort(["sim-01"], 3)[0]
    w = EsfWorld(prof, [seed], step_rate_hz=50.0, emg_rate_hz=100.0, grades=grades)
    w.hand_object(obj)
    w.show(condition=condition, cue="preshape")
    return w


def test_felt_grade_comes_from_what_the_devices_delivered() -> None:
    w = _touching(G1, "WESF")
    assert w.felt_grade() == 0                      # nothing delivered: nothing felt
    w.vibrate_motor(0, 40.0)                        # vibration is not attended under WESF
    assert w.felt_grade() == 0
    w.stimulate(1, 40.0)                            # grade 4 on electrode B, 50 ms latency
    w.advance(0.02)
    assert w.felt_grade() == 0
    w.advance(0.1)
    assert w.felt_grade() == w._felt_esf[4] and w.felt_grade() in (3, 4, 5)
    w.show(condition="WVM")
    assert w.felt_grade() == w._felt_vib[4]
    w.show(condition="NESF")                        # vision only: the skin is not attended
    assert w.felt_grade() == 0


def test_felt_grade_follows_the_protocol_grade_table() -> None:
    from handlab.models.esf import StimulationGrade

    table = tuple(StimulationGrade(g.number, f, g.duty, g.force_low, g.force_high)
                  for g, f in zip(GRADES, (3.0, 6.0, 12.0, 25.0, 50.0, 100.0)))
    w = _touching(G1, "WVM", grades=table)
    w.vibrate_motor(2, 100.0)                       # grade 6 of this table (Table 1: 5-6)
    assert w.felt_grade() == w._felt_vib[6]
    w.vibrate_motor(2, 25.0)                        # grade 4 here, grade 3-4 in Table 1
    assert w.felt_grade() == w._felt_vib[4]
    with pytest.raises(ValueError, match="grades: the ESF subject learns a table of 6 grades"):
        EsfWorld(esf_cohort(["sim-01"], 3)[0], [0], grades=table[:5])


def test_band_centres_take_the_open_top_band_as_wide_as_the_one_below() -> None:
    assert band_centres(GRADES) == pytest.approx((0.025, 0.15, 0.35, 0.55, 0.75, 0.95))


def test_the_subject_stops_at_the_visual_estimate_when_nothing_is_felt() -> None:
    """Same seed, same world draws: a WESF subject whose electrodes deliver nothing closes
    exactly as under NESF (the trial's closing: F_C rises while the envelope is above 0.5 V)."""
    def close(condition: str, feedback: bool) -> float:
        w = _touching(G1, condition)
        w.preshape("grasp")
        w.advance(1.0)
        w.show(cue="close")
        closure, t = 0.0, 1.0
        while t < 9.0:
            t += 0.02
            w.advance(t)
            data, _ = w.drain_emg()
            if len(data) and data[-1, 0] > 0.5:
                closure += 0.25 * 0.02
                w.close([closure] * 3)
            if feedback:
                for m, tau in enumerate(w.torques()):
                    w.stimulate(m, 0.0 if tau < 0.01 else
                                GRADES[grade_for_force(tau) - 1].frequency_hz)
        return closure

    nesf = close("NESF", False)
    assert close("WESF", False) == nesf
    assert close("WVM", False) == nesf
    estimate = _touching(G1, "NESF").anticipated_force()
    assert estimate <= nesf < estimate + 0.05       # stops when the command reaches it
    with_feedback = close("WESF", True)
    assert with_feedback != nesf
