"""liblsl kept on this machine for the test suite, and a check that it stays there.

The loopback-only configuration is :mod:`tests.fakes.lsl_config` (set by tests/conftest.py
before pylsl is imported). liblsl has no setting for the address of an outlet's TCP data server
(it listens on every IPv4 interface), so :func:`lsl_sockets` lets a test assert that every
connection this process made is between loopback addresses and that nothing listens on IPv6.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ..fakes.lsl_config import CONFIG, configure  # noqa: F401  (re-exported)

CONFIG_PATH = configure()
pylsl = pytest.importorskip("pylsl")


def _hex_address(text: str) -> tuple[str, int]:
    host, port = text.split(":")
    raw = bytes.fromhex(host)[::-1] if len(host) == 8 else bytes.fromhex(host)
    return (".".join(str(b) for b in raw) if len(raw) == 4 else raw.hex()), int(port, 16)


def lsl_sockets() -> list[dict[str, object]]:
    """This process's inet sockets from /proc: ``proto, local, remote, state`` each."""
    inodes = set()
    for fd in Path("/proc/self/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for proto in ("tcp", "udp", "tcp6", "udp6"):
        lines = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        for line in lines:
            f = line.split()
            if f[9] in inodes:
                out.append({"proto": proto, "local": _hex_address(f[1]),
                            "remote": _hex_address(f[2]), "state": f[3]})
    return out


def test_the_configuration_is_the_one_liblsl_reads() -> None:
    assert os.environ["LSLAPICFG"] == str(CONFIG_PATH)
    text = CONFIG_PATH.read_text()
    assert "ResolveScope = machine" in text and "IPv6 = disable" in text
    assert f"SessionID = handlab-test-{os.getpid()}" in text


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net")
def test_an_outlet_and_its_inlet_talk_over_loopback_only() -> None:
    info = pylsl.StreamInfo("handlab-loopback-probe", "EMG", 2, 100.0, "float32",
                            "handlab-loopback-probe")
    outlet = pylsl.StreamOutlet(info)
    found = pylsl.resolve_byprop("source_id", "handlab-loopback-probe", 1, 5.0)
    assert [f.name() for f in found] == ["handlab-loopback-probe"]
    assert found[0].session_id() == f"handlab-test-{os.getpid()}"
    inlet = pylsl.StreamInlet(found[0])
    inlet.open_stream(timeout=5.0)
    outlet.push_sample([1.0, 2.0])
    sample, _ = inlet.pull_sample(timeout=5.0)
    assert sample == [1.0, 2.0]
    socks = lsl_sockets()
    assert not [s for s in socks if s["proto"] in ("tcp6", "udp6")]
    established = [s for s in socks if s["proto"] == "tcp" and s["state"] == "01"]
    assert established, "the inlet's data connection should be open"
    for s in established:
        assert s["local"][0] == "127.0.0.1" and s["remote"][0] == "127.0.0.1", s
    multicast = [s for s in socks if s["proto"] == "udp" and s["local"][1] == 16571]
    assert multicast and all(s["local"][0] == "127.0.0.1" for s in multicast), multicast
    inlet.close_stream()
    del inlet, outlet
