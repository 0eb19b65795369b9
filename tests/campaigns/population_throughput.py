"""Population throughput: subjects simulated per minute by 1 and 2 local worker processes and by
a 2-worker Dask ``LocalCluster`` bound to 127.0.0.1, and whether they simulate the same subjects.

Each engine simulates the same population (same session script, seed and size) into a folder
of its own, from scratch; the script prints the wall time, the subjects per minute and the
speed-up over one worker, then compares every subject's analysis rows across the engines
(byte for byte). This is a measurement, not a test: the figures depend on the machine and
its load (run it on an otherwise idle machine). Run::

    .venv/bin/python -m tests.campaigns.population_throughput \\
        sessions/examples/force-tracking-dry-run.toml --population 16
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["measure", "main", "engine", "engine_label"]


@contextmanager
def engine(name: str) -> Iterator[dict[str, Any]]:
    """The population options of engine ``name`` (``1``, ``2``: local workers; ``cluster``: a
    2-worker LocalCluster on 127.0.0.1, started here and closed after the block)."""
    if name != "cluster":
        yield {"workers": int(name)}
        return
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None)
    try:
        yield {"scheduler": cluster.scheduler_address}
    finally:
        cluster.close()


def engine_label(name: str) -> str:
    return ("2-worker LocalCluster" if name == "cluster"
            else f"{name} local worker{'s' if name != '1' else ''}")


def _rows_digest(folder: Path, n: int) -> list[str]:
    from handlab.sessions.population import subject_folder

    out = []
    for i in range(n):
        h = hashlib.sha256()
        for f in sorted(subject_folder(folder, i).glob("*.csv*")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
        out.append(h.hexdigest())
    return out


def measure(session: Path, population: int, engines: list[str]) -> list[str]:
    """One line per engine (``1``, ``2``: local workers; ``cluster``: a 2-worker LocalCluster)."""
    from handlab.analysis.power import write_subject_rows
    from handlab.sessions.population import simulate_population

    lines, digests, base = [], {}, None
    with tempfile.TemporaryDirectory(prefix="handlab-throughput-") as tmp:
        for name in engines:
            folder = Path(tmp) / f"pop-{name}"
            with engine(name) as kwargs:
                t0 = time.perf_counter()
                simulate_population(session, folder, population, after=write_subject_rows,
                                    **kwargs)
                wall = time.perf_counter() - t0
            digests[name] = _rows_digest(folder, population)
            rate = population / wall * 60.0
            if base is None:
                base = wall
            lines.append(f"{engine_label(name):24s} {population} subjects in {wall:7.1f} s  "
                         f"{rate:6.2f} subjects/min  speed-up over the first {base / wall:4.2f}x")
    first = next(iter(digests.values()))
    same = all(d == first for d in digests.values())
    lines.append(f"analysis rows identical across engines: {'yes' if same else 'NO'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--engines", default="1,2,cluster",
                    help="comma-separated: 1, 2 (local workers), cluster (2-worker LocalCluster)")
    args = ap.parse_args(argv)
    for line in measure(args.session, args.population, args.engines.split(",")):
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
