"""LSL input latency and a wall-clock session fed by an LSL stream from another process.

Two measurements, both on this machine's loopback only (the configuration of
:mod:`tests.fakes.lsl_config`, inherited by the sender through ``LSLAPICFG``):

``latency``
    A separate process runs a pylsl outlet of ``--channels`` double-precision channels at
    ``--rate`` Hz, pushing one chunk per millisecond-scale tick as an amplifier's app does; the
    first channel of every sample holds liblsl's ``local_clock()`` at the moment it was pushed.
    This process reads the stream with handlab's :class:`~handlab.devices.lsl.LslEmg` inside a
    1 kHz control loop on the wall clock (the runner's loop) and, for every sample the loop sees,
    records the time from the push to the tick that drained it (both on liblsl's clock, which is
    the machine's monotonic clock in both processes). Printed: p50, p99 and max (ms), samples,
    gaps and late chunks.

``session``
    A separate process replays a synthetic 2-channel 1 kHz EMG signal (bursts of band-limited
    noise at the force-tracking levels' effort) as an LSL stream; ``handlab run`` runs a short
    force-level-tracking session on the wall clock with its ``emg`` role bound to that stream
    (``driver = "lsl"``) and the other roles simulated. Printed: the trials, their statuses,
    and what every trial recorded about the stream: the session-clock offset, liblsl's clock
    correction, gaps, missing samples and late chunks.

This is a measurement, not a test: the figures depend on the machine and its load. Run::

    .venv/bin/python -m tests.campaigns.lsl_latency latency --rate 2000 --seconds 20
    .venv/bin/python -m tests.campaigns.lsl_latency latency --rate 200 --seconds 20
    .venv/bin/python -m tests.campaigns.lsl_latency session
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

from tests.fakes import lsl_config

__all__ = ["SENDER", "measure_latency", "run_session", "main"]

_ROOT = Path(__file__).resolve().parents[2]

#: The sending process: an outlet pushing chunks at the nominal rate, paced on local_clock; the
#: first channel of each sample is its push time (``--stamp``) or a synthetic EMG value.
SENDER = textwrap.dedent("""\
    import sys, time
    import numpy as np
    import pylsl
    name, source_id, rate, channels, seconds, stamp = (sys.argv[1], sys.argv[2],
        float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), sys.argv[6] == "stamp")
    info = pylsl.StreamInfo(name, "EMG", channels, rate, "double64", source_id)
    chans = info.desc().append_child("channels")
    for i in range(channels):
        c = chans.append_child("channel")
        c.append_child_value("label", f"ch{i}")
        c.append_child_value("unit", "V")
        c.append_child_value("type", "EMG")
    outlet = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=60)
    print("ready", flush=True)
    rng = np.random.default_rng(7)
    t0 = pylsl.local_clock()
    sent = 0
    while True:
        now = pylsl.local_clock()
        if now - t0 >= seconds:
            break
        due = int((now - t0) * rate) - sent
        if due > 0:
            times = t0 + (sent + np.arange(due)) / rate
            # effort bursts: 8 s of contraction at 0.2-0.6 of the range, then 2 s of rest
            phase = (times - t0) % 10.0
            level = np.where(phase < 8.0, 0.2 + 0.4 * ((times - t0) // 10.0 % 2), 0.02)
            data = rng.normal(0.0, 1.0, (due, channels)) * level[:, None] * 1e-4
            if stamp:
                data[:, 0] = now
            outlet.push_chunk(data.tolist(), times.tolist())
            sent += due
        time.sleep(0.0005)
    print("sent", sent, flush=True)
""")


def _sender(name: str, source_id: str, rate: float, channels: int, seconds: float,
            stamp: bool) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", SENDER, name, source_id, str(rate), str(channels), str(seconds),
         "stamp" if stamp else "signal"], stdout=subprocess.PIPE, text=True,
        env=dict(os.environ))
    line = proc.stdout.readline() if proc.stdout is not None else ""
    if line.strip() != "ready":
        proc.kill()
        raise RuntimeError(f"the LSL sender did not start (it said {line!r})")
    return proc


def measure_latency(rate_hz: float, channels: int = 8, seconds: float = 20.0,
                    tick_hz: float = 1000.0) -> dict[str, Any]:
    """Push-to-tick latency of an LSL stream read by :class:`~handlab.devices.lsl.LslEmg`."""
    import numpy as np
    import pylsl

    from handlab.devices.clock import WallClock
    from handlab.devices.lsl import LslEmg

    source = f"handlab-latency-{os.getpid()}"
    proc = _sender("handlab-latency", source, rate_hz, channels, seconds + 4.0, stamp=True)
    clock = WallClock()
    dev = LslEmg("emg", clock.now, [f"ch{i}" for i in range(channels)], rate_hz, "V",
                 source_id=source, timeout_s=10.0)
    lat: list[np.ndarray] = []
    try:
        dev.open()
        # session time minus liblsl's clock, as the driver maps the stamps
        offset = np.median([clock.now() - pylsl.local_clock() for _ in range(9)])
        period = 1.0 / tick_hz
        next_tick = time.perf_counter()
        end = next_tick + seconds
        warm = next_tick + 1.0                       # the first second fills the pipes
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            if now < next_tick:
                time.sleep(max(0.0, next_tick - now - 0.0002))
                continue
            next_tick += period
            block = dev.read()
            if len(block.t_s) and now >= warm:
                seen = clock.now() - offset          # liblsl clock of this tick
                lat.append(seen - block.data[:, 0])
        stats = dev.stats()
    finally:
        dev.close()
        proc.kill()
        proc.wait()
    ms = np.concatenate(lat) * 1000.0 if lat else np.empty(0)
    return {"rate_hz": rate_hz, "channels": channels, "tick_hz": tick_hz,
            "samples": int(ms.size),
            "latency_p50_ms": float(np.percentile(ms, 50)) if ms.size else None,
            "latency_p99_ms": float(np.percentile(ms, 99)) if ms.size else None,
            "latency_max_ms": float(ms.max()) if ms.size else None,
            **{k: stats[k] for k in ("gaps", "missing_samples", "late_chunks", "losses")}}


def run_session(folder: Path) -> dict[str, Any]:
    """A short wall-clock force-tracking session whose EMG is an LSL stream from another
    process; returns what each trial recorded about the stream."""
    from handlab.cli import main as handlab
    from handlab.protocols import LIBRARY_DIR
    from handlab.sessions.store import StoreReader

    # the library protocol with 8 s levels and 2 s rests (the test suite's short protocol)
    text = (LIBRARY_DIR / "force-level-tracking.toml").read_text()
    for old, new in (("level_duration_s = 100", "level_duration_s = 8"),
                     ("rest_after_s = 600", "rest_after_s = 2")):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    protocol = folder / "force-level-tracking.toml"
    protocol.write_text(text)
    source = f"handlab-replay-{os.getpid()}"
    session = folder / "lsl-force.toml"
    session.write_text(textwrap.dedent(f"""\
        [session]
        id = "lsl-force"
        study = "lsl-force"
        protocol = "{protocol}"
        seed = 3
        clock = "wall"
        [subjects]
        ids = ["sim-01"]
        simulated = true
        [devices]
        emg = {{ driver = "lsl", source_id = "{source}", timeout_s = 10 }}
        hand = {{ driver = "simulated" }}
        vibration = {{ driver = "simulated" }}
        screen = {{ driver = "simulated" }}
        [schedule]
        note = "a short wall-clock run for the LSL measurement"
        """))
    proc = _sender("handlab-replay", source, 1000.0, 2, 3600.0, stamp=False)
    store = folder / "lsl.sqlite"
    w0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(sys.stderr):      # stdout carries the JSON
            status = handlab(["run", str(session), "--store", str(store), "-q"])
    finally:
        proc.kill()
        proc.wait()
    wall = time.perf_counter() - w0
    trials = []
    with StoreReader(store) as r:
        for a in r.attempts():
            facts = [e for e in r.events(a["id"]) if e["kind"] == "device-clock"]
            trials.append({"plan_index": a["plan_index"], "kind": a["kind"],
                           "status": a["status"], "duration_s": a["duration_s"],
                           "clock": facts[0]["data"] if facts else None})
    return {"exit_status": status, "wall_s": wall, "trials": trials}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    la = sub.add_parser("latency")
    la.add_argument("--rate", type=float, default=2000.0)
    la.add_argument("--channels", type=int, default=8)
    la.add_argument("--seconds", type=float, default=20.0)
    se = sub.add_parser("session")
    se.add_argument("--keep", type=Path, help="keep the store in this folder")
    args = ap.parse_args(argv)
    lsl_config.configure()
    if args.what == "latency":
        print(json.dumps(measure_latency(args.rate, args.channels, args.seconds), indent=1))
        return 0
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        print(json.dumps(run_session(args.keep), indent=1, default=str))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        print(json.dumps(run_session(Path(tmp)), indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
