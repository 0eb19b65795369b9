"""liblsl kept on this machine for the test suite: the loopback-only configuration.

:func:`configure` writes an ``lsl_api.cfg`` and points ``LSLAPICFG`` at it; every LSL test
module calls it before pylsl is imported (liblsl reads its configuration once per process, at
first use). The settings are liblsl's documented keys (``api_config.cpp``):

- ``[ports] IPv6 = disable``: IPv4 only;
- ``[multicast] ResolveScope = machine``, ``ListenAddress = 127.0.0.1``, ``AddressesOverride =
  {127.0.0.1}``, ``Interfaces = {127.0.0.1}``, ``TTLOverride = 0``: stream discovery is sent
  to and answered on the loopback address only;
- ``[lab] KnownPeers = {127.0.0.1}`` and a ``SessionID`` of this test process: no stream of
  another program (or another test run) on the machine is seen, and none of ours by it;
- short ``[tuning]`` watchdog times, so that a lost outlet is noticed within a second.

liblsl has no setting for the address of an outlet's TCP data server (it listens on every
IPv4 interface), so :func:`lsl_sockets` lets a test assert that every connection this process
made is between loopback addresses and that nothing listens on IPv6
(tests/devices/test_lsl_loopback.py). tests/conftest.py calls :func:`configure` first.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

CONFIG = """\
[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
ListenAddress = 127.0.0.1
AddressesOverride = {{127.0.0.1}}
Interfaces = {{127.0.0.1}}
TTLOverride = 0
[lab]
KnownPeers = {{127.0.0.1}}
SessionID = {session}
[tuning]
WatchdogCheckInterval = 0.5
WatchdogTimeThreshold = 1.0
[log]
level = -3
"""


def configure() -> Path:
    """Write the loopback ``lsl_api.cfg`` (once per process) and set ``LSLAPICFG``."""
    existing = os.environ.get("LSLAPICFG")
    # this process's own file: a test worker started by another test process (pytest -n)
    # inherits its LSLAPICFG but gets a configuration, and a SessionID, of its own
    if existing and Path(existing).name == "lsl_api.cfg" and \
            f"handlab-lsl-{os.getpid()}-" in existing:
        return Path(existing)
    folder = Path(tempfile.mkdtemp(prefix=f"handlab-lsl-{os.getpid()}-"))
    path = folder / "lsl_api.cfg"
    path.write_text(CONFIG.format(session=f"handlab-test-{os.getpid()}"))
    os.environ["LSLAPICFG"] = str(path)
    return path
