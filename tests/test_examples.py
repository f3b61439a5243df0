"""Every script in docs/examples/ runs, in its quick mode, and checks its own result.

Each example asserts what it shows (the method succeeded, judged by ground truth), so a
stale example fails here. They run as their own processes from an unrelated folder, as a user
would run them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "docs" / "examples").glob("*.py"))


def test_the_three_uses_have_an_example() -> None:
    assert {p.stem for p in EXAMPLES} >= {"constrained_servoing", "plan_and_control",
                                           "meshcat_debugging"}


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs_in_quick_mode(script: Path, tmp_path: Path) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    argv = [sys.executable, str(script), "--quick"]
    if "--out" in script.read_text():
        argv += ["--out", str(tmp_path / "out")]
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert done.stdout.strip(), "an example prints what it found"
