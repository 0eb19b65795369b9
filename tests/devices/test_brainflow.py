"""The BrainFlow driver on BrainFlow's synthetic board (``BoardIds.SYNTHETIC_BOARD``: 16 EMG
channels in uV and an accelerometer at 250 Hz, no hardware): board names, the checks against
the role, volts and g on the session clock, one board session shared by the EMG and IMU
roles of a session script."""

from __future__ import annotations

import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

board_shim = pytest.importorskip("brainflow.board_shim")

from handlab.devices.brainflow_board import (BrainflowBoard, BrainflowEmg, BrainflowImu,  # noqa: E402
                                             board_id, describe_board)
from handlab.devices.clock import WallClock  # noqa: E402
from handlab.devices.errors import DeviceValueError  # noqa: E402
from handlab.sessions.rig import SessionRig  # noqa: E402
from handlab.sessions.schema import load_session  # noqa: E402

from ..fakes.protocols import recording_protocol  # noqa: E402

SYNTHETIC = board_shim.BoardIds.SYNTHETIC_BOARD.value


@pytest.fixture(autouse=True)
def quiet_brainflow():
    """BrainFlow's own logger off for the test (it prints to stderr otherwise)."""
    board_shim.BoardShim.disable_board_logger()
    yield
    board_shim.BoardShim.disable_board_logger()


@pytest.mark.parametrize("name", ["synthetic", "SYNTHETIC_BOARD", "Synthetic", SYNTHETIC])
def test_boards_are_named_as_brainflow_names_them(name) -> None:
    assert board_id(name) == SYNTHETIC


def test_board_names_are_checked_and_boards_described_without_hardware() -> None:
    assert board_id("cyton-daisy") == board_shim.BoardIds.CYTON_DAISY_BOARD.value
    with pytest.raises(DeviceValueError, match=r"unknown BrainFlow board 'cyton_dasy'; expected "
                                               r"a BoardIds name.*Did you mean 'cyton_daisy'\?"):
        board_id("cyton_dasy")
    cyton = describe_board("cyton")
    assert (cyton["rate_hz"], len(cyton["emg_channels"])) == (250.0, 8)
    assert cyton["emg_names"] == ["Fp1", "Fp2", "C3", "C4", "P7", "P8", "O1", "O2"]
    synth = describe_board("synthetic")
    assert len(synth["emg_channels"]) == 16 and len(synth["accel_channels"]) == 3


def _read_for(devices, seconds: float) -> list[tuple[np.ndarray, np.ndarray]]:
    got = [([], []) for _ in devices]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for (data, ts), dev in zip(got, devices):
            blk = dev.read()
            if len(blk):
                data.append(blk.data)
                ts.append(blk.t_s)
        time.sleep(0.02)
    return [(np.concatenate(d), np.concatenate(t)) for d, t in got]


def test_emg_in_volts_and_acceleration_in_g_from_one_board_session() -> None:
    clock = WallClock(start_s=50.0)
    board = BrainflowBoard(clock.now, "synthetic", role="bf")
    emg = board.emg_role("emg", ["a", "b"], 250.0, "V", select=[0, 3])
    imu = board.imu_role("imu", ["ax", "ay", "az"], 250.0)
    emg.open()
    imu.open()
    try:
        [(e, te), (a, ta)] = _read_for([emg, imu], 1.0)
        lag = clock.now() - te[-1]
        assert emg.silent_for() < 0.5
    finally:
        emg.close()
        imu.close()
    assert board._shim is None                        # the last role closed the session
    assert 150 <= len(te) <= 350 and len(ta) == len(te)   # 250 Hz for about a second
    assert e.shape[1] == 2 and a.shape[1] == 3
    # the synthetic board's EMG is tens to hundreds of uV: in volts it is below a millivolt
    peak = np.abs(e).max()
    assert 1e-6 < peak < 1e-3
    assert np.abs(a).max() < 16.0                     # g
    # on the board's 250 Hz grid, anchored to the earliest of BrainFlow's host stamps
    steps = np.diff(te)
    assert np.median(steps) == pytest.approx(1 / 250.0, rel=1e-3)   # drift followed: <= 1000 ppm
    assert steps.min() >= 0.5 / 250.0 and steps.max() < 1.5 / 250.0
    assert 0.0 <= lag < 0.5
    assert emg.info()["rows"] == [1, 4] and imu.info()["rows"] == [17, 18, 19]
    facts = emg.clock_facts()
    assert facts["session_offset_s"] == pytest.approx(clock.now() - time.time(), abs=0.05)
    assert facts["gaps"] == 0


@pytest.mark.parametrize("make, expected", [
    (lambda b: b.emg_role("emg", ["a", "b"], 1000.0, "V", select=[0, 1]),
     r"devices\.emg: the BrainFlow board 'Synthetic' samples at 250 Hz; role 'emg' requires "
     r"1000 Hz"),
    (lambda b: b.emg_role("emg", ["a", "b"], 250.0, "V"),
     r"devices\.emg: the BrainFlow board 'Synthetic' has 16 EMG channels at 250 Hz in uV; role "
     r"'emg' requires 2 channels at 250 Hz: select 2 of them with channels = \[\.\.\.\]"),
    (lambda b: b.emg_role("emg", ["a"], 250.0, "normalised"),
     r"in 'normalised' units: give the role units = \"V\""),
    (lambda b: b.emg_role("emg", ["a", "b"], 250.0, "V", select=[0, 16]),
     r"devices\.emg\.channels: 16 is not an EMG channel of the board 'Synthetic'; expected an "
     r"index from 0 to 15 or one of \['Fz'"),
    (lambda b: b.imu_role("imu", ["qw", "ax"], 250.0),
     r"role 'imu' requires IMU channel 'qw'; the BrainFlow board 'Synthetic' offers \['ax', 'ay', "
     r"'az', 'gx', 'gy', 'gz'\]"),
])
def test_a_role_the_board_cannot_serve_is_refused(make, expected: str) -> None:
    board = BrainflowBoard(WallClock().now, "synthetic")
    with pytest.raises(DeviceValueError, match=expected):
        make(board)


def test_emg_channels_are_selected_by_the_board_names() -> None:
    board = BrainflowBoard(WallClock().now, "synthetic")
    emg = board.emg_role("emg", ["a", "b"], 250.0, "V", select=["Cz", "Fz"])
    assert emg._rows == [3, 1]


PROTOCOL = recording_protocol("board-recording", "Prompted recording from a BrainFlow board", """
[roles.emg]
kind = "emg"
channels = 2
rate_hz = 250

[roles.imu]
kind = "imu"
rate_hz = 250
channels = ["ax", "ay", "az"]
""")


def test_a_session_script_binds_emg_and_imu_to_one_board(tmp_path: Path) -> None:
    (tmp_path / "protocol.toml").write_text(PROTOCOL)
    path = tmp_path / "session.toml"
    path.write_text(textwrap.dedent("""\
        [session]
        id = "board-check"
        study = "board-recording"
        protocol = "protocol.toml"
        [subjects]
        ids = ["P01"]
        [devices]
        emg = { driver = "brainflow", board = "synthetic", channels = [0, "C3"] }
        imu = { driver = "brainflow", board = "synthetic" }
        screen = { driver = "browser" }
        """))
    loaded = load_session(path)
    rig = SessionRig(loaded.protocol.model, dict(loaded.model.devices), 0,
                     safety=loaded.model.safety, real_subjects=True)
    emg, imu = rig.devices["emg"], rig.devices["imu"]
    assert isinstance(emg, BrainflowEmg) and isinstance(imu, BrainflowImu)
    assert emg.board is imu.board                     # one BrainFlow session
    assert emg._rows == [1, 2]
    assert set(rig.watched) == {"emg", "imu", "screen"}   # the subject's page too
    rig.clock = WallClock()
    rig.open()
    try:
        [(e, _), (a, _)] = _read_for([emg, imu], 0.4)
    finally:
        rig.close()
    assert len(e) > 20 and len(a) == len(e)
