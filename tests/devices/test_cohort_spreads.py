"""The simulated cohorts: each world's between-subject spreads are one module-level table, and
the profiles drawn from it stay exactly those the cohort functions drew before the tables.

The sha256 pins were taken from the cohort functions as they were before their spreads moved
into tables (the inline literals); a change to a pin must be a deliberate change of a world,
said in that world's module docstring.
"""

from __future__ import annotations

import hashlib
import json
from types import MappingProxyType

import numpy as np
import pytest

from handlab.devices.sim import armband, esf, glove, patterns, smart_glove, subject
from handlab.devices.sim.spreads import Spread

SUBJECTS = ["sim-01", "sim-02", "amp-01", "sim-03"]

COHORTS = {
    "default": (subject.default_cohort, subject.COHORT_SPREADS),
    "armband": (armband.armband_cohort, armband.COHORT_SPREADS),
    "glove": (glove.glove_cohort, glove.COHORT_SPREADS),
    "pattern": (patterns.pattern_cohort, patterns.COHORT_SPREADS),
    "smart_glove": (smart_glove.smart_glove_cohort, smart_glove.COHORT_SPREADS),
    "esf": (esf.esf_cohort, esf.COHORT_SPREADS),
}

# (world, seed) -> first 20 hex digits of sha256(json of the drawn profiles of SUBJECTS)
PINS = {
    ("default", 20220801): "8dd125fa21390eaf8f67",
    ("default", 7): "fb908c6d99a6e63fc39e",
    ("armband", 20220801): "1d3bc00d0b1afdc17f19",
    ("armband", 7): "c9fb6b3692a33422ee20",
    ("glove", 20220801): "d43215dfe53aa9f4c5e0",
    ("glove", 7): "1a6b81a84be7b5de80d5",
    ("pattern", 20220801): "272c8644a90321c30769",
    ("pattern", 7): "5756e4ca7ae6f8c42278",
    # deliberately changed: relaxed_sd widened from uniform(0.14, 0.22) to (0.26, 0.36) by the
    # calibration against paper 003 (module docstring of handlab.devices.sim.smart_glove);
    # before: 13f6caa12f73a3c545c0 and d67d7505409372bbfafb
    ("smart_glove", 20220801): "f2a108d3b2b6fea21dff",
    ("smart_glove", 7): "615472cc4fbca701be6a",
    # deliberately changed: the healthy vibration accuracies of grades 3-5 by the calibration
    # against paper 001's Fig. 9 (module docstring of handlab.devices.sim.esf);
    # before: 2d7ee0d07dadb8d00ab6 and 2e09d99fb0fa1aa03165
    ("esf", 20220801): "24bcad09e8f7127cd609",
    ("esf", 7): "8b45ee035d41e5574b53",
}


def _digest(profiles) -> str:
    text = json.dumps([p.to_dict() for p in profiles], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@pytest.mark.parametrize("world,seed", sorted(PINS))
def test_drawn_profiles_are_pinned(world, seed):
    cohort, _ = COHORTS[world]
    assert _digest(cohort(SUBJECTS, seed)) == PINS[(world, seed)]


def test_a_few_drawn_values_are_pinned():
    p = subject.default_cohort(["sim-01"], 20220801)[0]
    assert p.reaction_time_s == 0.378717477208382
    assert p.mains_v == (4.899237348846966e-05, 5.507121640109734e-05)
    g = smart_glove.smart_glove_cohort(["sim-01"], 20220801)[0]
    assert g.finger_gain == (1.1035280802472038, 1.1762236549713834)
    assert g.pinch_fingers_p == (0.28850724279827955, 0.0414930748846184, 0.669999682317102)


@pytest.mark.parametrize("world", sorted(COHORTS))
def test_subject_depends_only_on_seed_and_index(world):
    cohort, _ = COHORTS[world]
    alone = cohort(["sim-01", "sim-02"], 11)
    assert cohort(["sim-01", "sim-02", "sim-09"], 11)[:2] == alone
    assert cohort(["sim-01", "sim-02"], 12) != alone


@pytest.mark.parametrize("world", sorted(COHORTS))
def test_spreads_are_one_immutable_documented_table(world):
    _, table = COHORTS[world]
    assert isinstance(table, MappingProxyType)
    with pytest.raises(TypeError):
        table["x"] = None                     # type: ignore[index]
    leaves = list(_leaves(table))
    assert leaves
    for name, s in leaves:
        assert isinstance(s, Spread), name
        assert s.reason.strip(), f"{world}: {name} has no reason"


def _leaves(table, prefix=""):
    for k, v in table.items():
        if isinstance(v, MappingProxyType):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def test_spread_draws_as_the_generator_does():
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    assert Spread("uniform", (0.2, 0.4), reason="r").draw(r1) == float(r2.uniform(0.2, 0.4))
    got = Spread("uniform", (0.0, 1.0), size=3, reason="r").draw(r1)
    assert np.array_equal(got, r2.uniform(0.0, 1.0, size=3))
    assert Spread("integers", (0, 8), reason="r").draw(r1) == int(r2.integers(0, 8))
    assert np.array_equal(Spread("dirichlet", (2.0, 1.0, 3.0), reason="r").draw(r1),
                          r2.dirichlet([2.0, 1.0, 3.0]))
    assert Spread("fixed", (0.95,), reason="r").draw(r1) == 0.95
    assert r1.random() == r2.random()         # the fixed value drew nothing


def test_spread_rejects_an_unknown_distribution():
    with pytest.raises(ValueError, match="'gamma'"):
        Spread("gamma", (1.0,), reason="r")
