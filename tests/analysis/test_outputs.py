"""Exports and reports are complete or absent: atomic output folders with a manifest."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from handlab.analysis import export as export_module
from handlab.analysis.errors import AnalysisError
from handlab.analysis.export import export_csv
from handlab.analysis.outputs import MANIFEST, atomic_output, check_output, read_manifest

from .test_export_report import small_store  # noqa: F401  (module-scoped store fixture)


def _write(folder: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def test_finished_output_has_a_manifest_of_every_file(tmp_path):
    target = tmp_path / "out"
    with atomic_output(target, kind="export") as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(".out.partial-")
        assert not target.exists()            # nothing visible under the target while writing
        _write(tmp, {"a.csv": b"x,y\n1,2\n", "streams/s/b.csv.gz": b"\x1f\x8b..."})
    doc = read_manifest(target)
    assert doc["kind"] == "export" and doc["format"] == 1
    assert doc["files"] == {
        "a.csv": {"bytes": 8, "sha256": hashlib.sha256(b"x,y\n1,2\n").hexdigest()},
        "streams/s/b.csv.gz": {"bytes": 5, "sha256": hashlib.sha256(b"\x1f\x8b...").hexdigest()}}
    assert check_output(target) == []
    assert [p.name for p in tmp_path.iterdir()] == ["out"]   # no temporary folder left


def test_check_output_finds_changed_missing_and_foreign_files(tmp_path):
    target = tmp_path / "out"
    with atomic_output(target, kind="report") as tmp:
        _write(tmp, {"report.html": b"<html>", "report.md": b"# r", "figures/f.png": b"png"})
    (target / "report.md").write_bytes(b"# R")
    (target / "figures" / "f.png").unlink()
    (target / "extra.txt").write_text("mine")
    assert check_output(target) == ["figures/f.png: missing",
                                    "report.md: changed since it was written",
                                    "extra.txt: not part of the output"]
    with pytest.raises(AnalysisError, match="holds no .handlab-output.json"):
        check_output(tmp_path)


def test_an_error_inside_leaves_no_folder_and_the_previous_output_intact(tmp_path):
    target = tmp_path / "out"
    with atomic_output(target, kind="export") as tmp:
        _write(tmp, {"trials.csv": b"old"})
    with pytest.raises(RuntimeError, match="disk"):
        with atomic_output(target, kind="export", overwrite=True) as tmp:
            _write(tmp, {"trials.csv": b"new, half written"})
            raise RuntimeError("disk full")
    assert (target / "trials.csv").read_bytes() == b"old" and check_output(target) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_overwrite_replaces_the_whole_folder(tmp_path):
    target = tmp_path / "out"
    with atomic_output(target, kind="export") as tmp:
        _write(tmp, {"trials.csv": b"old", "streams/x.csv.gz": b"gone"})
    with pytest.raises(AnalysisError, match=r"already holds a finished export; write into a new "
                                            r"or empty folder, or pass --overwrite"):
        with atomic_output(target, kind="export", option="--overwrite"):
            pass
    with atomic_output(target, kind="export", overwrite=True) as tmp:
        _write(tmp, {"trials.csv": b"new"})
    assert sorted(p.name for p in target.iterdir()) == [MANIFEST, "trials.csv"]
    assert (target / "trials.csv").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("content, message", [
    ({"notes.txt": b"mine"}, r"is not empty and is not a finished handlab export \(it holds "
                             r"notes\.txt\)"),
    ({"report.html": b"<html>"}, r"is not empty and is not a finished handlab export"),
])
def test_a_folder_with_other_files_is_never_replaced(tmp_path, content, message):
    target = tmp_path / "out"
    _write(target, content)
    with pytest.raises(AnalysisError, match=message):
        with atomic_output(target, kind="export", overwrite=True):
            pass
    assert {p.name for p in target.iterdir()} == set(content)


def test_a_report_folder_is_not_an_export(tmp_path):
    target = tmp_path / "out"
    with atomic_output(target, kind="report") as tmp:
        _write(tmp, {"report.html": b"<html>"})
    with pytest.raises(AnalysisError, match=r"holds a handlab report, not an export"):
        with atomic_output(target, kind="export", overwrite=True):
            pass


def test_an_output_written_before_manifests_is_recognised(tmp_path):
    target = tmp_path / "out"
    _write(target, {"trials.csv": b"a", "attempts.csv": b"b", "streams/s/x.csv.gz": b"c"})
    with pytest.raises(AnalysisError, match="already holds a finished export"):
        with atomic_output(target, kind="export"):
            pass
    with atomic_output(target, kind="export", overwrite=True) as tmp:
        _write(tmp, {"trials.csv": b"new"})
    assert check_output(target) == []


def test_a_file_as_target_is_refused(tmp_path):
    target = tmp_path / "out"
    target.write_text("a file")
    with pytest.raises(AnalysisError, match=r"'.*out' is a file; expected a folder"):
        with atomic_output(target, kind="report"):
            pass
    assert target.read_text() == "a file"


_KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from handlab.analysis.outputs import atomic_output

    with atomic_output(Path(sys.argv[1]), kind="export", overwrite=True) as tmp:
        (tmp / "trials.csv").write_text("complete table\\n")
        (tmp / "streams").mkdir()
        (tmp / "streams" / "half.csv.gz").write_bytes(b"\\x1f\\x8b truncated")
        os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.parametrize("earlier", [False, True])
def test_a_killed_writer_leaves_no_folder_that_looks_finished(tmp_path, earlier):
    target = tmp_path / "out"
    if earlier:
        with atomic_output(target, kind="export") as tmp:
            _write(tmp, {"trials.csv": b"earlier export"})
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target)])
    assert proc.returncode == -signal.SIGKILL
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".out.partial-")]
    assert len(leftovers) == 1 and (leftovers[0] / "trials.csv").is_file()
    assert read_manifest(leftovers[0]) is None            # never passes for finished
    if earlier:
        assert (target / "trials.csv").read_bytes() == b"earlier export"
        assert check_output(target) == []
    else:
        assert not target.exists()
    # the next writer of that target removes what the killed one left
    with atomic_output(target, kind="export", overwrite=True) as tmp:
        _write(tmp, {"trials.csv": b"complete"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert check_output(target) == []


def test_a_live_writers_folder_is_left_alone(tmp_path):
    """A temporary folder named after a running process (this one) is not removed."""
    target = tmp_path / "out"
    live = tmp_path / f".out.partial-{os.getpid()}-feedbeef"
    live.mkdir()
    with atomic_output(target, kind="export") as tmp:
        _write(tmp, {"trials.csv": b"x"})
    assert live.is_dir()


def test_an_export_that_fails_midway_keeps_the_earlier_export(small_store, tmp_path,  # noqa: F811
                                                              monkeypatch):
    out = tmp_path / "export"
    first = export_csv(small_store, out)
    before = {p: p.read_bytes() for p in first}
    real = export_module._write_stream
    calls = []

    def failing(stream, path, sep):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(28, "No space left on device", str(path))
        real(stream, path, sep)

    monkeypatch.setattr(export_module, "_write_stream", failing)
    with pytest.raises(OSError, match="No space left"):
        export_csv(small_store, out, overwrite=True)
    assert {p: p.read_bytes() for p in first} == before and check_output(out) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]
    manifest = json.loads((out / MANIFEST).read_text())
    assert set(manifest["files"]) == {p.relative_to(out).as_posix() for p in first}
