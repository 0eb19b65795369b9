"""Tests for models.posture: forearm angle from the IMU quaternion and eq. (2)-(3) of paper 004."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import handlab.models.posture
from handlab.models.errors import ModelError
from handlab.models.posture import FORMS, PostureCompensator, forearm_angle, forearm_angle_one


def _about(axis: str, angle_rad: float) -> list[float]:
    """Unit quaternion (w, x, y, z) of a rotation by angle_rad about a coordinate axis."""
    q = [math.cos(angle_rad / 2), 0.0, 0.0, 0.0]
    q["xyz".index(axis) + 1] = math.sin(angle_rad / 2)
    return q


# --------------------------------------------------------------------------- forearm_angle


@pytest.mark.parametrize(
    ("quaternion", "expected"),
    [
        ([1.0, 0.0, 0.0, 0.0], 0.0),                       # identity: forearm vertical
        (_about("x", math.pi / 2), math.pi / 2),           # 90 deg about x: horizontal
        (_about("x", math.pi / 4), math.pi / 4),           # 45 deg about x
        (_about("y", math.pi / 4), math.pi / 4),           # 45 deg about y
        (_about("y", 2 * math.pi / 3), 2 * math.pi / 3),   # 120 deg: hand below the elbow
        ([0.0, 1.0, 0.0, 0.0], math.pi),                   # 180 deg about x: upside down
        (_about("z", math.pi / 2), 0.0),                   # yaw about the vertical: no tilt
        ([3 * c for c in _about("x", math.pi / 4)], math.pi / 4),  # not normalised
        ([-c for c in _about("x", math.pi / 4)], math.pi / 4),     # -q is the same rotation
    ],
    ids=["identity", "x90", "x45", "y45", "y120", "x180", "yaw", "non-unit", "minus-q"],
)
def test_forearm_angle_hand_computed(quaternion, expected):
    gamma = forearm_angle(quaternion)
    assert isinstance(gamma, float)
    assert gamma == pytest.approx(expected, abs=1e-12)


def test_forearm_angle_vectorised_and_tilt_then_yaw():
    # 30 deg about x, then 70 deg about the vertical: the tilt stays 30 deg
    tilt, yaw = Rotation.from_euler("x", 30, degrees=True), Rotation.from_euler("z", 70, degrees=True)
    q = (yaw * tilt).as_quat(scalar_first=True)
    batch = np.array([[1.0, 0, 0, 0], _about("x", math.pi / 2), q])
    gamma = forearm_angle(batch)
    assert gamma.shape == (3,)
    np.testing.assert_allclose(gamma, [0.0, math.pi / 2, math.radians(30)], atol=1e-12)


def test_forearm_angle_matches_scipy_rotation():
    # Reference from outside the project: rotate the sensor's Z axis into the inertial frame
    # with scipy.spatial.transform.Rotation and take its angle to the vertical.
    rng = np.random.default_rng(4)
    q = rng.standard_normal((200, 4)) * rng.uniform(0.1, 10.0, (200, 1))
    z_axis = Rotation.from_quat(q, scalar_first=True).apply([0.0, 0.0, 1.0])
    expected = np.arccos(np.clip(z_axis[:, 2], -1.0, 1.0))
    np.testing.assert_allclose(forearm_angle(q), expected, atol=1e-7)  # arccos loses digits
    assert np.all((forearm_angle(q) >= 0) & (forearm_angle(q) <= math.pi))


def test_forearm_angle_one_equals_forearm_angle():
    rng = np.random.default_rng(5)
    q = rng.standard_normal((50, 4))
    fast = [forearm_angle_one(*row) for row in q.tolist()]
    assert all(type(g) is float for g in fast)
    np.testing.assert_allclose(fast, forearm_angle(q), rtol=0, atol=1e-15)
    assert forearm_angle_one(0.0, 0.0, 0.0, 0.0) == 0.0  # documented: no validation per tick


def test_forearm_angle_is_accurate_near_vertical():
    # 1e-9 rad of tilt: arccos(1 - 2 sin^2) would round to 0 or 2e-8; atan2 does not
    assert forearm_angle(_about("x", 1e-9)) == pytest.approx(1e-9, rel=1e-9)


@pytest.mark.parametrize(
    ("quaternion", "match"),
    [
        ([0.0, 0.0, 0.0, 0.0], r"quaternion must be non-zero \(a zero quaternion has no orientation\)$"),
        ([[1.0, 0, 0, 0], [0.0, 0, 0, 0]], r"must be non-zero .* at rows \[1\]"),
        ([1.0, 0.0, 0.0], r"shape \(4,\) or \(n, 4\) as \(w, x, y, z\), got shape \(3,\)"),
        (np.ones((2, 2, 4)), r"got shape \(2, 2, 4\)"),
        ([1.0, np.nan, 0.0, 0.0], "quaternion must contain only finite values"),
    ],
    ids=["zero", "zero-row", "three", "3d", "nan"],
)
def test_forearm_angle_errors(quaternion, match):
    with pytest.raises(ModelError, match=match):
        forearm_angle(quaternion)


# --------------------------------------------------------------------------- compensator

# Rest-phase MAV, 3 channels. Means by hand: mu_0 = [0.2, 0.2, 0.1], mu_pi/2 = [0.3, 0.6, 0.1]
VERTICAL = np.array([[0.1, 0.2, 0.1], [0.3, 0.2, 0.1]])
HORIZONTAL = np.array([[0.2, 0.5, 0.1], [0.4, 0.7, 0.1], [0.3, 0.6, 0.1]])
MU0 = [0.2, 0.2, 0.1]
MU1 = [0.3, 0.6, 0.1]
COEF = {"offset": [0.1, 0.4, 0.0],                # mu_pi/2 - mu_0
        "printed": [2.0 / 3.0, 1.0 / 3.0, 1.0]}  # mu_0 / mu_pi/2


@pytest.fixture(params=FORMS)
def fitted(request) -> PostureCompensator:
    return PostureCompensator(form=request.param).fit(VERTICAL, HORIZONTAL)


def test_default_form_is_offset():
    assert PostureCompensator().form == "offset"
    assert repr(PostureCompensator()) == "PostureCompensator(form='offset')"


def test_fit_means_and_coefficients(fitted):
    np.testing.assert_allclose(fitted.mu_vertical_, MU0, atol=1e-15)
    np.testing.assert_allclose(fitted.mu_horizontal_, MU1, atol=1e-15)
    np.testing.assert_allclose(fitted.coef_, COEF[fitted.form], atol=1e-15)
    assert fitted.n_channels_ == 3


# q_f = 0.5 on every channel. gamma = pi/3: 1 - cos = 1/2; gamma = pi/2: 1 - cos = 1.
HAND = {
    ("offset", math.pi / 3): [0.5 - 0.05, 0.5 - 0.2, 0.5],
    ("offset", math.pi / 2): [0.5 - 0.1, 0.5 - 0.4, 0.5],
    ("printed", math.pi / 3): [0.5 - 1.0 / 3.0, 0.5 - 1.0 / 6.0, 0.0],  # 0.5 - 0.5 * 1.0
    ("printed", math.pi / 2): [0.0, 0.5 - 1.0 / 3.0, 0.0],  # 0.5 - 2/3 < 0: clipped
}


@pytest.mark.parametrize("gamma", [math.pi / 3, math.pi / 2], ids=["60deg", "90deg"])
def test_transform_hand_computed(fitted, gamma):
    q_f = np.full((1, 3), 0.5)
    expected = HAND[(fitted.form, gamma)]
    np.testing.assert_allclose(fitted.transform(q_f, gamma)[0], expected, atol=1e-15)
    np.testing.assert_allclose(fitted.transform_one(q_f[0], gamma), expected, atol=1e-15)


def test_clipping_at_zero_offset_form():
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    # horizontal: x = [0.05 - 0.1, 0.1 - 0.4, 0.0 - 0.0] = [-0.05, -0.3, 0.0] -> all 0
    out = comp.transform_one([0.05, 0.1, 0.0], math.pi / 2)
    assert out == [0.0, 0.0, 0.0]
    assert all(type(v) is float for v in out)
    np.testing.assert_array_equal(comp.transform([[0.05, 0.1, 0.0]], math.pi / 2), [[0, 0, 0]])


def test_gamma_zero_leaves_the_signal_unchanged(fitted):
    q_f = np.array([[0.0, 0.01, 0.3], [0.5, 0.7, 0.02]])
    np.testing.assert_array_equal(fitted.transform(q_f, 0.0), q_f)
    np.testing.assert_array_equal(fitted.transform(q_f, [0.0, 0.0]), q_f)
    assert fitted.transform_one(q_f[1], 0.0) == q_f[1].tolist()


def test_offset_form_removes_the_rest_offset_exactly():
    # The physical meaning: at rest, the horizontal MAV is brought back to the vertical one.
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    np.testing.assert_allclose(comp.transform([MU1], math.pi / 2)[0], MU0, atol=1e-15)
    # the printed form does not (channel 2's rest level is the same in both postures, yet
    # it is lowered by mu_0 / mu_pi/2 = 1)
    printed = PostureCompensator(form="printed").fit(VERTICAL, HORIZONTAL)
    assert printed.transform([MU1], math.pi / 2)[0, 2] == 0.0


def test_transform_per_sample_gamma_matches_transform_one(fitted):
    rng = np.random.default_rng(7)
    q_f = rng.uniform(0.0, 0.8, (50, 3))
    gamma = rng.uniform(0.0, math.pi, 50)
    block = fitted.transform(q_f, gamma)
    rows = [fitted.transform_one(q, float(g)) for q, g in zip(q_f, gamma)]
    np.testing.assert_allclose(block, rows, rtol=0, atol=1e-15)
    assert block.shape == (50, 3) and np.all(block >= 0)


def test_eight_channels_and_from_means():
    rng = np.random.default_rng(3)
    vertical, horizontal = rng.uniform(0, 0.1, (40, 8)), rng.uniform(0, 0.2, (30, 8))
    comp = PostureCompensator().fit(vertical, horizontal)
    same = PostureCompensator.from_means(vertical.mean(0), horizontal.mean(0))
    q_f = rng.uniform(0, 0.5, 8)
    assert comp.transform_one(q_f, 0.9) == same.transform_one(q_f, 0.9)
    assert len(comp.transform_one(q_f, 0.9)) == 8


def test_nan_passes_through_transform_one():
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    out = comp.transform_one([math.nan, 0.5, 0.5], 1.0)
    assert math.isnan(out[0]) and out[1] > 0  # not silently turned into 0


@settings(max_examples=50, deadline=None)
@given(
    q=st.lists(st.floats(0, 2), min_size=3, max_size=3),
    gamma=st.floats(0, math.pi),
)
def test_offset_form_never_raises_a_channel_whose_rest_rises(q, gamma):
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)  # coef_ >= 0 on every channel
    out = comp.transform_one(q, gamma)
    assert all(0.0 <= o <= v for o, v in zip(out, q))


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("vertical", "horizontal", "match"),
    [
        (np.ones((2, 3)), np.ones((2, 4)),
         "rest_mav_vertical and rest_mav_horizontal must have the same number of channels, got 3 and 4"),
        (np.ones(3), np.ones((2, 3)),
         r"rest_mav_vertical must have shape \(n_samples, n_channels\) with at least one sample, got shape \(3,\)"),
        (np.ones((2, 3)), np.ones((0, 3)), r"rest_mav_horizontal must have shape .* got shape \(0, 3\)"),
        (np.ones((2, 3)), [[1.0, np.inf, 1.0]], "rest_mav_horizontal must contain only finite values"),
        ([[0.1, -0.2, 0.1]], np.ones((2, 3)),
         r"rest_mav_vertical must be a MAV \(>= 0\); got -0.2 at sample 0, channel 1"),
    ],
    ids=["channels", "1d", "empty", "inf", "negative"],
)
def test_fit_errors(vertical, horizontal, match):
    with pytest.raises(ModelError, match=match):
        PostureCompensator().fit(vertical, horizontal)


def test_unknown_form_is_named_with_a_suggestion():
    with pytest.raises(ModelError, match=r"form must be one of 'offset', 'printed', got 'ofset'\. "
                                         r"Did you mean 'offset'\?"):
        PostureCompensator(form="ofset").fit(VERTICAL, HORIZONTAL)
    with pytest.raises(ModelError, match=r"got 3\.$"):
        PostureCompensator(form=3).fit(VERTICAL, HORIZONTAL)


def test_printed_form_refuses_zero_horizontal_mean():
    horizontal = HORIZONTAL.copy()
    horizontal[:, [0, 2]] = 0.0
    with pytest.raises(ModelError, match=r"form='printed' divides by mu_i,pi/2 .* which is 0 for "
                                         r"channel\(s\) \[0, 2\]; .* use form='offset'"):
        PostureCompensator(form="printed").fit(VERTICAL, horizontal)
    PostureCompensator().fit(VERTICAL, horizontal)  # the offset form has no division


def test_from_means_errors():
    with pytest.raises(ModelError, match=r"mu_vertical must have shape \(n_channels,\), got shape \(1, 3\)"):
        PostureCompensator.from_means([MU0], MU1)
    with pytest.raises(ModelError, match="same number of channels, got 3 and 2"):
        PostureCompensator.from_means(MU0, MU1[:2])
    with pytest.raises(ModelError, match=r"mu_horizontal must be a MAV \(>= 0\); got -1.0"):
        PostureCompensator.from_means(MU0, [-1.0, 0.0, 0.0])


def test_not_fitted():
    for call in (lambda c: c.transform([[0.1] * 3], 0.0), lambda c: c.transform_one([0.1] * 3, 0.0)):
        with pytest.raises(ModelError, match=r"not fitted yet: call fit\(\) with the rest-phase MAV"):
            call(PostureCompensator())


@pytest.mark.parametrize(
    ("q_f", "gamma", "match"),
    [
        ([[0.1, 0.1]], 0.0, r"q_f must have shape \(n_samples, 3\), got shape \(1, 2\)"),
        ([[0.1, np.nan, 0.1]], 0.0, "q_f must contain only finite values"),
        ([[0.1] * 3] * 2, [0.1, 0.2, 0.3], r"gamma must be a number or have shape \(2,\) .* got shape \(3,\)"),
        ([[0.1] * 3] * 2, [0.1, 90.0],
         r"gamma must be angles in radians in \[0, pi\] \(see forearm_angle\); got 90.0 at sample 1"),
        ([[0.1] * 3], 45.0, r"gamma must be an angle in radians in \[0, pi\] .* got 45.0"),
        ([[0.1] * 3], -0.1, r"in \[0, pi\] .* got -0.1"),
    ],
    ids=["channels", "nan", "gamma-shape", "gamma-degrees", "scalar-degrees", "negative"],
)
def test_transform_errors(q_f, gamma, match):
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    with pytest.raises(ModelError, match=match):
        comp.transform(q_f, gamma)


@pytest.mark.parametrize(
    ("q_f", "gamma", "match"),
    [
        ([0.1, 0.1], 0.0, r"q_f must have shape \(3,\) \(one MAV per channel\), got \(2,\)"),
        (np.ones((1, 3)), 0.0, r"q_f must have shape \(3,\) .* got \(1, 3\)"),
        ([0.1] * 3, 90.0, r"gamma must be an angle in radians in \[0, pi\] .* got 90.0"),
        ([0.1] * 3, math.nan, r"in \[0, pi\] .* got nan"),
        ([0.1] * 3, True, r"gamma must be a real number \(radians\), got True"),
        ([0.1] * 3, "0.5", r"gamma must be a real number \(radians\), got '0.5'"),
    ],
    ids=["length", "2d", "degrees", "nan", "bool", "str"],
)
def test_transform_one_errors(q_f, gamma, match):
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    with pytest.raises(ModelError, match=match):
        comp.transform_one(q_f, gamma)


def test_transform_one_accepts_numpy_and_int_angles():
    comp = PostureCompensator().fit(VERTICAL, HORIZONTAL)
    expected = comp.transform_one([0.5] * 3, 1.0)
    assert comp.transform_one(np.full(3, 0.5), np.float64(1.0)) == expected
    assert comp.transform_one((0.5, 0.5, 0.5), 1) == expected


def test_docstring_examples_run():
    result = doctest.testmod(handlab.models.posture, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 2 and result.failed == 0
