"""The tick loop of a trial: one clock, one rate, devices drained every tick.

The cyclic garbage collector is paused while a loop runs (reference counting still frees
almost everything at once), so that no collection pause lands inside a tick; it runs again
between loops.

Each tick waits for its deadline on the session clock, brings the inputs up to that time
(:meth:`Rig.sync`), then calls the trial's ``on_tick``. On a wall clock a tick that starts more
than ``max_lateness_s`` after its deadline trips the watchdog: every actuator goes to its safe
state and the trial fails with the measured lateness. An emergency stop (the rig's ``estop``)
ends the trial at the next tick with the actuators safe.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from typing import Any

from .context import EmergencyStopped, TrialContext, TrialFailed

__all__ = ["tick_loop", "DEFAULT_MAX_LATENESS_S"]

DEFAULT_MAX_LATENESS_S = 0.1


def tick_loop(ctx: TrialContext, on_tick: Callable[[float], bool], *, max_duration_s: float,
              max_lateness_s: float | None = None) -> tuple[float, bool]:
    """Tick at the control rate until ``on_tick(t)`` returns True or time runs out.

    ``max_lateness_s`` defaults to the session's ``[safety] max_lateness_s`` (the rig's), else
    :data:`DEFAULT_MAX_LATENESS_S`. When the rig watches real input devices, every tick also
    runs its input watchdog (``rig.check_inputs``), which fails the trial with the actuators
    safe if an input has gone silent.

    Returns
    -------
    end_s : float
        Session time of the last tick.
    finished : bool
        True if ``on_tick`` ended the loop, False if ``max_duration_s`` ran out.
    """
    if max_lateness_s is None:
        max_lateness_s = getattr(ctx.rig, "max_lateness_s", DEFAULT_MAX_LATENESS_S)
    t0 = ctx.clock.now()
    n_max = max(1, math.ceil(max_duration_s * ctx.control_rate_hz - 1e-9))
    gc_was_enabled = gc.isenabled()
    gc.disable()
    estop = getattr(ctx.rig, "estop", None)
    was_in_loop = estop.in_loop if estop is not None else False
    if estop is not None:
        if estop.is_set():                      # stopped between two loops of a trial
            ctx.rig.safe_state()
            raise EmergencyStopped(estop.source or "SIGINT")
        estop.in_loop = True
    try:
        return _ticks(ctx, on_tick, t0, n_max, max_lateness_s, estop)
    finally:
        if estop is not None:
            estop.in_loop = was_in_loop
        if gc_was_enabled:
            gc.enable()


def _ticks(ctx: TrialContext, on_tick: Callable[[float], bool], t0: float, n_max: int,
           max_lateness_s: float, estop: Any) -> tuple[float, bool]:
    clock, rate, sync, times = ctx.clock, ctx.control_rate_hz, ctx.rig.sync, ctx.tick_times
    check_inputs = ctx.rig.check_inputs if getattr(ctx.rig, "watched", None) else None
    t = t0
    for k in range(1, n_max + 1):
        t = t0 + k / rate
        late = clock.wait_until(t)
        if late > max_lateness_s:
            ctx.rig.safe_state()
            raise TrialFailed(f"watchdog: tick {k} started {late * 1000:.1f} ms late "
                              f"(limit {max_lateness_s * 1000:.0f} ms); actuators made safe")
        if estop is not None and estop.is_set():
            ctx.rig.safe_state()
            raise EmergencyStopped(estop.source or "SIGINT")
        sync(t)
        if check_inputs is not None:
            check_inputs()
        if times is None:
            if on_tick(t):
                return t, True
            continue
        w0 = time.perf_counter()
        stop = on_tick(t)
        times.append(time.perf_counter() - w0)
        if stop:
            return t, True
    return t, False
