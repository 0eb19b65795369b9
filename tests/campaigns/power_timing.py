"""Wall time of a whole power analysis (``handlab power``) with 1 and 2 local workers and with a
2-worker Dask ``LocalCluster`` bound to 127.0.0.1, and whether the three give the same table.

Each engine runs the same command (same session script, population size, cohort sizes and
draws) into a folder of its own, its population simulated from scratch; the command is timed
from the start of its process to its end, so the time holds the population, the draws, the
report and handlab's start. The script then compares the engines' ``power.csv`` byte for
byte, and prints the command's own times of its two phases (the population; the cohort draws).
This is a measurement, not a test: the figures depend on the machine and its load (run
it on an otherwise idle machine; the issue's figures are for 200 subjects and 1000 draws).
Run::

    .venv/bin/python -m tests.campaigns.power_timing \\
        sessions/examples/force-tracking-dry-run.toml --population 200 --draws 1000 \\
        --out /tmp/power-timing
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.campaigns.population_throughput import engine, engine_label

__all__ = ["measure", "main"]


def _command(session: Path, out: Path, population: int, sizes: str, draws: int,
             engine: list[str]) -> list[str]:
    return [sys.executable, "-m", "handlab.cli", "power", str(session),
            "--population", str(population), "--n", sizes, "--draws", str(draws),
            "--out", str(out), *engine]


def measure(session: Path, out: Path, population: int, sizes: str, draws: int,
            engines: list[str]) -> list[str]:
    """One line per engine (``1``, ``2``: local workers; ``cluster``: a 2-worker LocalCluster),
    then whether every engine's ``power.csv`` is the same."""
    lines: list[str] = []
    tables: dict[str, bytes] = {}
    base = None
    for name in engines:
        folder = out / f"engine-{name}"
        for old in (folder, Path(f"{folder}.population")):
            if old.exists():
                shutil.rmtree(old)
        with engine(name) as options:
            flags = [f"--{key}={value}" for key, value in options.items()]
            t0 = time.perf_counter()
            done = subprocess.run(_command(session, folder, population, sizes, draws, flags),
                                  capture_output=True, text=True)
            wall = time.perf_counter() - t0
        if done.returncode != 0:
            lines.append(f"{name}: handlab power failed ({done.returncode}): "
                         f"{done.stderr.strip()[-2000:]}")
            continue
        tables[name] = (folder / "power.csv").read_bytes()
        if base is None:
            base = wall
        lines.append(f"{engine_label(name):24s} {population} subjects, {draws} draws per n: "
                     f"{wall:8.1f} s  "
                     f"({wall / 60.0:5.1f} min)  speed-up over the first {base / wall:4.2f}x")
        # the command's own account of its two phases: the population, then the draws
        lines += [f"    {line.strip()}" for line in done.stderr.splitlines()
                  if line.startswith(("population ", "power: "))]
    if len(tables) == len(engines):
        first = next(iter(tables.values()))
        same = all(t == first for t in tables.values())
        lines.append(f"power.csv identical across engines: {'yes' if same else 'NO'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("--population", type=int, default=200)
    ap.add_argument("--n", default="4,6,8,12")
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--engines", default="1,2,cluster",
                    help="comma-separated: 1, 2 (local workers), cluster (2-worker LocalCluster)")
    ap.add_argument("--out", type=Path, required=True,
                    help="a folder for the engines' reports and populations")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for line in measure(args.session, args.out, args.population, args.n, args.draws,
                        args.engines.split(",")):
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
