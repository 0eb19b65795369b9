"""Safety caps hold to the last bit, at the wire, for every output role and driver.

The values are read back from what each device received (the lines an emulator parsed, the
Myo payload bytes, what reached the simulated world; see ``tests/campaigns/wire.py``), never
from what the driver meant to send: never above a cap or below a floor, nothing but rest
outputs while the emergency-stop latch is set, and a command that cannot be interpreted is a
``DeviceError`` raised after the output was made safe. The long version of these properties
is the campaign ``python -m tests.campaigns.fuzz_commands``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from decimal import Decimal
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handlab.devices.base import (ElectrotactileStimulator, GloveActuator, GripperOutput,
                                  HandActuator, ProstheticHand, VibrationMotorArray,
                                  VibrotactileActuator)
from handlab.devices.errors import DeviceTypeError, DeviceValueError
from handlab.devices.myo import MAX_VIBRATION_MS, vibration_command
from handlab.devices.myo_ble import MyoVibration
from handlab.devices.safety import (GloveLimits, GripperLimits, HandLimits, StimulationLimits,
                                    VibrationLimits, VibrationMotorLimits, float32_toward_zero,
                                    quantise, quantise_steps)
from handlab.devices.serial import (SerialHand, SerialProstheticHand, SerialSoftGlove,
                                    SerialStimulator, SerialVibrationMotor)
from handlab.devices.sim import drivers as sim
from handlab.devices.sim.smart_glove import SimGripper
from tests.campaigns.wire import (BLE_RIG, CHANNELS, FIRMWARE_CAPS, LIMITS, MOTORS, PTY_RIGS,
                                  RIGS, Op, interpretable, make_rig, run_stream)


@pytest.fixture(autouse=True)
def _rounded_caps_quietly() -> Any:
    """Random caps are mostly finer than the wire: their warnings would flood the log (the
    tests that check the warning listen with ``caplog.at_level``)."""
    logger = logging.getLogger("handlab.devices.base")
    level = logger.level
    logger.setLevel(logging.ERROR)
    yield
    logger.setLevel(level)


# -- rounding toward the safe side ---------------------------------------------------------------


@pytest.mark.parametrize("value, step, high, low, expected", [
    (6.1, "0.01", 6.098, 0, "6.09"),        # the cap, rounded down: never 6.1 for 6.098
    (6.09, "0.01", 6.09, 0, "6.09"),        # a cap on the grid is kept (not 6.08 for 6.0899...)
    (2.3479, "0.01", 10, 0, "2.34"),        # toward zero, not to the nearest step
    (-2.0004, "0.001", 3.0, -3.0, "-2.000"),
    (-5.0, "0.001", 2.9995, -2.9995, "-2.999"),    # a floor is rounded up
    (0.00049, "0.001", 1.0, 0, "0.000"),    # below one step: nothing
    (0.0001, "0.001", 0.0001, 0, "0.000"),  # a cap below one step: nothing, ever
    (Fraction(1, 3), "0.01", 1, 0, "0.33"),
    (7, "5", 100, 0, "5"),
    (5e-324, "0.0001", 1.0, 0, "0.0000"),
])
def test_quantise_rounds_toward_the_safe_side(value: object, step: str, high: float, low: float,
                                              expected: str) -> None:
    q = quantise(value, step, high=high, low=low)
    assert format(q, "f") == expected


@pytest.mark.parametrize("value, high, message", [
    (math.nan, 1.0, "expected a finite real number; got nan"),
    (True, 1.0, "expected a finite real number; got True"),
    ("1", 1.0, "expected a finite real number; got '1'"),
    (1.0, True, "a bound must be a finite real number; got True"),
    (1.0, [1.0], r"a bound must be a finite real number; got \[1\.0\]"),
    (1.0, -1.0, "no multiple of the wire step 0.01 lies between the floor 0 and the cap -1.0"),
])
def test_quantise_refuses_what_is_not_a_finite_number(value: object, high: object,
                                                      message: str) -> None:
    with pytest.raises(DeviceValueError, match=message):
        quantise(value, "0.01", high=high)


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12),
       st.floats(min_value=1e-9, max_value=1e6), st.integers(-2, 6), st.booleans())
def test_quantised_values_never_pass_a_bound(value: float, cap: float, decimals: int,
                                             symmetric: bool) -> None:
    step = Decimal(1).scaleb(-decimals)
    low = -cap if symmetric else 0.0
    if step > Decimal(repr(cap)):
        return                          # no multiple of the step in [0, cap] but 0: below
    q = quantise(value, step, high=cap, low=low)
    exact = Fraction(q)
    assert exact <= Fraction(repr(cap)) and float(q) <= cap        # the cap, both ways
    assert exact >= Fraction(repr(low)) and float(q) >= low
    assert exact % Fraction(step) == 0                                # on the grid
    clipped = Fraction(repr(min(max(value, low), cap)))
    assert abs(exact) <= abs(clipped) and abs(clipped - exact) < Fraction(step)   # toward 0
    assert quantise_steps(value, step, high=cap, low=low) * step == q


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e30, max_value=1e30),
       st.floats(min_value=1e-30, max_value=1e30))
def test_float32_toward_zero_never_passes_the_cap(value: float, cap: float) -> None:
    f = float32_toward_zero(value, high=cap, low=-cap)
    assert float(np.float32(f)) == f                     # a float32
    assert -cap <= f <= cap
    clipped = min(max(value, -cap), cap)
    assert abs(f) <= abs(clipped)
    assert float(np.nextafter(np.float32(abs(f)), np.float32(np.inf))) >= abs(clipped)


def test_a_plain_float32_cast_lands_above_the_cap() -> None:
    assert float(np.float32(2.9)) > 2.9                  # what float32_toward_zero avoids
    assert float32_toward_zero(2.9, high=2.9) == float(np.nextafter(np.float32(2.9),
                                                                    np.float32(0)))


# -- limits refuse what is not a number -----------------------------------------------------------

_FIELDS = [(cls, f.name) for cls in LIMITS.values() for f in dataclasses.fields(cls)]


@pytest.mark.parametrize("cls, name", _FIELDS, ids=[f"{c.__name__}.{n}" for c, n in _FIELDS])
@pytest.mark.parametrize("bad, shown", [("5", "'5'"), (True, "True"), (None, "None"),
                                        (math.nan, "nan"), (math.inf, "inf"),
                                        (10 ** 400, "an integer of 1329 bits"),
                                        (1 + 2j, r"\(1\+2j\)")])
def test_every_limit_field_refuses_strings_booleans_and_non_finite_values(
        cls: type, name: str, bad: object, shown: str) -> None:
    expected = ("an integer from 1 to 256" if name in ("n_channels", "n_motors")
                else "a positive number" if name.startswith("max_") else "a number")
    with pytest.raises(DeviceValueError, match=rf"^{name} must be {expected}.*; got {shown}$"):
        cls(**{name: bad})


@pytest.mark.parametrize("cls", list(LIMITS.values()))
def test_limit_fields_are_stored_as_plain_numbers(cls: type) -> None:
    values = {f.name: (np.int64(2) if f.name in ("n_channels", "n_motors")
                       else Fraction(1, 10) if f.name.startswith("max_") else np.float32(0.25))
              for f in dataclasses.fields(cls)}
    if cls is StimulationLimits:
        values["n_channels"] = np.int64(3)
    limits = cls(**values)
    for f in dataclasses.fields(cls):
        kind = int if f.name in ("n_channels", "n_motors") else float
        assert type(getattr(limits, f.name)) is kind, f.name


def test_a_protocol_period_must_be_a_number() -> None:
    assert VibrationLimits(max_on_s=1.0).with_period(0.25).max_on_s == 0.25
    with pytest.raises(DeviceValueError, match=r"period_s must be a positive number; got '0\.5'"):
        VibrationLimits().with_period("0.5")


def test_limits_of_the_wrong_class_are_refused() -> None:
    glove = make_rig("glove/simulated")
    glove.start(GloveLimits())
    with pytest.raises(DeviceTypeError, match=r"glove: the limits must be a GloveLimits; got "
                                              r"HandLimits\("):
        glove.device.limits = HandLimits()


# -- a cap finer than the wire: rounded down, and said ------------------------------------------

def test_a_cap_finer_than_the_wire_is_rounded_down_and_logged(
        caplog: pytest.LogCaptureFixture) -> None:
    rig = make_rig("glove/soft-glove")
    with caplog.at_level(logging.WARNING, logger="handlab.devices.base"):
        rig.start(GloveLimits(max_finger_force_n=6.098))
    assert ("glove: max_finger_force_n = 6.098 N is finer than the soft-glove wire format's "
            "step of 0.01 N: the device is sent at most 6.09 N. Write a multiple of 0.01 N in "
            "the session script's limits to state the cap the device keeps.") in caplog.messages
    assert rig.device.wire_caps == {"max_finger_force_n": 6.09}
    assert rig.device.info()["wire_caps"] == {"max_finger_force_n": 6.09}
    assert rig.device.command_forces([6.1, 6.0999, 3.456]) == [6.09, 6.09, 3.45]
    assert rig.outputs()[-1].text.split()[2:] == ["6.09", "6.09", "3.45"]


def test_a_cap_on_the_grid_is_kept_without_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    rig = make_rig("glove/soft-glove")
    with caplog.at_level(logging.WARNING, logger="handlab.devices.base"):
        rig.start(GloveLimits(max_finger_force_n=6.09))
    assert caplog.messages == [] and rig.device.wire_caps == {"max_finger_force_n": 6.09}
    rig.device.command_forces([7.0, 6.09, 6.0899999])
    assert rig.outputs()[-1].text.split()[2:] == ["6.09", "6.09", "6.08"]


def test_a_cap_below_one_step_never_drives_the_output(caplog: pytest.LogCaptureFixture) -> None:
    rig = make_rig(BLE_RIG)
    with caplog.at_level(logging.WARNING, logger="handlab.devices.base"):
        rig.start(VibrationLimits(max_on_s=0.0001))
    assert any("max_on_s = 0.0001 s is finer than the myo-ble wire format's step of 0.001 s: "
               "the device is sent at most 0.0 s; the output is never driven" in m
               for m in caplog.messages)
    assert rig.device.vibrate(1.0) == 0.0                  # not 1 ms: nothing at all
    assert [o.text for o in rig.outputs()] == ["03 01 00"]


@pytest.mark.parametrize("ms, steps", [(0, None), (1, [1]), (65535, [65535]),
                                       (65536, [65535, 1]), (MAX_VIBRATION_MS, [65535] * 6)])
def test_myo_vibration_payload_carries_exactly_the_milliseconds(ms: int, steps: Any) -> None:
    payload = vibration_command(ms, 200)
    if steps is None:
        assert payload == bytes.fromhex("030100")
        return
    assert payload[:2] == bytes.fromhex("0712") and len(payload) == 20
    got = [int.from_bytes(payload[2 + 3 * k:4 + 3 * k], "little") for k in range(6)
           if payload[4 + 3 * k]]
    assert got == steps and all(payload[4 + 3 * k] == 200 for k in range(len(steps)))


def test_myo_on_time_beyond_one_payload_is_cut_to_what_it_carries() -> None:
    rig = make_rig(BLE_RIG)
    rig.start(VibrationLimits(max_on_s=1000.0))
    assert rig.device.vibrate(999.9999) == MAX_VIBRATION_MS / 1000
    assert rig.outputs()[-1].values[0][1] == Fraction(MAX_VIBRATION_MS, 1000)


# -- the stop latch is the base class's, for every output role -------------------------------------

_DRIVERS = [
    (sim.SimHand, HandActuator), (SerialHand, HandActuator),
    (sim.SimGlove, GloveActuator), (SerialSoftGlove, GloveActuator),
    (sim.SimVibration, VibrotactileActuator), (SerialVibrationMotor, VibrotactileActuator),
    (MyoVibration, VibrotactileActuator),
    (sim.SimStimulator, ElectrotactileStimulator), (SerialStimulator, ElectrotactileStimulator),
    (sim.SimProstheticHand, ProstheticHand), (SerialProstheticHand, ProstheticHand),
    (sim.SimVibrationMotors, VibrationMotorArray), (SimGripper, GripperOutput),
]
_PUBLIC = {HandActuator: ["command_joint_velocity"], GloveActuator: ["command_forces"],
           VibrotactileActuator: ["vibrate"], GripperOutput: ["command"],
           ElectrotactileStimulator: ["request", "stimulate", "set_grades"],
           ProstheticHand: ["close_fingers", "preshape"],
           VibrationMotorArray: ["vibrate", "set_grades"]}


@pytest.mark.parametrize("driver, role", _DRIVERS, ids=[d.__name__ for d, _ in _DRIVERS])
def test_no_driver_replaces_a_command_method_of_its_role(driver: type, role: type) -> None:
    for name in _PUBLIC[role]:        # the latch, limits and wire rounding live there
        assert getattr(driver, name) is getattr(role, name), name


@pytest.mark.parametrize("name", ["vibration-motors/simulated", "stimulator/stimulator",
                                  "vibrotactile/vibro-motor", "prosthetic-hand/hitdlr-hand"])
def test_a_latched_device_receives_only_rest_outputs(name: str) -> None:
    rig = make_rig(name)
    kind = name.split("/")[0]
    rig.start(LIMITS[kind](**({"n_motors": 3} if kind == "vibration-motors" else {})))
    commands = {"vibration-motors": [Op("vibrate", ("index", 6)), Op("set_grades", ([3, 3, 3],))],
                "stimulator": [Op("stimulate", ("B", 6)), Op("request", (0, 50, 0.1, 4, 10))],
                "vibrotactile": [Op("vibrate", (0.5,))],
                "prosthetic-hand": [Op("close_fingers", ([1.0, 1.0, 1.0],)),
                                    Op("preshape", ("pinch",)), Op("instruction", ("grasp",))]}
    ops = [*commands[kind], Op("estop"), *commands[kind], Op("release"), *commands[kind]]
    tally = run_stream(rig, rig.device.limits, ops)
    assert tally.problems == 0, tally.examples
    assert rig.device.blocked_commands >= len(commands[kind])
    assert not all(o.at_rest for o in rig.outputs())      # released: it drives again


# -- the property: every role x driver, arbitrary commands and limits --------------------------

_GARBAGE = st.one_of(
    st.none(), st.booleans(), st.just(np.bool_(True)), st.text(max_size=3),
    st.complex_numbers(allow_nan=False, max_magnitude=10), st.just(Decimal("1.5")),
    st.integers(min_value=2 ** 1030, max_value=2 ** 1100).map(lambda i: i * (1 if i % 2 else -1)),
    st.lists(st.floats(), max_size=2), st.just({}), st.just(b"1"), st.just(np.array(1.0)),
)


def _near(cap: float, step: float) -> st.SearchStrategy:
    return st.sampled_from([cap, math.nextafter(cap, math.inf), cap + step / 2, -cap, 0.0, -0.0,
                            cap * (1 + 1e-12), math.nan, math.inf, -math.inf, 1e308, 5e-324])


def _number(cap: float, step: float, p_bad: bool = False) -> st.SearchStrategy:
    ok = st.one_of(st.floats(-2 * cap, 2 * cap), _near(cap, step),
                   st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                   st.fractions(max_denominator=9).filter(lambda f: abs(f) < 10 * cap + 10),
                   st.floats(0, 2, width=32).map(lambda x: np.float32(x * cap)))
    return st.one_of(ok, _GARBAGE) if p_bad else ok


def _vector(n: int, cap: float, step: float) -> st.SearchStrategy:
    good = st.lists(_number(cap, step), min_size=n, max_size=n)
    bad = st.one_of(st.lists(_number(cap, step, True), min_size=n, max_size=n),
                    st.lists(_number(cap, step), max_size=n + 2).filter(lambda v: len(v) != n),
                    st.just(np.zeros((2, n))), st.just("abc"), st.none(), st.floats())
    return st.one_of(good, good.map(tuple), good.map(lambda v: np.array(v, dtype=float)), bad)


def _cap(hi: float) -> st.SearchStrategy:
    """Caps a session script may hold: any float, a few decimals, finer than the wire, below
    one step, the firmware's own."""
    def with_decimals(k: int) -> st.SearchStrategy:
        top = math.floor(hi * 10 ** k)
        return st.integers(1, top).map(lambda m: m / 10 ** k) if top >= 1 else st.just(hi)

    return st.one_of(st.floats(min_value=1e-7, max_value=hi),
                     st.integers(0, 6).flatmap(with_decimals), st.floats(1e-6, 0.01),
                     st.just(hi))


_SIM_HI = {"max_finger_force_n": 100.0, "max_on_s": 10.0, "max_joint_velocity_rad_s": 20.0,
           "max_torque_nm": 5.0, "max_frequency_hz": 500.0}
_FIELD = {"hand": "max_joint_velocity_rad_s", "glove": "max_finger_force_n",
          "vibrotactile": "max_on_s", "prosthetic-hand": "max_torque_nm",
          "vibration-motors": "max_frequency_hz"}


@st.composite
def _limits(draw: Any, name: str) -> Any:
    kind, driver = name.split("/")
    firmware = FIRMWARE_CAPS.get(driver, {})
    interval = draw(st.one_of(st.just(0.0), st.floats(0.0, 0.05)))
    if kind == "gripper":
        return GripperLimits(min_interval_s=interval)
    if kind == "stimulator":
        hw = {"max_current_ma": 8.0, "max_voltage_v": 20.0, "max_frequency_hz": 120.0,
              "max_duty": 1.0}
        return StimulationLimits(min_command_interval_s=interval,
                                 **{k: draw(_cap(firmware.get(k, v))) for k, v in hw.items()})
    field = _FIELD[kind]
    hi = firmware.get(field, 1000.0 if driver == "myo" else _SIM_HI[field])
    extra = {"n_motors": 3} if kind == "vibration-motors" else {}
    return LIMITS[kind](**{field: draw(_cap(hi))}, min_command_interval_s=interval, **extra)


def _index(labels: list[str]) -> st.SearchStrategy:
    return st.one_of(st.sampled_from([0, 1, 2, *labels]),
                     st.sampled_from([3, -1, "D", True, None, 1.0, np.int64(1), [0]]))


_GRADE = st.one_of(st.integers(0, 6), st.sampled_from([7, -1, True, 2.0, None, "3"]))


@st.composite
def _op(draw: Any, name: str, limits: Any, n: int) -> Op:
    kind, driver = name.split("/")
    dt = draw(st.sampled_from([0.0, 0.001, 0.01, 0.05]))
    control = draw(st.sampled_from(["estop", "release", "safe_state"] + ["command"] * 9))
    if control != "command":
        return Op(control, (), dt)
    if kind == "hand":
        return Op("command_joint_velocity",
                  (draw(_vector(n, limits.max_joint_velocity_rad_s, 0.001)),), dt)
    if kind == "glove":
        return Op("command_forces", (draw(_vector(3, limits.max_finger_force_n, 0.01)),), dt)
    if kind == "vibrotactile":
        return Op("vibrate", (draw(_number(limits.max_on_s, 0.001, True)),), dt)
    if kind == "stimulator":
        caps = (limits.max_frequency_hz, limits.max_duty, limits.max_current_ma,
                limits.max_voltage_v)
        return draw(st.one_of(
            st.tuples(_index(CHANNELS), *(_number(c, 0.01, True) for c in caps)).map(
                lambda a: Op("request", a, dt)),
            st.tuples(_index(CHANNELS), _GRADE).map(lambda a: Op("stimulate", a, dt)),
            st.lists(_GRADE, min_size=2, max_size=4).map(lambda g: Op("set_grades", (g,), dt)),
            st.just(Op("off", (), dt))))
    if kind == "prosthetic-hand":
        names = ["grasp", "unclench", "pinch"] if driver == "hitdlr-hand" else []
        return draw(st.one_of(
            _vector(3, limits.max_torque_nm, 0.001).map(lambda v: Op("close_fingers", (v,), dt)),
            st.sampled_from(["grasp", "hook", "pinch", "fist", None]).map(
                lambda g: Op("preshape", (g,), dt)),
            st.sampled_from(names or ["-"]).map(
                lambda i: Op("instruction", (i,), dt) if names else Op("open_hand", (), dt)),
            st.just(Op("open_hand", (), dt))))
    if kind == "vibration-motors":
        return draw(st.one_of(
            st.tuples(_index(MOTORS), _GRADE).map(lambda a: Op("vibrate", a, dt)),
            st.lists(_GRADE, min_size=2, max_size=4).map(lambda g: Op("set_grades", (g,), dt)),
            st.just(Op("off", (), dt))))
    name_ = draw(st.sampled_from(["open", "close", "release", "opne", None, 3]))
    t = draw(st.one_of(st.floats(0, 100), st.sampled_from([math.nan, "soon", None, 10 ** 400])))
    return Op("command", (name_, t), dt)


@st.composite
def _stream(draw: Any, name: str, n: int) -> tuple[Any, list[Op]]:
    limits = draw(_limits(name))
    return limits, draw(st.lists(_op(name, limits, n), min_size=1, max_size=12))


def _check(rig: Any, stream: tuple[Any, list[Op]]) -> None:
    limits, ops = stream
    tally = run_stream(rig, limits, ops)
    assert tally.problems == 0, "\n".join(tally.examples)


def _property(name: str, transport: str, examples: int) -> Any:
    rig = make_rig(name, transport)

    @settings(max_examples=examples, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(stream=_stream(name, rig.n))
    def prop(stream: tuple[Any, list[Op]]) -> None:
        _check(rig, stream)

    return rig, prop


@pytest.mark.parametrize("name", sorted(RIGS))
def test_no_command_passes_a_cap_or_the_latch_on_the_wire(name: str) -> None:
    """In-process: serial drivers on their emulators through the host transport, the Myo's
    payload bytes, simulated drivers on a recording world."""
    rig, prop = _property(name, "in-process", 40)
    prop()


@pytest.mark.parametrize("name", sorted(PTY_RIGS))
def test_no_command_passes_a_cap_or_the_latch_over_a_pty(name: str) -> None:
    """The whole serial path: the driver's I/O thread, a pty, the emulator's own thread."""
    rig, prop = _property(name, "pty", 10)
    try:
        prop()
    finally:
        rig.close()


def test_no_vibration_passes_its_cap_or_the_latch_through_bleak() -> None:
    """The Myo role through bleak's front end to the simulated armband."""
    rig, prop = _property(BLE_RIG, "ble", 10)
    try:
        prop()
    finally:
        rig.close()


# -- the checks can fail -----------------------------------------------------------------------

class _RoundsToNearest(SerialSoftGlove):
    """A glove driver that rounds to the nearest step after clipping."""

    wire_steps: dict = {}

    def _write_forces(self, forces_n: list[float]) -> None:
        self._send("F", *(round(f, 2) for f in forces_n))


class _ForgetsTheLatch(sim.SimVibrationMotors):
    """A vibration-motor array that sends whatever it is asked, latch or not."""

    def vibrate(self, motor: Any, grade: int) -> float:      # (what no driver may do)
        f = self.grades[grade - 1].frequency_hz if grade else 0.0
        self._write_frequency(MOTORS.index(motor) if isinstance(motor, str) else motor, f)
        return f


def test_the_wire_checks_catch_a_half_step_above_the_cap() -> None:
    rig = make_rig("glove/soft-glove")
    rig.cls = _RoundsToNearest
    tally = run_stream(rig, GloveLimits(max_finger_force_n=6.098),
                       [Op("command_forces", ([6.1, 0.0, 0.0],))])
    assert tally.cap_violations == 1 and "'F 2 6.1 0 0'" in tally.examples[0]


def test_the_wire_checks_catch_a_motor_driven_through_the_latch() -> None:
    rig = make_rig("vibration-motors/simulated")
    rig.build = lambda holder, limits: _ForgetsTheLatch("vibration", holder, MOTORS, limits)
    tally = run_stream(rig, VibrationMotorLimits(), [Op("estop"), Op("vibrate", ("index", 4))])
    assert tally.latch_violations == 1 and "motor 1 40.0" in tally.examples[0]


def test_the_checks_know_what_cannot_be_interpreted() -> None:
    assert interpretable("glove", 3, Op("command_forces", ([1, 2.5, np.float32(1)],)))
    assert interpretable("glove", 3, Op("command_forces", ([math.nan, math.inf, 0],)))
    for bad in ([1, 2], [True, 1, 1], "abc", None, [[1], 2, 3], np.zeros((1, 3)),
                [10 ** 400, 0, 0], [Decimal(1), 0, 0]):
        assert not interpretable("glove", 3, Op("command_forces", (bad,))), bad
    assert not interpretable("vibration-motors", 3, Op("vibrate", ("A", 1)))   # not a motor
    assert interpretable("vibration-motors", 3, Op("vibrate", ("index", 1)))


@pytest.mark.parametrize("bad, error, message", [
    ([True, 0.0, 0.0], DeviceTypeError, r"entry 0 is True, not a number"),
    ([None, 0.0, 0.0], DeviceTypeError, r"entry 0 is None, not a number"),
    ("1.0", DeviceTypeError, r"a str is not a sequence of 3 numbers"),
    ([[1.0], 0.0, 0.0], DeviceTypeError, r"entry 0 is \[1\.0\], not a number"),
    ([10 ** 400, 0.0, 0.0], DeviceValueError, r"entry 0 is an integer of 1329 bits, beyond the "
                                              r"range of a float"),
    (np.zeros((1, 3)), DeviceValueError, r"an array of shape \(1, 3\) is not a flat sequence"),
    ([1.0, 2.0], DeviceValueError, r"2 finger forces for fingers \['thumb', 'index', 'middle'\]"),
])
def test_a_command_that_cannot_be_interpreted_zeroes_the_glove_then_says_why(
        bad: object, error: type, message: str) -> None:
    rig = make_rig("glove/soft-glove")
    rig.start(GloveLimits())
    rig.device.command_forces([2.0, 2.0, 2.0])
    with pytest.raises(error, match=message):
        rig.device.command_forces(bad)
    assert rig.outputs()[-1].text.split()[2:] == ["0", "0", "0"]


def test_a_refusal_is_raised_even_when_the_safe_output_cannot_be_sent(
        caplog: pytest.LogCaptureFixture) -> None:
    rig = make_rig("stimulator/stimulator")
    rig.start(StimulationLimits())
    rig.device._link._connected = False               # the link is down
    with caplog.at_level(logging.WARNING, logger="handlab.devices.base"):
        with pytest.raises(DeviceValueError, match=r"stimulator: unknown channel 'D'"):
            rig.device.request("D", 10.0, 0.1, 1.0, 1.0)
    assert any("the safe output before refusing a command was not sent: stimulator: the "
               "safe-state command OFF could not be sent" in m for m in caplog.messages)
