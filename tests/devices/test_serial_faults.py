"""The serial transport under faults, against the emulators on a pty or TCP: partial lines,
garbage bytes, a device that resets on open, a stalled device, a spontaneous reset, an
unplugged port and a dropped link."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import pytest

from handlab.devices.base import DeviceError
from handlab.devices.serial import SerialHand, SerialSoftGlove, SerialVibrationMotor
from handlab.devices.serial.emulators import (HandEmulator, SoftGloveEmulator,
                                      VibroMotorEmulator)

from .test_serial_drivers import commands, wait_for

FAST = {"boot_timeout_s": 2.0, "reconnect_delay_s": 0.05, "reconnect_max_delay_s": 0.2}


def test_lines_written_in_pieces_are_assembled(start: Callable) -> None:
    emu = start(HandEmulator, split_writes=True)
    with SerialHand(emu.port, **FAST) as hand:
        time.sleep(0.5)
        n = len(hand.read_forces())
        st = hand.stats()
    assert n >= 15 and st["bad_lines"] == 0 and st["gaps"] == 0


def test_garbage_between_lines_is_dropped_and_counted(start: Callable) -> None:
    emu = start(HandEmulator)
    with SerialHand(emu.port, **FAST) as hand:
        time.sleep(0.2)
        hand.read_forces()
        emu.inject(b"\xff\xfe\x00 garbage without a line end")       # joins the next sample
        time.sleep(0.05)
        emu.inject(b"H 1 2 3*00\r\n")                                 # a wrong checksum
        emu.inject(os.urandom(300) .replace(b"\n", b"") + b"\n")      # over-long noise
        time.sleep(0.3)
        st = hand.stats()
        assert st["bad_lines"] == 2 and st["overlong_lines"] == 1
        assert len(hand.read_forces()) >= 10 and hand.is_connected
        assert st["gaps"] == 1 and st["missing_samples"] == 1   # the line the garbage joined


def test_a_device_that_resets_on_open_is_waited_for(start: Callable) -> None:
    emu = start(SoftGloveEmulator, boot_s=1.2, boot_noise=b"\x00\xf0\x7f\x1b")
    glove = SerialSoftGlove(emu.port, **FAST)
    t0 = time.monotonic()
    glove.open()
    try:
        assert 1.2 <= time.monotonic() - t0 < 2.0
        assert emu.resets == 1 and glove._link.identity.kind == "soft-glove"
        glove.command_forces([1.0, 2.0, 3.0])
        assert wait_for(lambda: emu.forces == [1.0, 2.0, 3.0])
    finally:
        glove.close()


def test_a_device_that_boots_too_slowly_is_a_clear_error(start: Callable) -> None:
    emu = start(SoftGloveEmulator, boot_s=5.0)
    glove = SerialSoftGlove(emu.port, boot_timeout_s=0.5)
    with pytest.raises(DeviceError, match=f"glove: no answer from {emu.port} within 0.5 s: "
                                          "expected handlab soft-glove firmware \\(protocol 1\\) "
                                          "at 115200 baud; it sent nothing"):
        glove.open()
    assert not glove.is_open


def test_the_wrong_device_on_the_port_is_refused(start: Callable) -> None:
    emu = start(HandEmulator)
    with pytest.raises(DeviceError, match=f"glove: the device on {emu.port} is a 'hand', not a "
                                          "'soft-glove'; check which port each device is on"):
        SerialSoftGlove(emu.port, **FAST).open()


def test_a_missing_port_is_a_device_error_naming_it() -> None:
    with pytest.raises(DeviceError, match="vibration: cannot open serial port "
                                          "'/dev/ttyHANDLAB-NONE': .*No such file.*'handlab "
                                          "devices scan' lists the serial ports"):
        SerialVibrationMotor("/dev/ttyHANDLAB-NONE").open()


def test_a_stalled_device_is_reconnected_and_commands_never_wait(start: Callable) -> None:
    emu = start(HandEmulator)
    hand = SerialHand(emu.port, stall_timeout_s=0.4, **FAST)
    with hand:
        time.sleep(0.2)
        emu.stall()
        t0 = time.monotonic()
        for _ in range(200):
            hand.command_joint_velocity([0.1, 0.1, 0.1])
        assert time.monotonic() - t0 < 1.0   # never blocks (one blocked write alone: 1 s)
        assert wait_for(lambda: not hand.is_connected, 1.5)
        st = hand.stats()
        assert st["stalls"] == 1 and st["disconnects"] == 1
        assert not hand._link.send("V", 0, 0, 0)            # dropped while the link is down
        emu.resume()
        assert wait_for(lambda: hand.is_connected, 3.0)
        assert hand.stats()["reconnects"] == 1 and emu.resets == 2   # reopening resets it
        hand.read_forces()
        time.sleep(0.3)
        assert len(hand.read_forces()) >= 10                          # streaming again


def test_a_spontaneous_reset_restarts_the_stream(start: Callable) -> None:
    emu = start(HandEmulator)
    with SerialHand(emu.port, **FAST) as hand:
        time.sleep(0.2)
        emu.reset()
        assert wait_for(lambda: hand.stats()["device_resets"] == 1)
        hand.read_forces()
        time.sleep(0.3)
        assert len(hand.read_forces()) >= 10
        assert len(commands(emu, "START")) == 2 and hand.stats()["gaps"] == 0


def test_an_unplugged_port_is_retried_without_raising_in_the_loop(start: Callable) -> None:
    emu = start(VibroMotorEmulator)
    vib = SerialVibrationMotor(emu.port, **FAST)
    vib.open()
    emu.unplug()
    assert wait_for(lambda: not vib.is_connected, 2.0)
    assert vib.vibrate(0.5) == 0.5                       # accepted, dropped, counted
    assert wait_for(lambda: vib.stats()["failed_reconnects"] >= 2, 2.0)
    st = vib.stats()
    assert st["disconnects"] == 1 and st["dropped_commands"] >= 1
    t0 = time.monotonic()
    vib.close()
    assert time.monotonic() - t0 < 3.0 and not vib.is_open


def test_a_dropped_tcp_link_is_reconnected(start: Callable) -> None:
    emu = start(HandEmulator, tcp=True)
    assert emu.port.startswith("socket://127.0.0.1:")
    with SerialHand(emu.port, **FAST) as hand:
        time.sleep(0.2)
        emu.drop_connection()
        assert wait_for(lambda: hand.stats()["reconnects"] == 1, 3.0)
        hand.read_forces()
        time.sleep(0.3)
        assert len(hand.read_forces()) >= 10
        hand.command_joint_velocity([0.5, 0.0, 0.0])
        assert wait_for(lambda: commands(emu, "V")[-1:] == [["0.5", "0", "0"]])
        assert hand.stats()["disconnects"] == 1 and emu.resets == 2


def test_requests_fail_cleanly_when_the_device_does_not_answer(start: Callable) -> None:
    emu = start(HandEmulator)
    with SerialHand(emu.port, stall_timeout_s=5.0, **FAST) as hand:
        emu.stall()
        with pytest.raises(DeviceError, match=f"no reply to 'PING' from {emu.port} within 0.5 s"):
            hand._link.request("PING")
        assert hand.stats()["missed_replies"] >= 1
        emu.resume()
        hand._link.request("PING")
