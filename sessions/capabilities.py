"""What each real input driver can serve, and the bindings of a session that ask for more.

Every real input driver declares a **capability**: for each role kind it serves, the channels
it delivers, the rates it streams at and its units (or format). A driver whose stream is
described by the device itself (``lsl``, ``brainflow``) declares ``"from the device"`` and is
checked when it opens; what can be known before (a BrainFlow board's rate and EMG channel
count from BrainFlow's board description, the number of channels an ``lsl`` or ``brainflow``
binding selects) is checked here too.

The facts come from :mod:`handlab.devices.stream_facts`, which imports neither numpy nor a
device library, so that validating a session stays cheap: the LSL and BrainFlow role classes
carry their capability as the class attribute ``capability`` (``LSL_CAPABILITY``,
``BRAINFLOW_CAPABILITY``); the Myo and serial sensor drivers' are declared in :data:`DECLARED`
below, from the same constants their modules stream with.

:func:`capability_problems` returns one sentence per binding that cannot serve its role, naming
the role, the driver, what the role requires, what the driver offers and what to do, so that
``handlab validate`` can refuse the session before any device is opened.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from handlab.devices.stream_facts import (BRAINFLOW_CAPABILITY, FROM_DEVICE, HAND_STATE_RATE_HZ,
                                          LSL_CAPABILITY, MYO_EMG_RATE_HZ, MYO_IMU_CHANNELS,
                                          MYO_IMU_RATE_HZ, MYO_N_EMG_CHANNELS,
                                          SMART_GLOVE_RATE_HZ, SOFT_GLOVE_FSR_RATE_HZ)

__all__ = ["DECLARED", "FROM_DEVICE", "capability_of", "binding_problems",
           "capability_problems"]

#: driver -> role kind -> ``{"channels": int or list of names, "rates_hz": tuple,
#: "units": tuple, "rate_key": the role's rate field}`` of the drivers whose stream the device
#: fixes (see :func:`capability_of`)
DECLARED: dict[str, dict[str, dict[str, Any]]] = {
    "myo": {"emg": {"channels": MYO_N_EMG_CHANNELS, "rates_hz": (MYO_EMG_RATE_HZ,),
                    "units": ("int8",)},
            "imu": {"channels": list(MYO_IMU_CHANNELS), "rates_hz": (MYO_IMU_RATE_HZ,)}},
    "smart-glove": {"smart-glove": {"channels": 3, "rates_hz": (SMART_GLOVE_RATE_HZ,),
                                    "units": ("counts",)}},
    "soft-glove": {"glove": {"rates_hz": (SOFT_GLOVE_FSR_RATE_HZ,), "rate_key": "fsr_rate_hz",
                             "units": ("N",)}},
    "serial-hand": {"hand": {"rates_hz": (HAND_STATE_RATE_HZ,), "rate_key": "force_rate_hz",
                             "units": ("N",)}},
}


def capability_of(driver: str) -> Mapping[str, Any] | None:
    """The declared capability of a real input driver: ``{"kinds": ..., ...}``, ``FROM_DEVICE``
    fields for LSL and BrainFlow; None for a driver with nothing to declare (an actuator)."""
    if driver == "lsl":
        return LSL_CAPABILITY
    if driver == "brainflow":
        return BRAINFLOW_CAPABILITY
    kinds = DECLARED.get(driver)
    return None if kinds is None else {"kinds": tuple(kinds), "by_kind": kinds}


def _rate_of(spec: Any, key: str = "rate_hz") -> float | None:
    value = getattr(spec, key, None)
    return None if value is None else float(value)


def binding_problems(role: str, spec: Any, binding: Any) -> list[str]:
    """What keeps ``binding`` (a session script's ``[devices]`` entry) from serving the protocol
    role ``spec``; empty when it can, or when only the device can tell (checked at open)."""
    driver = binding.driver
    cap = capability_of(driver)
    if cap is None or spec.kind not in cap["kinds"]:
        return []
    where = f"devices.{role}: driver '{driver}'"
    if driver == "lsl":
        return _selection_problem(where, role, spec, binding)
    if driver == "brainflow":
        return _brainflow_problems(where, role, spec, binding)
    if spec.kind == "hand" and not getattr(spec, "force_sensors", None):
        return []
    offer = cap["by_kind"][spec.kind]
    problems = []
    want_ch = spec.channels if spec.kind in ("emg", "imu") else None
    have_ch = offer.get("channels")
    if want_ch is not None and have_ch is not None and want_ch != have_ch:
        n = len(have_ch) if isinstance(have_ch, list) else have_ch
        problems.append(f"{where} offers {n} channels{_names(have_ch)}; protocol role "
                        f"'{role}' ({spec.kind}) requires {_count(want_ch)}{_names(want_ch)}: "
                        f"bind a driver that serves them (lsl or brainflow, checked at open) "
                        f"or change the role's channels")
    key = offer.get("rate_key", "rate_hz")
    rate = _rate_of(spec, key)
    rates = offer.get("rates_hz")
    if rate is not None and rates and all(abs(rate - r) > 1e-9 * r for r in rates):
        problems.append(f"{where} streams at {_rates(rates)}; protocol role '{role}' "
                        f"({spec.kind}) requires {key} = {rate:g}: set {key} = "
                        f"{rates[0]:g} in the protocol or bind a driver that streams at "
                        f"{rate:g} Hz")
    units = offer.get("units")
    want_units = getattr(spec, "units", None) if spec.kind == "emg" else None
    if want_units is not None and units and want_units not in units:
        problems.append(f"{where} delivers {' or '.join(units)}; protocol role '{role}' "
                        f"(emg) requires units = {want_units!r}: set units = {units[0]!r} in "
                        "the protocol's role")
    return problems


def _count(ch: Any) -> str:
    return f"{len(ch)} channels" if isinstance(ch, list) else f"{ch} channels"


def _names(ch: Any) -> str:
    return f" ({', '.join(ch)})" if isinstance(ch, list) else ""


def _rates(rates: Any) -> str:
    return " or ".join(f"{r:g} Hz" for r in rates)


def _selection_problem(where: str, role: str, spec: Any, binding: Any) -> list[str]:
    want = spec.channels if isinstance(spec.channels, int) else len(spec.channels)
    sel = getattr(binding, "channels", None)
    if spec.kind == "emg" and sel is not None and len(sel) != want:
        return [f"{where} selects {len(sel)} channels {list(sel)}; protocol role '{role}' "
                f"({spec.kind}) requires {want}: select one stream channel per role channel"]
    if spec.kind == "smart-glove" and sel is not None and len(sel) != 3:
        return [f"{where} selects {len(sel)} channels {list(sel)}; protocol role '{role}' "
                "(smart-glove) requires 3 (index, middle, fsr)"]
    return []


def _brainflow_problems(where: str, role: str, spec: Any, binding: Any) -> list[str]:
    """The board's description (no hardware) against the role; nothing if BrainFlow is not
    installed (the driver then refuses at open)."""
    from handlab.devices.errors import DeviceError

    try:
        from handlab.devices.brainflow_board import describe_board
        d = describe_board(binding.board)
    except DeviceError as exc:
        if "not installed" in str(exc):
            return []
        return [f"devices.{role}.board: {exc}"]
    problems = _selection_problem(where, role, spec, binding)
    rate = float(spec.rate_hz)
    if abs(d["rate_hz"] - rate) > 1e-9 * rate:
        problems.append(f"{where} board {d['name']!r} samples at {d['rate_hz']:g} Hz; "
                        f"protocol role '{role}' ({spec.kind}) requires {rate:g} Hz: set the "
                        f"role's rate_hz = {d['rate_hz']:g} or bind another board")
    if spec.kind == "emg":
        n = len(d["emg_channels"])
        if getattr(binding, "channels", None) is None and n != spec.channels:
            problems.append(f"{where} board {d['name']!r} has {n} EMG channels; protocol role "
                            f"'{role}' (emg) requires {spec.channels}: select them with "
                            "channels = [...] (indices from 0 or the board's channel names)")
        if spec.units != "V":
            problems.append(f"{where} delivers volts (the board's uV scaled); protocol role "
                            f"'{role}' (emg) requires units = {spec.units!r}: set units = 'V'")
    return problems


def capability_problems(loaded: Any) -> list[str]:
    """Every binding of a loaded session (:func:`handlab.sessions.schema.load_session`) that
    cannot serve its protocol role, one sentence each, in the order of the roles.

    Examples
    --------
    A Myo bound to a 2-channel 1 kHz EMG role gives ``"devices.emg: driver 'myo' offers 8
    channels; protocol role 'emg' (emg) requires 2 channels: ..."`` and ``"devices.emg: driver
    'myo' streams at 200 Hz; protocol role 'emg' (emg) requires rate_hz = 1000: ..."``.
    """
    roles = loaded.protocol.model.roles
    out: list[str] = []
    for role, spec in roles.items():
        binding = loaded.model.devices.get(role)
        if binding is not None and binding.driver != "simulated":
            out.extend(binding_problems(role, spec, binding))
    return out
