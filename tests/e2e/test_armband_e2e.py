"""End to end: the target-acquisition and balance dry runs (paper 004), their export and
report, and the paper's findings in direction."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from handlab.analysis.store_io import trials_table
from handlab.cli import main
from handlab.sessions.store import StoreReader

pytestmark = pytest.mark.slow


def _run(root: Path, examples_dir: Path, name: str) -> dict[str, Path]:
    store = root / f"{name}.sqlite"
    assert main(["run", str(examples_dir / f"{name}-dry-run.toml"), "--store", str(store), "-q",
                 "--report", str(root / f"{name}-report")]) == 0
    assert main(["export", str(store), "--format", "csv", "--out", str(root / name)]) == 0
    return {"store": store, "export": root / name, "report": root / f"{name}-report"}


@pytest.fixture(scope="module")
def target_run(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path) -> dict[str, Path]:
    return _run(tmp_path_factory.mktemp("ta"), examples_dir, "target-acquisition")


@pytest.fixture(scope="module")
def balance_run(tmp_path_factory: pytest.TempPathFactory, examples_dir: Path) -> dict[str, Path]:
    return _run(tmp_path_factory.mktemp("balance"), examples_dir, "balance")


def _rows(run: dict[str, Path]) -> list[dict[str, str]]:
    with open(run["export"] / "trials.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_target_acquisition_export(target_run: dict[str, Path]) -> None:
    rows = _rows(target_run)
    assert len(rows) == 480                         # 5 subjects x 2 decoders x 3 distances x 16
    for col in ("subject", "decoder", "distance", "target", "target_angle_rad", "acquired",
                "completion_time_s", "path_efficiency", "overshoots", "throughput_bps",
                "status", "duration_s"):
        assert col in rows[0], col
    assert {r["decoder"] for r in rows} == {"nmf", "nmf-lr"}
    assert {float(r["distance"]) for r in rows} == {0.5, 0.75, 1.0}
    assert {int(r["target"]) for r in rows} == set(range(16))
    assert {r["acquired"] for r in rows} <= {"0", "1"}
    # every subject saw the 6 trials, in an order that differs between subjects
    orders = {}
    for r in rows:
        orders.setdefault(r["subject"], [])
        key = (r["decoder"], r["distance"])
        if key not in orders[r["subject"]]:
            orders[r["subject"]].append(key)
    assert all(len(o) == 6 for o in orders.values())
    assert len({tuple(o) for o in orders.values()}) == 5


def test_target_acquisition_reproduces_the_paper_in_direction(target_run: dict[str, Path]) -> None:
    rows = _rows(target_run)
    rate = {d: np.mean([int(r["acquired"]) for r in rows if r["decoder"] == d])
            for d in ("nmf", "nmf-lr")}
    assert rate["nmf-lr"] > rate["nmf"]                          # paper: 92.08 vs 77.08 %
    acquired = [r for r in rows if r["acquired"] == "1"]
    ct = np.mean([float(r["completion_time_s"]) for r in acquired])
    pe = np.mean([float(r["path_efficiency"]) for r in acquired])
    pooled = np.mean([int(r["acquired"]) for r in rows])
    assert 0.60 <= pooled <= 0.99, pooled
    assert 1.0 <= ct <= 5.0, ct
    assert 0.20 <= pe <= 0.90, pe


def test_online_acquisition_agrees_with_the_metric(target_run: dict[str, Path]) -> None:
    with StoreReader(target_run["store"]) as r:
        online = [res["acquired_online"] for a in r.attempts("completed")
                  if a["kind"] == "reach-target" for res in r.results(a["id"])]
        offline = trials_table(r)["acquired"].tolist()
    assert [int(x) for x in online] == [int(x) for x in offline]


def test_target_acquisition_report(target_run: dict[str, Path]) -> None:
    md = (target_run["report"] / "report.md").read_text()
    assert "Table I: target acquisition per decoder" in md
    for metric in ("Acquisition rate (%)", "Path efficiency (%)", "Completion time (s)",
                   "Overshoot", "Throughput (bit/s)"):
        assert metric in md
    figs = target_run["report"] / "figures"
    assert (figs / "acquisition_map.png").stat().st_size > 5000
    assert (figs / "cursor_paths.png").stat().st_size > 5000


def test_balance_export_and_finding(balance_run: dict[str, Path]) -> None:
    rows = [r for r in _rows(balance_run) if r["mean_distance"] != ""]
    assert len(rows) == 30                          # 5 subjects x 3 angles x on/off
    for col in ("subject", "angle_rad", "compensation", "mean_distance", "status", "duration_s"):
        assert col in rows[0], col
    def mean(angle: float, comp: str) -> float:
        return float(np.mean([float(r["mean_distance"]) for r in rows
                              if abs(float(r["angle_rad"]) - angle) < 1e-6
                              and r["compensation"] == comp]))
    horizontal = np.pi / 2
    assert mean(horizontal, "on") < mean(horizontal, "off")     # paper: 0.03 vs 0.25
    assert abs(mean(0.0, "on") - mean(0.0, "off")) < 0.05       # no real difference at 0
    md = (balance_run["report"] / "report.md").read_text()
    assert "Table II: balance test, compensation off and on" in md
    assert (balance_run["report"] / "figures" / "balance.png").stat().st_size > 5000
