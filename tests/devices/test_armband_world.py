"""The simulated armband world's step on plain floats gives exactly what its numpy form gave:
the same EMG levels, IMU rows, intent and activations, step by step, for any subject, posture,
prompt and cursor history."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handlab.devices.sim.armband import ArmbandProfile, ArmbandWorld, armband_cohort


class _NumpyWorld(ArmbandWorld):
    """The world as it was written with numpy arrays: the reference."""

    def __init__(self, profile: ArmbandProfile, seed: list[int], **kw) -> None:
        super().__init__(profile, seed, **kw)
        self._w = np.asarray(profile.synergies)
        self._rest = np.asarray(profile.rest_level)
        self._load = np.asarray(profile.posture_load)
        self.prompt_levels = np.zeros(4)
        self._imu_t: list[float] = []

    def advance(self, t_s: float) -> None:
        while self.origin_s + (self._n_steps + 1) * self.dt <= t_s + 1e-9:
            self._step()

    def drain_imu(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._imu_buf:
            return np.empty((0, 10)), np.empty(0)
        data, t = np.array(self._imu_buf), np.array(self._imu_t)
        self._imu_buf.clear()
        self._imu_t.clear()
        return data, t

    def show(self, **state: object) -> None:
        if "cue" in state:
            self.cue = (str(state["cue"]), self.t)
        if "prompt_levels" in state:
            self.prompt_levels = np.asarray(state["prompt_levels"], dtype=float)
        if "target" in state:
            tgt = state["target"]
            self.target = None if tgt is None else (float(tgt[0]), float(tgt[1]))
        if "cursor" in state:
            self.cursor = tuple(state["cursor"])
            self._seen.append((self.t, self.cursor))
            if len(self._seen) > 64:
                del self._seen[:32]
        if "cursor_visible" in state:
            self.cursor_visible = bool(state["cursor_visible"])

    def _cursor_seen(self) -> tuple[float, float]:
        when = self.t - self.profile.reaction_time_s
        for ts, c in reversed(self._seen):
            if ts <= when:
                return c
        return (0.0, 0.0)

    def _intended_activations(self) -> list[float]:
        p = self.profile
        cue, since = self.cue
        if cue == "follow-prompt":
            noise = self._gauss4()
            return [a * p.max_effort * (1.0 + 0.5 * p.motor_noise * n)
                    for a, n in zip(self.prompt_levels.tolist(), noise)]
        if cue == "reach" and self.target is not None and self.t - since > p.reaction_time_s:
            d1, d2 = self.intent
            if self.cursor_visible:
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
            return [ai * (1.0 + p.motor_noise * n) for ai, n in zip(a, self._gauss4())]
        self.intent = [0.0, 0.0]
        return [0.0, 0.0, 0.0, 0.0]

    def _step(self) -> None:
        p = self.profile
        self._n_steps += 1
        self.t = self.origin_s + self._n_steps * self.dt
        a = self._intended_activations()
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
            angle = self.gamma + 0.01 * self._gauss4()[0]
            q = (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)
            self._imu_buf.append([*q, 0.0, math.sin(self.gamma), math.cos(self.gamma),
                                  0.0, 0.0, 0.0])
            self._imu_t.append(self.t)


def _dot_sums_in_pairs() -> bool:
    """Whether numpy's (8, 4) @ (4,) product sums each row as (0 + 2) + (1 + 3) here, as the
    BLAS kernel of the machines the recorded data were made on does (OpenBLAS, Haswell)."""
    r = np.random.default_rng(0)
    for _ in range(200):
        w, a = r.random((8, 4)), r.random(4).tolist()
        pairs = [(row[0] * a[0] + row[2] * a[2]) + (row[1] * a[1] + row[3] * a[3])
                 for row in w.tolist()]
        if np.dot(w, a).tolist() != pairs:
            return False
    return True


def _levels_of(world: ArmbandWorld) -> list[bytes]:
    """Record the exact bytes of every level the world emits."""
    seen: list[bytes] = []
    emit = world.emg.emit

    def recording(level, n):
        seen.append(np.asarray(level, dtype=np.float64).tobytes())
        emit(level, n)

    world.emg.emit = recording
    return seen


def _script(r: np.random.Generator, n_steps: int):
    """What the protocols do to the world, in random order: prompts, reaches with cursors
    shown (several at one time too), postures from vertical to past horizontal, rest."""
    for k in range(n_steps):
        u = r.random()
        if k % 200 == 0:
            angles = [0.0, math.pi / 4, math.pi / 2, r.uniform(0, math.pi)]
            yield {"posture": float(r.choice(angles))}
        if k % 300 == 0:
            cue = r.choice(["follow-prompt", "reach", "rest", "hold"])
            state = {"cue": str(cue)}
            if cue == "reach":
                a = r.uniform(0, 2 * math.pi)
                d = r.choice([0.5, 0.75, 1.0])
                state.update(target=(d * math.cos(a), d * math.sin(a)),
                             cursor_visible=bool(r.random() < 0.8))
            yield {"show": state}
        if u < 0.6:
            levels = np.zeros(4)
            levels[r.integers(0, 4)] = r.choice([0.0, 1.0, r.uniform(0, 1)])
            yield {"show": {"prompt_levels": levels.tolist()}}
        if u < 0.9:
            for _ in range(int(r.integers(1, 3))):
                yield {"show": {"cursor": tuple(r.uniform(-1.1, 1.1, 2).tolist())}}
        if u > 0.998:
            yield {"show": {"target": None}}
        yield {"step": True}


@pytest.mark.parametrize("seed", [1, 7, 20161010])
def test_the_float_step_equals_the_numpy_step(seed: int) -> None:
    if not _dot_sums_in_pairs():
        pytest.skip("this machine's BLAS sums a matrix-vector product in another order, so "
                    "the numpy form's levels differ here in the last bit")
    profiles = armband_cohort([f"sim-{i:02d}" for i in range(3)], seed)
    for i, profile in enumerate(profiles):
        kw = {"origin_s": 12.5 * i} if i else {}
        new, ref = ArmbandWorld(profile, [seed, i], **kw), _NumpyWorld(profile, [seed, i], **kw)
        got, want = _levels_of(new), _levels_of(ref)
        r = np.random.default_rng([seed, i, 99])
        emg_new, emg_ref, imu_new, imu_ref = [], [], [], []
        for action in _script(r, 3000):
            if "posture" in action:
                new.set_posture(action["posture"])
                ref.set_posture(action["posture"])
            elif "show" in action:
                new.show(**action["show"])
                ref.show(**action["show"])
            else:
                new.advance(new.t + new.dt)
                ref.advance(ref.t + ref.dt)
                assert new.intent == ref.intent and new._act == ref._act
                assert new._cursor_seen() == ref._cursor_seen()
                if r.random() < 0.5:      # the drivers drain at their own pace
                    emg_new.append(new.drain_emg())
                    emg_ref.append(ref.drain_emg())
                    imu_new.append(new.drain_imu())
                    imu_ref.append(ref.drain_imu())
        assert len(got) == len(want) == 3000
        assert got == want                           # every level, bit for bit
        for (d1, t1), (d2, t2) in zip(emg_new + imu_new, emg_ref + imu_ref):
            np.testing.assert_array_equal(d1, d2)
            np.testing.assert_array_equal(t1, t2)
        assert new.rng.bit_generator.state == ref.rng.bit_generator.state


def test_the_seen_cursor_is_the_last_shown_a_reaction_time_ago() -> None:
    profile = armband_cohort(["sim-01"], 3)[0]
    new, ref = ArmbandWorld(profile, [3]), _NumpyWorld(profile, [3])
    r = np.random.default_rng(5)
    for k in range(400):                 # past the trimming of the history (64 -> 32)
        shown_at = 0.02 * (k // 3)        # three cursors at each time
        for world in (new, ref):
            world.t = shown_at
            world.show(cursor=(float(k), -float(k)))
        # asked at times from before the first cursor to long after the last
        for ago in (-0.1, 0.0, 0.02, 0.3, r.uniform(0, 3), 50.0, 1e9):
            for world in (new, ref):
                world.t = shown_at - ago + profile.reaction_time_s
            assert new._cursor_seen() == ref._cursor_seen()
    assert new._seen == ref._seen and len(new._seen) <= 64


def test_prompt_levels_must_be_one_per_movement() -> None:
    world = ArmbandWorld(armband_cohort(["sim-01"], 3)[0], [3])
    world.show(prompt_levels=np.array([0.0, 0.5, 0.0, 0.0]))
    assert world.prompt_levels == [0.0, 0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"prompt_levels: expected 4 levels, one per movement "
                                         r"\['dof1\+', 'dof2\+', 'dof1-', 'dof2-'\], got 3"):
        world.show(prompt_levels=[0.0, 1.0, 0.0])


def test_a_profile_of_another_shape_is_refused() -> None:
    profile = armband_cohort(["sim-01"], 3)[0]
    bad = ArmbandProfile(**{**profile.to_dict(), "synergies": profile.synergies[:7]})
    with pytest.raises(ValueError, match=r"ArmbandProfile.synergies of 'sim-01': expected 8 "
                                         r"rows \(channels\) of 4 weights .* "
                                         r"got \[4, 4, 4, 4, 4, 4, 4\]"):
        ArmbandWorld(bad, [3])
    bad = ArmbandProfile(**{**profile.to_dict(), "rest_level": (0.03,) * 9})
    with pytest.raises(ValueError, match=r"ArmbandProfile.rest_level of 'sim-01': expected 8 "
                                         r"values \(one per channel\), got 9"):
        ArmbandWorld(bad, [3])


@pytest.mark.parametrize("step_rate_hz", [50.0, 100.0, 200.0])
def test_imu_rows_and_stamps_over_many_drains(step_rate_hz: float) -> None:
    profile = armband_cohort(["sim-01"], 9)[0]
    kw = {"step_rate_hz": step_rate_hz, "origin_s": 3.7}
    new, ref = ArmbandWorld(profile, [9], **kw), _NumpyWorld(profile, [9], **kw)
    r = np.random.default_rng(1)
    got, want = [], []
    for k in range(12000):               # past the first batch of 4096 stamps
        if k % 1000 == 0:
            gamma = float(r.choice([r.uniform(0, math.pi), 0.0, -0.0, math.pi / 2]))
            for world in (new, ref):
                world.set_posture(gamma)
        for world in (new, ref):
            world.advance(world.t + world.dt)
        if r.random() < 0.3:
            got.append(new.drain_imu())
            want.append(ref.drain_imu())
    got.append(new.drain_imu())
    want.append(ref.drain_imu())
    assert sum(len(t) for _, t in got) == 12000 // int(step_rate_hz / 50)
    for (d1, t1), (d2, t2) in zip(got, want):
        assert d1.tobytes() == d2.tobytes() and t1.tobytes() == t2.tobytes()
    empty, t = new.drain_imu()
    assert empty.shape == (0, 10) and t.shape == (0,)


@pytest.mark.parametrize("step_rate_hz,origin_s", [(50.0, 0.0), (60.0, 123.456), (200.0, 7.1)])
def test_advance_takes_the_steps_due_by_then(step_rate_hz: float, origin_s: float) -> None:
    profile = armband_cohort(["sim-01"], 2)[0]
    kw = {"step_rate_hz": step_rate_hz, "origin_s": origin_s}
    new, ref = ArmbandWorld(profile, [2], **kw), _NumpyWorld(profile, [2], **kw)
    r = np.random.default_rng(8)
    t, dt = origin_s, 1.0 / step_rate_hz
    for _ in range(3000):
        t += float(r.choice([0.0, dt, 2 * dt, 0.02, r.uniform(0, 5 * dt)]))
        for when in (t - 2e-9, t - 1e-9, t):           # at the tolerance of a step's time
            new.advance(when)
            ref.advance(when)
            assert new._n_steps == ref._n_steps and new.t == ref.t
