"""``handlab bench``: an untimed warm-up run, and the profile of the tick path."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest


def test_bench_profile_lists_the_tick_path_by_own_time(short_session, tmp_path: Path) -> None:
    from handlab.sessions.bench import bench_session

    session = short_session.write(tmp_path)
    res = bench_session(session, profile=12)
    rows = res["profile"]
    assert len(rows) == 12
    own = [r["own_us_per_tick"] for r in rows]
    assert own == sorted(own, reverse=True)
    for r in rows:
        assert r["calls"] >= 1
        assert 0.0 <= r["own_us_per_tick"] <= r["cumulative_us_per_tick"] + 1e-9
    # the force-tracking pipeline and its simulated world are what a tick does
    names = " ".join(r["function"] for r in rows)
    assert "handlab/" in names
    assert any(r["function"].startswith(("handlab/protocols/kinds/force.py",
                                         "handlab/devices/sim/")) for r in rows), names
    # the timed figures are there as without a profile
    assert res["ticks"] > 1000 and res["dry_run_speed_x"] > 1.0
    assert "profile" not in bench_session(session)


def test_bench_warms_up_before_it_times(short_session, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The first run loads the modules; the timed one (and only it) gives the figures."""
    import handlab.sessions.bench as bench

    runs: list[float] = []
    real = bench._timed_run

    def counted(*args, **kwargs):
        out = real(*args, **kwargs)
        runs.append(out[2])
        return out

    monkeypatch.setattr(bench, "_timed_run", counted)
    session = short_session.write(tmp_path)
    res = bench.bench_session(session)
    assert len(runs) == 2
    assert res["wall_s"] == runs[1]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_bench_refuses_a_bad_profile_count(short_session, tmp_path: Path, bad) -> None:
    from handlab.sessions.bench import bench_session

    with pytest.raises(ValueError, match=r"'profile' parameter: expected a whole number >= 0 "
                                         r"\(functions to list\), but got "):
        bench_session(short_session.write(tmp_path), profile=bad)


def test_bench_cli_prints_the_profile(short_session, tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    from handlab.cli import main

    session = short_session.write(tmp_path)
    assert main(["bench", str(session), "--profile", "5"]) == 0
    out = capsys.readouterr().out
    assert "dry_run_speed_x:" in out
    table = out.split("profiled run (cProfile; us per control tick):")[1].strip().splitlines()
    assert table[0].split() == ["own", "cumul.", "calls", "function"]
    assert len(table) == 6
    with pytest.raises(SystemExit):
        main(["bench", str(session), "--profile", "-2"])
    assert "expected a whole number >= 0; got '-2'" in capsys.readouterr().err


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
