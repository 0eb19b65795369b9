"""``handlab bench``: time a session's real-time path on simulated input.

The first subject's plan runs with every role simulated, on a temporary store, up to and
including the first trial that produces results. Each control tick's work — draining the
devices, the signal chain, the decoder, the controller, the feedback law, the commands and the
recording — is timed on its own; the simulated world's physics (which real hardware does for
free) is not. Dry-run speed is session time simulated per wall second for the whole run,
physics, model fitting and store writes included (the interpreter's start and the imports
are not).

With ``view=True`` the same run is repeated with the live view
(:class:`~handlab.sessions.live_view.LiveView`, its logging process included) logging
everything it records to a rerun recording file, the two runs alternating, so that both tick
distributions come from the same moment of the machine; the result holds both, their
difference and what the view dropped.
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


def bench_session(session_path: str | Path, *, view: bool = False,
                  rounds: int = 3, profile: int = 0) -> dict[str, Any]:
    """Return ``tick_period_ms, tick_p50_ms, tick_p99_ms, tick_max_ms`` and the dry-run speed.

    ``tick_p99_fraction_of_period`` relates the p99 to the control period; ``dry_run_speed_x``
    is session seconds simulated per wall second (calibration and the first measurement
    trial, physics and store writes included).

    With ``view``, ``rounds`` runs without and ``rounds`` runs with the live view alternate;
    the keys above describe the runs without it (all their ticks pooled), and
    ``view_tick_p50_ms, view_tick_p99_ms, view_tick_max_ms, view_ticks`` the runs with it;
    ``view_p99_delta_ms`` is the median over the rounds of (p99 with - p99 without) of each
    pair of neighbouring runs, which is less swayed by other load on the machine than the
    pooled values; ``tick_p99_ms_rounds`` and ``view_tick_p99_ms_rounds`` list each run's
    p99, and ``view_logged_samples``, ``view_dropped_items``, ``view_dropped_samples`` what
    the view sent and dropped in all its runs.

    ``profile`` (>= 0): with N > 0, ``profile`` holds the N functions with the most own time
    in a profiled run, as ``{function, calls, own_us_per_tick, cumulative_us_per_tick}``.
    """
    loaded = load_session(session_path)
    if not loaded.every_device_simulated:
        raise RunError(f"{session_path}: handlab bench times the real-time path on simulated "
                       "input; bind every role to driver = \"simulated\" in a copy of the script")
    rate = loaded.protocol.model.protocol.control_rate_hz
    for block in loaded.protocol.model.blocks:   # load the trial kinds' code before timing
        for trial in block.trials:
            kind_for(trial.kind).preload()
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ValueError(f"Invalid value for the 'rounds' parameter: expected a whole number "
                         f">= 1, but got {rounds!r} instead.")
    if isinstance(profile, bool) or not isinstance(profile, int) or profile < 0:
        raise ValueError(f"Invalid value for the 'profile' parameter: expected a whole number "
                         f">= 0 (functions to list), but got {profile!r} instead.")
    _timed_run(session_path, loaded, None)         # untimed: loads every module it uses
    if not view:
        ticks, simulated_s, wall = _timed_run(session_path, loaded, None)
        out = _tick_stats(ticks, rate, session_path) | _speed(simulated_s, wall)
        if profile:
            out["profile"] = _profiled(session_path, loaded, profile)
        return out
    from .live_view import LiveView, open_target

    plain: list[float] = []
    viewed: list[float] = []
    p99_plain: list[float] = []
    p99_view: list[float] = []
    stats = {"logged_samples": 0, "dropped_items": 0, "dropped_samples": 0}
    simulated_s = wall = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(rounds):
            ticks, simulated_s, wall = _timed_run(session_path, loaded, None)
            plain += ticks
            p99_plain.append(_tick_stats(ticks, rate, session_path)["tick_p99_ms"])
            target, _ = open_target(f"bench-{i}", rrd=Path(tmp) / f"bench-{i}.rrd")
            live = LiveView(target, roles=loaded.protocol.model.roles).start()
            try:
                ticks, _, _ = _timed_run(session_path, loaded, live)
            finally:
                got = live.close()
            viewed += ticks
            p99_view.append(_tick_stats(ticks, rate, session_path)["tick_p99_ms"])
            for k in stats:
                stats[k] += got[k]
    out = _tick_stats(plain, rate, session_path) | _speed(simulated_s, wall)
    with_view = _tick_stats(viewed, rate, session_path)
    out |= {f"view_{k}": with_view[k] for k in ("tick_p50_ms", "tick_p99_ms", "tick_max_ms",
                                                "ticks")}
    out["view_p99_delta_ms"] = float(np.median(np.subtract(p99_view, p99_plain)))
    out["tick_p99_ms_rounds"] = [round(v, 4) for v in p99_plain]
    out["view_tick_p99_ms_rounds"] = [round(v, 4) for v in p99_view]
    out |= {f"view_{k}": v for k, v in stats.items()}
    if profile:
        out["profile"] = _profiled(session_path, loaded, profile)
    return out


def _profiled(session_path: str | Path, loaded: Any, top: int) -> list[dict[str, Any]]:
    """The ``top`` functions by own time in one profiled run, per control tick."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    ticks: list[float] = []

    def run() -> None:
        ticks.extend(_timed_run(session_path, loaded, None)[0])

    prof.runcall(run)
    n = max(len(ticks), 1)
    rows = []
    for (file, line, name), (_cc, calls, own, cum, _callers) in pstats.Stats(prof).stats.items():
        where = name if file == "~" else f"{_short(file)}:{line}({name})"
        rows.append({"function": where, "calls": int(calls),
                     "own_us_per_tick": own / n * 1e6, "cumulative_us_per_tick": cum / n * 1e6})
    rows.sort(key=lambda r: -r["own_us_per_tick"])
    return rows[:top]


def _short(file: str) -> str:
    """A source path from the package or library root (``handlab/...``, ``numpy/...``)."""
    parts = Path(file).parts
    if "site-packages" in parts:           # an installed package, handlab's wheel included
        return "/".join(parts[len(parts) - parts[::-1].index("site-packages"):])
    try:                                   # handlab's own source (an editable install)
        return "handlab/" + Path(file).resolve().relative_to(_ROOT).as_posix()
    except ValueError:
        return file


_ROOT = Path(__file__).resolve().parents[1]


def _timed_run(session_path: str | Path, loaded: Any,
               view: Any) -> tuple[list[float], float, float]:
    """One benchmark run: the tick times (s), session time simulated and wall time (s)."""
    ticks: list[float] = []
    first = loaded.model.subjects.ids[0]
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "bench.sqlite"
        w0 = time.perf_counter()
        summary = run_session(
            session_path, store_path=store, tick_times=ticks, view=view,
            stop_when=lambda e: e.subject != first or kind_for(e.kind).measurement)
        wall = time.perf_counter() - w0
    return ticks, float(summary.simulated_s), float(wall)


def _speed(simulated_s: float, wall: float) -> dict[str, float]:
    return {"simulated_s": simulated_s, "wall_s": wall, "dry_run_speed_x": simulated_s / wall}


def _tick_stats(ticks: list[float], rate: float, session_path: str | Path) -> dict[str, Any]:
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
    }
