"""The simulated motion-pattern world: electrodes, subjects, cohort, and the rig's choice."""

from __future__ import annotations

import numpy as np
import pytest

from handlab.devices.sim.patterns import PatternWorld, muscle_activation, pattern_cohort
from handlab.models.patterns import PATTERNS, split_recording
from handlab.protocols.loader import load_protocol
from handlab.sessions.rig import SessionRig
from handlab.sessions.schema import SimulatedBinding

IDS = ["sim-01", "sim-02", "amp-01", "sim-03"]


def _record(profile, pattern, *, session=1, group=1, seed=(1, 2, 3), prepare_s=2.0,
            record_s=5.0):
    w = PatternWorld(profile, list(seed))
    w.show(cue="prepare", session=session, group=group, pattern_state=list(PATTERNS[pattern]))
    w.advance(prepare_s)
    w.drain_emg()
    w.show(cue="go", pattern_state=list(PATTERNS[pattern]))
    w.advance(prepare_s + record_s)
    return w.drain_emg()


def test_cohort_groups_and_determinism():
    profiles = pattern_cohort(IDS, 5)
    assert [p.group for p in profiles] == ["trained", "untrained", "amputee", "trained"]
    again = pattern_cohort(IDS, 5)
    assert [p.to_dict() for p in profiles] == [p.to_dict() for p in again]
    assert pattern_cohort(IDS, 6)[0].mixing != profiles[0].mixing


def test_learning_effect_only_for_the_untrained():
    m, f, _amp, _ = pattern_cohort(IDS, 5)
    assert f.skill(1) < 0.3 < 0.85 < f.skill(4) < f.skill(5) < 1.0
    assert m.skill(1) >= 0.95


def test_muscles_of_a_state():
    np.testing.assert_array_equal(muscle_activation((-1, 0, 1)), [1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(muscle_activation((1, -1, 0)), [0, 1, 1, 0, 0, 0])
    with pytest.raises(ValueError, match="must be -1, 0 or 1"):
        muscle_activation((2, 0, 0))


def test_recording_timing_range_and_hold():
    prof = pattern_cohort(IDS, 5)[0]
    x, t = _record(prof, 15)
    assert x.shape == (500, 6)
    np.testing.assert_allclose(np.diff(t), 0.01)
    assert x.min() >= 0.0 and x.max() <= 5.0
    d = split_recording(x)
    assert d.onset > 10 and d.offset < 490            # relax -> ... -> relax
    assert len(d.threshold) > 250                      # hold over half the recording
    assert int(np.argmax(x[d.steady].mean(axis=0))) == 5     # others_flexor channel


def test_relaxation_stays_below_the_threshold():
    for prof in pattern_cohort(IDS, 5):
        x, _ = _record(prof, 1)
        assert x.max() < 0.5


def test_reaction_time_varies_and_seed_reproduces():
    prof = pattern_cohort(IDS, 5)[1]
    onsets = {split_recording(_record(prof, 7, seed=(9, k))[0]).onset for k in range(6)}
    assert len(onsets) > 2
    a, _ = _record(prof, 7, seed=(4, 4))
    b, _ = _record(prof, 7, seed=(4, 4))
    np.testing.assert_array_equal(a, b)


def test_fatigue_raises_the_amplitude_over_the_groups():
    prof = pattern_cohort(IDS, 5)[0]
    first = np.mean([_record(prof, 26, group=1, seed=(k,))[0].max(axis=0).sum()
                     for k in range(8)])
    fifth = np.mean([_record(prof, 26, group=5, seed=(k,))[0].max(axis=0).sum()
                     for k in range(8)])
    assert fifth > 1.05 * first


def _hold_direction(profile, pattern):
    x, _ = _record(profile, pattern)
    v = x[split_recording(x).steady].mean(axis=0) - np.asarray(profile.rest_v)
    return v / np.linalg.norm(v)


def test_amputee_thumb_bending_and_index_extension_share_information():
    healthy, _, amputee, _ = pattern_cohort(IDS, 5)
    cos_h = _hold_direction(healthy, 2) @ _hold_direction(healthy, 10)
    cos_a = _hold_direction(amputee, 2) @ _hold_direction(amputee, 10)
    assert cos_h < 0.5 < 0.9 < cos_a


def test_the_rig_builds_the_pattern_world_for_the_study(library_dir):
    proto = load_protocol(library_dir / "motion-patterns-svm.toml").model
    bindings = {r: SimulatedBinding(driver="simulated") for r in proto.roles}
    rig = SessionRig(proto, bindings, seed=3)
    assert rig.world.name == "motion-patterns"
    profiles = rig.cohort(["sim-01", "amp-01"], 3)
    assert [p.group for p in profiles] == ["trained", "amputee"]
    rig.start_attempt(profiles[0], 0, 0, 10.0)
    assert isinstance(rig.holder.world, PatternWorld)
    rig.sync(10.5)
    block = rig.devices["emg"].read()
    assert block.data.shape == (50, 6)
    np.testing.assert_allclose(block.t_s[0], 10.01)
