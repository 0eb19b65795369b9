"""Shared fixtures: paths, the real Myo data set location, and device emulators."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LIBRARY = ROOT / "protocols" / "library"
EXAMPLES = ROOT / "sessions" / "examples"
SHARED_DATA = ROOT.parent / "shared" / "data"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-hardware", action="store_true", default=False,
                     help="run tests that need real devices attached")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--run-hardware"):
        return
    skip = pytest.mark.skip(reason="needs real hardware; run with --run-hardware on a rig")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def force_protocol_text() -> str:
    return (LIBRARY / "force-level-tracking.toml").read_text()


@pytest.fixture
def emulators() -> Iterator[list]:
    """Device emulators started by a test; stopped when it ends."""
    started: list = []
    yield started
    for e in started:
        e.stop()


@pytest.fixture
def start(emulators: list) -> Callable[..., object]:
    """``start(EmulatorClass, tcp=False, **options)``: an emulator serving on a new pty (or a
    loopback TCP socket), stopped at the end of the test; its ``port`` is the address."""
    def _start(cls: type, tcp: bool = False, **kw: object) -> object:
        emu = cls(**kw)
        emu.start_tcp() if tcp else emu.start_pty()
        emulators.append(emu)
        return emu
    return _start
