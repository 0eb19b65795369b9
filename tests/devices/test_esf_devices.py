"""Devices of the ESF study (paper 001): the electrotactile stimulator, the prosthetic hand and
the vibration motors apply their caps at the device boundary; the pinch split of eq. 8; the
HIT/DLR instruction frames of Table 5."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handlab.devices.base import DeviceError, ElectrotactileStimulator, ProstheticHand, VibrationMotorArray
from handlab.devices.hitdlr import INSTRUCTION_FRAMES, frame_bytes
from handlab.devices.safety import (ProstheticHandLimits, StimulationCommand, StimulationLimits,
                            VibrationMotorLimits)
from handlab.models.errors import ModelError
from handlab.models.esf import GRADES, split_force

anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                     st.none(), st.text(max_size=3), st.booleans())


class _Stim(ElectrotactileStimulator):
    def __init__(self, **kw) -> None:
        super().__init__("stimulator", ["A", "B", "C"], StimulationLimits(), **kw)
        self.wire: list[StimulationCommand] = []

    def _write_channel(self, command: StimulationCommand) -> None:
        self.wire.append(command)


class _Hand(ProstheticHand):
    def __init__(self, limits: ProstheticHandLimits | None = None) -> None:
        super().__init__("hand", ["thumb", "index", "others"], limits or ProstheticHandLimits())
        self.wire: list[tuple[str, object]] = []

    def _write_preshape(self, grasp_type: str) -> None:
        self.wire.append(("preshape", grasp_type))

    def _write_close(self, torques_nm: list[float]) -> None:
        self.wire.append(("close", torques_nm))

    def _write_open_hand(self) -> None:
        self.wire.append(("open", None))

    def positions(self):  # pragma: no cover - not used here
        return [0.0, 0.0, 0.0]

    def torques(self):  # pragma: no cover - not used here
        return [0.0, 0.0, 0.0]


class _Vib(VibrationMotorArray):
    def __init__(self) -> None:
        super().__init__("vibration", ["A", "B", "C"], VibrationMotorLimits())
        self.wire: list[tuple[int, float]] = []

    def _write_frequency(self, motor: int, frequency_hz: float) -> None:
        self.wire.append((motor, frequency_hz))


def _within_caps(cmd: StimulationCommand) -> None:
    for v in (cmd.frequency_hz, cmd.duty, cmd.current_ma, cmd.voltage_v):
        assert math.isfinite(v) and v >= 0.0
    assert cmd.frequency_hz <= 120.0 and cmd.current_ma <= 8.0 and cmd.voltage_v <= 20.0
    assert cmd.duty <= 0.3


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0, 1, 2, "A", "B", "C"]), anything, anything,
                          anything, anything), max_size=6),
       st.lists(anything, min_size=3, max_size=3),
       st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True,
                                                                  allow_infinity=True))
def test_no_request_reaches_the_wire_above_the_caps(raw, grades, current, voltage) -> None:
    stim = _Stim(current_ma=current, voltage_v=voltage)
    for ch, f, d, i, v in raw:
        index = ch if isinstance(ch, int) else "ABC".index(ch)
        try:
            stim.request(ch, f, d, i, v)
        except DeviceError:      # a value that is not a number: the channel went off first
            assert stim.wire[-1] == StimulationCommand(index, 0.0, 0.0, 0.0, 0.0)
            assert any(not isinstance(x, (int, float)) or isinstance(x, bool)
                       for x in (f, d, i, v))
    try:
        stim.set_grades(grades)
    except DeviceError:
        pass
    for ch in range(3):
        try:
            stim.stimulate(ch, grades[ch])
        except DeviceError:
            assert stim.state[ch].frequency_hz == 0.0   # a bad grade switches the channel off
    for cmd in stim.wire:
        _within_caps(cmd)


def test_grades_map_to_table_1_at_the_requested_amplitude() -> None:
    stim = _Stim(current_ma=6.0, voltage_v=15.0)
    for g in GRADES:
        cmd = stim.stimulate("B", g.number)
        assert (cmd.channel, cmd.frequency_hz, cmd.duty, cmd.current_ma, cmd.voltage_v) == (
            1, g.frequency_hz, g.duty, 6.0, 15.0)
    assert stim.stimulate("B", 0) == StimulationCommand(1, 0.0, 0.0, 0.0, 0.0)


def test_amplitude_above_the_caps_is_clipped_at_the_device() -> None:
    stim = _Stim(current_ma=50.0, voltage_v=-90.0)
    cmd = stim.stimulate(0, 6)
    assert (cmd.frequency_hz, cmd.current_ma, cmd.voltage_v) == (120.0, 8.0, 20.0)


@pytest.mark.parametrize("bad", [7, -1, 2.5, True, "3", None])
def test_a_bad_grade_switches_the_channel_off_and_says_so(bad: object) -> None:
    stim = _Stim()
    stim.stimulate("C", 5)
    with pytest.raises(DeviceError, match=rf"stimulator: grade {bad!r} is not an integer from "
                                          r"0 \(off\) to 6"):
        stim.stimulate("C", bad)  # type: ignore[arg-type]
    assert stim.wire[-1] == StimulationCommand(2, 0.0, 0.0, 0.0, 0.0)


def test_unknown_channel_is_an_error() -> None:
    with pytest.raises(DeviceError, match=r"stimulator: unknown channel 'D'; expected one of "
                                          r"\['A', 'B', 'C'\]"):
        _Stim().stimulate("D", 2)
    with pytest.raises(DeviceError, match=r"stimulator: channel 3 does not exist"):
        _Stim().request(3, 10, 0.1, 1, 1)


def test_safe_state_switches_every_channel_off() -> None:
    stim = _Stim()
    stim.set_grades([6, 4, 2])
    assert [c.frequency_hz for c in stim.state] == [120.0, 40.0, 10.0]
    stim.wire.clear()
    stim.safe_state()
    assert stim.wire == [StimulationCommand(i, 0.0, 0.0, 0.0, 0.0) for i in range(3)]
    assert all(c.frequency_hz == 0.0 and c.current_ma == 0.0 for c in stim.state)


def test_hand_close_is_capped_per_motor() -> None:
    hand = _Hand(ProstheticHandLimits(max_torque_nm=1.0))
    sent = hand.close_fingers([0.5, 3.0, float("nan")])
    assert sent == [0.5, 1.0, 0.0]
    assert hand.wire[-1] == ("close", [0.5, 1.0, 0.0])
    assert hand.close_fingers([-2.0, float("inf"), 0.2]) == [0.0, 0.0, 0.2]   # a fault: 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3))
def test_hand_commands_never_exceed_the_cap(forces) -> None:
    hand = _Hand()
    for v in hand.close_fingers(forces):
        assert 0.0 <= v <= 1.2


def test_hand_rejects_wrong_lengths_and_grasp_types() -> None:
    hand = _Hand()
    with pytest.raises(DeviceError, match=r"hand: 2 closing forces for motors \['thumb', "
                                          r"'index', 'others'\]; expected one each"):
        hand.close_fingers([0.1, 0.2])
    with pytest.raises(DeviceError, match=r"hand: unknown grasp type 'fist'; expected one of "
                                          r"grasp, hook, pinch"):
        hand.preshape("fist")
    # each refusal took the closing force off first, and nothing else reached the hand
    assert hand.wire == [("close", [0.0, 0.0, 0.0])] * 2


def test_hand_safe_state_stops_squeezing_without_opening() -> None:
    hand = _Hand()
    hand.close_fingers([0.9, 0.9, 0.9])
    hand.safe_state()
    assert hand.wire[-1] == ("close", [0.0, 0.0, 0.0])


def test_hand_limits_refuse_a_nonsense_cap() -> None:
    with pytest.raises(ValueError, match=r"max_torque_nm must be a positive number; got -1"):
        ProstheticHandLimits(max_torque_nm=-1)


@pytest.mark.parametrize("grasp, f_c, expected", [
    ("pinch", 0.4, (0.2, 0.2, 0.0)),        # eq. 8: F_C/2, F_C/2, 0
    ("grasp", 0.4, (0.4, 0.4, 0.4)),
    ("hook", 0.4, (0.0, 0.4, 0.4)),
])
def test_closure_split_by_grasp_type(grasp: str, f_c: float, expected: tuple) -> None:
    assert split_force(grasp, f_c) == pytest.approx(expected)


def test_split_rejects_bad_input() -> None:
    with pytest.raises(ModelError, match=r"grasp type must be one of grasp, hook, pinch; "
                                         r"got 'fist'"):
        split_force("fist", 1.0)
    with pytest.raises(ModelError, match=r"closure force must be a finite number >= 0; got -1"):
        split_force("pinch", -1)


def test_vibration_motors_code_grades_as_frequencies_within_caps() -> None:
    vib = _Vib()
    assert vib.set_grades([1, 3, 6]) == [2.0, 20.0, 120.0]
    with pytest.raises(DeviceError, match=r"vibration: grade 9 is not an integer"):
        vib.vibrate("A", 9)
    assert vib.frequencies_hz[0] == 0.0
    vib.safe_state()
    assert vib.frequencies_hz == [0.0, 0.0, 0.0] and vib.wire[-3:] == [(0, 0.0), (1, 0.0), (2, 0.0)]
    lim = VibrationMotorLimits(max_frequency_hz=100.0)
    assert [lim.clip(0, f) for f in (150.0, -3.0, float("nan"))] == [100.0, 0.0, 0.0]
    assert lim.clip(3, 50.0) == 0.0


def test_instruction_frames_of_table_5() -> None:
    assert INSTRUCTION_FRAMES == {"grasp": "F700AA11AA11", "unclench": "F700AD41AD41",
                                  "pinch": "F700AC31AC31"}
    assert frame_bytes("pinch") == bytes([0xF7, 0x00, 0xAC, 0x31, 0xAC, 0x31])
    with pytest.raises(ValueError, match=r"unknown instruction 'open'; expected one of grasp, "
                                         "unclench, pinch"):
        frame_bytes("open")


def test_the_protocol_grade_table_reaches_every_device_that_codes_grades(
        tmp_path, library_dir, examples_dir) -> None:
    """A protocol with other frequencies than Table 1: the simulated stimulator and vibration
    motors, a real serial stimulator and the simulated subject all use its table."""
    from handlab.devices.serial import SerialStimulator
    from handlab.sessions.rig import SessionRig
    from handlab.sessions.schema import SerialBinding, load_session

    proto = (library_dir / "esf-grasp-sets.toml").read_text()
    for old, new in (("frequency_hz = 80\n", "frequency_hz = 70\n"),
                     ("frequency_hz = 120\n", "frequency_hz = 100\n")):
        assert proto.count(old) == 1
        proto = proto.replace(old, new)
    (tmp_path / "esf.toml").write_text(proto)
    text = (examples_dir / "esf-grasp-dry-run.toml").read_text().replace(
        '"../../protocols/library/esf-grasp-sets.toml"', f'"{tmp_path / "esf.toml"}"')
    (tmp_path / "session.toml").write_text(text)
    loaded = load_session(tmp_path / "session.toml")
    rig = SessionRig(loaded.protocol.model, dict(loaded.model.devices), 1)
    freqs = [g.frequency_hz for g in rig.esf_grades]
    assert freqs == [2.0, 10.0, 20.0, 40.0, 70.0, 100.0]
    assert rig.devices["stimulator"].grades == rig.esf_grades
    assert rig.devices["vibration"].grades == rig.esf_grades
    assert rig.devices["vibration"].set_grades([5, 6, 0]) == [70.0, 100.0, 0.0]
    assert rig.devices["stimulator"].set_grades([0, 6, 5])[1].frequency_hz == 100.0
    rig.start_attempt(rig.cohort(["sim-01"], 1)[0], 0, 0, 0.0)
    assert rig.holder.world.grades == rig.esf_grades
    # a real stimulator on a serial port (built, not opened)
    binding = SerialBinding(driver="stimulator", port="loop://")
    stim = rig._factory.build("stimulator", loaded.protocol.model.roles["stimulator"], binding,
                              StimulationLimits())
    assert isinstance(stim, SerialStimulator) and stim.grades == rig.esf_grades
    assert SerialStimulator("loop://").grades == GRADES          # default: Table 1
