"""Simulate a population of subjects once, one subject per task, through the runner.

A population is what a power analysis draws its cohorts from: ``n_subjects`` simulated
subjects, each running the protocol's plan for one subject, each stored in its own folder so
that the population grows subject by subject and survives interruption.

Layout of a population folder::

    population.json          identity: session script sha256, protocol sha256, seed, size,
                             and the sha256 of the simulator (the code that runs a subject)
    protocol.toml            the protocol, copied (every subject's script names this file)
    subjects/000001/         one finished subject: session.toml, store.sqlite, and what the
                             caller's ``after`` hook wrote there (e.g. the analysis rows)
    subjects/.000007.partial-<pid>-<token>/   a subject being simulated (or lost)

Subject ``i`` (0-based) is ``pop-<i + 1>`` and runs a generated one-subject copy of the session
script whose seed is :func:`subject_seed` ``(seed, i)``; its simulated profile, its worlds and
its plan depend on that seed only, so subject ``i`` is the same whatever the order, the worker
or the number of workers. A subject folder is published by one ``rename`` once its run (and the
``after`` hook) finished; a worker that dies leaves only a partial folder, which is removed and
simulated again. An interrupted sweep therefore resumes with the subjects still missing, and a
later sweep of the same population reuses every finished subject.

Workers: local processes (one process per subject, at most one per core by default, started
by a ``multiprocessing`` fork server that has imported the code a subject's run needs, see
:mod:`handlab.sessions.warm`), or a Dask distributed cluster given its scheduler
address (``tcp://host:port``); with Dask the population folder must be on a file system
every worker can write.

Counterbalancing across subjects (``order = "latin-square"`` or ``"permutation"``) needs the
subject's position in the study: every population subject runs as the only subject of its
session, whose script says ``[subjects] first_position`` = the script's own (default 0) plus
the subject's index, so population subject ``i`` gets the Latin-square row (the permutation,
the ``random`` order) of subject ``first_position + i``, as it would in one session of all the
subjects.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import secrets
import shutil
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import RunError
from .schema import load_session

__all__ = ["PopulationSummary", "population_identity", "subject_seed", "subject_id",
           "subject_script", "simulate_population", "finished_subjects", "subject_folder",
           "POPULATION_FILE", "MAX_LOSSES", "simulator_sha256"]

logger = logging.getLogger(__name__)

#: The identity file of a population folder.
POPULATION_FILE = "population.json"
#: 2: subjects run at their position in the study (``subjects.first_position``)
_FORMAT = 2
#: How many times one subject may be lost (its worker died) before the sweep gives up.
MAX_LOSSES = 3
_SEED_MASK = 2**63 - 1


def subject_seed(seed: int, index: int) -> int:
    """The session seed of population subject ``index`` (0-based): 63 bits drawn from
    :class:`numpy.random.SeedSequence` ``([seed, index])``, independent of every other subject."""
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint64)
    return int(state[0]) & _SEED_MASK


def subject_id(index: int) -> str:
    """The subject id of population subject ``index`` (0-based): ``pop-000001`` for 0."""
    return f"pop-{index + 1:06d}"


def subject_folder(folder: str | Path, index: int) -> Path:
    """Where the finished population subject ``index`` is kept."""
    return Path(folder) / "subjects" / f"{index + 1:06d}"


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


#: The code whose behaviour makes a population, relative to the package root: the simulated
#: subjects and devices, the trial kinds, the models, the runner, and the analysis rows
#: written beside each subject. A population simulated by other code is another population.
_SIMULATOR_CODE = ("models", "devices", "protocols", "sessions/runner.py", "sessions/rig.py",
                   "sessions/schema.py", "sessions/store.py", "sessions/drivers.py",
                   "sessions/population.py", "analysis/store_io.py", "analysis/power.py")


@functools.lru_cache(maxsize=1)
def simulator_sha256() -> str:
    """sha256 of the source of the code that simulates a population subject (every ``.py``
    and ``.c`` file of :data:`_SIMULATOR_CODE`, by relative path and content, in sorted
    order: the compiled kernels' source counts as the Python's does), as it was
    when this module was imported (close to when the code that runs was loaded; a worker
    process inherits its parent's value or computes its own when it imports this module)."""
    return _code_sha256(Path(__file__).resolve().parents[1])


def _code_sha256(root: Path) -> str:
    files: list[Path] = []
    for part in _SIMULATOR_CODE:
        path = root / part
        files += (sorted(f for f in path.rglob("*") if f.suffix in (".py", ".c"))
                  if path.is_dir() else [path])
    h = hashlib.sha256()
    for f in sorted(files, key=lambda f: f.relative_to(root).as_posix()):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()


def population_identity(session_path: str | Path, n_subjects: int,
                        seed: int | None = None) -> dict[str, Any]:
    """What identifies a population: the session script's and the protocol's sha256, the seed
    (the script's unless ``seed`` is given), the number of subjects and the simulator's sha256
    (:func:`simulator_sha256`).

    Raises
    ------
    ProtocolError
        The session script or its protocol is invalid.
    RunError
        The session's subjects are not simulated.
    """
    loaded = load_session(session_path)
    if not loaded.model.subjects.simulated or not loaded.every_device_simulated:
        raise RunError(f"{session_path}: a population is simulated, but this session script "
                       "has real subjects or real devices; use a dry-run script (subjects."
                       "simulated = true and every device driver = \"simulated\")")
    return {"format": _FORMAT, "session_sha256": loaded.sha256,
            "protocol_sha256": loaded.protocol.sha256,
            "seed": int(loaded.model.session.seed if seed is None else seed),
            "n_subjects": int(n_subjects), "simulator_sha256": simulator_sha256(),
            "study": loaded.model.session.study,
            "protocol_id": loaded.protocol.model.protocol.id}


# -- the one-subject session scripts --------------------------------------------------------------

def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)            # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}"
                                for k, v in value.items()) + " }"
    raise RunError(f"cannot write a value of type {type(value).__name__} into a session script")


def subject_script(session_text: str, index: int, seed: int, protocol_path: str) -> str:
    """The one-subject session script of population subject ``index``.

    The original script (its text ``session_text``) with ``session.id``
    ``population-<i + 1>``, ``session.seed`` :func:`subject_seed` ``(seed, index)``,
    ``session.protocol`` ``protocol_path``, ``subjects.ids`` ``[subject_id(index)]``,
    ``subjects.first_position`` the script's (default 0) plus ``index`` (its counterbalancing
    position in the study), and no ``session.store``; every other table (devices, safety, schedule) is kept.
    """
    data = tomllib.loads(session_text)
    session = dict(data.get("session", {}))
    session.pop("store", None)
    session.update(id=f"population-{index + 1:06d}", seed=subject_seed(seed, index),
                   protocol=protocol_path)
    subjects = dict(data.get("subjects", {}))
    subjects["ids"] = [subject_id(index)]
    subjects["first_position"] = int(subjects.get("first_position", 0)) + int(index)
    data.update(session=session, subjects=subjects)
    lines = [f"# Population subject {index + 1} (0-based index {index}) of a handlab power "
             "sweep; generated from the session script."]
    for table, content in data.items():
        lines.append(f"\n[{table}]")
        for key, value in content.items():
            lines.append(f"{json.dumps(key)} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


# -- one subject ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class _SubjectTask:
    index: int
    folder: str
    script: str
    after: Callable[[Path, Path], None] | None = None
    simulator: str = ""        # the sweep's simulator_sha256(): a worker must run the same code


def _simulate_subject(task: _SubjectTask) -> int:
    """Run population subject ``task.index`` and publish its folder; return the index.

    Runs in a worker process. A finished folder already there (another worker got there
    first) is kept and this run's result dropped.
    """
    from threadpoolctl import threadpool_limits

    from .runner import run_session

    if task.simulator and task.simulator != simulator_sha256():
        raise RunError(f"population subject {task.index + 1}: this worker's handlab simulates "
                       f"with other code (sha256 {simulator_sha256()[:12]}) than the sweep's "
                       f"({task.simulator[:12]}); install the same handlab on every worker")
    final = subject_folder(task.folder, task.index)
    if final.is_dir():
        return task.index
    tmp = final.parent / f".{final.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
    tmp.mkdir(parents=True)
    try:
        script = tmp / "session.toml"
        script.write_text(task.script, encoding="utf-8")
        with threadpool_limits(limits=1):      # one core per subject; the pool uses the others
            run_session(script, store_path=tmp / "store.sqlite")
            if task.after is not None:
                task.after(tmp / "store.sqlite", tmp)
        try:
            os.rename(tmp, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)   # a duplicate run finished first
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return task.index


def finished_subjects(folder: str | Path, n_subjects: int) -> list[int]:
    """The indices (0-based, increasing) of the population's finished subjects."""
    return [i for i in range(n_subjects) if subject_folder(folder, i).is_dir()]


# -- the population -------------------------------------------------------------------------------

@dataclass
class PopulationSummary:
    """What a sweep did: the population folder, its identity, the subjects simulated now, the
    subjects found finished, the subjects lost (and simulated again) and the engine used."""

    folder: Path
    identity: dict[str, Any]
    simulated: list[int] = field(default_factory=list)
    reused: list[int] = field(default_factory=list)
    lost: list[int] = field(default_factory=list)
    engine: str = ""


def _check_identity(folder: Path, identity: dict[str, Any]) -> bool:
    """Whether ``folder`` already holds this population; RunError if it holds another."""
    path = folder / POPULATION_FILE
    if not path.is_file():
        if folder.is_dir() and any(folder.iterdir()):
            raise RunError(f"{str(folder)!r} is not empty and holds no {POPULATION_FILE}: it is "
                           "not a population folder; give a new or empty folder")
        return False
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RunError(f"{str(path)!r} cannot be read ({exc}); it is not a population "
                       "identity file") from None
    for key, what in (("format", "format (how its subjects' sessions are generated)"),
                      ("session_sha256", "session script (sha256)"),
                      ("protocol_sha256", "protocol (sha256)"), ("seed", "seed"),
                      ("n_subjects", "population size (--population)"),
                      ("simulator_sha256", "simulator (the sha256 of the handlab code that "
                                           "simulates its subjects)")):
        if stored.get(key) != identity[key]:
            have, want = stored.get(key), identity[key]
            if key.endswith("sha256"):
                have, want = str(have)[:12], str(want)[:12]
            raise RunError(f"{str(folder)!r} holds another population: its {what} is {have}, "
                           f"this sweep's is {want}; use the same session script, seed and "
                           "--population to reuse it, or a new folder")
    return True


def _engine_name(workers: int | None, scheduler: str | None) -> str:
    if scheduler is not None:
        return f"dask distributed at {scheduler}"
    return f"{workers} local worker process{'es' if workers != 1 else ''}"


def simulate_population(session_path: str | Path, folder: str | Path, n_subjects: int, *,
                        seed: int | None = None, workers: int | None = None,
                        scheduler: str | None = None,
                        after: Callable[[Path, Path], None] | None = None,
                        progress: Callable[[str], None] | None = None) -> PopulationSummary:
    """Simulate the subjects of a population that are not finished yet.

    Parameters
    ----------
    session_path : path
        A dry-run session script (simulated subjects and devices).
    folder : path
        The population folder (new, empty, or holding this same population).
    n_subjects : int
        Population size, >= 1.
    seed : int, optional
        Replaces the session script's seed.
    workers : int, optional
        Local worker processes (default: the machine's cores). Not with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler, ``tcp://host:port``.
    after : callable, optional
        ``after(store_path, subject_folder)``, run by the worker once a subject's session
        completed and before its folder is published (e.g. to write its analysis rows there).
        It must be picklable (a module-level function or a :func:`functools.partial` of one).
    progress : callable, optional
        Called with one line per finished subject.

    Returns
    -------
    PopulationSummary

    Raises
    ------
    RunError
        A bad size or worker count, a folder holding another population, a subject lost more
        than :data:`MAX_LOSSES` times, or a subject's run failing (the message names it).
    """
    if isinstance(n_subjects, bool) or not isinstance(n_subjects, int) or n_subjects < 1:
        raise RunError(f"--population: expected a whole number of subjects >= 1; got "
                       f"{n_subjects!r}")
    if workers is not None and scheduler is not None:
        raise RunError("give --workers (local processes) or --scheduler (a Dask cluster), "
                       "not both")
    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise RunError(f"--workers: expected a whole number >= 1; got {workers!r}")
    say = progress or (lambda _m: None)
    folder = Path(folder).absolute()
    identity = population_identity(session_path, n_subjects, seed)
    loaded = load_session(session_path)
    exists = _check_identity(folder, identity)
    (folder / "subjects").mkdir(parents=True, exist_ok=True)
    protocol_copy = folder / "protocol.toml"
    if not exists:
        protocol_copy.write_text(loaded.protocol.text, encoding="utf-8")
        tmp = folder / f".{POPULATION_FILE}.tmp"
        tmp.write_text(json.dumps(identity, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, folder / POPULATION_FILE)
    for partial in (folder / "subjects").glob(".*.partial-*"):
        logger.info("removing %s, left by a sweep that stopped", partial)
        shutil.rmtree(partial, ignore_errors=True)
    done = set(finished_subjects(folder, n_subjects))
    todo = [i for i in range(n_subjects) if i not in done]
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    summary = PopulationSummary(folder, identity, reused=sorted(done),
                                engine=_engine_name(n_workers, scheduler))
    tasks = [_SubjectTask(i, str(folder), subject_script(loaded.text, i, identity["seed"],
                                                         str(protocol_copy)), after,
                          identity["simulator_sha256"])
             for i in todo]
    if not tasks:
        return summary
    if scheduler is not None:
        _run_dask(tasks, scheduler, summary, say)
    else:
        _run_local(tasks, n_workers, summary, say)
    for partial in (folder / "subjects").glob(".*.partial-*"):   # left by workers that died
        shutil.rmtree(partial, ignore_errors=True)
    missing = [i for i in range(n_subjects) if not subject_folder(folder, i).is_dir()]
    if missing:
        raise RunError(f"population {str(folder)!r}: subjects {[i + 1 for i in missing][:10]} "
                       "were not simulated; run the sweep again to simulate them")
    return summary


def _subject_failed(task: _SubjectTask, exc: BaseException) -> RunError:
    return RunError(f"population subject {task.index + 1} ({subject_id(task.index)}) failed: "
                    f"{type(exc).__name__}: {exc}")


def _process_main(task: _SubjectTask, conn: Any) -> None:
    """Body of one local worker process: simulate one subject, send back None or the error."""
    try:
        _simulate_subject(task)
    except BaseException as exc:   # sent to the sweep, which reports it
        conn.send(f"{type(exc).__name__}: {exc}")
        conn.close()
        raise SystemExit(1) from None
    conn.send(None)
    conn.close()


def _preloaded(tasks: Sequence[_SubjectTask]) -> list[str]:
    """The modules the fork server imports before it forks a subject's process: the runner,
    this module, :mod:`handlab.sessions.warm` (every trial kind's numerical code, the simulated
    devices, the models) and the module of each task's ``after`` hook that is part of handlab
    (another hook's module may not be importable there, and is loaded when it is unpickled)."""
    hooks = {getattr(t.after, "__module__", None) for t in tasks}
    hooks = {m for m in hooks if isinstance(m, str) and m.startswith("handlab.")}
    return ["handlab.sessions.runner", "handlab.sessions.population", "handlab.sessions.warm",
            *sorted(hooks)]


def _run_local(tasks: Sequence[_SubjectTask], workers: int, summary: PopulationSummary,
               say: Callable[[str], None]) -> None:
    """Run ``tasks`` on at most ``workers`` local processes, one process per subject, so that
    a process that dies loses only its own subject, which runs again."""
    import multiprocessing
    from multiprocessing.connection import wait

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(_preloaded(tasks))
    losses: dict[int, int] = {}
    queue = list(tasks)
    running: dict[Any, tuple[Any, _SubjectTask]] = {}     # sentinel -> (process, task)
    conns: dict[int, Any] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                task = queue.pop(0)
                here, there = context.Pipe(duplex=False)
                proc = context.Process(target=_process_main, args=(task, there),
                                       name=f"handlab-subject-{task.index + 1}", daemon=True)
                proc.start()
                there.close()
                running[proc.sentinel] = (proc, task)
                conns[task.index] = here
            for sentinel in wait(list(running)):
                proc, task = running.pop(sentinel)
                proc.join()
                conn = conns.pop(task.index)
                try:
                    message = conn.recv() if conn.poll() else "no answer"
                except EOFError:              # the process died before it could answer
                    message = "no answer"
                conn.close()
                if subject_folder(task.folder, task.index).is_dir():
                    summary.simulated.append(task.index)
                    say(f"subject {task.index + 1} ({subject_id(task.index)}): simulated")
                    continue
                if proc.exitcode == 1 and message not in (None, "no answer"):
                    raise RunError(f"population subject {task.index + 1} "
                                   f"({subject_id(task.index)}) failed: {message}")
                losses[task.index] = losses.get(task.index, 0) + 1
                summary.lost.append(task.index)
                if losses[task.index] > MAX_LOSSES:
                    raise RunError(f"population subject {task.index + 1} "
                                   f"({subject_id(task.index)}): its worker process died "
                                   f"{losses[task.index]} times (exit code {proc.exitcode}); "
                                   "giving up")
                say(f"subject {task.index + 1} ({subject_id(task.index)}): its worker process "
                    f"died (exit code {proc.exitcode}); simulating it again")
                queue.append(task)
    finally:
        for proc, _task in running.values():
            proc.terminate()
            proc.join()
    summary.simulated.sort()


def dask_client(scheduler: str, error: type[Exception]) -> Any:
    """A Dask distributed client of the scheduler at ``scheduler``; else ``error``, saying how
    to install Dask distributed or to start a scheduler there."""
    try:
        from distributed import Client
    except ImportError:
        raise error("--scheduler needs Dask distributed; install it with "
                    "pip install 'handlab[cluster]'") from None
    try:
        return Client(scheduler)
    except (OSError, TimeoutError) as exc:
        raise error(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc}); "
                    "start one with dask-scheduler and workers with dask-worker "
                    f"{scheduler}") from None


def _run_dask(tasks: Sequence[_SubjectTask], scheduler: str, summary: PopulationSummary,
              say: Callable[[str], None]) -> None:
    """Run ``tasks`` on the Dask cluster at ``scheduler``. The scheduler re-runs the task of a
    worker that dies (up to its ``allowed-failures``); a subject it gives up on is an error."""
    client = dask_client(scheduler, RunError)
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = secrets.token_hex(4)
    try:
        futures = {client.submit(_simulate_subject, t, pure=False,
                                 key=f"handlab-subject-{t.index + 1}-{token}"): t for t in tasks}
        for fut in as_completed(list(futures)):
            task = futures[fut]
            try:
                fut.result()
            except KilledWorker as exc:
                raise RunError(f"population subject {task.index + 1} "
                               f"({subject_id(task.index)}): the Dask workers running it died "
                               f"too often ({exc}); run the sweep again") from None
            except Exception as exc:
                raise _subject_failed(task, exc) from None
            summary.simulated.append(task.index)
            say(f"subject {task.index + 1} ({subject_id(task.index)}): simulated")
    finally:
        client.close()
    summary.simulated.sort()


simulator_sha256()      # at import: the code this process loads, not what the disk holds later
