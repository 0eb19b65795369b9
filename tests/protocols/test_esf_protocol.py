"""The ESF grasp-set protocol: the library file as the paper states it, and loader errors that
name the key, the bad value and what was expected."""

from __future__ import annotations

from pathlib import Path

import pytest

from handlab.protocols import LIBRARY_DIR
from handlab.protocols.errors import ProtocolError
from handlab.protocols.loader import load_protocol
from handlab.protocols.plan import expand_plan
from handlab.sessions.schema import load_session

ESF = LIBRARY_DIR / "esf-grasp-sets.toml"


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = ESF.read_text()
    assert text.count(old) == 1, old
    path = tmp_path / "esf.toml"
    path.write_text(text.replace(old, new))
    return path


def test_library_protocol_follows_the_paper() -> None:
    p = load_protocol(ESF).model
    assert [b.id for b in p.blocks] == ["nesf", "wesf", "wvm"]
    for b, cond in zip(p.blocks, ("NESF", "WESF", "WVM")):
        assert b.factors["condition"] == [cond] and b.repetitions == 500
        assert len(b.factors["object"]) == 10
        assert b.trials[0].kind == "esf-grasp" and b.trials[0].slot_s == 360   # 10 an hour
    table = {(o, s.grasp_type, s.diameter_mm, s.weight_g, s.target_grade)
             for o, s in p.objects.items()}
    assert table == {("G1", "grasp", 50, 200, 4), ("G2", "grasp", 85, 800, 6),
                     ("G3", "grasp", 45, 100, 3), ("G4", "grasp", 80, 200, 5),
                     ("G5", "grasp", 85, 750, 6), ("G6", "grasp", None, 100, 4),
                     ("G7", "grasp", None, 830, 6), ("H1", "hook", 18, 60, 2),
                     ("H2", "hook", 20, 200, 5), ("P1", "pinch", 40, 80, 2)}
    assert [(g.frequency_hz, g.duty, g.force_low, g.force_high) for g in p.esf.grades] == [
        (2, 0.0046, 0.0, 0.05), (10, 0.023, 0.05, 0.25), (20, 0.046, 0.25, 0.45),
        (40, 0.092, 0.45, 0.65), (80, 0.184, 0.65, 0.85), (120, 0.276, 0.85, None)]
    stim = p.roles["stimulator"]
    assert (stim.current_ma, stim.voltage_v, stim.latency_s, stim.carrier_hz) == (8, 20, 0.05, 1000)
    assert "not stated in the paper" in ESF.read_text()
    plan = expand_plan(p, ["S01"], 0)
    assert len(plan) == 3 * 10 * 500
    assert [e.conditions["condition"] for e in plan[::5000]] == ["NESF", "WESF", "WVM"]


def test_dry_run_script_shortens_the_schedule(examples_dir: Path) -> None:
    s = load_session(examples_dir / "esf-grasp-dry-run.toml")
    assert s.model.subjects.ids == ["sim-01", "sim-02", "amp-01"]
    assert [b.repetitions for b in s.protocol.model.blocks] == [10, 10, 10]
    assert all(b.driver == "simulated" for b in s.model.devices.values())


@pytest.mark.parametrize("bad, message", [
    ("7", r"objects\.G1\.target_grade: expected a value less than or equal to 6; got 7"),
    ("0", r"objects\.G1\.target_grade: expected a value greater than or equal to 1; got 0"),
])
def test_out_of_range_target_grade_names_the_key(tmp_path: Path, bad: str, message: str) -> None:
    path = _variant(tmp_path, "target_grade = 4\nfriction = 0.8 ",
                    f"target_grade = {bad}\nfriction = 0.8 ")
    with pytest.raises(ProtocolError, match=message) as info:
        load_protocol(path)
    assert str(path) in str(info.value)


def test_unknown_condition(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'condition = ["WESF"]', 'condition = ["WEF"]')
    with pytest.raises(ProtocolError, match=r"blocks\[1\]\.factors\.condition\[0\]: unknown "
                                            r"condition 'WEF'; expected one of NESF, WESF, WVM\. "
                                            r"Did you mean 'WESF'\?"):
        load_protocol(path)


def test_object_without_friction(tmp_path: Path) -> None:
    path = _variant(tmp_path, "friction = 0.8 ", "")
    with pytest.raises(ProtocolError, match=r"objects\.G1\.friction: required for the esf-grasp "
                                            r"trial at blocks\[0\]\.trials\[0\]"):
        load_protocol(path)


def test_slot_shorter_than_a_grasp(tmp_path: Path) -> None:
    text = ESF.read_text().replace("slot_s = 360", "slot_s = 5", 1)
    path = tmp_path / "esf.toml"
    path.write_text(text)
    with pytest.raises(ProtocolError, match=r"blocks\[0\]\.trials\[0\]: slot_s \(5\) is shorter "
                                            r"than the longest grasp \(13 s"):
        load_protocol(path)


def test_grade_table_must_be_contiguous_and_within_the_caps(tmp_path: Path) -> None:
    path = _variant(tmp_path, "force_low = 0.25\nforce_high = 0.45",
                    "force_low = 0.3\nforce_high = 0.45")
    with pytest.raises(ProtocolError, match=r"grades\[2\]\.force_low is 0\.3 but grade 2 ends at "
                                            r"0\.25; bands must be contiguous"):
        load_protocol(path)
    path = _variant(tmp_path, "frequency_hz = 120", "frequency_hz = 150")
    with pytest.raises(ProtocolError, match=r"esf\.grades\[5\]\.frequency_hz: expected a value "
                                            r"less than or equal to 120; got 150"):
        load_protocol(path)


def test_esf_roles_must_have_the_right_kind(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'stimulator = "stimulator"\nvibration',
                    'stimulator = "hand"\nvibration')
    with pytest.raises(ProtocolError, match=r"esf\.stimulator: role 'hand' is a 'prosthetic-hand' "
                                            r"role; expected a 'stimulator' role"):
        load_protocol(path)


def test_esf_protocol_without_a_display_is_refused() -> None:
    import tomllib

    from handlab.protocols.loader import parse_protocol

    text = ESF.read_text()
    data = tomllib.loads(text)
    data["esf"]["display"] = None
    with pytest.raises(ProtocolError, match=r"esf\.display: no display role given; the ESF grasp "
                                            r"trial cues the subject .* naming a role of kind "
                                            r"'display'") as info:
        parse_protocol(data, text, "esf-no-display.toml")
    assert "esf-no-display.toml" in str(info.value)


def test_esf_display_must_name_a_display_role(tmp_path: Path) -> None:
    path = _variant(tmp_path, 'display = "screen"', 'display = "emg"')
    with pytest.raises(ProtocolError, match=r"esf\.display: role 'emg' is a 'emg' role; expected "
                                            r"a 'display' role"):
        load_protocol(path)


def test_wvm_schedule_is_marked_as_not_stated_in_the_paper() -> None:
    text = ESF.read_text()
    wvm = text[text.index('id = "wvm"'):]
    assert "repetitions = 500               # not stated in the paper" in wvm.splitlines()[3]
    assert "WVM: 500 grasps of every object, after WESF: not stated in the paper" in text
