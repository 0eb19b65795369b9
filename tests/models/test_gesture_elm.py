"""The ELM on simulated smart-glove data, the hold-window vote and the gripper mapping."""

from __future__ import annotations

import numpy as np
import pytest

from handlab.devices.sim.smart_glove import GESTURES, SmartGloveWorld, smart_glove_cohort
from handlab.devices.smart_glove import parse_line
from handlab.models.gesture import gripper_command, majority_vote
from handlab.protocols.kinds.gesture import make_gesture_model

SEED = 20220801


def _record(world: SmartGloveWorld, mode: str, reps: int, settle_s: float = 1.5,
            hold_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Cue each gesture ``reps`` times; the samples of each hold, labelled."""
    X, y = [], []
    for _ in range(reps):
        for label, g in enumerate(GESTURES):
            world.drain_bytes()
            world.show(cue=f"{mode}:{g}")
            world.advance(world.t + settle_s)
            world.drain_bytes()
            world.advance(world.t + hold_s)
            codes = [parse_line(x)[2:] for x in world.drain_bytes().split(b"\r\n")[:-1]]
            X += codes
            y += [label] * len(codes)
            world.show(cue="rest")
            world.advance(world.t + 1.0)
    return np.asarray(X, dtype=float), np.asarray(y)


@pytest.fixture(scope="module")
def fitted() -> tuple:
    profile = smart_glove_cohort(["S01", "S02"], SEED)[1]
    train = SmartGloveWorld(profile, [SEED, 1, 0], rate_hz=50.0)
    X, y = _record(train, "calibrate", reps=5)
    model = make_gesture_model(20, 0.0, "standard", 3).fit(X, y)
    return profile, model, X, y


def test_elm_learns_the_training_gestures(fitted: tuple) -> None:
    profile, model, X, y = fitted
    assert X.shape == (5 * 3 * 150, 3)
    predicted = model.predict(X)
    # fist and pinch are learnt; a relaxed hand varies from hold to hold (some users hold it
    # straight, others slightly bent: paper 003), so some of its training holds look unlike
    # the others
    assert np.mean(predicted[y == 1] == 1) > 0.97 and np.mean(predicted[y == 2] == 2) > 0.97
    assert np.mean(predicted[y == 0] == 0) > 0.75
    assert np.mean(predicted == y) > 0.9
    assert model[-1].input_weights_.shape == (3, 20)
    assert np.abs(model[-1].input_weights_).max() <= 1.0


def _holds(world: SmartGloveWorld, reps: int, hold_s: float) -> list[tuple[int, np.ndarray]]:
    """``_record`` split into its holds: (label, samples) per hold."""
    X, y = _record(world, "gesture", reps=reps, hold_s=hold_s)
    n = int(round(hold_s * 50))
    return [(int(y[i]), X[i:i + n]) for i in range(0, len(y), n)]


@pytest.fixture(scope="module")
def cohort_trials() -> dict:
    """Six simulated users, each trained on seven holds per gesture (the library protocol's
    training repetitions) and tested in 15 fresh trials per gesture. Per trial: the sample
    accuracy and, for relaxed, the distance (flex codes) of the hold to the nearest relaxed
    training hold of the user."""
    acc: dict[int, list[float]] = {0: [], 1: [], 2: []}
    dist: dict[bool, list[float]] = {True: [], False: []}
    for i, profile in enumerate(smart_glove_cohort([f"S{k:02d}" for k in range(6)], SEED)):
        train = _holds(SmartGloveWorld(profile, [SEED, i, 0], rate_hz=50.0), reps=7,
                       hold_s=3.0)
        X = np.concatenate([x for _, x in train])
        y = np.concatenate([np.full(len(x), k) for k, x in train])
        model = make_gesture_model(20, 0.0, "standard", 3).fit(X, y)
        seen = np.array([x[:, :2].mean(axis=0) for k, x in train if k == 0])
        for attempt in range(1, 16):          # a fresh hand per trial, as in a session
            world = SmartGloveWorld(profile, [SEED, i, attempt], rate_hz=50.0)
            for label, x in _holds(world, 1, 2.0):
                a = float(np.mean(model.predict(x) == label))
                acc[label].append(a)
                if label == 0:
                    d = float(np.min(np.linalg.norm(seen - x[:, :2].mean(axis=0), axis=1)))
                    dist[a > 0.5].append(d)
    return {"acc": acc, "dist": dist}


def test_relaxed_is_the_least_accurate_gesture_of_a_cohort(cohort_trials: dict) -> None:
    """Training holds and trials come from the same postures; relaxed is recognised worst
    because a relaxed hand is held at no target and varies widely from hold to hold."""
    mean = {k: float(np.mean(v)) for k, v in cohort_trials["acc"].items()}
    assert mean[0] < mean[1] and mean[0] < mean[2]
    assert 0.5 < mean[0] < 0.97


def test_misrecognised_relaxed_hands_are_ones_the_training_never_saw(cohort_trials: dict
                                                                      ) -> None:
    """The relaxed holds the ELM gets wrong lie farther from every relaxed training hold of
    the user than the holds it gets right."""
    dist = cohort_trials["dist"]
    assert len(dist[False]) >= 3 and len(dist[True]) > len(dist[False])
    assert np.median(dist[False]) > 2 * np.median(dist[True])


def test_the_same_random_state_gives_the_same_model(fitted: tuple) -> None:
    _, model, X, y = fitted
    again = make_gesture_model(20, 0.0, "standard", 3).fit(X, y)
    np.testing.assert_array_equal(again[-1].input_weights_, model[-1].input_weights_)
    other = make_gesture_model(20, 0.0, "none", 4).fit(X, y)
    assert not hasattr(other, "steps")
    assert not np.array_equal(other.input_weights_, model[-1].input_weights_)


def test_majority_vote() -> None:
    scores = np.zeros((5, 3))
    label, votes = majority_vote(np.array([0, 1, 1, 2, 1]), scores, 3)
    assert label == 1 and votes.tolist() == [1, 3, 1]
    scores[:, 2] = 10.0            # scores only break ties: three votes beat any score
    assert majority_vote(np.array([0, 1, 1, 2, 1]), scores, 3)[0] == 1


def test_majority_vote_tie_goes_to_the_larger_score() -> None:
    scores = np.array([[0.9, 0.1], [0.1, 0.6], [0.8, 0.2], [0.3, 0.7]])
    # two votes each; summed scores 2.1 (label 0) against 1.6 (label 1)
    assert majority_vote(np.array([0, 1, 0, 1]), scores, 2)[0] == 0
    scores[:, 1] += 1.0
    assert majority_vote(np.array([0, 1, 0, 1]), scores, 2)[0] == 1


@pytest.mark.parametrize("labels, scores, match", [
    (np.array([], dtype=int), np.zeros((0, 3)), "non-empty 1-D array"),
    (np.array([0, 3]), np.zeros((2, 3)), r"labels must lie in 0 \.\. 2; got 0 \.\. 3"),
    (np.array([0, 1]), np.zeros((2, 2)), r"scores must have shape \(2, 3\); got \(2, 2\)"),
])
def test_majority_vote_errors(labels: np.ndarray, scores: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        majority_vote(labels, scores, 3)


@pytest.mark.parametrize("gesture, handover, command", [
    ("relaxed", False, "open"), ("pinch", False, "close"), ("fist", False, "none"),
    ("pinch", True, "release"), ("relaxed", True, "none"), ("fist", True, "none"),
    ("wave", False, "none"),
])
def test_gripper_command(gesture: str, handover: bool, command: str) -> None:
    commands = {"relaxed": "open", "fist": "none", "pinch": "close"}
    assert gripper_command(gesture, commands, handover=handover, release_on="pinch") == command
