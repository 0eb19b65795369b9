"""The LSL latency measurement (tests/campaigns/lsl_latency.py) runs: an outlet in another
process, handlab's LSL driver in a 1 kHz loop, every sample seen once, in order, with no gap.
The figures themselves are printed by the campaign, not asserted here."""

from __future__ import annotations

import pytest

from ..fakes.lsl_config import configure

configure()
pytest.importorskip("pylsl")


def test_latency_campaign_sees_every_sample_of_a_stream_from_another_process() -> None:
    from ..campaigns.lsl_latency import measure_latency

    res = measure_latency(200.0, channels=8, seconds=2.5)
    # 1.5 s measured after a 1 s warm-up, at 200 Hz: about 300 samples
    assert 200 <= res["samples"] <= 400, res
    assert res["gaps"] == res["missing_samples"] == res["losses"] == 0, res
    assert 0.0 <= res["latency_p50_ms"] <= res["latency_p99_ms"] <= res["latency_max_ms"]
