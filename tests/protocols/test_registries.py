"""The registries a protocol names: trial kinds, their metrics, simulated worlds; strict values;
no study inferred from a protocol id or from the kinds present."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from handlab.protocols import LIBRARY_DIR
from handlab.protocols.errors import ProtocolError
from handlab.protocols.kinds import kind_for, metrics_for, trial_kinds
from handlab.protocols.kinds.base import Metric, TrialKind, register_kind
from handlab.protocols.loader import load_protocol
from handlab.protocols.schema.base import Frozen
from handlab.protocols.schema.protocol import TRIAL_KINDS, TrialSpec
from handlab.protocols.worlds import WORLDS, world_named

PACKAGES = ("models", "devices", "protocols", "sessions", "analysis")
ROOT = Path(__file__).resolve().parents[2]
LIBRARY = sorted(p.name for p in LIBRARY_DIR.glob("*.toml"))


def _variant(tmp_path: Path, name: str, *edits: tuple[str, str]) -> Path:
    text = (LIBRARY_DIR / name).read_text()
    for old, new in edits:
        assert text.count(old) == 1, f"{old!r} should occur once in {name}"
        text = text.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_kind_module_registers_its_kinds() -> None:
    kinds_dir = ROOT / "protocols" / "kinds"
    modules = {p.stem for p in kinds_dir.glob("*.py")} - {"__init__", "base"}
    by_module = {cls.__module__.rsplit(".", 1)[1] for cls in trial_kinds().values()}
    assert by_module == modules
    union = {m.model_fields["kind"].annotation.__args__[0]
             for m in TrialSpec.__origin__.__args__}
    assert union == set(trial_kinds()) == set(TRIAL_KINDS)
    for name, cls in trial_kinds().items():
        assert cls.name == name and kind_for(name) is cls
        for metric in cls.metrics.values():
            assert isinstance(metric, Metric) and metric.columns and metric.description


def test_unknown_kind_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError, match=r"kind: unknown trial kind 'track-force-level'; "
                                            r"expected one of .*Did you mean "
                                            r"'track-force-levels'\?"):
        kind_for("track-force-level")


def test_a_kind_is_registered_once_with_a_matching_spec() -> None:
    class Spec(Frozen):
        kind: str

    class Bad(TrialKind):
        name = "bad-kind"
        spec_model = Spec

        def run(self):  # pragma: no cover - never run
            raise NotImplementedError

    with pytest.raises(TypeError, match=r"Bad.spec_model must have a field kind: "
                                        r"Literal\['bad-kind'\]"):
        register_kind(Bad)
    twin = type("Twin", (kind_for("rest"),), {})
    with pytest.raises(TypeError, match=r"trial kind 'rest' is registered twice"):
        register_kind(twin)


def test_metrics_of_kinds() -> None:
    m = metrics_for(["track-force-levels"])
    assert set(m) == {"settling-time", "sse", "level-force"}
    assert m["sse"]["track-force-levels"].columns == ("sse_n2",)
    both = metrics_for(["esf-grasp", "motion-pattern-svm"])
    assert set(both["success-ratio"]) == {"esf-grasp", "motion-pattern-svm"}


@pytest.mark.parametrize("name", LIBRARY)
def test_library_protocols_name_their_world_and_metrics(name: str) -> None:
    p = load_protocol(LIBRARY_DIR / name).model
    assert p.simulation is not None and p.simulation.world in WORLDS
    served = WORLDS[p.simulation.world].serves
    assert all(r.kind in served for r in p.roles.values())
    assert p.analysis.metrics, f"{name} lists no [analysis] metrics"
    assert set(p.analysis.metrics) <= set(metrics_for(p.trial_kinds()))


def test_unknown_metric(tmp_path: Path) -> None:
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('metrics = ["settling-time", "sse", "level-force"]',
                     'metrics = ["settling-time", "sse2"]'))
    with pytest.raises(ProtocolError, match=re.escape(
            "analysis.metrics[1]: unknown metric 'sse2'; the trial kinds of this protocol "
            "(synergy-calibration, track-force-levels) offer: settling-time, sse, level-force. "
            "Did you mean 'sse'?")):
        load_protocol(path)


def test_anova_on_a_metric_not_requested(tmp_path: Path) -> None:
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('metrics = ["settling-time", "sse", "level-force"]',
                     'metrics = ["settling-time", "level-force"]'))
    with pytest.raises(ProtocolError, match=re.escape(
            "analysis.anova[1].dv: 'sse_n2' is not a column of the requested metrics; expected "
            "one of settled, settling_time_s, mean_force_n, sd_force_n")):
        load_protocol(path)


def test_unknown_world(tmp_path: Path) -> None:
    path = _variant(tmp_path, "balance.toml", ('world = "armband"', 'world = "armbnd"'))
    with pytest.raises(ProtocolError, match=re.escape(
            "simulation.world: unknown simulated world 'armbnd'; expected one of "
            f"{', '.join(WORLDS)}. Did you mean 'armband'?")):
        load_protocol(path)
    with pytest.raises(ProtocolError, match=r"simulation.world: unknown simulated world 'x'"):
        world_named("x")


def test_world_that_cannot_serve_a_role(tmp_path: Path) -> None:
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('world = "tendon-hand"', 'world = "armband"'))
    with pytest.raises(ProtocolError, match=re.escape(
            "roles.hand: the simulated world 'armband' cannot serve role 'hand' (a 'hand' role); "
            "it serves emg, imu, display roles; list the roles it serves in [simulation] roles")):
        load_protocol(path)
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('world = "tendon-hand"', 'world = "tendon-hand"\nroles = ["emg", "hnd"]'))
    with pytest.raises(ProtocolError, match=re.escape(
            "simulation.roles[1]: role 'hnd' is not declared under [roles]")):
        load_protocol(path)


@pytest.mark.parametrize("old, new, message", [
    ("levels_n = [0.2, 0.4, 0.6]", 'levels_n = [0.2, "0.4", 0.6]',
     "blocks[1].trials[0].levels_n[1]: expected a valid number; got '0.4'"),
    ("level_duration_s = 100", "level_duration_s = true",
     "blocks[1].trials[0].level_duration_s: expected a valid number; got True"),
    ("n_synergies = 2", 'n_synergies = 2.0',
     "decoder.n_synergies: expected a valid integer; got 2.0"),
    ("control_rate_hz = 100 ", 'control_rate_hz = "100" ',
     "protocol.control_rate_hz: expected a valid number; got '100'"),
])
def test_strict_values(tmp_path: Path, old: str, new: str, message: str) -> None:
    path = _variant(tmp_path, "force-level-tracking.toml", (old, new))
    with pytest.raises(ProtocolError, match=re.escape(message)):
        load_protocol(path)


def test_pairs_are_written_as_arrays(tmp_path: Path) -> None:
    p = load_protocol(LIBRARY_DIR / "force-level-tracking.toml").model
    assert p.controller.dead_zone == (-0.1, 0.1) and p.decoder.sigma_range == (-0.5, 0.5)
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ("dead_zone = [-0.1, 0.1]", 'dead_zone = [-0.1, "0.1"]'))
    with pytest.raises(ProtocolError, match=re.escape("controller.dead_zone[1]: expected a valid "
                                                      "number; got '0.1'")):
        load_protocol(path)


def _library_ids() -> list[str]:
    return [tomllib.loads((LIBRARY_DIR / n).read_text())["protocol"]["id"] for n in LIBRARY]


def test_no_protocol_id_in_library_code() -> None:
    """No code looks a study up by its protocol id: the ids stand only in protocol files and
    example session scripts. A trial kind may share its name with a protocol id ('aan-grasp'
    does) and is named where kinds are used; for such an id only a line that also speaks of a
    protocol (``protocol_id == ...``, ``trials["protocol"] == ...``) counts."""
    kinds = set(trial_kinds())
    found = []
    for pid in _library_ids():
        quoted = re.compile(rf"[\"']{re.escape(pid)}[\"']")
        for pkg in PACKAGES:
            for path in (ROOT / pkg).rglob("*.py"):
                for no, line in enumerate(path.read_text().splitlines(), 1):
                    if quoted.search(line) and (pid not in kinds or "protocol" in line):
                        found.append(f"{path.relative_to(ROOT)}:{no}: {line.strip()}")
    assert not found, "protocol ids in library code:\n" + "\n".join(found)


def test_validate_does_not_load_the_numerical_stack() -> None:
    heavy = ("scipy", "sklearn", "pandas", "statsmodels", "pingouin", "matplotlib", "bleak",
             "serial", "rerun")
    session = str(ROOT / "sessions" / "examples" / "esf-grasp-dry-run.toml")
    code = ("import sys\nfrom handlab.cli import main\n"
            f"rc = main(['validate', {session!r}])\n"
            f"rc |= main(['validate', {str(LIBRARY_DIR / 'target-acquisition.toml')!r}])\n"
            f"print('LOADED', sorted({{m.split('.')[0] for m in sys.modules}} & set({heavy!r})))\n"
            "sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "LOADED []" in out.stdout, out.stdout


def test_validate_checks_report_sections_against_kinds_and_metrics(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from handlab.cli import main

    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('metrics = ["settling-time", "sse", "level-force"]',
                     'metrics = ["settling-time", "sse"]'))
    assert main(["validate", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"handlab: error: {path}: analysis.report[0]: report section 'force-tracking' reads the "
        "metrics settling-time, sse, level-force, but [analysis] metrics does not ask for "
        "'level-force'; add it to metrics or drop the section\n")
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('report = ["force-tracking"]',
                     'report = ["force-tracking", "reach-targets"]'))
    assert main(["validate", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"handlab: error: {path}: analysis.report[1]: report section 'reach-targets' reads "
        "trials of kind 'reach-target', which this protocol does not have (its trial kinds: "
        "synergy-calibration, track-force-levels)\n")
    path = _variant(tmp_path, "force-level-tracking.toml",
                    ('report = ["force-tracking"]', 'report = ["force-trackng"]'))
    assert main(["validate", str(path)]) == 2
    assert "analysis.report[0]: unknown report section 'force-trackng'" in capsys.readouterr().err


def test_validate_says_when_a_session_runs_another_number_of_subjects(
        capsys: pytest.CaptureFixture) -> None:
    from handlab.cli import main

    assert main(["validate", str(ROOT / "sessions" / "examples" / "esf-grasp-dry-run.toml")]) == 0
    assert "   the protocol plans 2 subjects; this session runs 3\n" in capsys.readouterr().out
