"""The stored models handlab 0.1.0 wrote (tests/data/models/) still load and still compute what
they computed then: a later release must keep reading this release's stores."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handlab.models.persist import codec_kinds, decode_model, read_model_header

FIXTURES = Path(__file__).resolve().parents[1] / "data" / "models"
EXPECTED: dict[str, dict[str, Any]] = json.loads((FIXTURES / "expected.json").read_text())


def _call(obj: Any, method: str, args: list[Any]) -> Any:
    """As ``call`` in tests/data/models/make_fixtures.py."""
    if method == "float":
        return float(obj)
    if method == "[]":
        value = obj
        for key in args:
            value = value[key]
        return value
    return getattr(obj, method)(*[np.asarray(a) if isinstance(a, list) else a for a in args])


def test_every_stored_kind_has_a_fixture():
    assert {e["kind"] for e in EXPECTED.values()} == set(codec_kinds())
    assert sorted(p.name for p in FIXTURES.glob("*.hlmodel")) == sorted(
        e["file"] for e in EXPECTED.values())


def test_the_fixtures_stay_small():
    assert sum(p.stat().st_size for p in FIXTURES.iterdir()) < 80_000


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_a_model_written_by_0_1_0_loads_and_computes_the_same(name):
    entry = EXPECTED[name]
    blob = (FIXTURES / entry["file"]).read_bytes()
    header = read_model_header(blob)
    assert header["kind"] == entry["kind"]
    assert header["written_by"] == entry["written_by"]
    assert header["written_by"]["handlab"] == "0.1.0"
    model = decode_model(blob, name=f"fixture {name!r}")
    assert entry["calls"]
    for call in entry["calls"]:
        got = _call(model, call["method"], call["args"])
        want = call["output"]
        if isinstance(want, (str, bool)) or (isinstance(want, list) and want
                                              and isinstance(want[0], str)):
            assert got == want
        elif isinstance(got, np.ndarray) and got.dtype.kind in "iub":
            np.testing.assert_array_equal(got, want)       # class labels, pattern numbers
        else:
            # the same arithmetic on the same numbers; the tolerance only covers another BLAS
            np.testing.assert_allclose(np.asarray(got, dtype=float), np.asarray(want, float),
                                       rtol=1e-12, atol=1e-14)
