"""``handlab devices scan`` with a fake Bluetooth radio, and on a machine without one."""

from __future__ import annotations

import json

import pytest

from handlab.sessions import device_scan
from handlab.cli import main

from ..fakes.fake_myo import FakeAir, FakeMyo


def test_scan_finds_the_armbands_in_range() -> None:
    air = FakeAir(FakeMyo("D4:0A:1E:00:00:01"), FakeMyo("D4:0A:1E:00:00:02", name="Lab Myo"))
    res = device_scan.scan_devices(0.2, ble_backend=air.scanner_backend)
    assert res["bluetooth"] == "ok"
    assert sorted(a["address"] for a in res["armbands"]) == ["D4:0A:1E:00:00:01",
                                                             "D4:0A:1E:00:00:02"]
    assert isinstance(res["serial_ports"], list)


def test_no_adapter_is_reported_not_raised() -> None:
    air = FakeAir(FakeMyo(), adapter_error=FileNotFoundError(2, "No such file or directory"))
    res = device_scan.scan_devices(0.2, ble_backend=air.scanner_backend)
    assert res["armbands"] == []
    assert res["bluetooth"].startswith("no Bluetooth adapter found")


def test_cli_scan_on_this_machine(capsys: pytest.CaptureFixture[str],
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    air = FakeAir(adapter_error=FileNotFoundError(2, "No such file or directory"))
    real = device_scan.scan_devices
    monkeypatch.setattr(device_scan, "scan_devices",
                        lambda t: real(t, ble_backend=air.scanner_backend))
    monkeypatch.setattr(device_scan, "_serial_ports", lambda: [])
    assert main(["devices", "scan", "--timeout", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "Bluetooth: no Bluetooth adapter found" in out
    assert "serial ports: none found" in out
    assert main(["devices", "scan", "--timeout", "0.2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["armbands"] == [] and res["serial_ports"] == []
