"""``handlab bench``: time a session's real-time path on simulated input.

The first subject's plan runs with every role simulated, on a temporary store, up to and
including the first trial that produces results. Each control tick's work — draining the
devices, the signal chain, the decoder, the controller, the feedback law, the commands and the
recording — is timed on its own; the simulated world's physics (which real hardware does for
free) is not. Dry-run speed is session time simulated per wall second for the whole run,
physics, model fitting and store writes included (the interpreter's start and the imports
are not).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from handlab.protocols.kinds import kind_for

from .errors import RunError
from .runner import run_session
from .schema import load_session

__all__ = ["bench_session"]


def bench_session(session_path: str | Path) -> dict[str, Any]:
    """Return ``tick_period_ms, tick_p50_ms, tick_p99_ms, tick_max_ms`` and the dry-run speed.

    ``tick_p99_fraction_of_period`` relates the p99 to the control period; ``dry_run_speed_x``
    is session seconds simulated per wall second (calibration and the first measurement
    trial, physics and store writes included).
    """
    loaded = load_session(session_path)
    if not loaded.all_simulated:
        raise RunError(f"{session_path}: handlab bench times the real-time path on simulated "
                       "input; bind every role to driver = \"simulated\" in a copy of the script")
    rate = loaded.protocol.model.protocol.control_rate_hz
    for block in loaded.protocol.model.blocks:   # load the trial kinds' code before timing
        for trial in block.trials:
            kind_for(trial.kind).preload()
    ticks: list[float] = []
    first = loaded.model.subjects.ids[0]
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "bench.sqlite"
        w0 = time.perf_counter()
        summary = run_session(
            session_path, store_path=store, tick_times=ticks,
            stop_when=lambda e: e.subject != first or kind_for(e.kind).measurement)
        wall = time.perf_counter() - w0
    if not ticks:
        raise RunError(f"{session_path}: the session ran no control ticks to time")
    ms = np.asarray(ticks) * 1000.0
    period = 1000.0 / rate
    return {
        "tick_period_ms": period,
        "tick_p50_ms": float(np.percentile(ms, 50)),
        "tick_p99_ms": float(np.percentile(ms, 99)),
        "tick_max_ms": float(ms.max()),
        "tick_p99_fraction_of_period": float(np.percentile(ms, 99) / period),
        "ticks": int(len(ms)),
        "simulated_s": float(summary.simulated_s),
        "wall_s": float(wall),
        "dry_run_speed_x": float(summary.simulated_s / wall),
    }
