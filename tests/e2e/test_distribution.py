"""The built wheel: one top-level import package, ``handlab``, holding every source file of the
five folders, the command line as ``handlab.cli`` and the package data (library protocols,
example sessions, firmware, line-protocol notes)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("models", "devices", "protocols", "sessions", "analysis")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """The file names in a wheel built from a fresh copy of the project (so that no build
    folder left in the working tree can add or hide a file)."""
    src, out = tmp_path_factory.mktemp("src") / "handlab", tmp_path_factory.mktemp("wheel")
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", "tests", "handlab-data",
        "reports"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q",
                           "-w", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = out.glob("handlab-*.whl")
    with zipfile.ZipFile(wheel) as z:
        return z.namelist()


def _expected(path: Path) -> str:
    """Where a source file of the repository lands in the wheel."""
    rel = path.relative_to(ROOT)
    if rel.parts[:2] == ("sessions", "cli"):
        return "handlab/cli/" + "/".join(rel.parts[2:])
    return "handlab/" + rel.as_posix()


def test_one_top_level_package(wheel_names: list[str]) -> None:
    top = {n.split("/")[0] for n in wheel_names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"handlab"}
    assert not any(n.startswith("handlab/__init__") for n in wheel_names)   # a namespace
    subpackages = {n.split("/")[1] for n in wheel_names if n.startswith("handlab/")}
    assert subpackages == {*PACKAGES, "cli"}
    assert not any(n.startswith("handlab/sessions/cli/") for n in wheel_names)


def test_every_source_file_and_the_package_data_are_in_the_wheel(
        wheel_names: list[str]) -> None:
    names = set(wheel_names)
    sources = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
               if "__pycache__" not in p.parts]
    missing = sorted(_expected(p) for p in sources if _expected(p) not in names)
    assert not missing, f"source files missing from the wheel: {missing}"
    data = [*ROOT.glob("protocols/library/*.toml"), *ROOT.glob("sessions/examples/*.toml"),
            ROOT / "devices" / "serial" / "PROTOCOLS.md",
            *(p for p in (ROOT / "devices" / "firmware").rglob("*") if p.is_file())]
    missing = sorted(_expected(p) for p in data if _expected(p) not in names)
    assert not missing, f"package data missing from the wheel: {missing}"


def test_no_package_imports_the_command_line_or_a_package_above_it() -> None:
    """models <- devices <- protocols <- sessions <- analysis; only handlab.cli knows them all.
    (A name imported only for type checking does not count, nor does a function-level import
    of a lower package.)"""
    order = {pkg: i for i, pkg in enumerate(PACKAGES)}
    bad = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("sessions", "cli"):
                continue
            for no, line in enumerate(path.read_text().splitlines(), 1):
                words = line.split()
                if len(words) < 2 or words[0] not in ("from", "import"):
                    continue
                target = words[1].split(".")
                if target[0] != "handlab" or len(target) < 2:
                    continue
                if target[1] == "cli" or order.get(target[1], -1) > order[pkg]:
                    bad.append(f"{rel}:{no}: {line.strip()}")
    assert not bad, "imports of a package above:\n" + "\n".join(bad)
