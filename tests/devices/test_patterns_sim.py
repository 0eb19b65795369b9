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


class _BufferedWorld(PatternWorld):
    """The world as it emitted before its samples were kept as slices of the look-ahead cache:
    every emitted sample copied into a growing output buffer, its time computed again."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._out, self._out_t, self._n_out = np.empty((256, 6)), np.empty(256), 0

    def _emit(self, n):
        k0 = self._n_emitted + 1
        if self._cache_k0 is None or not (self._cache_k0 <= k0
                                          and k0 + n <= self._cache_k0 + len(self._cache)):
            self._cache, _ = self._compute(k0, max(n, 64))
            self._cache_k0 = k0
        i = k0 - self._cache_k0
        v = self._cache[i:i + n]
        t = self.origin_s + (k0 + np.arange(n)) / self.emg_rate_hz
        if self._n_out + n > len(self._out):
            cap = max(2 * len(self._out), self._n_out + n)
            out, out_t = np.empty((cap, 6)), np.empty(cap)
            out[:self._n_out], out_t[:self._n_out] = (self._out[:self._n_out],
                                                      self._out_t[:self._n_out])
            self._out, self._out_t = out, out_t
        self._out[self._n_out:self._n_out + n] = v
        self._out_t[self._n_out:self._n_out + n] = t
        self._n_out += n
        self._n_emitted += n

    def drain_emg(self):
        n = self._n_out
        data, t = self._out[:n].copy(), self._out_t[:n].copy()
        self._n_out = 0
        return data, t


@pytest.mark.parametrize("emg_rate_hz", [100.0, 200.0])
@pytest.mark.parametrize("subject", [0, 2])
def test_emitted_samples_and_times_are_those_of_the_buffered_world(emg_rate_hz, subject):
    """Random schedules of displays, advances (up to several hundred steps at once, some not
    drained for a while) and drains: the same samples, times, shapes and dtypes, bit for bit."""
    profile = pattern_cohort(IDS, 5)[subject]
    rng = np.random.default_rng(subject + int(emg_rate_hz))
    worlds = [cls(profile, [4, 5, 6], emg_rate_hz=emg_rate_hz, origin_s=3.25)
              for cls in (PatternWorld, _BufferedWorld)]
    t, got = 3.25, [[], []]
    patterns = list(PATTERNS)
    for _ in range(600):
        r = rng.uniform()
        if r < 0.05:
            pat = patterns[rng.integers(len(patterns))]
            state = {"cue": str(rng.choice(["go", "prepare", "rest"])),
                     "pattern_state": list(PATTERNS[pat]),
                     "session": int(rng.integers(1, 4)), "group": int(rng.integers(1, 6))}
            for w in worlds:
                w.show(**state)
        elif r < 0.1:
            t += float(rng.uniform(0.0, 4.0))           # a long step (a prompt, a pause)
        else:
            t += 0.01 * int(rng.integers(0, 3))          # ticks, sometimes none
        for w in worlds:
            w.advance(t)
        if rng.uniform() < 0.7:
            for w, out in zip(worlds, got):
                out.append(w.drain_emg())
    for w, out in zip(worlds, got):
        out.append(w.drain_emg())
        out.append(w.drain_emg())                          # nothing left: empty arrays
    assert sum(len(d) for d, _ in got[0]) > 4000
    for (d_new, t_new), (d_old, t_old) in zip(*got):
        assert d_new.shape == d_old.shape and t_new.shape == t_old.shape
        assert d_new.dtype == d_old.dtype and t_new.dtype == t_old.dtype
        assert d_new.flags.c_contiguous and d_new.flags.writeable and d_new.base is None
        np.testing.assert_array_equal(d_new, d_old)
        np.testing.assert_array_equal(t_new, t_old)
    assert got[0][-1][0].shape == (0, 6) and got[0][-1][1].shape == (0,)


def test_a_drained_block_is_the_callers_own():
    w = PatternWorld(pattern_cohort(IDS, 5)[0], [1, 2, 3])
    w.show(cue="go", pattern_state=[1, 1, 1])
    w.advance(1.0)
    data, t = w.drain_emg()
    w.advance(1.5)
    keep = w.drain_emg()[0].copy()
    data[:] = -1.0                  # the caller writes into its block: later samples unchanged
    w.advance(1.2)
    w2 = PatternWorld(pattern_cohort(IDS, 5)[0], [1, 2, 3])
    w2.show(cue="go", pattern_state=[1, 1, 1])
    w2.advance(1.0)
    w2.drain_emg()
    w2.advance(1.5)
    np.testing.assert_array_equal(w2.drain_emg()[0], keep)


def test_many_steps_without_a_drain_are_those_of_the_buffered_world():
    """Hundreds of single steps between two drains (their blocks are merged on the way)."""
    profile = pattern_cohort(IDS, 5)[1]
    worlds = [cls(profile, [7, 8, 9]) for cls in (PatternWorld, _BufferedWorld)]
    got = [[], []]
    t = 0.0
    for n_steps in (1, 63, 64, 65, 200, 1000, 3):
        for w in worlds:
            w.show(cue="go", pattern_state=[-1, 0, 1], group=2)
        for _ in range(n_steps):
            t += 0.01
            for w in worlds:
                w.advance(t)
        for w, out in zip(worlds, got):
            out.append(w.drain_emg())
    for (d_new, t_new), (d_old, t_old) in zip(*got):
        assert len(d_new) == len(t_new) > 0
        np.testing.assert_array_equal(d_new, d_old)
        np.testing.assert_array_equal(t_new, t_old)
    assert [len(d) for d, _ in got[0]] == [1, 63, 64, 65, 200, 1000, 3]
