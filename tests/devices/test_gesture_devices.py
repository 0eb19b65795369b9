"""Smart glove and gripper roles, their simulated drivers, the cohort and the protocol checks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from handlab.devices.base import DeviceError, GripperOutput
from handlab.devices.safety import GripperLimits
from handlab.devices.sim.drivers import WorldHolder
from handlab.devices.sim.smart_glove import (SimGripper, SimSmartGlove, SmartGloveWorld,
                                     smart_glove_cohort)
from handlab.devices.smart_glove import parse_line
from handlab.protocols.errors import ProtocolError
from handlab.protocols.loader import load_protocol

SEED = 20220801


@pytest.fixture
def world() -> SmartGloveWorld:
    return SmartGloveWorld(smart_glove_cohort(["S01"], SEED)[0], [SEED, 0, 0], rate_hz=50.0)


def _gripper(limit_s: float = 0.5, safe: str = "hold") -> tuple[SimGripper, WorldHolder]:
    h = WorldHolder()
    return SimGripper("gripper", h, GripperLimits(min_interval_s=limit_s), safe), h


@pytest.mark.parametrize("name", ["opne", "grab", "", "OPEN", None, 3])
def test_gripper_rejects_unknown_commands(name: object) -> None:
    g, _ = _gripper()
    with pytest.raises(DeviceError, match=r"gripper: unknown gripper command .*; expected one of "
                                          r"'open', 'close', 'release'"):
        g.command(name, 0.0)  # type: ignore[arg-type]
    assert g.received == ["hold"] and g.log == []     # stopped where it is, then refused


@pytest.mark.parametrize("t", [math.nan, math.inf, "soon", None])
def test_gripper_rejects_a_bad_time(t: object) -> None:
    g, _ = _gripper()
    with pytest.raises(DeviceError, match="is not a finite number of seconds"):
        g.command("open", t)  # type: ignore[arg-type]
    assert g.received == ["hold"] and g.log == []


def test_gripper_rate_limit() -> None:
    g, _ = _gripper(limit_s=0.5)
    assert g.command("close", 10.0) is True
    assert g.command("open", 10.2) is False          # 0.2 s after the last one sent
    assert g.command("open", 10.49) is False
    assert g.command("release", 10.5) is True        # exactly the limit: allowed
    assert g.command("open", 10.8) is False          # counted from the last *sent* command
    assert g.received == ["close", "release"]
    assert g.drain_log() == [(10.0, "close", "sent"), (10.2, "open", "rate-limited"),
                             (10.49, "open", "rate-limited"), (10.5, "release", "sent"),
                             (10.8, "open", "rate-limited")]
    assert g.log == []


@pytest.mark.parametrize("safe, sent", [("hold", "hold"), ("open", "open")])
def test_gripper_safe_state_is_configured_and_never_rate_limited(safe: str, sent: str) -> None:
    g, h = _gripper(limit_s=10.0, safe=safe)
    h.world = SmartGloveWorld(smart_glove_cohort(["S01"], 1)[0], [1], rate_hz=50.0)
    g.command("close", 0.0)
    g.safe_state()
    g.safe_state()
    assert g.received == ["close", sent, sent]
    assert [c for _, c in h.world.gripper_log] == ["close", sent, sent]
    assert g.state == ("closed" if safe == "hold" else "open")


def test_gripper_configuration_errors() -> None:
    with pytest.raises(DeviceError, match=r"'safe_state' parameter.*'hold', 'open', but got "
                                          r"'shut' instead"):
        SimGripper("gripper", WorldHolder(), GripperLimits(), "shut")
    with pytest.raises(ValueError, match=r"min_interval_s must be a number >= 0; got -1"):
        GripperLimits(min_interval_s=-1)
    assert issubclass(SimGripper, GripperOutput)


def test_simulated_glove_prints_real_lines_and_parses_them(world: SmartGloveWorld) -> None:
    h = WorldHolder()
    h.world = world
    glove = SimSmartGlove("glove", h, 50.0)
    world.advance(1.0)
    raw = world.drain_bytes()
    lines = raw.split(b"\r\n")
    assert lines[-1] == b"" and len(lines) == 51
    samples = [parse_line(x) for x in lines[:-1]]
    assert [s.seq for s in samples] == list(range(50))
    assert samples[-1].t_ms == 1000
    world.advance(2.0)
    blk = glove.read()
    assert blk.data.shape == (50, 3)
    np.testing.assert_allclose(blk.t_s, 1.0 + np.arange(1, 51) / 50.0)
    assert glove.rejected_lines == 0 and glove.lost_samples == 0


def _hold(world: SmartGloveWorld, cue: str, seconds: float = 3.0) -> np.ndarray:
    world.drain_bytes()
    world.show(cue=cue)
    world.advance(world.t + seconds)
    codes = np.array([parse_line(x)[2:] for x in world.drain_bytes().split(b"\r\n")[:-1]])
    return codes[-50:].mean(axis=0)


def test_gestures_move_the_sensors(world: SmartGloveWorld) -> None:
    relaxed = _hold(world, "calibrate:relaxed")
    fist = _hold(world, "calibrate:fist")
    pinch = _hold(world, "calibrate:pinch")
    assert (fist[:2] < relaxed[:2] - 150).all()        # bending lowers the flex codes (eq. 1)
    assert relaxed[2] < 20 and fist[2] < 60            # thumb outside the fist: FSR unloaded
    assert pinch[2] > 200                              # pinch loads the FSR (eq. 2)


def test_cohort_is_seeded_per_subject_index() -> None:
    three = smart_glove_cohort(["S01", "S02", "S03"], SEED)
    again = smart_glove_cohort(["S01", "S02"], SEED)
    assert three[:2] == again
    assert three[0].relaxed_curl != three[1].relaxed_curl
    assert smart_glove_cohort(["S01"], SEED + 1)[0] != three[0]
    for p in three:
        assert sum(p.pinch_fingers_p) == pytest.approx(1.0)
        # a relaxed hand is held at no target: its hold-to-hold spread is the widest
        assert p.relaxed_sd > 2 * p.fist_sd


def _lines(world: SmartGloveWorld, cue: str, seconds: float = 3.0) -> bytes:
    world.show(cue=cue)
    world.advance(world.t + seconds)
    return world.drain_bytes()


@pytest.mark.parametrize("gesture", ["relaxed", "fist", "pinch"])
def test_the_user_does_not_know_training_from_trials(gesture: str) -> None:
    """The same hand, seeded alike, makes the same samples after a training cue and a trial
    cue: the posture of a gesture has one distribution in both phases."""
    profile = smart_glove_cohort(["S01", "S02"], SEED)[1]
    a = SmartGloveWorld(profile, [SEED, 1, 7], rate_hz=50.0)
    b = SmartGloveWorld(profile, [SEED, 1, 7], rate_hz=50.0)
    for _ in range(3):
        assert _lines(a, f"calibrate:{gesture}") == _lines(b, f"gesture:{gesture}")
        assert _lines(a, "rest") == _lines(b, "rest")


def test_relaxed_curl_is_a_trait_with_a_wide_spread() -> None:
    """Relaxed holds of one user scatter around the user's mean curl; a user who relaxes with
    a slight bend flexes the strips more, on average, than one who relaxes nearly straight."""
    import dataclasses

    base = smart_glove_cohort(["S01"], SEED)[0]
    straight = dataclasses.replace(base, relaxed_curl=0.05, relaxed_sd=0.15)
    bent = dataclasses.replace(base, relaxed_curl=0.35, relaxed_sd=0.15)
    means = {}
    for name, prof in (("straight", straight), ("bent", bent)):
        holds = []
        for k in range(30):
            w = SmartGloveWorld(prof, [SEED, 0, k], rate_hz=50.0)
            holds.append(_hold(w, "gesture:relaxed")[:2].mean())
        means[name] = np.array(holds)
    assert means["bent"].mean() < means["straight"].mean() - 100   # more bend, lower codes
    assert means["bent"].std() > 30                                 # holds differ widely


def _edited(tmp_path: Path, library_dir: Path, old: str, new: str) -> Path:
    text = (library_dir / "gesture-elm.toml").read_text()
    assert text.count(old) == 1, old
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new))
    return path


def test_library_protocol_loads(library_dir: Path) -> None:
    p = load_protocol(library_dir / "gesture-elm.toml").model
    assert p.gesture.gestures == ["relaxed", "fist", "pinch"]
    assert p.roles["glove"].kind == "smart-glove" and p.roles["gripper"].kind == "gripper"
    rec = next(b for b in p.blocks if b.id == "recognition")
    assert rec.repetitions == 50 and rec.order == "fixed"


@pytest.mark.parametrize("old, new, match", [
    ('factors = { gesture = ["relaxed", "fist", "pinch"] }',
     'factors = { gesture = ["relaxed", "fits", "pinch"] }',
     r"blocks\[1\]\.factors\.gesture\[1\]: unknown gesture 'fits'; .*Did you mean 'fist'\?"),
    ('input = "glove"', 'input = "screen"',
     r"gesture\.input: role 'screen' is a 'display' role; expected a 'smart-glove' role"),
    ('output = "gripper"', 'output = "grip"',
     r"gesture\.output: role 'grip' is not declared under \[roles\].*Did you mean 'gripper'\?"),
    ('handover_release_on = "pinch"', 'handover_release_on = "wave"',
     r"gesture 'wave' \(in commands or handover_release_on\) is not one of gestures"),
    ('kind = "gesture"\n', 'kind = "gesture"\ngesture = "wave"\n',
     r"blocks\[1\]\.trials\[0\]\.gesture: unknown gesture 'wave'"),
    ('rate_hz = 50                         #', 'rate_hz = 0 #', r"roles\.glove\.rate_hz: expected a value greater than 0"),
    ('flex_adc_bits = 12', 'flex_adc_bits = 16', r"roles\.glove\.flex_adc_bits"),
])
def test_protocol_errors_name_the_key(tmp_path: Path, library_dir: Path, old: str, new: str,
                                      match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        load_protocol(_edited(tmp_path, library_dir, old, new))


def test_gesture_trials_need_the_gesture_section(tmp_path: Path, library_dir: Path) -> None:
    text = (library_dir / "gesture-elm.toml").read_text()
    start, end = text.index("[gesture]"), text.index("[[blocks]]")
    path = tmp_path / "p.toml"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(ProtocolError, match=r"blocks\[0\]\.trials\[0\]: a gesture-calibration "
                                            r"trial needs a \[gesture\] section"):
        load_protocol(path)


@pytest.mark.parametrize("safe", ["hold", "open"])
def test_rig_builds_the_simulated_glove_world(tmp_path: Path, examples_dir: Path,
                                              safe: str) -> None:
    from handlab.sessions.rig import SessionRig
    from handlab.sessions.schema import load_session

    text = (examples_dir / "gesture-elm-dry-run.toml").read_text()
    text = text.replace('"../../protocols/library/gesture-elm.toml"', '"library:gesture-elm"')
    text = text.replace('safe = "hold"', f'safe = "{safe}"')
    path = tmp_path / "s.toml"
    path.write_text(text)
    loaded = load_session(path)
    rig = SessionRig(loaded.protocol.model, dict(loaded.model.devices), 5)
    assert isinstance(rig.devices["glove"], SimSmartGlove)
    assert isinstance(rig.devices["gripper"], SimGripper)
    assert rig.devices["gripper"].safe_mode == safe
    profiles = rig.cohort(["S01", "S02"], 5)
    assert profiles == smart_glove_cohort(["S01", "S02"], 5)
    rig.start_attempt(profiles[1], 1, 7, origin_s=12.0)
    assert isinstance(rig.holder.world, SmartGloveWorld)
    rig.sync(13.0)
    blk = rig.devices["glove"].read()
    assert len(blk) == 50 and blk.t_s[0] == pytest.approx(12.02)
    rig.safe_state()
    assert rig.devices["gripper"].received == [safe]
