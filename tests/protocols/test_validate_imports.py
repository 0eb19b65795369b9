"""``handlab validate`` stays cheap: it counts the plan instead of expanding it and imports no
numpy (the trial kinds import their numerical code when a trial runs). Its timings are printed
by ``python -m tests.campaigns.validate_time``, not asserted here."""

from __future__ import annotations

import subprocess
import sys

from handlab.protocols import LIBRARY_DIR
from handlab.sessions import EXAMPLES_DIR

# the pattern SVM's spec takes its default sample caps from handlab.models.patterns
_NEEDS_MODELS = "motion-patterns-svm"


def test_validate_imports_no_numpy() -> None:
    paths = sorted(LIBRARY_DIR.glob("*.toml")) + sorted(EXAMPLES_DIR.glob("*.toml"))
    files = [str(p) for p in paths if _NEEDS_MODELS not in p.name]
    assert len(files) >= 12
    code = ("import contextlib, io, sys\nfrom handlab.cli import main\n"
            f"for f in {files!r}:\n"
            "    with contextlib.redirect_stdout(io.StringIO()):\n"
            "        assert main(['validate', f]) == 0, f\n"
            "    assert 'numpy' not in sys.modules, f\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout == "ok\n", out.stderr


def test_validate_counts_a_plan_it_would_take_seconds_to_expand() -> None:
    code = ("import sys\nfrom handlab.cli import main\nimport handlab.protocols.plan as plan\n"
            "def refuse(*a, **k):\n    raise AssertionError('validate expanded the plan')\n"
            "plan.expand_plan = refuse\n"
            f"sys.exit(main(['validate', {str(LIBRARY_DIR / 'esf-grasp-sets.toml')!r}]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "15000 plan entries per subject" in out.stdout
