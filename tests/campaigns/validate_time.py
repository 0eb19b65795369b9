"""How long ``handlab validate`` takes, as a user runs it: a new process per call.

For every library protocol, every example session script and the worst inputs the bounds allow
(huge repetitions, a huge factor product, nesting thousands deep, one string, array or table as
large as the file bound, thousands of unknown keys, a file over the bound, a session whose plan
is over the bound), ``python -m handlab.cli validate FILE`` runs ``--runs`` times; the minimum
wall time and CPU time are printed with the exit status, in three settings:

* ``cached``: bytecode written and read (``PYTHONDONTWRITEBYTECODE`` unset; one warm-up run);
* ``no-write``: ``PYTHONDONTWRITEBYTECODE=1``, bytecode read where it already exists;
* ``fresh``: ``PYTHONDONTWRITEBYTECODE=1`` on a fresh checkout: handlab's modules (a copy of
  its five folders without ``__pycache__``, first on ``PYTHONPATH``) are compiled at every
  run, the standard library and the dependencies are read from their bytecode.

This is a measurement, not a test: the figures depend on the machine and its load. Run::

    .venv/bin/python -m tests.campaigns.validate_time [--runs 5] [--modes cached no-write fresh]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from handlab.protocols import LIBRARY_DIR
from handlab.protocols.bounds import MAX_FILE_BYTES
from handlab.sessions import EXAMPLES_DIR

__all__ = ["adversarial_inputs", "fresh_checkout", "time_validate", "main"]

MODES = ("cached", "no-write", "fresh")
_ROOT = Path(__file__).resolve().parents[2]
_FOLDERS = ("models", "devices", "protocols", "sessions", "analysis")


def fresh_checkout(folder: Path) -> Path:
    """A copy of handlab's folders without bytecode, importable as ``handlab`` from the
    returned path (the layout ``pyproject.toml`` maps: five folders and ``sessions/cli``)."""
    src, pkg = folder / "src", folder / "pkg" / "handlab"
    pkg.mkdir(parents=True)
    for name in _FOLDERS:
        shutil.copytree(_ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        (pkg / name).symlink_to(src / name)
    (pkg / "cli").symlink_to(src / "sessions" / "cli")
    return folder / "pkg"


def adversarial_inputs(folder: Path) -> dict[str, Path]:
    """The worst inputs, written in ``folder``: name -> file."""
    force = (LIBRARY_DIR / "force-level-tracking.toml").read_text()
    out: dict[str, Path] = {}

    def write(name: str, text: str) -> None:
        out[name] = folder / f"{name}.toml"
        out[name].write_text(text)

    write("huge-repetitions", force.replace("repetitions = 1\n",
                                            "repetitions = 1180591620717411303424\n"))
    factors = ", ".join(f"f{k} = [{', '.join(str(i) for i in range(10))}]" for k in range(60))
    write("huge-factor-product", force.replace(
        'factors = { object = ["box", "cylinder", "sphere"] }',
        f'factors = {{ object = ["box", "cylinder", "sphere"], {factors} }}'))
    write("inf-rate", force.replace("control_rate_hz = 100 ", "control_rate_hz = inf "))
    depth = (MAX_FILE_BYTES - 20) // 2
    write("deep-arrays", "a = " + "[" * depth + "]" * depth + "\n")
    depth = (MAX_FILE_BYTES - 20) // 8
    write("deep-tables", "a = " + "{ b = " * depth + "1" + " }" * depth + "\n")
    write("huge-string", force.replace('title = "', 'title = "' + "x" * (MAX_FILE_BYTES
                                                                          - len(force) - 50)))
    write("dense-array", "[protocol]\nlevels = [" + "1," * ((MAX_FILE_BYTES - 40) // 2) + "1]\n")
    write("dense-tables", "blocks = [" + "{a=1}," * ((MAX_FILE_BYTES - 40) // 6) + "{a=1}]\n")
    lines, size = [], len(force)
    while size < MAX_FILE_BYTES - 40:
        lines.append(f"unknown_{len(lines)} = {len(lines)}\n")
        size += len(lines[-1])
    write("many-unknown-keys", force.replace("[protocol]\n", "[protocol]\n" + "".join(lines)))
    write("over-the-file-bound", 'title = "' + "x" * (16 * MAX_FILE_BYTES) + '"\n')
    session = (EXAMPLES_DIR / "esf-grasp-dry-run.toml").read_text()
    ids = ", ".join(f'"sim-{i:03d}"' for i in range(1000))
    write("plan-over-the-bound", session.replace(
        'protocol = "../../protocols/library/esf-grasp-sets.toml"',
        f'protocol = "{LIBRARY_DIR / "esf-grasp-sets.toml"}"').replace(
        'ids = ["sim-01", "sim-02", "amp-01"]', f"ids = [{ids}]").replace(
        "repetitions = { nesf = 10, wesf = 10, wvm = 10 }", ""))
    return out


def time_validate(path: Path, mode: str, runs: int,
                  fresh: Path | None = None) -> tuple[float, float, int]:
    """(minimum wall time, minimum CPU time, exit status) of ``runs`` validations; ``fresh``
    is the path :func:`fresh_checkout` returned (for the ``fresh`` mode)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if mode != "cached":
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    if mode == "fresh":
        env["PYTHONPATH"] = os.pathsep.join([str(fresh), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep)
    argv = [sys.executable, "-m", "handlab.cli", "validate", str(path)]
    if mode == "cached":
        subprocess.run(argv, capture_output=True, env=env)          # writes the bytecode
    walls, cpus, code = [], [], 0
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        code = subprocess.run(argv, capture_output=True, env=env).returncode
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return min(walls), min(cpus), code


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.campaigns.validate_time",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--only", nargs="+", metavar="NAME",
                   help="only the inputs whose names contain one of these")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="handlab-time-") as tmp:
        folder = Path(tmp)
        fresh = fresh_checkout(folder / "fresh") if "fresh" in args.modes else None
        inputs = {p.name: p for p in sorted(LIBRARY_DIR.glob("*.toml"))}
        inputs |= {p.name: p for p in sorted(EXAMPLES_DIR.glob("*.toml"))}
        inputs |= adversarial_inputs(folder)
        if args.only:
            inputs = {k: v for k, v in inputs.items() if any(o in k for o in args.only)}
        head = "".join(f" | {m:>8s} wall    cpu" for m in args.modes)
        print(f"{'input':36s}{head} | exit")
        worst = {m: (0.0, "") for m in args.modes}
        for name, path in inputs.items():
            cells, code = [], 0
            for mode in args.modes:
                wall, cpu, code = time_validate(path, mode, args.runs, fresh)
                cells.append(f" | {wall:8.3f} s {cpu:5.3f}")
                if wall > worst[mode][0]:
                    worst[mode] = (wall, name)
            print(f"{name:36s}{''.join(cells)} | {code}", flush=True)
        for mode, (wall, name) in worst.items():
            print(f"slowest ({mode}): {wall:.3f} s, {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
