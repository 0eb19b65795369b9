"""Bad inputs through the command line, in-process: every wrong protocol, session script, file or
option ends with exit status 1 or 2, one error line on stderr that names the problem (and the
file, for a file), no traceback and no exception out of ``handlab.cli.main``.

The property tests draw their cases from :mod:`tests.campaigns.bad_inputs` (mutations of the
library protocols and example sessions that the schema must refuse, files that are not
protocols, bad option values); ``python -m tests.campaigns.bad_inputs`` runs many more. The
regressions below are the inputs an earlier campaign found accepted or hanging.
"""

from __future__ import annotations

import random
import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handlab.protocols import LIBRARY_DIR
from handlab.sessions import EXAMPLES_DIR
from tests.campaigns.bad_inputs import (CLI_COMMANDS, FILE_KINDS, OPS, Case, Outcome,
                                        build_case, problems, run_case, warm_up)

# time is not judged here (see the campaign's hang count); a case running a minute is stopped
_KILL_S = 60.0
_SETTINGS = settings(max_examples=40, deadline=None, database=None,
                     suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module", autouse=True)
def _imports_loaded() -> None:
    """Each command's first call imports its stack (pandas and the statistics for stats)."""
    warm_up()


def _check(case: Case, outcome: Outcome) -> None:
    assert problems(case, outcome, hang_s=None) == []
    assert outcome.code in (1, 2), (case.note, outcome.stdout, outcome.stderr)
    errors = [line for line in outcome.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, outcome.stderr
    assert re.search(r"error: \S{2,}", errors[0]), errors[0]
    if not case.category.startswith("cli:"):   # a file's problem names the file
        assert errors[0].startswith(f"handlab: error: {case.argv[1]}: "), errors[0]


def _one(rng: random.Random, category: str) -> None:
    with tempfile.TemporaryDirectory(prefix="handlab-bad-") as tmp:
        case = build_case(rng, category, Path(tmp), must_fail_only=True)
        _check(case, run_case(case.argv, _KILL_S))
        if case.then_run:                       # the runner refuses what validate refused
            run = Case(category, ["run", *case.argv[1:]], True, case.note)
            _check(run, run_case(run.argv, _KILL_S))


@_SETTINGS
@given(rng=st.randoms(use_true_random=False), op=st.sampled_from(OPS))
def test_mutated_library_protocols_are_refused(rng, op) -> None:
    _one(rng, f"protocol:{op}")


@_SETTINGS
@given(rng=st.randoms(use_true_random=False), op=st.sampled_from(OPS))
def test_mutated_session_scripts_are_refused_by_validate_and_run(rng, op) -> None:
    _one(rng, f"session:{op}")


@settings(max_examples=25, deadline=None, database=None)
@given(rng=st.randoms(use_true_random=False), kind=st.sampled_from(FILE_KINDS))
def test_files_that_are_not_protocols(rng, kind) -> None:
    _one(rng, f"file:{kind}")


@settings(max_examples=40, deadline=None, database=None)
@given(rng=st.randoms(use_true_random=False), command=st.sampled_from(CLI_COMMANDS))
def test_bad_command_line_options(rng, command) -> None:
    _one(rng, f"cli:{command}")


# --------------------------------------------------------------------------- regressions


def _validate(path: Path) -> Outcome:
    outcome = run_case(["validate", str(path)])
    assert outcome.exception is None and "Traceback" not in outcome.stderr, outcome
    return outcome


def _edited(tmp_path: Path, source: Path, *edits: tuple[str, str]) -> Path:
    text = source.read_text()
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp_path / source.name
    path.write_text(text)
    return path


def test_huge_repetitions_are_refused_not_expanded(tmp_path) -> None:
    path = _edited(tmp_path, LIBRARY_DIR / "force-level-tracking.toml",
                   ("repetitions = 1\n", "repetitions = 1180591620717411303424\n"))
    outcome = _validate(path)
    assert (outcome.code, outcome.stderr) == (2, (
        f"handlab: error: {path}: blocks[1].repetitions: expected a value less than or equal "
        "to 10000; got 1180591620717411303424\n"))


_INFINITE = [  # (old, new, key path): the rates and durations a campaign found accepted
    ("control_rate_hz = 100 ", "control_rate_hz = inf ", "protocol.control_rate_hz"),
    ("rate_hz = 1000\n", "rate_hz = inf\n", "roles.emg.rate_hz"),
    ("force_rate_hz = 100 ", "force_rate_hz = inf ", "roles.hand.force_rate_hz"),
    ("period_s = 1.0\n\n[roles.screen]", "period_s = inf\n\n[roles.screen]",
     "roles.vibration.period_s"),
    ("level_duration_s = 100", "level_duration_s = inf", "blocks[1].trials[0].level_duration_s"),
    ("grasp_timeout_s = 30", "grasp_timeout_s = inf", "blocks[1].trials[0].grasp_timeout_s"),
    ("rest_after_s = 600 ", "rest_after_s = inf ", "blocks[1].rest_after_s"),
    ("open_s = 2.0", "open_s = inf", "blocks[0].trials[0].open_s"),
    ("sse_sample_rate_hz = 100 ", "sse_sample_rate_hz = inf ", "analysis.sse_sample_rate_hz"),
    ("window_s = 0.2 }", "window_s = inf }", "signal.emg.steps[2].window_s"),
]


@pytest.mark.parametrize(("old", "new", "key"), _INFINITE, ids=[k for _, _, k in _INFINITE])
def test_infinite_rates_and_durations_are_refused(tmp_path, old, new, key) -> None:
    path = _edited(tmp_path, LIBRARY_DIR / "force-level-tracking.toml", (old, new))
    outcome = _validate(path)
    assert (outcome.code, outcome.stderr) == (
        2, f"handlab: error: {path}: {key}: expected a finite number; got inf\n")


def _session(tmp_path: Path, *edits: tuple[str, str], append: str = "") -> Path:
    source = EXAMPLES_DIR / "force-tracking-dry-run.toml"
    protocol = LIBRARY_DIR / "force-level-tracking.toml"
    path = _edited(tmp_path, source, ('protocol = "../../protocols/library/force-level-tracking'
                                      '.toml"', f'protocol = "{protocol}"'), *edits)
    path.write_text(path.read_text() + append)
    return path


@pytest.mark.parametrize(("edits", "append", "message"), [
    ((), "\n[safety]\nmax_lateness_s = inf\n",
     "safety.max_lateness_s: expected a finite number; got inf"),
    ((), "\n[safety]\ninput_silence_s = true\n",
     "safety.input_silence_s: expected a number of seconds > 0, not true or false; got True"),
    ((("seed = 20190701", "seed = true"),), "",
     "session.seed: expected an integer >= 0, not true or false; got True"),
    ((('hand = { driver = "simulated" }',
       'hand = { driver = "simulated", limits = { max_joint_velocity_rad_s = "5" } }'),), "",
     "devices.hand.limits.max_joint_velocity_rad_s: expected a number, not a string; got '5'"),
    ((('hand = { driver = "simulated" }',
       'hand = { driver = "simulated", limits = { max_joint_velocity_rad_s = true } }'),), "",
     "devices.hand.limits.max_joint_velocity_rad_s: expected a number, not true or false; "
     "got True"),
], ids=["lateness-inf", "silence-true", "seed-true", "limit-string", "limit-true"])
def test_session_numbers_that_are_not_numbers(tmp_path, edits, append, message) -> None:
    path = _session(tmp_path, *edits, append=append)
    for argv in (["validate", str(path)], ["run", str(path)]):
        outcome = run_case(argv)
        assert (outcome.exception, outcome.code, outcome.stderr) == (
            None, 2, f"handlab: error: {path}: {message}\n")


def test_a_library_reference_cannot_leave_the_library(tmp_path) -> None:
    path = _session(tmp_path)
    text = path.read_text()
    path.write_text(re.sub(r'protocol = "[^"]*"',
                           'protocol = "library:../../sessions/examples/balance-dry-run"', text,
                           count=1))
    outcome = _validate(path)
    assert outcome.code == 2
    assert outcome.stderr.startswith(
        f"handlab: error: {path}: session.protocol: 'library:../../sessions/examples/"
        "balance-dry-run' does not name a library protocol")
    assert "the library has: aan-grasp, balance," in outcome.stderr
