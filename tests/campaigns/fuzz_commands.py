"""Command-fuzzing campaign: random command streams through every output role x driver, with
random session limits, checked on the wire.

Each stream draws limits for its role (caps with any number of decimals, caps finer than the
wire format's step, caps below one step, on-grid caps, the firmware's own caps; sometimes a
command rate limit) and 5-25 steps: commands with ordinary, extreme and non-finite values
(NaN, infinities, 1e308, the cap and the next float above it, the cap plus half a wire step,
NumPy scalars, fractions), commands that cannot be interpreted (None, strings, booleans,
NumPy booleans, nested lists, arrays of another shape, the wrong count of values, complex and
Decimal values, integers beyond the range of a float, unknown channels, grades and grasp
types), emergency stops (latch, then safe state) and their release. What every device
received is decoded from its wire (:mod:`tests.campaigns.wire`) and checked: never above a
cap or below a floor, nothing but rest outputs while latched, no exception but a
``DeviceError`` from a command method, every uninterpretable command refused and its output
made safe before the refusal.

``--streams`` streams run per pair in-process (serial drivers on their emulators through the
real host transport code, the Myo's payloads where the driver hands them to the BLE thread,
simulated drivers on a recording world); then ``--pty-streams`` per serial driver over a pty
with the emulator in its own thread, and ``--ble-streams`` through the simulated Myo behind
bleak.

Run::

    .venv/bin/python -m tests.campaigns.fuzz_commands --streams 10000 --seed 1

It prints one row per role x driver (and transport): streams, commands, outputs decoded, cap
violations on the wire, latch violations, exceptions other than DeviceError, uninterpretable
commands accepted, refusals without a safe output, valid commands refused, commands the
device itself refused (ERR); and the first problems found, if any. The exit status is 1 if
any count but streams, commands and outputs is non-zero.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from decimal import Decimal
from fractions import Fraction
from typing import Any

import numpy as np

from tests.campaigns.wire import (BLE_RIG, CHANNELS, FIRMWARE_CAPS, LIMITS, MOTORS, PTY_RIGS,
                                  RIGS, Op, OutputRig, Tally, make_rig, run_stream)

#: largest caps drawn for simulated drivers (which have no firmware cap) and for the Myo
_SIM_CAPS = {"max_finger_force_n": 100.0, "max_on_s": 10.0, "max_joint_velocity_rad_s": 20.0,
             "max_torque_nm": 5.0, "max_frequency_hz": 500.0}
_MYO_MAX_ON_S = 1000.0                    # beyond the 393.21 s one vibrate2 command carries
_STIM_CAPS = {"max_current_ma": 8.0, "max_voltage_v": 20.0, "max_frequency_hz": 120.0,
              "max_duty": 1.0}


def _cap(rng: np.random.Generator, hi: float) -> float:
    """A cap in (0, hi] of one of the shapes a session script may hold."""
    shape = rng.integers(7)
    if shape == 0:
        return hi                                        # the firmware's (hardware) cap
    if shape == 1:                                       # on a grid of 0..4 decimals
        k = int(rng.integers(5))
        v = math.floor(rng.uniform(0.0, hi) * 10 ** k) / 10 ** k
        return v if v > 0 else hi
    if shape == 2:                                       # a few decimals more than the wire
        k = int(rng.integers(3, 8))
        v = round(rng.uniform(0.0, hi), k)
        return v if 0 < v <= hi else hi
    if shape == 3:                                       # below a typical wire step
        return float(rng.uniform(1e-7, 0.02)) * min(hi, 1.0)
    if shape == 4:                                       # log-uniform over seven decades
        return float(hi * 10 ** rng.uniform(-7, 0))
    v = float(rng.uniform(0.0, hi))                      # any float, 17 digits
    return v if v > 0 else hi


def random_limits(name: str, rng: np.random.Generator) -> Any:
    """Limits for pair ``name`` (``"glove/soft-glove"``): within the firmware's caps for a
    serial driver, anything a session script may hold otherwise."""
    kind, driver = name.split("/")
    cls = LIMITS[kind]
    interval = 0.0 if rng.random() < 0.7 else float(rng.uniform(0.0, 0.05))
    if kind == "gripper":
        return cls(min_interval_s=float(rng.uniform(0.0, 0.05)))
    firmware = FIRMWARE_CAPS.get(driver, {})
    if kind == "stimulator":
        caps = {n: _cap(rng, firmware.get(n, hi)) for n, hi in _STIM_CAPS.items()}
        return cls(n_channels=3, min_command_interval_s=interval, **caps)
    field = {"hand": "max_joint_velocity_rad_s", "glove": "max_finger_force_n",
             "vibrotactile": "max_on_s", "prosthetic-hand": "max_torque_nm",
             "vibration-motors": "max_frequency_hz"}[kind]
    hi = firmware.get(field, _MYO_MAX_ON_S if driver == "myo" else _SIM_CAPS[field])
    extra = {"n_motors": 3} if kind == "vibration-motors" else {}
    return cls(**{field: _cap(rng, hi)}, min_command_interval_s=interval, **extra)


_GARBAGE: list[Any] = [None, "1.0", "", True, False, np.bool_(True), [1.0], (0.5,), complex(1, 1),
                       Decimal("1.5"), 10 ** 400, -10 ** 400, Fraction(10 ** 400, 3), {},
                       object(), b"1", np.array(1.0), np.array([[1.0]]), float, "nan"]


def _value(rng: np.random.Generator, cap: float, step: float) -> Any:
    """One command value around ``cap``: mostly numbers, sometimes extreme or non-finite."""
    specials = [cap, math.nextafter(cap, math.inf), cap + step / 2, cap * (1 + 1e-12), -cap,
                0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324,
                int(rng.integers(-10, 10)), np.float32(rng.uniform(0, 2 * cap)),
                np.int64(rng.integers(0, 5)), Fraction(int(rng.integers(0, 100)), 7)]
    r = int(rng.integers(7 + len(specials)))
    return float(rng.uniform(-2 * cap, 2 * cap)) if r < 7 else specials[r - 7]


def _scalar(rng: np.random.Generator, cap: float, step: float, p_bad: float) -> Any:
    if rng.random() < p_bad:
        return _GARBAGE[int(rng.integers(len(_GARBAGE)))]
    return _value(rng, cap, step)


def _vector(rng: np.random.Generator, n: int, cap: float, step: float) -> Any:
    """``n`` values in a list, a tuple or an array; sometimes the wrong count or shape, or
    an entry that cannot be interpreted."""
    r = rng.random()
    count = n if r < 0.9 else int(rng.choice([0, n - 1, n + 1]))
    p_bad = 0.0 if rng.random() < 0.85 else 0.4
    values = [_scalar(rng, cap, step, p_bad) for _ in range(max(count, 0))]
    form = rng.integers(10)
    if form < 5:
        return values
    if form < 7:
        return tuple(values)
    if form < 9:
        try:
            return np.array(values, dtype=float if p_bad == 0.0 else object)
        except (TypeError, ValueError, OverflowError):
            return values
    return [np.zeros((2, n)), np.full((1, n), 0.5), "fast", None, 3.0, {"a": 1.0},
            [values]][int(rng.integers(7))]


def _index(rng: np.random.Generator, labels: list[str]) -> Any:
    return [0, 1, 2, labels[0], labels[1], labels[2], np.int64(1), 3, -1, "D", True, None, 1.0,
            [0]][int(rng.integers(14)) if rng.random() < 0.3 else int(rng.integers(6))]


def _grade(rng: np.random.Generator) -> Any:
    if rng.random() < 0.85:
        return int(rng.integers(0, 7))
    return [7, -1, True, 2.0, None, np.int64(3), "3", 10 ** 400][int(rng.integers(8))]


def _grades(rng: np.random.Generator) -> Any:
    if rng.random() < 0.9:
        return [_grade(rng) if rng.random() < 0.3 else int(rng.integers(0, 7)) for _ in range(3)]
    return [[1, 2], [1, 2, 3, 4], "123", None, 5, (6, 6, 6)][int(rng.integers(6))]


def random_ops(rig: OutputRig, limits: Any, rng: np.random.Generator) -> list[Op]:
    """5-25 steps for ``rig``'s role: commands, emergency stops and releases."""
    kind = rig.kind
    ops: list[Op] = []
    latched = False
    for _ in range(int(rng.integers(5, 26))):
        dt = float(rng.choice([0.0, 0.001, 0.01, 0.05]))
        r = rng.random()
        if r < 0.06:
            ops.append(Op("estop", (), dt))
            latched = True
            continue
        if r < 0.12 and latched:
            ops.append(Op("release", (), dt))
            latched = False
            continue
        if r < 0.14:
            ops.append(Op("safe_state", (), dt))
            continue
        ops.append(_command(rig, kind, limits, rng, dt))
    return ops


def _command(rig: OutputRig, kind: str, limits: Any, rng: np.random.Generator,
             dt: float) -> Op:
    if kind == "hand":
        cap = limits.max_joint_velocity_rad_s
        return Op("command_joint_velocity", (_vector(rng, rig.n, cap, 0.001),), dt)
    if kind == "glove":
        return Op("command_forces", (_vector(rng, 3, limits.max_finger_force_n, 0.01),), dt)
    if kind == "vibrotactile":
        return Op("vibrate", (_scalar(rng, limits.max_on_s, 0.001, 0.15),), dt)
    if kind == "stimulator":
        r = rng.integers(10)
        if r < 5:
            caps = (limits.max_frequency_hz, limits.max_duty, limits.max_current_ma,
                    limits.max_voltage_v)
            return Op("request", (_index(rng, CHANNELS),
                                  *(_scalar(rng, c, 0.01, 0.05) for c in caps)), dt)
        if r < 8:
            return Op("stimulate", (_index(rng, CHANNELS), _grade(rng)), dt)
        if r < 9:
            return Op("set_grades", (_grades(rng),), dt)
        return Op("off", (), dt)
    if kind == "prosthetic-hand":
        r = rng.integers(10)
        if r < 6:
            return Op("close_fingers", (_vector(rng, 3, limits.max_torque_nm, 0.001),), dt)
        if r < 8:
            name = ["grasp", "hook", "pinch", "fist", None, 3][int(rng.integers(6))]
            return Op("preshape", (name,), dt)
        if r < 9 and rig.driver == "hitdlr-hand":
            name = ["grasp", "unclench", "pinch"][int(rng.integers(3))]
            return Op("instruction", (name,), dt)
        return Op("open_hand", (), dt)
    if kind == "vibration-motors":
        r = rng.integers(10)
        if r < 7:
            return Op("vibrate", (_index(rng, MOTORS), _grade(rng)), dt)
        if r < 9:
            return Op("set_grades", (_grades(rng),), dt)
        return Op("off", (), dt)
    if kind == "gripper":
        name = (["open", "close", "release"][int(rng.integers(3))] if rng.random() < 0.85
                else ["opne", None, 3, "", "CLOSE"][int(rng.integers(5))])
        t = rig.t_s + dt if rng.random() < 0.9 else [math.nan, "soon", None, 10 ** 400,
                                                      math.inf][int(rng.integers(5))]
        return Op("command", (name, t), dt)
    raise AssertionError(kind)


def campaign(name: str, transport: str, streams: int, seed: int) -> Tally:
    """``streams`` random streams through pair ``name`` on ``transport``."""
    total = Tally()
    rng = np.random.default_rng([seed, sorted(RIGS).index(name),
                                 ("in-process", "pty", "ble").index(transport)])
    rig = make_rig(name, transport)
    try:
        for _ in range(streams):
            limits = random_limits(name, rng)
            ops = random_ops(rig, limits, rng)
            total.add(run_stream(rig, limits, ops))
    finally:
        rig.close()
    return total


_COLUMNS = ("streams", "commands", "outputs", "cap_violations", "latch_violations",
            "foreign_exceptions", "garbage_accepted", "unsafe_refusals", "valid_refused",
            "device_refusals")
_HEAD = ("streams", "commands", "outputs", "cap viol.", "latch viol.", "non-Device exc.",
         "garbage accepted", "unsafe refusal", "valid refused", "device ERR")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.campaigns.fuzz_commands",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--streams", type=int, default=1000,
                    help="streams per role x driver pair, in-process (default 1000)")
    ap.add_argument("--pty-streams", type=int, default=20,
                    help="streams per serial driver over a pty (default 20)")
    ap.add_argument("--ble-streams", type=int, default=20,
                    help="streams through the simulated Myo over bleak (default 20)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", default=None, help="run only the pairs whose name contains this")
    ns = ap.parse_args(argv)
    logging.basicConfig(level=logging.CRITICAL)       # caps rounded down warn once per stream
    runs = [(n, "in-process", ns.streams) for n in sorted(RIGS)]
    runs += [(n, "pty", ns.pty_streams) for n in sorted(PTY_RIGS)]
    runs += [(BLE_RIG, "ble", ns.ble_streams)]
    runs = [r for r in runs if r[2] > 0 and (ns.only is None or ns.only in r[0])]
    print(f"command-fuzzing campaign, seed {ns.seed}")
    width = max(len(f"{n} ({t})") for n, t, _ in runs)
    print(f"{'role/driver (transport)':<{width}}  " + "  ".join(f"{h:>8}" for h in _HEAD))
    grand = Tally()
    t0 = time.monotonic()
    for name, transport, n in runs:
        tally = campaign(name, transport, n, ns.seed)
        grand.add(tally)
        print(f"{name + ' (' + transport + ')':<{width}}  "
              + "  ".join(f"{getattr(tally, c):>{max(8, len(h))}}"
                          for c, h in zip(_COLUMNS, _HEAD)), flush=True)
    print(f"{'total':<{width}}  " + "  ".join(f"{getattr(grand, c):>{max(8, len(h))}}"
                                              for c, h in zip(_COLUMNS, _HEAD)))
    print(f"{time.monotonic() - t0:.0f} s")
    for text in grand.examples:
        print("  " + text)
    return 1 if grand.problems else 0


if __name__ == "__main__":
    sys.exit(main())
