"""Each serial driver against its emulator on a pty: commands on the wire, safety limits at
the device boundary, safe states, streams, and ``check()``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pytest

from handlab.devices.base import DeviceError
from handlab.devices.hitdlr import INSTRUCTION_FRAMES
from handlab.devices.safety import (GloveLimits, HandLimits, ProstheticHandLimits, StimulationLimits,
                            VibrationLimits)
from handlab.devices.serial import (DRIVERS, SerialHand, SerialProstheticHand, SerialSmartGlove,
                            SerialSoftGlove, SerialStimulator, SerialVibrationMotor)
from handlab.devices.serial.emulators import (HandEmulator, LineDeviceEmulator, SmartGloveEmulator,
                                      SoftGloveEmulator, StimulatorEmulator, VibroMotorEmulator)

FAST = {"boot_timeout_s": 2.0, "reconnect_delay_s": 0.05}


def wait_for(cond: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def commands(emu: LineDeviceEmulator, tag: str) -> list[list[str]]:
    """Arguments of every ``tag`` command the emulator received (sequence numbers dropped)."""
    return [f[2:] for f in emu.received if f[0] == tag]


# -- soft glove ---------------------------------------------------------------------------

def test_glove_forces_are_capped_before_the_wire(start: Callable) -> None:
    emu = start(SoftGloveEmulator)
    with SerialSoftGlove(emu.port, limits=GloveLimits(max_finger_force_n=8.0), **FAST) as glove:
        assert glove.firmware_max_force_n == 30.0
        assert glove.command_forces([5.0, 50.0, -3.0]) == [5.0, 8.0, 0.0]
        assert wait_for(lambda: emu.forces == [5.0, 8.0, 0.0])
        # two decimals on the wire, rounded down: what is returned is what was sent
        assert glove.command_forces([math.nan, math.inf, 2.3479]) == [0.0, 0.0, 2.34]
        assert wait_for(lambda: emu.forces == [0.0, 0.0, 2.34])
        with pytest.raises(DeviceError, match=r"2 finger forces for fingers \['thumb', "
                                              r"'index', 'middle'\]; expected one each"):
            glove.command_forces([1.0, 2.0])
        with pytest.raises(DeviceError, match="are not numbers"):
            glove.command_forces(["a", 1.0, 2.0])
    assert commands(emu, "F")[-1] == ["0", "0", "0"]          # close() made it safe
    assert emu.forces == [0.0, 0.0, 0.0]


def test_glove_streams_fsr_at_2_hz_on_the_session_clock(start: Callable) -> None:
    emu = start(SoftGloveEmulator, fsr=lambda f, t: [1.25, 2.5, 20.0])
    t0 = time.monotonic()
    glove = SerialSoftGlove(emu.port, clock=lambda: time.monotonic() - t0 + 1000.0, **FAST)
    glove.open()
    try:
        time.sleep(1.6)
        block = glove.read_fsr()
        assert block.data.shape[1] == 3 and 3 <= len(block) <= 5
        np.testing.assert_allclose(block.data, [[1.25, 2.5, 20.0]] * len(block))
        assert np.all(block.t_s > 1000.0) and np.all(block.t_s < 1000.0 + 2.0)
        np.testing.assert_allclose(np.diff(block.t_s), 0.5, atol=0.15)   # 2 Hz, loaded host
        assert len(glove.read_fsr()) == 0                     # drained
        assert glove.stats()["gaps"] == 0
    finally:
        glove.close()


def test_glove_safe_state_overtakes_queued_commands(start: Callable) -> None:
    emu = start(SoftGloveEmulator)
    with SerialSoftGlove(emu.port, **FAST) as glove:
        emu.stall()                               # nothing is read: commands wait in the pty
        glove.command_forces([4.0, 4.0, 4.0])
        glove.safe_state()
        emu.resume()
        assert wait_for(lambda: len(commands(emu, "F")) >= 1)
        time.sleep(0.1)
        assert emu.forces == [0.0, 0.0, 0.0]


def test_driver_keeps_the_device_watchdog_fed_and_the_device_trips_without_it(
        start: Callable) -> None:
    emu = start(SoftGloveEmulator, watchdog_s=0.3)
    glove = SerialSoftGlove(emu.port, **FAST)
    glove.open()
    glove.command_forces([3.0, 3.0, 3.0])
    time.sleep(1.0)
    assert emu.watchdog_trips == 0 and emu.forces == [3.0, 3.0, 3.0]
    glove._link._stop.set()                      # the host dies without a word
    glove._link._thread.join(2.0)
    assert wait_for(lambda: emu.watchdog_trips == 1, 1.0)
    assert emu.forces == [0.0, 0.0, 0.0]
    glove._link._close_port()


def test_device_watchdog_trips_when_the_host_closes_the_port_without_a_word(
        start: Callable) -> None:
    emu = start(SoftGloveEmulator, watchdog_s=0.3)
    glove = SerialSoftGlove(emu.port, **FAST)
    glove.open()
    glove.command_forces([3.0, 3.0, 3.0])
    assert wait_for(lambda: emu.forces == [3.0, 3.0, 3.0])
    glove._link._stop.set()
    glove._link._thread.join(2.0)
    glove._link._close_port()                    # the cable is pulled: the box runs on alone
    assert wait_for(lambda: emu.watchdog_trips == 1, 1.0)
    assert emu.forces == [0.0, 0.0, 0.0]


def test_glove_with_another_finger_count_is_refused(start: Callable) -> None:
    emu = start(SoftGloveEmulator)
    glove = SerialSoftGlove(emu.port, fingers=("thumb", "index"), **FAST)
    with pytest.raises(DeviceError, match=r"glove box on .* has 3 fingers; the driver was "
                                          r"configured for 2 \(thumb, index\)"):
        glove.open()
    assert not glove.is_open and not glove.is_connected


# -- vibration motor ----------------------------------------------------------------------

@pytest.mark.parametrize("on_s, on_ms", [(0.25, 250), (3.0, 1000), (-1.0, 0), (math.nan, 0),
                                         (0.0004, 0)])
def test_vibration_on_time_is_capped(start: Callable, on_s: float, on_ms: int) -> None:
    emu = start(VibroMotorEmulator)
    with SerialVibrationMotor(emu.port, limits=VibrationLimits(max_on_s=1.0), **FAST) as vib:
        vib.vibrate(on_s)
        assert wait_for(lambda: len(commands(emu, "VIB")) == 1)
        assert commands(emu, "VIB")[0] == [str(on_ms)]
        assert vib.firmware_max_on_s == 5.0
    assert commands(emu, "VIB")[-1] == ["0"]


def test_vibration_runs_for_its_on_time_and_safe_state_stops_it(start: Callable) -> None:
    emu = start(VibroMotorEmulator)
    with SerialVibrationMotor(emu.port, **FAST) as vib:
        vib.vibrate(0.3)
        assert wait_for(lambda: emu.running)
        time.sleep(0.4)
        assert not emu.running
        vib.vibrate(1.0)
        assert wait_for(lambda: emu.running)
        vib.safe_state()
        assert wait_for(lambda: not emu.running, 0.6)        # well before the 1 s on-time


# -- hand (joint velocities) --------------------------------------------------------------

def test_hand_velocities_are_capped_and_the_state_streams(start: Callable) -> None:
    emu = start(HandEmulator, contact_rad=0.2, stiffness=2.0)
    hand = SerialHand(emu.port, limits=HandLimits(max_joint_velocity_rad_s=1.0),
                      force_channels=["thumb", "index", "others"], **FAST)
    with hand:
        assert np.isnan(hand.joint_positions()).all() or len(hand.read_forces()) > 0
        assert hand.command_joint_velocity(np.array([2.0, -5.0, math.nan])) == [1.0, -1.0, 0.0]
        assert wait_for(lambda: commands(emu, "V") == [["1", "-1", "0"]])
        time.sleep(0.5)
        q = hand.joint_positions()
        assert 0.25 < q[0] < 0.9 and q[1] == 0.0 and q[2] == 0.0      # 1 rad/s, limit at 0
        forces = hand.read_forces()
        assert forces.data.shape[1] == 3 and hand.force_unit == "Nm"
        assert forces.data[-1, 0] == pytest.approx(2.0 * (q[0] - 0.2), abs=0.05)
        assert hand.read_positions().data.shape[1] == 3
        with pytest.raises(DeviceError, match="has 2 values; expected 3"):
            hand.command_joint_velocity([0.1, 0.1])
    assert commands(emu, "HOLD")                                    # safe on close


def test_hand_safe_state_opens_when_configured(start: Callable) -> None:
    emu = start(HandEmulator)
    with SerialHand(emu.port, safe="open", **FAST) as hand:
        hand.command_joint_velocity([1.0, 1.0, 1.0])
        time.sleep(0.3)
        hand.safe_state()
        assert wait_for(lambda: emu.mode == "target" and emu.target == [0.0, 0.0, 0.0])
        assert wait_for(lambda: max(emu.q) == 0.0, 1.0)


def test_hand_firmware_cap_is_the_second_line_of_defence(start: Callable) -> None:
    emu = start(HandEmulator)
    # session limits looser than the firmware's are refused when the hand is opened
    with pytest.raises(DeviceError, match=r"hand: the device on .* has stricter caps than the "
                                          r"session's limits \(max_joint_velocity_rad_s 5 > 3\)"):
        SerialHand(emu.port, limits=HandLimits(max_joint_velocity_rad_s=5.0), **FAST).open()
    with SerialHand(emu.port, **FAST) as hand:
        assert hand.firmware_max_velocity_rad_s == 3.0
        hand._link.send("V", 4.0, 0.0, 0.0)        # what a faulty host would send
        assert wait_for(lambda: hand.stats()["error_replies"] == 1)
        assert "RANGE velocity above 3.00 rad/s" in hand._link.last_error
        assert emu.qd == [0.0, 0.0, 0.0]


def test_hand_options_are_checked() -> None:
    with pytest.raises(DeviceError, match="Allowed values are 'hold', 'open', but got 'drop'"):
        SerialHand("/dev/null", safe="drop")
    with pytest.raises(DeviceError, match="'n_joints' parameter: expected a positive integer"):
        SerialHand("/dev/null", n_joints=0)
    with pytest.raises(DeviceError, match="unknown option\\(s\\) 'baud' for the serial-hand "
                                          "driver; expected any of boot_timeout_s"):
        SerialHand("/dev/null", baud=9600)
    with pytest.raises(DeviceError, match="'reply_timeout_s' parameter: expected a positive "
                                          "number, but got -1"):
        SerialHand("/dev/null", reply_timeout_s=-1)


# -- prosthetic hand (HIT/DLR layout) -----------------------------------------------------

def test_prosthetic_hand_closing_force_is_capped(start: Callable) -> None:
    emu = start(HandEmulator, contact_rad=0.3, stiffness=2.0)
    with SerialProstheticHand(emu.port, limits=ProstheticHandLimits(max_torque_nm=0.8),
                              **FAST) as hand:
        assert hand.close_fingers([0.5, 3.0, -1.0]) == [0.5, 0.8, 0.0]
        assert wait_for(lambda: commands(emu, "CLOSE") == [["0.5", "0.8", "0"]])
        assert wait_for(lambda: abs(hand.torques()[1] - 0.8) < 0.06, 2.0)
        assert hand.torques()[0] == pytest.approx(0.5, abs=0.05)
        assert hand.positions()[2] == 0.0
        hand.safe_state()
        assert wait_for(lambda: emu.mode == "velocity" and emu.qd == [0.0, 0.0, 0.0])
        q = list(emu.q)
        time.sleep(0.1)
        assert emu.q == q                                   # posture held, nothing dropped


def test_prosthetic_hand_instruction_frames_are_the_papers(start: Callable) -> None:
    emu = start(HandEmulator)
    with SerialProstheticHand(emu.port, limits=ProstheticHandLimits(max_torque_nm=0.8),
                              **FAST) as hand:
        for name in ("grasp", "pinch", "unclench"):
            assert hand.instruction(name)
            time.sleep(0.05)
        assert hand.instructions == [("grasp", "F700AA11AA11"), ("pinch", "F700AC31AC31"),
                                     ("unclench", "F700AD41AD41")]    # paper 001, Table 5
        assert [INSTRUCTION_FRAMES[n] for n in ("grasp", "pinch", "unclench")] == \
            [f for _, f in hand.instructions]
        # the closing instructions close through the capped command, never as raw frames
        assert wait_for(lambda: commands(emu, "FRAME") == [["F700AD41AD41"]])
        assert wait_for(lambda: commands(emu, "CLOSE")[-2:] == [["0.8", "0.8", "0.8"],
                                                               ["0.4", "0.4", "0"]])
        assert [c[0] for c in commands(emu, "PRESHAPE")][-2:] == ["grasp", "pinch"]
        with pytest.raises(DeviceError, match="unknown instruction 'fist'; expected one of "
                                              "grasp, unclench, pinch"):
            hand.instruction("fist")
        hand.preshape("hook")
        assert wait_for(lambda: emu.target == [0.0, 0.8, 0.8])
        hand.open_hand()
        assert wait_for(lambda: commands(emu, "OPEN") == [[]])
    assert commands(emu, "HOLD") and len(commands(emu, "OPEN")) == 1      # safe: hold
    with SerialProstheticHand(emu.port, safe="open", **FAST) as hand:
        hand.safe_state()
        assert wait_for(lambda: len(commands(emu, "OPEN")) == 2)


# -- stimulator ---------------------------------------------------------------------------

def test_stimulator_sends_table_1_grades_inside_the_caps(start: Callable) -> None:
    emu = start(StimulatorEmulator)
    limits = StimulationLimits(max_current_ma=4.0)
    with SerialStimulator(emu.port, limits=limits, **FAST) as stim:
        stim.set_grades([1, 6, 0])
        assert wait_for(lambda: len(commands(emu, "STIM")) == 3)
        assert commands(emu, "STIM") == [["0", "2", "0.0046", "4", "20"],
                                         ["1", "120", "0.276", "4", "20"],
                                         ["2", "0", "0", "0", "0"]]
        assert emu.channels[1] == (120.0, 0.276, 4.0, 20.0)
        with pytest.raises(DeviceError, match="grade 7 is not an integer from 0"):
            stim.stimulate("C", 7)
        stim.request(0, 500.0, 0.9, 100.0, -50.0)          # raw request: clipped, never refused
        assert wait_for(lambda: emu.channels[0] == (120.0, 0.3, 4.0, 20.0))
        assert stim.stats()["error_replies"] == 0
        stim.off()
        assert wait_for(lambda: emu.channels == [(0.0, 0.0, 0.0, 0.0)] * 3)
    assert commands(emu, "OFF")


def test_stimulator_with_stricter_caps_than_the_limits_is_refused(start: Callable) -> None:
    emu = start(StimulatorEmulator)
    emu.caps = (5.0, 20.0, 120.0, 0.3)
    emu.id_extra = lambda: ["5.0", "20.0", "120", "0.30"]
    stim = SerialStimulator(emu.port, **FAST)
    with pytest.raises(DeviceError, match=r"stricter caps than the session's limits "
                                          r"\(max_current_ma 8 > 5\)"):
        stim.open()
    with SerialStimulator(emu.port, limits=StimulationLimits(max_current_ma=5.0), **FAST):
        pass


# -- smart glove --------------------------------------------------------------------------

@pytest.mark.parametrize("handshake", [True, False])
def test_smart_glove_lines_become_code_blocks(start: Callable, handshake: bool) -> None:
    emu = start(SmartGloveEmulator, codes=lambda t: (812, 790, 1023))
    with SerialSmartGlove(emu.port, handshake=handshake, **FAST) as glove:
        time.sleep(0.5)
        block = glove.read()
        assert 15 <= len(block) <= 35 and block.data.shape == (len(block), 3)
        np.testing.assert_array_equal(block.data[0], [812, 790, 1023])
        assert glove.channels == ["index", "middle", "fsr"] and glove.units == "counts"
        assert glove.silent_for() < 0.1
        assert (glove.info()["firmware"] == "1.0") is handshake


def test_smart_glove_rejects_bad_lines_and_counts_lost_samples(start: Callable) -> None:
    emu = start(SmartGloveEmulator)
    with SerialSmartGlove(emu.port, **FAST) as glove:
        time.sleep(0.2)
        emu.inject(b"S,1,2,3,4,5*00\r\n")            # a checksum that does not match
        emu.inject(b"S,1,2,3,4")                      # cut short: runs into the next line
        time.sleep(0.1)
        emu._seq += 7                                 # seven samples never sent
        time.sleep(0.2)
        glove.read()
        assert glove.rejected_lines == 2
        assert "checksum mismatch" in str(glove.last_line_error) or \
            "partial" in str(glove.last_line_error)
        # the cut line swallowed the sample after it: 7 + 1 lost, in two gaps
        assert glove.lost_samples == 8 and glove.stats()["gaps"] == 2


# -- check() and the registry -------------------------------------------------------------

def test_registry_names_the_session_script_drivers() -> None:
    assert {name: cls.driver for name, cls in DRIVERS.items()} == {
        n: n for n in ("soft-glove", "smart-glove", "stimulator", "vibro-motor", "serial-hand",
                       "hitdlr-hand")}


@pytest.mark.parametrize("name, emulator, streams", [
    ("soft-glove", SoftGloveEmulator, True), ("smart-glove", SmartGloveEmulator, True),
    ("stimulator", StimulatorEmulator, False), ("vibro-motor", VibroMotorEmulator, False),
    ("serial-hand", HandEmulator, True), ("hitdlr-hand", HandEmulator, True)])
def test_check_reports_rate_gaps_and_the_harmless_command(start: Callable, name: str,
                                                          emulator: type, streams: bool) -> None:
    emu = start(emulator)
    duration = 2.0 if name == "soft-glove" else 0.5
    res = DRIVERS[name](emu.port, **FAST).check(duration_s=duration, n_pings=5)
    assert res["ok"], res["errors"]
    assert res["port"] == emu.port and res["device_kind"] == emu.kind
    assert res["pings_answered"] == 5 and res["ping_ms_max"] < 500
    assert res["gaps"] == 0 and res["bad_lines"] == 0
    if name == "smart-glove":
        assert res["actuator_answered"] is None
    else:
        assert res["actuator_answered"] is True and res["command_reply_ms"] < 500
    if streams:
        assert res["rate_hz"] == pytest.approx(res["expected_rate_hz"], rel=0.1)
    else:
        assert "rate_hz" not in res


def test_check_reports_lost_samples(start: Callable) -> None:
    emu = start(HandEmulator)
    hand = SerialHand(emu.port, **FAST)
    with hand:
        time.sleep(0.1)                  # the stream runs (a loss before the first sample
        emu.drop_samples(4)              # cannot be seen)
        res = hand.check(duration_s=0.5, n_pings=1)
    assert not res["ok"] and res["gaps"] == 1 and res["missing_samples"] == 4
    assert "1 gaps (4 samples lost)" in res["errors"][0]
    assert hand.is_open is False


def test_check_of_a_missing_port_names_it() -> None:
    res = SerialVibrationMotor("/dev/ttyHANDLAB-NONE", **FAST).check()
    assert res["ok"] is False
    assert "cannot open serial port '/dev/ttyHANDLAB-NONE'" in res["errors"][0]


# -- the limits cannot be bypassed ------------------------------------------------------------

@pytest.mark.parametrize("cls, base, public", [
    (SerialSoftGlove, "GloveActuator", ["command_forces"]),
    (SerialVibrationMotor, "VibrotactileActuator", ["vibrate"]),
    (SerialHand, "HandActuator", ["command_joint_velocity"]),
    (SerialProstheticHand, "ProstheticHand", ["close_fingers", "preshape", "open_hand"]),
    (SerialStimulator, "ElectrotactileStimulator", ["request", "stimulate", "set_grades"]),
])
def test_drivers_keep_the_role_s_public_commands(cls: type, base: str, public: list[str]) -> None:
    import handlab.devices.base as roles
    for name in public:                  # the limit-applying method of the role, untouched
        assert getattr(cls, name) is getattr(getattr(roles, base), name), name


def test_no_force_beyond_the_cap_ever_reaches_the_glove(start: Callable) -> None:
    rng = np.random.default_rng(7)
    emu = start(SoftGloveEmulator)
    specials = [math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 10.0, 10.0000001]
    with SerialSoftGlove(emu.port, limits=GloveLimits(max_finger_force_n=10.0), **FAST) as glove:
        for i in range(300):
            req = [float(x) for x in rng.normal(5.0, 20.0, 3)]
            if i % 3 == 0:
                req[int(rng.integers(3))] = specials[int(rng.integers(len(specials)))]
            glove.command_forces(req)
            time.sleep(0.001)
        assert wait_for(lambda: glove.stats()["commands"] - glove.stats()["replies"] < 5)
    sent = [[float(v) for v in f] for f in commands(emu, "F")]
    assert len(sent) > 50
    assert all(0.0 <= v <= 10.0 for f in sent for v in f)
    assert emu.bad_lines == 0 and emu.forces == [0.0, 0.0, 0.0]
