"""Declared driver capabilities against the protocol roles a session binds them to."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from handlab.devices.brainflow_board import BRAINFLOW_CAPABILITY, BrainflowEmg, BrainflowImu
from handlab.cli import main
from handlab.devices.lsl import LSL_CAPABILITY, LslEmg, LslImu, LslSmartGlove
from handlab.protocols.errors import ProtocolError
from handlab.sessions.capabilities import FROM_DEVICE, capability_of, capability_problems
from handlab.sessions.schema import load_session

from ..fakes.protocols import recording_protocol

ROLES = """
[roles.emg]
kind = "emg"
{emg}
"""


def _session(folder: Path, emg_role: str, binding: str) -> Path:
    (folder / "protocol.toml").write_text(recording_protocol("capability-check", "A recording",
                                                         ROLES.format(emg=emg_role)))
    path = folder / "session.toml"
    path.write_text(textwrap.dedent(f"""\
        [session]
        id = "capability-check"
        study = "capability-check"
        protocol = "protocol.toml"
        [subjects]
        ids = ["P01"]
        [devices]
        emg = {binding}
        screen = {{ driver = "browser" }}
        """))
    return path


def _problems(folder: Path, emg_role: str, binding: str) -> list[str]:
    """What loading the session refuses, one problem per line (none when it loads, and then
    :func:`capability_problems` of the loaded session must agree)."""
    path = _session(folder, emg_role, binding)
    try:
        loaded = load_session(path)
    except ProtocolError as exc:
        head, *lines = str(exc).split("\n")
        assert head.startswith(f"{path}: the devices bound cannot serve the protocol's roles")
        return [line.strip() for line in lines]
    assert capability_problems(loaded) == []
    return []


def test_a_myo_cannot_serve_a_two_channel_kilohertz_emg_role(tmp_path: Path) -> None:
    assert _problems(tmp_path, "channels = 2\nrate_hz = 1000", '{ driver = "myo" }') == [
        "devices.emg: driver 'myo' offers 8 channels; protocol role 'emg' (emg) requires 2 "
        "channels: bind a driver that serves them (lsl or brainflow, checked at open) or change "
        "the role's channels",
        "devices.emg: driver 'myo' streams at 200 Hz; protocol role 'emg' (emg) requires "
        "rate_hz = 1000: set rate_hz = 200 in the protocol or bind a driver that streams at "
        "1000 Hz",
        "devices.emg: driver 'myo' delivers int8; protocol role 'emg' (emg) requires units = "
        "'V': set units = 'int8' in the protocol's role",
    ]


@pytest.mark.parametrize("role, binding", [
    ("channels = 8\nrate_hz = 200\nunits = \"int8\"", '{ driver = "myo" }'),
    ("channels = 2\nrate_hz = 1000", '{ driver = "lsl", type = "EMG" }'),
    ("channels = 2\nrate_hz = 1000", '{ driver = "lsl", name = "amp", channels = [0, "EDC"] }'),
    ("channels = 2\nrate_hz = 250", '{ driver = "brainflow", board = "cyton", '
                                    'channels = ["C3", "C4"] }'),
    ("channels = 8\nrate_hz = 250", '{ driver = "brainflow", board = "cyton", '
                                    'serial_port = "/dev/ttyUSB0" }'),
])
def test_bindings_that_can_serve_their_role_have_no_problem(tmp_path: Path, role: str,
                                                            binding: str) -> None:
    assert _problems(tmp_path, role, binding) == []


@pytest.mark.parametrize("role, binding, expected", [
    ("channels = 2\nrate_hz = 1000", '{ driver = "lsl", name = "amp", channels = [0, 1, 2] }',
     ["devices.emg: driver 'lsl' selects 3 channels [0, 1, 2]; protocol role 'emg' (emg) "
      "requires 2: select one stream channel per role channel"]),
    ("channels = 2\nrate_hz = 1000", '{ driver = "brainflow", board = "cyton" }',
     ["devices.emg: driver 'brainflow' board 'Cyton' samples at 250 Hz; protocol role 'emg' "
      "(emg) requires 1000 Hz: set the role's rate_hz = 250 or bind another board",
      "devices.emg: driver 'brainflow' board 'Cyton' has 8 EMG channels; protocol role 'emg' "
      "(emg) requires 2: select them with channels = [...] (indices from 0 or the board's "
      "channel names)"]),
    ("channels = 2\nrate_hz = 250", '{ driver = "brainflow", board = "cytn", channels = [0, 1] }',
     [r"devices.emg.board: unknown BrainFlow board 'cytn'; expected a BoardIds name such as "
      r"'cyton', 'ganglion' or 'synthetic'. Did you mean 'cyton'?"]),
])
def test_bindings_that_cannot_serve_their_role_are_named(tmp_path: Path, role: str,
                                                         binding: str, expected) -> None:
    assert _problems(tmp_path, role, binding) == expected


def test_every_real_input_driver_declares_a_capability() -> None:
    for cls in (LslEmg, LslImu, LslSmartGlove):
        assert cls.capability is LSL_CAPABILITY
    for cls in (BrainflowEmg, BrainflowImu):
        assert cls.capability is BRAINFLOW_CAPABILITY
    assert LSL_CAPABILITY["channels"] == LSL_CAPABILITY["rates_hz"] == FROM_DEVICE
    assert BRAINFLOW_CAPABILITY["kinds"] == ("emg", "imu")
    myo = capability_of("myo")
    assert myo["by_kind"]["emg"] == {"channels": 8, "rates_hz": (200.0,), "units": ("int8",)}
    assert myo["by_kind"]["imu"]["rates_hz"] == (50.0,)
    assert capability_of("smart-glove")["by_kind"]["smart-glove"]["rates_hz"] == (50.0,)
    assert capability_of("soft-glove")["by_kind"]["glove"]["rates_hz"] == (2.0,)
    assert capability_of("stimulator") is None           # an actuator: nothing to serve


def test_validate_refuses_a_binding_that_cannot_serve_its_role(tmp_path: Path, capsys) -> None:
    path = _session(tmp_path, "channels = 2\nrate_hz = 1000", '{ driver = "myo" }')
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "(3 problems)" in err
    assert "devices.emg: driver 'myo' offers 8 channels; protocol role 'emg' (emg) requires 2" \
        in err
    assert main(["run", str(path), "--store", str(tmp_path / "s.sqlite")]) == 2
    assert not (tmp_path / "s.sqlite").exists()          # refused before anything was written


def test_validate_needs_no_device_library(tmp_path: Path) -> None:
    """The facts validate checks come from a module that imports neither numpy nor a device
    library, so a session with real drivers validates as fast as a dry run."""
    import subprocess
    import sys

    path = _session(tmp_path, "channels = 8\nrate_hz = 200\nunits = \"int8\"",
                    '{ driver = "myo" }')
    code = ("import contextlib, io, sys\nfrom handlab.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    assert main(['validate', {str(path)!r}]) == 0\n"
            "bad = [m for m in ('numpy', 'bleak', 'serial', 'pylsl', 'brainflow') "
            "if m in sys.modules]\n"
            "print(bad)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "[]\n"
