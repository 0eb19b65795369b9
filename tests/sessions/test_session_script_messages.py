"""Session scripts: the id rules in words, and numbers that are not numbers (sessions.schema).

Each message is asserted word for word, after the script's path, as ``handlab validate`` and
``handlab run`` print it.
"""

from __future__ import annotations

import re

import pytest

from handlab.protocols.errors import ProtocolError
from handlab.sessions.schema import SUBJECT_ID_PATTERN, load_session, role_limits

SESSION_ID_RULE = ("use lower-case letters, digits, '-' and '_', starting with a letter or digit, "
                   "at most 64 characters")
SUBJECT_ID_RULE = ("use a pseudonymous code, not a name: up to 8 letters, an optional '-' or '_', "
                   "then 1 to 6 digits, such as 'S01' or 'sim-03' (unlike a session id, it must "
                   "end in digits and may use upper-case letters)")


def _fails_with(path, message: str) -> None:
    with pytest.raises(ProtocolError, match="^" + re.escape(f"{path}: {message}") + "$"):
        load_session(path)


@pytest.mark.parametrize(("edit", "message"), [
    (('id = "short-run"', 'id = "Pilot 1"'), f"session.id: {SESSION_ID_RULE}; got 'Pilot 1'"),
    (('id = "short-run"', 'id = "short_run"'), None),
    (('id = "short-run"', 'id = "-run"'), f"session.id: {SESSION_ID_RULE}; got '-run'"),
    (('id = "short-run"', f'id = "{"r" * 64}"'), None),
    (('id = "short-run"', f'id = "{"r" * 65}"'),
     f"session.id: {SESSION_ID_RULE}; got '{'r' * 65}'"),
    (('study = "force-level-tracking"', 'study = "Force"'),
     f"session.study: {SESSION_ID_RULE}; got 'Force'"),
], ids=["space-and-capital", "underscore-ok", "leading-dash", "64-ok", "65-characters",
        "study-capital"])
def test_session_id_rule_in_words(tmp_path, short_session, edit, message) -> None:
    path = short_session.write(tmp_path, edits=[edit])
    if message is None:
        load_session(path)
    else:
        _fails_with(path, message)


@pytest.mark.parametrize(("subject", "index", "ok"), [
    ("John Smith", 0, False), ("Alice", 1, False), ("S01", 0, True), ("sim_03", 1, True),
    ("P-123456", 0, True), ("S1234567", 0, False), ("Subjectss1", 1, False), ("s01\n", 0, False),
])
def test_subject_id_rule_in_words(tmp_path, short_session, subject, index, ok) -> None:
    old = '"sim-01"' if index == 0 else '"sim-02"'
    path = short_session.write(tmp_path, edits=[(old, repr(subject).replace("'", '"'))])
    if ok:
        assert subject in load_session(path).model.subjects.ids
    else:
        _fails_with(path, f"subjects.ids[{index}]: {SUBJECT_ID_RULE}; got {subject!r}")


def test_the_subject_rule_in_words_is_the_pattern() -> None:
    assert re.fullmatch(SUBJECT_ID_PATTERN, "sim-03") and re.fullmatch(SUBJECT_ID_PATTERN, "S01")
    assert not re.fullmatch(SUBJECT_ID_PATTERN, "Alice")


@pytest.mark.parametrize(("edit", "append", "message"), [
    (("seed = 7", "seed = true"), "",
     "session.seed: expected an integer >= 0, not true or false; got True"),
    (("seed = 7", "seed = false"), "",
     "session.seed: expected an integer >= 0, not true or false; got False"),
    (("seed = 7", 'seed = "7"'), "",
     "session.seed: expected an integer >= 0, not a string; got '7'"),
    (None, "\n[safety]\ninput_silence_s = true\n",
     "safety.input_silence_s: expected a number of seconds > 0, not true or false; got True"),
    (None, '\n[safety]\nmax_lateness_s = "0.1"\n',
     "safety.max_lateness_s: expected a number of seconds > 0, not a string; got '0.1'"),
    (('hand = { driver = "simulated" }',
      'hand = { driver = "simulated", limits = { max_joint_velocity_rad_s = true } }'), "",
     "devices.hand.limits.max_joint_velocity_rad_s: expected a number, not true or false; "
     "got True"),
    (None, "\n[schedule]\nrepetitions = { force-tracking = true }\n",
     "schedule.repetitions.force-tracking: expected a positive integer, not true or false; "
     "got True"),
], ids=["seed-true", "seed-false", "seed-string", "silence-true", "lateness-string",
        "limit-true", "repetitions-true"])
def test_booleans_and_strings_are_not_numbers(tmp_path, short_session, edit, append,
                                              message) -> None:
    path = short_session.write(tmp_path, edits=[edit] if edit else [], append=append)
    _fails_with(path, message)


def test_a_refused_limit_names_the_binding(tmp_path, short_session) -> None:
    path = short_session.write(tmp_path, edits=[(
        'hand = { driver = "simulated" }',
        'hand = { driver = "simulated", limits = { max_joint_velocity_rad_s = -1 } }')])
    _fails_with(path, "devices.hand.limits: max_joint_velocity_rad_s must be a positive number; "
                      "got -1")


@pytest.mark.parametrize(("role", "limits", "message"), [
    (None, {"max_duty": 1.5},
     "limits of a 'stimulator' role: max_duty is a fraction of the cycle (at most 1); got 1.5"),
    ("stim", {"max_duty": 1.5},
     "devices.stim.limits: max_duty is a fraction of the cycle (at most 1); got 1.5"),
    ("stim", {"max_dutty": 0.2},
     "devices.stim.limits: unknown limit 'max_dutty' for a 'stimulator' role; expected one of "
     "max_current_ma, max_voltage_v, max_frequency_hz, max_duty, min_command_interval_s. "
     "Did you mean 'max_duty'?"),
])
def test_role_limits_raises_protocol_errors(role, limits, message) -> None:
    with pytest.raises(ProtocolError, match="^" + re.escape(message) + "$"):
        role_limits("stimulator", limits, role)


def test_role_limits_of_a_kind_without_limits() -> None:
    assert role_limits("display", {}) is None
    with pytest.raises(ProtocolError, match=r"^a 'display' role has no safety limits to set; "
                                            r"got \['x'\]$"):
        role_limits("display", {"x": 1})


def test_a_simulated_binding_needs_the_protocols_world(tmp_path, short_session) -> None:
    path = short_session.write(tmp_path)
    proto = tmp_path / "short-protocol.toml"
    text = proto.read_text()
    sim = '[simulation]                   # the simulated world of dry runs ' \
          '(handlab.protocols.worlds)\nworld = "tendon-hand"\n'
    assert text.count(sim) == 1
    proto.write_text(text.replace(sim, ""))
    _fails_with(path, "devices.emg: driver 'simulated' needs a simulated world, but protocol "
                      "'force-level-tracking' has no [simulation] section; bind a real driver or "
                      "add [simulation] world = \"...\" to the protocol")
    proto.write_text(text.replace(sim, sim + 'roles = ["emg", "hand", "vibration"]\n'))
    _fails_with(path, "devices.screen: driver 'simulated' is not available for role 'screen': "
                      "the protocol's simulated world 'tendon-hand' serves only the roles emg, "
                      "hand, vibration; bind a real driver")


def test_a_rig_without_a_world_says_so(library_dir) -> None:
    from handlab.protocols.loader import parse_protocol, read_toml
    from handlab.sessions.rig import SessionRig

    data, text = read_toml(library_dir / "force-level-tracking.toml")
    data.pop("simulation")
    model = parse_protocol(data, text, "p.toml").model
    rig = SessionRig.__new__(SessionRig)          # only the world lookup is exercised
    rig.protocol, rig.world = model, None
    with pytest.raises(ProtocolError, match=re.escape(
            "protocol 'force-level-tracking' has no [simulation] world, so its roles cannot be "
            "simulated")):
        rig.cohort(["sim-01"], 0)
