"""Simulated populations: seeding per subject, identity, resumption and parallel engines."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from handlab.analysis.power import ROWS_FILE, write_subject_rows
from handlab.sessions.errors import RunError
from handlab.sessions.population import (POPULATION_FILE, population_identity,
                                         simulate_population, subject_folder, subject_id,
                                         subject_script, subject_seed)
from handlab.sessions.schema import load_session

N_SUBJECTS = 4


def _tiny_session(short_session, folder: Path) -> Path:
    """The short force-tracking session with 5 s levels and 1 s rests (fast populations)."""
    folder.mkdir(parents=True, exist_ok=True)
    proto = folder / "short-protocol.toml"
    text = short_session.replace_once(short_session.library_protocol.read_text(),
                                      "level_duration_s = 100", "level_duration_s = 5")
    proto.write_text(short_session.replace_once(text, "rest_after_s = 600", "rest_after_s = 1"))
    path = folder / "session.toml"
    path.write_text(short_session.replace_once(short_session.template.read_text(),
                                               "@PROTOCOL@", str(proto)))
    return path


@pytest.fixture(scope="module")
def tiny(short_session, tmp_path_factory) -> Path:
    return _tiny_session(short_session, tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def one_worker(tiny: Path, tmp_path_factory) -> Path:
    """A population of 4 subjects simulated by one local worker process."""
    folder = tmp_path_factory.mktemp("pop1") / "population"
    summary = simulate_population(tiny, folder, N_SUBJECTS, workers=1, after=write_subject_rows)
    assert summary.simulated == list(range(N_SUBJECTS))
    return folder


def _rows(folder: Path) -> list[pd.DataFrame]:
    return [pd.read_csv(subject_folder(folder, i) / ROWS_FILE) for i in range(N_SUBJECTS)]


def _assert_same_population(a: Path, b: Path) -> None:
    for i, (ra, rb) in enumerate(zip(_rows(a), _rows(b))):
        assert len(ra) > 0, f"subject {i} has no rows"
        pd.testing.assert_frame_equal(ra, rb)


# -- seeding and scripts --------------------------------------------------------------------------

def test_subject_seeds_depend_on_seed_and_index_only():
    seeds = [subject_seed(7, i) for i in range(50)]
    assert len(set(seeds)) == 50
    assert seeds == [subject_seed(7, i) for i in range(50)]
    assert subject_seed(8, 0) != subject_seed(7, 0)
    assert all(0 <= s < 2**63 for s in seeds)


def test_subject_script_is_a_one_subject_session(tiny: Path, tmp_path: Path):
    loaded = load_session(tiny)
    text = subject_script(loaded.text, 11, 7, str(loaded.protocol.path))
    data = tomllib.loads(text)
    assert data["subjects"]["ids"] == [subject_id(11)] == ["pop-000012"]
    assert data["session"]["seed"] == subject_seed(7, 11)
    assert data["devices"] == tomllib.loads(loaded.text)["devices"]
    path = tmp_path / "s.toml"
    path.write_text(text)
    again = load_session(path)
    assert again.model.subjects.ids == ["pop-000012"]
    assert again.protocol.sha256 == loaded.protocol.sha256


# -- identity -------------------------------------------------------------------------------------

def test_another_population_in_the_folder_is_refused(tiny: Path, tmp_path: Path):
    folder = tmp_path / "population"
    folder.mkdir()
    identity = population_identity(tiny, 5)
    (folder / POPULATION_FILE).write_text(json.dumps(identity))
    with pytest.raises(RunError, match=r"holds another population: its population size "
                                       r"\(--population\) is 5, this sweep's is 3"):
        simulate_population(tiny, folder, 3, workers=1)
    with pytest.raises(RunError, match=r"its seed is 7, this sweep's is 8"):
        simulate_population(tiny, folder, 5, seed=8, workers=1)


def test_a_population_of_other_simulator_code_is_refused(tiny: Path, tmp_path: Path):
    from handlab.sessions.population import simulator_sha256

    folder = tmp_path / "population"
    folder.mkdir()
    identity = population_identity(tiny, 3)
    assert identity["simulator_sha256"] == simulator_sha256()
    (folder / POPULATION_FILE).write_text(json.dumps(identity | {"simulator_sha256": "ab" * 32}))
    with pytest.raises(RunError, match=r"its simulator \(the sha256 of the handlab code that "
                                       r"simulates its subjects\) is abababababab, this "
                                       rf"sweep's is {simulator_sha256()[:12]}"):
        simulate_population(tiny, folder, 3, workers=1)


def test_the_simulator_hash_follows_the_simulating_code_only(tmp_path: Path):
    import shutil

    import handlab.sessions.population as population

    root = Path(population.__file__).resolve().parents[1]
    copy = tmp_path / "handlab"
    for part in population._SIMULATOR_CODE + ("sessions/cli",):
        src = root / part
        if src.is_dir():
            shutil.copytree(src, copy / part, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (copy / part).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, copy / part)
    base = population._code_sha256(copy)
    assert base == population.simulator_sha256()          # the same files, the same hash
    cli = copy / "sessions" / "cli" / "__init__.py"
    cli.write_text(cli.read_text() + "\n# a comment\n")
    assert population._code_sha256(copy) == base           # the CLI does not simulate
    (copy / "models" / "_kernels.so").write_bytes(b"built")   # what a build leaves: not hashed
    assert population._code_sha256(copy) == base
    kernels = copy / "models" / "_kernels.c"                  # the compiled kernels' source
    kernels.write_text(kernels.read_text() + "\n/* a comment */\n")
    with_c = population._code_sha256(copy)
    assert with_c != base
    world = copy / "devices" / "sim" / "world.py"
    world.write_text(world.read_text() + "\n# a comment\n")
    assert population._code_sha256(copy) not in (base, with_c)


def test_a_worker_running_other_code_refuses_the_subject(tiny: Path, tmp_path: Path):
    from handlab.sessions import population

    task = population._SubjectTask(0, str(tmp_path), subject_script(
        Path(tiny).read_text(), 0, 7, str(tiny)), None, "cd" * 32)
    with pytest.raises(RunError, match=r"population subject 1: this worker's handlab simulates "
                                       r"with other code \(sha256 [0-9a-f]{12}\) than the "
                                       r"sweep's \(cdcdcdcdcdcd\); install the same handlab"):
        population._simulate_subject(task)
    assert not any(tmp_path.iterdir())                    # nothing written


def test_a_folder_that_is_not_a_population_is_refused(tiny: Path, tmp_path: Path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match="is not empty and holds no population.json"):
        simulate_population(tiny, tmp_path, 2, workers=1)


@pytest.mark.parametrize("kwargs, match", [
    ({"workers": 0}, r"--workers: expected a whole number >= 1; got 0"),
    ({"workers": 2, "scheduler": "tcp://127.0.0.1:1"}, "not both"),
])
def test_bad_engine_options(tiny: Path, tmp_path: Path, kwargs, match):
    with pytest.raises(RunError, match=match):
        simulate_population(tiny, tmp_path / "p", 2, **kwargs)


# -- resumption -----------------------------------------------------------------------------------

@pytest.mark.slow
def test_a_finished_population_is_reused_and_a_lost_subject_is_simulated_again(
        one_worker: Path, tiny: Path):
    summary = simulate_population(tiny, one_worker, N_SUBJECTS, workers=1,
                                  after=write_subject_rows)
    assert summary.simulated == [] and summary.reused == list(range(N_SUBJECTS))
    # a partial folder left by a worker that died is removed and that subject is run again
    final = subject_folder(one_worker, 2)
    kept = pd.read_csv(final / ROWS_FILE)
    partial = final.parent / f".{final.name}.partial-99999-dead"
    os.rename(final, partial)
    summary = simulate_population(tiny, one_worker, N_SUBJECTS, workers=1,
                                  after=write_subject_rows)
    assert summary.simulated == [2]
    assert not partial.exists()
    pd.testing.assert_frame_equal(pd.read_csv(final / ROWS_FILE), kept)


# -- engines --------------------------------------------------------------------------------------

def kill_once(marker: Path, index: int, store_path: Path, folder: Path) -> None:
    """The population hook of the kill tests: the worker simulating subject ``index`` dies
    (once, before publishing it) unless ``marker`` exists; then the rows are written."""
    if Path(folder).name.startswith(f".{index + 1:06d}.") and not marker.exists():
        marker.write_text("killed once")
        os._exit(9)
    write_subject_rows(store_path, folder)


@pytest.mark.slow
def test_two_workers_give_the_same_population_as_one(one_worker: Path, tiny: Path,
                                                     tmp_path: Path):
    folder = tmp_path / "population"
    summary = simulate_population(tiny, folder, N_SUBJECTS, workers=2, after=write_subject_rows)
    assert summary.simulated == list(range(N_SUBJECTS)) and summary.lost == []
    _assert_same_population(one_worker, folder)


@pytest.mark.slow
def test_a_worker_that_dies_loses_only_its_subject(one_worker: Path, tiny: Path,
                                                   tmp_path: Path):
    marker = tmp_path / "killed"
    folder = tmp_path / "population"
    lines: list[str] = []
    summary = simulate_population(tiny, folder, N_SUBJECTS, workers=2,
                                  after=functools.partial(kill_once, marker, 1),
                                  progress=lines.append)
    assert marker.exists()
    assert summary.lost == [1]
    assert summary.simulated == list(range(N_SUBJECTS))
    assert any("subject 2 (pop-000002): its worker process died (exit code 9)" in m
               for m in lines)
    _assert_same_population(one_worker, folder)


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    import cloudpickle

    # the kill hook lives in this test module, which the workers cannot import
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        yield cluster
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_population(one_worker: Path, tiny: Path,
                                                  tmp_path: Path, dask_cluster):
    folder = tmp_path / "population"
    marker = tmp_path / "killed"
    summary = simulate_population(tiny, folder, N_SUBJECTS,
                                  scheduler=dask_cluster.scheduler_address,
                                  after=functools.partial(kill_once, marker, 3))
    assert marker.exists()          # the worker simulating subject 4 died once
    assert summary.simulated == list(range(N_SUBJECTS))
    assert summary.engine.startswith("dask distributed at tcp://127.0.0.1:")
    _assert_same_population(one_worker, folder)


def test_an_unreachable_scheduler_is_a_clear_error(tiny: Path, tmp_path: Path):
    pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}), pytest.raises(
            RunError, match=r"--scheduler tcp://127\.0\.0\.1:9: cannot reach a Dask "
                            "scheduler there"):
        simulate_population(tiny, tmp_path / "p", 2, scheduler="tcp://127.0.0.1:9")


# -- counterbalancing: each population subject at its own position in the study ----------------

def _latin_session(short_session, folder: Path) -> Path:
    """The tiny session with its objects in Latin-square order (3 objects: 6 rows)."""
    path = _tiny_session(short_session, folder)
    proto = folder / "short-protocol.toml"
    proto.write_text(short_session.replace_once(proto.read_text(), 'order = "fixed"',
                                                'order = "latin-square"'))
    return path


def _object_orders(plan) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for e in plan:
        if e.kind == "track-force-levels":
            objects = out.setdefault(e.subject, [])
            if e.conditions["object"] not in objects:
                objects.append(e.conditions["object"])
    return out


def test_population_subjects_get_the_latin_square_rows_of_their_positions(short_session,
                                                                          tmp_path: Path):
    from handlab.protocols.plan import balanced_latin_square, expand_plan

    loaded = load_session(_latin_session(short_session, tmp_path))
    objects = list(loaded.protocol.model.blocks[-1].factors["object"])
    square = balanced_latin_square(len(objects))
    assert len(square) == 6
    # one session of 8 subjects: the reference
    ids = [f"sim-{k:02d}" for k in range(8)]
    together = _object_orders(expand_plan(loaded.protocol.model, ids, 5))
    for i in range(8):
        script = tmp_path / f"s{i}.toml"
        script.write_text(subject_script(loaded.text, i, 7, str(loaded.protocol.path)))
        one = load_session(script)
        assert one.model.subjects.first_position == i
        plan = expand_plan(one.protocol.model, list(one.model.subjects.ids), 5,
                           first_position=one.model.subjects.first_position)
        assert {e.subject_index for e in plan} == {0}          # session-local index unchanged
        order = _object_orders(plan)[subject_id(i)]
        assert order == [objects[c] for c in square[i % 6]] == together[f"sim-{i:02d}"]


def test_a_normal_session_keeps_its_orders_and_first_position_shifts_them(short_session,
                                                                         tmp_path: Path):
    from handlab.protocols.plan import expand_plan

    loaded = load_session(_latin_session(short_session, tmp_path))
    assert loaded.model.subjects.first_position == 0
    proto, ids = loaded.protocol.model, list(loaded.model.subjects.ids)
    assert expand_plan(proto, ids, 3) == expand_plan(proto, ids, 3, first_position=0)
    shifted = _object_orders(expand_plan(proto, ids, 3, first_position=2))
    longer = _object_orders(expand_plan(proto, ["x-01", "x-02", *ids], 3))
    assert [shifted[s] for s in ids] == [longer[s] for s in ids]


@pytest.mark.parametrize("value, match", [
    ("-1", "greater than or equal to 0"), ('"2"', "not a string"), ("1.5", "integer"),
    ("true", "not true or false")])
def test_first_position_is_validated(short_session, tmp_path: Path, value, match):
    from handlab.protocols.errors import ProtocolError

    path = _tiny_session(short_session, tmp_path)
    text = path.read_text()
    path.write_text(short_session.replace_once(text, "simulated = true",
                                               f"simulated = true\nfirst_position = {value}"))
    with pytest.raises(ProtocolError, match="subjects.first_position") as info:
        load_session(path)
    assert match in str(info.value)


def test_expand_plan_refuses_a_negative_first_position(short_session, tmp_path: Path):
    from handlab.protocols.errors import ProtocolError
    from handlab.protocols.plan import expand_plan

    loaded = load_session(_tiny_session(short_session, tmp_path))
    with pytest.raises(ProtocolError, match=r"subjects.first_position: expected a whole number "
                                            r">= 0 .*; got -3"):
        expand_plan(loaded.protocol.model, ["sim-01"], 1, first_position=-3)


# -- the fork server's preload ---------------------------------------------------------------------

def test_the_fork_server_preloads_what_a_subject_needs(tmp_path: Path):
    from handlab.sessions.population import _preloaded, _SubjectTask

    def task(after):
        return _SubjectTask(0, str(tmp_path), "", after)

    assert _preloaded([task(None)]) == ["handlab.sessions.runner", "handlab.sessions.population",
                                        "handlab.sessions.warm"]
    # the analysis hook's module is loaded too; a module outside handlab is left to unpickling
    assert _preloaded([task(write_subject_rows), task(functools.partial(kill_once, "x", 1)),
                       task(lambda *_: None)])[3:] == ["handlab.analysis.power"]
    code = ("import sys, handlab.sessions.warm\n"
            "print(' '.join(sorted(sys.modules)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    loaded = set(done.stdout.split())
    import handlab.devices.sim
    import handlab.models
    from handlab.sessions.warm import import_package

    for package in (handlab.models, handlab.devices.sim):
        names = import_package(package)
        assert names and set(names) <= loaded
    # every trial kind's numerical code (what TrialKind.preload imports)
    assert {"handlab.models.synergy", "handlab.models.regression", "handlab.models.elm",
            "handlab.models.rbf", "sklearn.svm"} <= loaded
