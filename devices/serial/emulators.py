"""Python emulators of handlab's serial devices, on a pty or a TCP socket.

Each emulator is the device end of the line protocol (``PROTOCOLS.md``), written from that
document independently of the host code (its framing is its own), and behaves like the
reference firmware in ``devices/firmware/``: it resets when the host opens the port (as an
Arduino does on DTR), stays silent while "booting", says ``HELLO``, answers ``PING``, ``ID``,
``START``, ``STOP``, ``SAFE`` and its device commands, streams at its rate, and puts its
outputs in the safe state when the host has been silent for the watchdog time.

Faults can be injected for tests and rehearsal: :meth:`LineDeviceEmulator.inject` (raw bytes:
garbage, partial lines), ``split_writes`` (every line written in two pieces), :meth:`stall` /
:meth:`resume` (a hung firmware: reads nothing, sends nothing), :meth:`reset` (a spontaneous
reset), :meth:`drop_connection` (TCP: the link drops, the device stays) and :meth:`unplug`
(the port disappears).

Run one by hand: ``python -m handlab.devices.serial.emulators soft-glove`` prints the pty path to give
a driver (or ``handlab devices check``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from ..smart_glove import format_line as smart_glove_line
from .emulator_base import LineDeviceEmulator, Refuse, frame

__all__ = ["LineDeviceEmulator", "SoftGloveEmulator", "SmartGloveEmulator",
           "StimulatorEmulator", "VibroMotorEmulator", "HandEmulator", "EMULATORS"]


class SoftGloveEmulator(LineDeviceEmulator):
    """Soft-glove control box: 3 fingers, FSRs at 2 Hz, force cap 30 N.

    ``fsr`` (callable of the commanded forces and time, returning the 3 FSR readings in N)
    models the contact; by default each FSR reads 90 % of its finger's force (0-20 N range).
    """

    kind = "soft-glove"
    n_channels = 3
    actuator = True
    default_rate_hz = 2.0
    max_force_n = 30.0

    def __init__(self, *, fsr: Callable[[list[float], float], list[float]] | None = None,
                 **kw: Any) -> None:
        self.fsr = fsr or (lambda f, t: [min(20.0, 0.9 * x) for x in f])
        self.force_log: list[tuple[float, list[float]]] = []
        super().__init__(**kw)

    def on_reset(self) -> None:
        self.forces = [0.0, 0.0, 0.0]

    def go_safe(self) -> None:
        super().go_safe()
        self._set([0.0, 0.0, 0.0])

    def _set(self, forces: list[float]) -> None:
        self.forces = forces
        self.force_log.append((time.monotonic(), list(forces)))

    def id_extra(self) -> list[str]:
        return [f"{self.max_force_n:.1f}"]

    def cmd_f(self, args: list[str]) -> list[str]:
        f = self._numbers(args, 3)
        if any(x < 0 or x > self.max_force_n for x in f):
            self._set([0.0, 0.0, 0.0])
            raise Refuse("RANGE", f"force outside 0..{self.max_force_n:.1f} N")
        self._set(f)
        return []

    def sample_line(self, counter: int, now: float) -> bytes:
        values = self.fsr(list(self.forces), now)
        return frame(f"S {counter} " + " ".join(f"{v:.2f}" for v in values))


class SmartGloveEmulator(LineDeviceEmulator):
    """Smart-glove Arduino: flex index, flex middle (ADS1015 codes), thumb FSR (10-bit).

    Samples are the lines of :mod:`handlab.devices.smart_glove` (``S,seq,t_ms,index,middle,fsr*hh``).
    Like the firmware, it streams from boot (``stream_on_boot``) and also answers the common
    commands. ``codes`` (callable of time, returning the three codes) sets the readings.
    """

    kind = "smart-glove"
    n_channels = 3
    default_rate_hz = 50.0

    def __init__(self, *, codes: Callable[[float], tuple[int, int, int]] | None = None,
                 stream_on_boot: bool = True, **kw: Any) -> None:
        self.codes = codes or (lambda t: (900 + int(100 * math.sin(t)), 850, 12))
        self.stream_on_boot = stream_on_boot
        self._seq = 0
        super().__init__(**kw)

    def on_reset(self) -> None:
        self._t0 = time.monotonic()
        self._seq = 0
        self.streaming = self.stream_on_boot

    def _tick(self, now: float, offline: bool = False) -> None:
        if self.streaming and self.rate_hz and now >= self._next_sample and not offline:
            self._next_sample = max(self._next_sample + 1.0 / self.rate_hz, now)
            index, middle, fsr = self.codes(now)
            self._write(smart_glove_line(self._seq, int((now - self._t0) * 1000), index, middle,
                                         fsr))
            self._seq += 1
            self.samples_sent += 1

    def cmd_start(self, args: list[str]) -> list[str]:
        if not self.streaming:
            self._next_sample = time.monotonic()
        self.streaming = True
        return [f"{self.rate_hz:.1f}"]


class StimulatorEmulator(LineDeviceEmulator):
    """Three-channel electrotactile stimulator with the hard caps 8 mA, 20 V, 120 Hz, 0.3."""

    kind = "stimulator"
    n_channels = 3
    actuator = True
    caps = (8.0, 20.0, 120.0, 0.3)      # current mA, voltage V, frequency Hz, duty

    def __init__(self, **kw: Any) -> None:
        self.log: list[tuple[float, int, tuple[float, float, float, float]]] = []
        super().__init__(**kw)

    def on_reset(self) -> None:
        self.channels = [(0.0, 0.0, 0.0, 0.0)] * 3    # frequency, duty, current, voltage

    def go_safe(self) -> None:
        super().go_safe()
        self.channels = [(0.0, 0.0, 0.0, 0.0)] * 3

    def id_extra(self) -> list[str]:
        return ["8.0", "20.0", "120", "0.30"]

    def cmd_stim(self, args: list[str]) -> list[str]:
        if len(args) != 5 or not args[0].isdigit() or int(args[0]) >= 3:
            raise Refuse("ARGS", "expected CH 0..2 FREQ DUTY MA V")
        ch = int(args[0])
        f, d, i, v = self._numbers(args[1:], 4)
        imax, vmax, fmax, dmax = self.caps
        if not (0 <= f <= fmax and 0 <= d <= dmax and 0 <= i <= imax and 0 <= v <= vmax):
            self._set(ch, (0.0, 0.0, 0.0, 0.0))
            raise Refuse("RANGE", "beyond the stimulation caps")
        self._set(ch, (f, d, i, v) if f > 0 and d > 0 else (0.0, 0.0, 0.0, 0.0))
        return []

    def _set(self, ch: int, state: tuple[float, float, float, float]) -> None:
        chans = list(self.channels)
        chans[ch] = state
        self.channels = chans
        self.log.append((time.monotonic(), ch, state))

    def cmd_off(self, args: list[str]) -> list[str]:
        self.channels = [(0.0, 0.0, 0.0, 0.0)] * 3
        return []


class VibroMotorEmulator(LineDeviceEmulator):
    """One vibration motor; ``VIB ON_MS`` runs it for ``ON_MS`` (at most 5000 ms)."""

    kind = "vibro-motor"
    n_channels = 1
    actuator = True
    max_ms = 5000

    def __init__(self, **kw: Any) -> None:
        self.log: list[tuple[float, int]] = []
        super().__init__(**kw)

    def on_reset(self) -> None:
        self._off_at = 0.0

    @property
    def running(self) -> bool:
        return time.monotonic() < self._off_at

    def go_safe(self) -> None:
        super().go_safe()
        self._off_at = 0.0

    def id_extra(self) -> list[str]:
        return [str(self.max_ms)]

    def cmd_vib(self, args: list[str]) -> list[str]:
        if len(args) != 1 or not args[0].isdigit():
            raise Refuse("ARGS", "expected ON_MS")
        ms = int(args[0])
        if ms > self.max_ms:
            self._off_at = 0.0
            raise Refuse("RANGE", f"on-time above {self.max_ms} ms")
        self._off_at = time.monotonic() + ms / 1000
        self.log.append((time.monotonic(), ms))
        return []


class HandEmulator(LineDeviceEmulator):
    """Hand controller: 3 motors (thumb, index, other fingers), joint range 0 (open) to
    1.6 rad, velocity cap 3 rad/s, closing-torque cap 1.5 N m, opening and closing speed
    1 rad/s; each base-joint torque rises by ``stiffness`` N m/rad once the joint passes
    ``contact_rad`` (an object in the hand). Understands ``PRESHAPE``, ``CLOSE`` (torque
    regulation) and the HIT/DLR instruction frames (grasp, unclench, pinch)."""

    kind = "hand"
    n_channels = 3
    actuator = True
    default_rate_hz = 50.0
    q_max = 1.6
    v_max = 3.0
    t_max = 1.5
    open_speed = 1.0
    close_speed = 1.0
    preshapes = {"grasp": [0.5, 0.4, 0.4], "hook": [0.0, 0.8, 0.8], "pinch": [0.6, 0.6, 1.6]}
    frames = {"AA11": "grasp", "AD41": "unclench", "AC31": "pinch"}

    def __init__(self, *, contact_rad: float = 1.0, stiffness: float = 2.0, **kw: Any) -> None:
        self.contact_rad = contact_rad
        self.stiffness = stiffness
        self.frame_log: list[str] = []
        super().__init__(**kw)

    def on_reset(self) -> None:
        self.q = [0.0, 0.0, 0.0]
        self.qd = [0.0, 0.0, 0.0]
        self.mode = "velocity"   # "target": OPEN, PRESHAPE, frames; "torque": CLOSE
        self.target = [0.0, 0.0, 0.0]
        self.torque_target = [0.0, 0.0, 0.0]
        self._last_update = time.monotonic()

    def go_safe(self) -> None:
        super().go_safe()
        self.qd = [0.0, 0.0, 0.0]
        self.mode = "velocity"

    def id_extra(self) -> list[str]:
        return ["3", "Nm", f"{self.v_max:.2f}", f"{self.t_max:.2f}"]

    def update(self, now: float) -> None:
        dt = now - self._last_update
        self._last_update = now
        tau = self.torques()
        for j in range(3):
            if self.mode == "torque":
                want = self.torque_target[j]
                if want <= 0.0:
                    step = 0.0                                  # hold the posture
                elif tau[j] < want:
                    step = self.close_speed * dt
                elif tau[j] > 1.05 * want:
                    step = -self.close_speed * dt
                else:
                    step = 0.0
            elif self.mode == "target":
                err = self.target[j] - self.q[j]
                speed = self.open_speed if err < 0 else self.close_speed
                step = max(-speed * dt, min(speed * dt, err))
            else:
                step = self.qd[j] * dt
            self.q[j] = min(self.q_max, max(0.0, self.q[j] + step))

    def torques(self) -> list[float]:
        return [max(0.0, q - self.contact_rad) * self.stiffness for q in self.q]

    def sample_line(self, counter: int, now: float) -> bytes:
        vals = [*self.q, *self.torques()]
        return frame(f"H {counter} " + " ".join(f"{v:.3f}" for v in vals))

    def cmd_v(self, args: list[str]) -> list[str]:
        v = self._numbers(args, 3)
        if any(abs(x) > self.v_max for x in v):
            self.go_safe()
            raise Refuse("RANGE", f"velocity above {self.v_max:.2f} rad/s")
        self.mode, self.qd = "velocity", v
        return []

    def cmd_hold(self, args: list[str]) -> list[str]:
        self.mode, self.qd = "velocity", [0.0, 0.0, 0.0]
        return []

    def cmd_open(self, args: list[str]) -> list[str]:
        self.mode, self.target = "target", [0.0, 0.0, 0.0]
        return []

    def cmd_preshape(self, args: list[str]) -> list[str]:
        if len(args) != 1 or args[0] not in self.preshapes:
            raise Refuse("ARGS", "expected grasp, hook or pinch")
        self.mode, self.target = "target", list(self.preshapes[args[0]])
        return []

    def cmd_close(self, args: list[str]) -> list[str]:
        t = self._numbers(args, 3)
        if any(x < 0 or x > self.t_max for x in t):
            self.go_safe()
            raise Refuse("RANGE", f"closing torque outside 0..{self.t_max:.2f} Nm")
        self.mode, self.torque_target = "torque", t
        return []

    def cmd_frame(self, args: list[str]) -> list[str]:
        h = args[0].upper() if len(args) == 1 else ""
        if len(h) != 12 or any(c not in "0123456789ABCDEF" for c in h) or h[:4] != "F700" \
                or h[4:8] != h[8:12]:
            raise Refuse("ARGS", "bad frame")
        name = self.frames.get(h[4:8])
        if name is None:
            raise Refuse("ARGS", "unknown frame")
        self.frame_log.append(name)
        closed = self.q_max
        self.mode = "target"
        self.target = {"grasp": [closed] * 3, "unclench": [0.0] * 3,
                       "pinch": [closed, closed, 0.0]}[name]
        return []


EMULATORS: dict[str, type[LineDeviceEmulator]] = {
    "soft-glove": SoftGloveEmulator, "smart-glove": SmartGloveEmulator,
    "stimulator": StimulatorEmulator, "vibro-motor": VibroMotorEmulator,
    "hand": HandEmulator,
}


def main(argv: list[str] | None = None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m handlab.devices.serial.emulators",
                                 description="Serve an emulated handlab serial device.")
    ap.add_argument("device", choices=sorted(EMULATORS))
    ap.add_argument("--tcp", action="store_true", help="serve on a TCP port, not a pty")
    ap.add_argument("--boot-s", type=float, default=1.5, help="boot time after a reset (s)")
    ns = ap.parse_args(argv)
    emu = EMULATORS[ns.device](boot_s=ns.boot_s)
    (emu.start_tcp() if ns.tcp else emu.start_pty())
    print(emu.port, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        emu.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
