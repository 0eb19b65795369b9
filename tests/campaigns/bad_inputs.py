"""Bad-input campaign: random wrong protocols, session scripts, files and command-line options
through ``handlab.cli.main``, in-process.

Each case is one category:

* ``protocol:<op>`` and ``session:<op>``: a library protocol or an example session script
  (its protocol named by absolute path) with one mutation: a value replaced by one of another
  type (``wrong-type``), a boolean, a string, ``inf``/``-inf``/``nan`` (``non-finite``), a huge
  integer, a negative number; a key deleted; an unknown key added; a table header or a key
  written twice (``duplicate-table``, ``duplicate-key``). Then ``handlab validate`` (and, for a
  session script it refused, ``handlab run``).
* ``file:<kind>``: files that are not protocols: garbage bytes, not UTF-8, empty, nested
  thousands deep, larger than the file bound, one huge string, thousands of unknown keys,
  the densest arrays and tables the file bound allows, a folder, a device, a missing file.
* ``cli:<command>``: ``validate``, ``run``, ``report``, ``export``, ``stats`` (and a few
  malformed command lines) with bad option values: seeds that are not whole numbers in range,
  output folders that are files, stores that are not stores, tables that are not tables,
  missing and unknown options.

A case is *bad by construction* (``must_fail``) when the schema guarantees the mutation is an
error (a string where a number is expected, ``nan`` anywhere, a key deleted that the model
requires...); other mutations (a new title, a larger force) may be valid, and their exit status
0 is counted, not reported.

Every case must end with exit status 1 or 2 (0 for a valid mutation), a message on stderr that
says what is wrong (``error: ...``), no traceback on stderr, no exception out of ``main``, and
within 2 s. Run::

    .venv/bin/python -m tests.campaigns.bad_inputs --cases 1000 --seed 1

It prints the cases tried, by category; tracebacks (exceptions out of ``main`` or a traceback
on stderr); hangs (> 2 s); bad-by-construction cases accepted (exit 0); failures without a
message; and the exit codes; then the first problems found. The exit status is 1 if any of
those problem counts is non-zero.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import math
import random
import re
import signal
import sys
import tempfile
import time
import tomllib
import traceback
import types
import typing
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import BaseModel

from handlab.protocols import LIBRARY_DIR
from handlab.protocols.bounds import MAX_FILE_BYTES
from handlab.sessions import EXAMPLES_DIR

__all__ = ["Case", "Outcome", "OPS", "FILE_KINDS", "CLI_COMMANDS", "CATEGORIES",
           "build_case", "run_case", "problems", "warm_up", "campaign", "main"]

#: Mutations of a protocol or session document.
OPS = ("wrong-type", "bool", "string", "non-finite", "huge-int", "negative", "delete-key",
       "unknown-key", "duplicate-table", "duplicate-key")
#: Files that are not protocols.
FILE_KINDS = ("garbage", "not-utf8", "empty", "deep-arrays", "deep-tables", "too-large",
              "huge-string", "many-keys", "dense-array", "dense-tables", "folder", "device",
              "missing")
#: Commands given bad options.
CLI_COMMANDS = ("validate", "run", "report", "export", "stats", "malformed")
CATEGORIES = tuple([f"protocol:{op}" for op in OPS] + [f"session:{op}" for op in OPS]
                   + [f"file:{k}" for k in FILE_KINDS] + [f"cli:{c}" for c in CLI_COMMANDS])

#: A case taking longer is a hang.
HANG_S = 2.0
#: A case still running after this is interrupted (and counted as a hang).
_KILL_S = 30.0

_PROTOCOLS = sorted(LIBRARY_DIR.glob("*.toml"))
_SESSIONS = sorted(EXAMPLES_DIR.glob("*.toml"))
_STRINGS = ("5", "", "inf", "nan", "true", "1e3", "library:../../etc/passwd", "../../x.toml",
            "x" * 5000, "ü", "kind", "\n", "None")
_HUGE = (2**70, 10**30, -(2**64), 1180591620717411303424)
_NEGATIVE = (-1, -0.5, -1e9, -(2**31))


@dataclass
class Case:
    """One input: the command line, the files it names, and whether it is bad by
    construction."""

    category: str
    argv: list[str]
    must_fail: bool
    note: str = ""
    #: a session case: run it too when validate refused it
    then_run: bool = False


@dataclass
class Outcome:
    """What ``main`` did with a case."""

    code: int | None
    stdout: str
    stderr: str
    seconds: float
    exception: str | None = None          # an exception that escaped main, formatted


@dataclass
class Tally:
    """Counts over a campaign."""

    cases: int = 0
    by_category: Counter = field(default_factory=Counter)
    codes: Counter = field(default_factory=Counter)
    tracebacks: int = 0
    hangs: int = 0
    accepted_bad: int = 0
    no_message: int = 0
    valid_mutations: int = 0
    slowest: tuple[float, str] = (0.0, "")
    found: list[str] = field(default_factory=list)
    first_calls: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- TOML writing


_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    return v.isoformat()                           # dates and times


def dumps(doc: dict[str, Any]) -> str:
    """``doc`` as TOML, every top-level key on one line (tables inline)."""
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())


# --------------------------------------------------------------------------- the schema's view


def _strip(tp: Any, node: Any, meta: list) -> Any:
    """``tp`` without Annotated and None, the union member ``node`` selects by its kind or
    driver; constraints found on the way are added to ``meta``."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            base, *extra = typing.get_args(tp)
            for e in extra:
                meta.extend(getattr(e, "metadata", [e]))
            tp = base
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(tp) if a is not type(None)]
            models = [m for m in members if isinstance(m, type) and issubclass(m, BaseModel)]
            if len(members) == 1:
                tp = members[0]
            elif models and len(models) == len(members) and isinstance(node, dict):
                tag = next((node[k] for k in ("kind", "driver") if k in node), None)
                chosen = [m for m in models for k in ("kind", "driver")
                          if k in m.model_fields
                          and tag in typing.get_args(m.model_fields[k].annotation)]
                return chosen[0] if chosen else None
            else:
                return tp                           # a union of plain types
        else:
            return tp


def _schema_at(root: type[BaseModel], doc: Any, path: tuple) -> tuple[Any, list, Any]:
    """(type, constraints, parent model or None) of the value at ``path`` of ``doc``."""
    tp: Any = root
    node = doc
    meta: list = []
    parent = None
    for part in path:
        meta = []
        tp = _strip(tp, node, meta)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            parent = tp
            f = tp.model_fields.get(str(part))
            if f is None:
                return None, [], parent
            tp = f.annotation
            meta = list(f.metadata)
        elif typing.get_origin(tp) is dict:
            parent, tp = None, typing.get_args(tp)[1]
        elif typing.get_origin(tp) in (list, tuple):
            parent, tp = None, typing.get_args(tp)[0]
        else:
            return None, [], None
        node = node[part] if isinstance(node, (dict, list)) else None
    return _strip(tp, node, meta), meta, parent


def _upper(meta: list) -> float | None:
    for m in meta:
        if isinstance(m, annotated_types.Le):
            return m.le
        if isinstance(m, annotated_types.Lt):
            return m.lt
    return None


def _non_negative(meta: list) -> bool:
    return any(isinstance(m, annotated_types.Gt) and m.gt >= 0
               or isinstance(m, annotated_types.Ge) and m.ge >= 0 for m in meta)


# --------------------------------------------------------------------------- mutations


def _nodes(doc: Any, path: tuple = ()) -> list[tuple[tuple, Any]]:
    out = [(path, doc)]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _nodes(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _nodes(v, path + (i,))
    return out


def _get(doc: Any, path: tuple) -> Any:
    for part in path:
        doc = doc[part]
    return doc


def _set(doc: Any, path: tuple, value: Any) -> None:
    _get(doc, path[:-1])[path[-1]] = value


def _copy(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_copy(v) for v in doc]
    return doc


def _kind_of(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "str"
    if isinstance(value, (dict, list)):
        return "container"
    return "other"


def _replacement_is_bad(tp: Any, meta: list, new: Any) -> bool:
    """Whether the schema type ``tp`` (with constraints ``meta``) must refuse ``new``."""
    if tp is None:
        return False
    if isinstance(new, float) and not math.isfinite(new):
        return True                                # Frozen refuses inf and nan everywhere
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return not isinstance(new, dict)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType) or origin is typing.Literal:
        members = typing.get_args(tp)
        if origin is typing.Literal:
            return new not in members or isinstance(new, bool) != any(
                isinstance(m, bool) for m in members if m == new)
        if isinstance(new, bool) and bool not in members:
            return True
        if isinstance(new, (dict, list)):
            return True
        return False
    if origin in (list, tuple, dict):
        return not isinstance(new, (list, dict)) or (origin is dict) != isinstance(new, dict)
    if tp is bool:
        return not isinstance(new, bool)
    if tp is str:
        return not isinstance(new, str)
    if tp in (int, float):
        if isinstance(new, bool) or not isinstance(new, (int, float)):
            return True
        if tp is int and isinstance(new, float):
            return True
        upper = _upper(meta)
        if upper is not None and new > upper:
            return True
        return _non_negative(meta) and new < 0
    return False


def _mutate_value(rng: random.Random, op: str, value: Any) -> Any:
    kind = _kind_of(value)
    if op == "wrong-type":
        pool = {"number": ["text", True, [1, 2], {"x": 1}], "str": [7, 2.5, True, [1], {"x": 1}],
                "bool": [1, "true", [True]], "container": ["text", 3, True]}.get(kind, [1])
        return rng.choice(pool)
    if op == "bool":
        return rng.choice([True, False])
    if op == "string":
        return rng.choice(_STRINGS)
    if op == "non-finite":
        return rng.choice([math.inf, -math.inf, math.nan])
    if op == "huge-int":
        return rng.choice(_HUGE)
    return rng.choice(_NEGATIVE)                   # negative


def _document(rng: random.Random, target: str, workdir: Path) -> tuple[str, dict, type, str]:
    """(text, parsed, root model, file name) of a random library protocol or example
    session (whose protocol is named by its absolute path)."""
    from handlab.protocols.schema.protocol import Protocol
    from handlab.sessions.schema import SessionScript

    if target == "protocol":
        path = rng.choice(_PROTOCOLS)
        text = path.read_text()
        return text, tomllib.loads(text), Protocol, path.name
    path = rng.choice(_SESSIONS)
    doc = tomllib.loads(path.read_text())
    ref = doc["session"]["protocol"]
    if not ref.startswith("library:"):
        doc["session"]["protocol"] = str((path.parent / ref).resolve())
    return dumps(doc), doc, SessionScript, path.name


def _doc_case(rng: random.Random, target: str, op: str, workdir: Path) -> tuple[str, bool, str]:
    """(text, must_fail, note) of one mutated document."""
    text, doc, root, name = _document(rng, target, workdir)
    if op in ("duplicate-table", "duplicate-key"):
        lines = text.splitlines(keepends=True)
        if op == "duplicate-table":
            heads = [ln for ln in lines if re.match(r"^\[[^\[\]]+\]\s*(#.*)?$", ln)]
            if heads:
                head = rng.choice(heads)
                out = text + "\n" + head.split("#")[0].rstrip() + "\n"
                return out, _not_toml(out), f"{name}: {head.strip()} twice"
        keyed = [i for i, ln in enumerate(lines) if re.match(r"^[A-Za-z0-9_-]+\s*=", ln)]
        i = rng.choice(keyed)
        out = "".join(lines[:i + 1] + [lines[i]] + lines[i + 1:])
        return out, _not_toml(out), f"{name}: line {i + 1} twice ({lines[i].strip()[:40]})"
    nodes = _nodes(doc)[1:]
    if op == "delete-key":
        keyed = [(p, v) for p, v in nodes if isinstance(p[-1], str)]
        path, _ = rng.choice(keyed)
        new = _copy(doc)
        del _get(new, path[:-1])[path[-1]]
        _, _, parent = _schema_at(root, doc, path)
        field_info = parent.model_fields.get(path[-1]) if parent is not None else None
        must = field_info is not None and field_info.is_required()
        return dumps(new), must, f"{name}: delete {_show(path)}"
    if op == "unknown-key":
        tables = [(p, v) for p, v in _nodes(doc) if isinstance(v, dict)]
        path, _ = rng.choice(tables)
        new = _copy(doc)
        _get(new, path)["unknwon_key"] = 1
        tp, _, _ = _schema_at(root, doc, path) if path else (root, [], None)
        must = isinstance(tp, type) and issubclass(tp, BaseModel)
        return dumps(new), must, f"{name}: unknown key in {_show(path) or 'the top level'}"
    leaves = [(p, v) for p, v in nodes if _kind_of(v) not in ("container", "other")]
    path, old = rng.choice(leaves)
    value = _mutate_value(rng, op, old)
    new = _copy(doc)
    _set(new, path, value)
    tp, meta, _ = _schema_at(root, doc, path)
    must = _replacement_is_bad(tp, meta, value)
    shown = repr(value) if len(repr(value)) < 40 else repr(value)[:37] + "..."
    return dumps(new), must, f"{name}: {_show(path)} = {shown} (was {old!r})"[:160]


def _show(path: tuple) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _not_toml(text: str) -> bool:
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return True
    return False


def _file_case(rng: random.Random, kind: str, workdir: Path) -> tuple[str, str]:
    """(path, note) of a file that is not a protocol."""
    path = workdir / f"{kind}.toml"
    if kind == "garbage":
        path.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4000))))
    elif kind == "not-utf8":
        path.write_bytes(b'[protocol]\nid = "\xff\xfe"\n')
    elif kind == "empty":
        path.write_text(rng.choice(["", "\n\n", "   ", "# only a comment\n"]))
    elif kind == "deep-arrays":
        n = rng.randrange(1000, 20000)
        path.write_text("a = " + "[" * n + "]" * n + "\n")
    elif kind == "deep-tables":
        n = rng.randrange(1000, 20000)
        path.write_text("a = " + "{ b = " * n + "1" + " }" * n + "\n")
    elif kind == "too-large":
        path.write_text('title = "' + "x" * (MAX_FILE_BYTES + rng.randrange(1, 1000)) + '"\n')
    elif kind == "huge-string":
        path.write_text('[protocol]\ndescription = "' + "y" * (MAX_FILE_BYTES - 100) + '"\n')
    elif kind == "many-keys":                     # up to the file bound
        lines, size = [], 0
        while size < MAX_FILE_BYTES - 20:
            lines.append(f"k{len(lines)} = {len(lines)}\n")
            size += len(lines[-1])
        path.write_text("".join(lines[:rng.randrange(1, len(lines) + 1)]))
    elif kind == "dense-array":                   # the slowest TOML to parse, near the bound
        path.write_text("[protocol]\nlevels = [" + "1," * ((MAX_FILE_BYTES - 40) // 2) + "1]\n")
    elif kind == "dense-tables":
        path.write_text("blocks = [" + "{a=1}," * ((MAX_FILE_BYTES - 40) // 6) + "{a=1}]\n")
    elif kind == "folder":
        path = workdir / "a-folder.toml"
        path.mkdir(exist_ok=True)
    elif kind == "device":
        return rng.choice(["/dev/null", "/dev/zero"]), kind
    else:
        path = workdir / "missing" / "nothing.toml"
    return str(path), kind


def _stores(workdir: Path) -> list[str]:
    """Paths that are not handlab stores."""
    empty = workdir / "empty.sqlite"
    empty.write_bytes(b"")
    garbage = workdir / "garbage.sqlite"
    garbage.write_bytes(b"SQLite format 3\x00" + b"\x07" * 200)
    text = workdir / "notes.txt"
    text.write_text("not a store\n")
    return [str(empty), str(garbage), str(text), str(workdir), str(workdir / "none.sqlite"),
            "/dev/null", str(_SESSIONS[0])]


def _tables(workdir: Path) -> list[tuple[str, list[str]]]:
    """(path, --dv --subject --within options) of tables anova must refuse."""
    header = workdir / "header.csv"
    header.write_text("subject,cond,rt\n")
    columns = workdir / "columns.csv"
    columns.write_text("a,b\n1,2\n3,4\n")
    words = workdir / "words.csv"
    words.write_text("subject,cond,rt\n" + "".join(f"s{i},c{i % 2},fast\n" for i in range(8)))
    garbage = workdir / "garbage.csv"
    garbage.write_bytes(b"\xff\xfe\x00\x01" * 50)
    one = workdir / "one.csv"
    one.write_text("subject,cond,rt\ns1,a,1.0\n")
    std = ["--dv", "rt", "--subject", "subject", "--within", "cond"]
    return [(str(header), std), (str(columns), std), (str(words), std), (str(garbage), std),
            (str(one), std), (str(workdir / "none.csv"), std), (str(workdir), std),
            ("/dev/null", std), (str(columns), ["--dv", "a", "--subject", "b", "--within", "zz"])]


_BAD_SEEDS = ("-1", "1.5", "nan", "inf", "abc", "", str(2**63), str(2**200), "1e3", "0x10",
              "true", "--", "-9223372036854775809")


def _cli_case(rng: random.Random, command: str, workdir: Path) -> tuple[list[str], str]:
    session = str(EXAMPLES_DIR / "force-tracking-dry-run.toml")
    a_file = workdir / "a-file.txt"
    a_file.write_text("x\n")
    out = str(workdir / "out")
    if command == "validate":
        argv = rng.choice([["validate"], ["validate", session, "--bogus"],
                           ["validate", session, session], ["validate", str(workdir / "no.toml")],
                           ["validate", str(a_file)], ["validate", "--seed", "1", session]])
    elif command == "run":
        argv = rng.choice([
            ["run", session, "--seed", rng.choice(_BAD_SEEDS)],
            ["run", session, "--report", str(a_file)],
            ["run", str(workdir / "no.toml")],
            ["run", session, "--store"],
            ["run", session, "--bogus"],
            ["run", str(a_file), "--seed", "1"],
            ["run"]])
    elif command == "report":
        store = rng.choice(_stores(workdir))
        argv = rng.choice([["report", store, "--out", out], ["report", store],
                           ["report", store, "--out", str(a_file)],
                           ["report", store, "--out", out, "--sections"],
                           ["report", store, "--out", out, "--sections", "no-such-section"],
                           ["report", "--out", out]])
    elif command == "export":
        store = rng.choice(_stores(workdir))
        argv = rng.choice([["export", store, "--out", out],
                           ["export", store, "--out", out, "--format", "xlsx"],
                           ["export", store, "--out", str(a_file)], ["export", store],
                           ["export", store, "--out", out, "--overwrite", "yes"]])
    elif command == "stats":
        path, opts = rng.choice(_tables(workdir))
        argv = rng.choice([["stats", "anova", path, *opts], ["stats", "anova", path],
                           ["stats", "anova", path, *opts, "--listwise", "1"], ["stats"],
                           ["stats", "ttest", path], ["stats", "anova", path, "--dv", "rt"]])
    else:
        argv = rng.choice([[], ["bogus"], ["--verbose"], ["-v"], ["validate", "-x"],
                           ["devices", "scan", "--timeout", rng.choice(["nan", "-1", "1e9", ""])],
                           ["devices"], ["datasets", "evaluate", "no-such-dataset", "x",
                                         "--decoder", "svm"]])
    return list(argv), " ".join(argv)[:160]


def build_case(rng: random.Random, category: str, workdir: Path, *,
               must_fail_only: bool = False, attempts: int = 40) -> Case:
    """A random case of ``category`` whose files are written in ``workdir``.

    With ``must_fail_only``, mutations are drawn until one is bad by construction (at most
    ``attempts`` draws; then a non-finite value is written, which always is).
    """
    target, what = category.split(":")
    if target in ("protocol", "session"):
        for _ in range(attempts if must_fail_only else 1):
            text, must, note = _doc_case(rng, target, what, workdir)
            if must or not must_fail_only:
                break
        else:
            text, must, note = _doc_case(rng, target, "non-finite", workdir)
        path = workdir / f"{target}.toml"
        path.write_text(text)
        return Case(category, ["validate", str(path)], must, note, then_run=target == "session")
    if target == "file":
        path, note = _file_case(rng, what, workdir)
        return Case(category, ["validate", path], True, note)
    argv, note = _cli_case(rng, what, workdir)
    return Case(category, argv, True, note)


# --------------------------------------------------------------------------- running a case


class _Hang(BaseException):
    """A case ran past the kill time."""


def _alarm(signum: int, frame: Any) -> None:
    raise _Hang()


def run_case(argv: list[str], kill_after_s: float = _KILL_S) -> Outcome:
    """``handlab.cli.main(argv)`` in-process: exit status, what it printed, how long it took,
    and any exception that escaped it."""
    from handlab.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = list(logging.root.handlers)
    use_alarm = hasattr(signal, "SIGALRM") and _in_main_thread()
    previous = signal.signal(signal.SIGALRM, _alarm) if use_alarm else None
    if use_alarm:
        signal.setitimer(signal.ITIMER_REAL, kill_after_s)
    code: int | None = None
    exception = None
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except _Hang:
        exception = f"interrupted after {kill_after_s:g} s"
    except BaseException as exc:   # what escaped main is the finding
        exception = "".join(traceback.format_exception(exc))
    finally:
        seconds = time.perf_counter() - t0
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
        for h in list(logging.root.handlers):      # main's basicConfig wrote to our buffer
            if h not in handlers:
                logging.root.removeHandler(h)
    return Outcome(code, out.getvalue(), err.getvalue(), seconds, exception)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()




def problems(case: Case, outcome: Outcome, hang_s: float | None = HANG_S) -> list[str]:
    """What is wrong with how ``main`` handled ``case`` (empty when nothing is); a case
    longer than ``hang_s`` is a hang (None: time is not judged)."""
    found = []
    where = f"{case.category} [{case.note}] argv={case.argv[:6]}"
    if outcome.exception is not None:
        kind = "hang" if outcome.exception.startswith("interrupted") else "exception"
        found.append(f"{kind} out of main: {where}\n{outcome.exception}")
    if "Traceback" in outcome.stderr:
        found.append(f"traceback on stderr: {where}\n{outcome.stderr[-2000:]}")
    if hang_s is not None and outcome.seconds > hang_s:
        found.append(f"hang ({outcome.seconds:.2f} s > {hang_s:g} s): {where}")
    if outcome.exception is None:
        if outcome.code not in (0, 1, 2):
            found.append(f"exit status {outcome.code}: {where}")
        if outcome.code == 0 and case.must_fail:
            found.append(f"bad input accepted (exit 0): {where}\n{outcome.stdout[-500:]}")
        if outcome.code in (1, 2) and not re.search(r"error: \S", outcome.stderr):
            found.append(f"no error message on stderr: {where}\n{outcome.stderr[-500:]!r}")
    return found


def _record(t: Tally, case: Case, outcome: Outcome, limit: int) -> None:
    t.cases += 1
    t.by_category[case.category] += 1
    t.codes["exception" if outcome.exception else outcome.code] += 1
    if outcome.seconds > t.slowest[0]:
        t.slowest = (outcome.seconds, f"{case.category} [{case.note}]")
    found = problems(case, outcome)
    if outcome.exception is not None and not outcome.exception.startswith("interrupted") \
            or "Traceback" in outcome.stderr:
        t.tracebacks += 1
    if outcome.seconds > HANG_S or (outcome.exception or "").startswith("interrupted"):
        t.hangs += 1
    if outcome.exception is None and outcome.code == 0:
        if case.must_fail:
            t.accepted_bad += 1
        else:
            t.valid_mutations += 1
    if outcome.exception is None and outcome.code in (1, 2) and \
            not re.search(r"error: \S", outcome.stderr):
        t.no_message += 1
    for f in found:
        if len(t.found) < limit:
            t.found.append(f)


def warm_up() -> dict[str, float]:
    """Import what each command loads on its first call (the schema; pandas and the statistics
    for ``stats``; the analysis for ``report`` and ``export``), so that a case's time is its
    own. Returns the seconds of each first call."""
    times = {}
    with tempfile.TemporaryDirectory(prefix="handlab-warm-") as tmp:
        table = Path(tmp) / "ok.csv"
        table.write_text("subject,cond,rt\n" + "".join(
            f"s{i},{c},{1.0 + i * 0.1 + (0.3 if c == 'b' else 0.0) + 0.01 * (i % 3)}\n"
            for i in range(6) for c in ("a", "b")))
        for name, argv in (("validate", ["validate", str(_PROTOCOLS[0])]),
                           ("stats", ["stats", "anova", str(table), "--dv", "rt", "--subject",
                                      "subject", "--within", "cond"]),
                           ("report", ["report", "/dev/null", "--out", str(Path(tmp) / "r")]),
                           ("export", ["export", "/dev/null", "--out", str(Path(tmp) / "e")])):
            times[name] = run_case(argv).seconds
    return times


def campaign(cases: int, seed: int, categories: tuple[str, ...] = CATEGORIES,
             show: int = 20) -> Tally:
    """Run ``cases`` random cases (categories drawn uniformly) from ``seed``."""
    rng = random.Random(seed)
    tally = Tally()
    from handlab.cli import main  # noqa: F401  (imported once, outside the timings)

    tally.first_calls = warm_up()
    for _ in range(cases):
        category = rng.choice(categories)
        with tempfile.TemporaryDirectory(prefix="handlab-bad-") as tmp:
            case = build_case(rng, category, Path(tmp))
            outcome = run_case(case.argv)
            _record(tally, case, outcome, show)
            if case.then_run and outcome.exception is None and outcome.code != 0:
                run = Case(category.replace(":", ":run-"), ["run", *case.argv[1:]], True,
                           case.note)
                _record(tally, run, run_case(run.argv), show)
    return tally


def _print(t: Tally, seconds: float) -> None:
    print(f"cases tried: {t.cases} in {seconds:.1f} s (slowest {t.slowest[0]:.3f} s: "
          f"{t.slowest[1]})")
    print("first call of each command, imports included (not counted as cases): "
          + ", ".join(f"{k} {v:.2f} s" for k, v in t.first_calls.items()))
    print("by category:")
    for cat in sorted(t.by_category):
        print(f"  {cat:28s} {t.by_category[cat]}")
    print(f"tracebacks seen: {t.tracebacks}")
    print(f"hangs (> {HANG_S:g} s): {t.hangs}")
    print(f"bad-by-construction inputs accepted (exit 0): {t.accepted_bad}")
    print(f"failures without an error message: {t.no_message}")
    print(f"mutations that were valid (exit 0, not bad by construction): {t.valid_mutations}")
    print("exit codes: " + ", ".join(f"{k}: {v}" for k, v in
                                     sorted(t.codes.items(), key=lambda kv: str(kv[0]))))
    if t.found:
        print(f"first problems ({len(t.found)}):")
        for f in t.found:
            print("  - " + f.replace("\n", "\n    "))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.campaigns.bad_inputs",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=1000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--category", action="append", choices=CATEGORIES,
                   help="only these categories (repeatable)")
    p.add_argument("--show", type=int, default=20, help="problems listed at the end")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    tally = campaign(args.cases, args.seed, tuple(args.category or CATEGORIES), args.show)
    _print(tally, time.perf_counter() - t0)
    bad = tally.tracebacks + tally.hangs + tally.accepted_bad + tally.no_message
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
