"""Whatever stream of commands a protocol or controller sends, what reaches the hardware side
of each actuator stays inside the limits the session script configured (hypothesis-generated
command streams through the rig's devices, the same objects the trial kinds use)."""

from __future__ import annotations

import math
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from handlab.sessions.rig import SessionRig
from handlab.sessions.schema import load_session

ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                      st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e308, -1e308]))


def _rig(short_session, tmp: Path, protocol: str, devices: str) -> SessionRig:
    loaded = load_session(short_session.library(tmp / "streams.toml",
                                                protocol.removesuffix(".toml"), devices))
    return SessionRig(loaded.protocol.model, dict(loaded.model.devices), 0)


def _spy(device, method: str) -> list:
    sent: list = []
    setattr(device, method, lambda value: sent.append(value))
    return sent


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(ANY_FLOAT, min_size=3, max_size=3), min_size=1, max_size=40),
       st.floats(0.5, 30.0))
def test_glove_force_stream_never_exceeds_the_session_cap(tmp_path_factory, short_session, stream,
                                                          cap):
    rig = _rig(short_session, tmp_path_factory.mktemp("g"), "aan-grasp.toml", f"""\
        emg = {{ driver = "simulated" }}
        screen = {{ driver = "simulated" }}
        glove = {{ driver = "simulated", limits = {{ max_finger_force_n = {cap!r} }} }}
        """)
    glove = rig.devices["glove"]
    sent = _spy(glove, "_write_forces")
    for command in stream:
        glove.command_forces(command)
    rig.safe_state()
    assert len(sent) == len(stream) + 1
    for forces in sent:
        assert all(math.isfinite(f) and 0.0 <= f <= cap for f in forces)
    assert sent[-1] == [0.0, 0.0, 0.0]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(ANY_FLOAT, min_size=15, max_size=15), min_size=1, max_size=30),
       st.lists(ANY_FLOAT, min_size=1, max_size=30), st.floats(0.1, 5.0), st.floats(0.05, 1.0))
def test_hand_and_vibration_streams_stay_inside_their_limits(tmp_path_factory, short_session,
                                                            hand_stream, vib_stream, vmax, on_max):
    rig = _rig(short_session, tmp_path_factory.mktemp("h"), "force-level-tracking.toml", f"""\
        emg = {{ driver = "simulated" }}
        hand = {{ driver = "simulated", limits = {{ max_joint_velocity_rad_s = {vmax!r} }} }}
        vibration = {{ driver = "simulated", limits = {{ max_on_s = {on_max!r} }} }}
        screen = {{ driver = "simulated" }}
        """)
    hand, vib = rig.devices["hand"], rig.devices["vibration"]
    joints = _spy(hand, "_write_joint_velocity")
    pulses = _spy(vib, "_write_vibrate")
    for i in range(max(len(hand_stream), len(vib_stream))):
        if i < len(hand_stream):
            hand.command_joint_velocity(hand_stream[i])
        if i < len(vib_stream):
            vib.vibrate(vib_stream[i])
    rig.safe_state()
    assert all(math.isfinite(v) and abs(v) <= vmax for q in joints for v in q)
    assert joints[-1] == [0.0] * 15
    # the protocol's 1 s cue period can only make the cap stricter
    assert all(0.0 <= p <= min(on_max, 1.0) for p in pulses)


def _esf_rig(short_session, tmp: Path, extra_limits: str = "") -> SessionRig:
    return _rig(short_session, tmp, "esf-grasp-sets.toml", f"""\
        emg = {{ driver = "simulated" }}
        hand = {{ driver = "simulated", limits = {{ max_torque_nm = 0.9 }} }}
        screen = {{ driver = "simulated" }}
        stimulator = {{ driver = "simulated", limits = {{ max_current_ma = 5.0{extra_limits} }} }}
        vibration = {{ driver = "simulated" }}
        """)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-2, 4), ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT),
                min_size=1, max_size=40),
       st.lists(st.lists(ANY_FLOAT, min_size=3, max_size=3), min_size=1, max_size=20))
def test_stimulator_and_prosthetic_hand_streams_stay_inside_the_session_caps(
        tmp_path_factory, short_session, stim_stream, hand_stream):
    from handlab.devices.base import DeviceError

    rig = _esf_rig(short_session, tmp_path_factory.mktemp("e"))
    stim, hand = rig.devices["stimulator"], rig.devices["hand"]
    pulses = _spy(stim, "_write_channel")
    closes = _spy(hand, "_write_close")
    for ch, f, d, i, v in stim_stream:
        try:
            stim.request(ch, f, d, i, v)
        except DeviceError:        # an unknown channel is refused, nothing is sent for it
            assert not 0 <= ch < 3
    for torques in hand_stream:
        hand.close_fingers(torques)
    rig.safe_state()
    for c in pulses:
        assert 0.0 <= c.frequency_hz <= 120.0 and 0.0 <= c.duty <= 0.3
        assert 0.0 <= c.current_ma <= 5.0 and 0.0 <= c.voltage_v <= 20.0
    assert [c.frequency_hz for c in pulses[-3:]] == [0.0, 0.0, 0.0]   # safe: all off
    assert all(0.0 <= x <= 0.9 for t in closes for x in t) and closes[-1] == [0.0] * 3


def test_command_rate_limits_from_the_session_script(tmp_path, short_session) -> None:
    from handlab.devices.clock import SimulatedClock

    rig = _rig(short_session, tmp_path, "aan-grasp.toml", """\
        emg = { driver = "simulated" }
        screen = { driver = "simulated" }
        glove = { driver = "simulated", limits = { max_finger_force_n = 4, min_command_interval_s = 0.1 } }
        """)
    clock = SimulatedClock(0.0)
    rig.clock = clock
    glove = rig.devices["glove"]
    sent = _spy(glove, "_write_forces")
    results = []
    for k in range(5):                                  # commands every 50 ms
        results.append(glove.command_forces([1.0 + k, 0.0, 0.0]))
        clock.advance(0.05)
    assert sent == [[1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
    assert results[1] == [1.0, 0.0, 0.0]                # what the glove keeps doing
    assert glove.rate_limited == 2
    rig.safe_state()                                    # never rate-limited
    assert sent[-1] == [0.0, 0.0, 0.0]

    erig = _esf_rig(short_session, tmp_path, ", min_command_interval_s = 0.2")
    eclock = SimulatedClock(0.0)
    erig.clock = eclock
    stim = erig.devices["stimulator"]
    first = stim.set_grades([3, 3, 3])                  # each channel has its own limit
    assert [c.frequency_hz for c in first] == [20.0, 20.0, 20.0]
    eclock.advance(0.1)
    assert [c.frequency_hz for c in stim.set_grades([6, 6, 6])] == [20.0, 20.0, 20.0]
    eclock.advance(0.1)
    assert [c.frequency_hz for c in stim.set_grades([6, 6, 6])] == [120.0, 120.0, 120.0]
