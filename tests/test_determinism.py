"""Same seed, same numbers: every shipped scenario's metrics.json is bit-identical across runs.

Each scenario runs twice in quick mode, at the same time: once in this interpreter (after
whatever the other tests left behind) and once through the command line in a fresh interpreter
with another hash seed (so an iteration over a set or a dict built from one cannot hide), and
the two metrics files must agree exactly once timing keys are removed.

Quick mode is a table of ``--set`` overrides per scenario *kind*, so a new scenario of a known
kind is covered without touching this file, and a new kind fails loudly until it gets an entry.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from uvsopt.run import run_scenario
from uvsopt.runners import RUNNERS
from uvsopt.runners.judge import claim_problems
from uvsopt.scenario import list_scenarios, load_scenario
from uvsopt.sweep import map_trials

#: ``--set`` overrides that make one run of each scenario kind take a few seconds: few trials,
#: small databases, few steps. A new runner kind needs an entry here.
QUICK: dict[str, list[str]] = {
    "servo": [
        "database.samples=200",
        "controller.max_steps=25",
        "task.goal_frames=2",
    ],
    "jacobian": [
        "experiment.trials=3",
        "experiment.samples=300",
        "experiment.k=20",
        "experiment.ks=[10,20]",
        "experiment.fractions=[0.3]",
    ],
    "trifocal": [
        "database.samples=60",
        "controller.max_steps=20",
        "task.goal_frames=2",
        "experiment.noise_free=false",
        "experiment.six_point=false",
    ],
    # A few faults: a tracker, a timing and a frame fault (the campaign test runs them all).
    "fault_campaign": ["experiment.seeds=1", "experiment.quick=true",
                       'experiment.faults=["none","swap=10","joint_lag=0.05","frame_drop=0.2"]',
                       # the pixel runs: one image fault (the campaign test runs the others)
                       'experiment.quick_pixel_faults=["cover=30"]'],
    "planning": ["experiment.baselines=[]", "task.goal_frames=2"],
    "video": ["controller.max_steps=15", "task.goal_frames=2", 'experiment.codecs=["FFV1"]'],
    # Iteration budgets, not wall-clock limits, end the plans and re-plans: then a seed fixes
    # them (a re-plan cut by its time limit would differ from run to run).
    "replanning": ["database.samples=800", "controller.max_steps=30",
                   "experiment.segment_steps=10", "experiment.max_replans=1",
                   "experiment.max_iterations=60", "experiment.time_limit=60.0",
                   "experiment.replan_time_limit=60.0", "experiment.repair_time_limit=60.0",
                   "experiment.baseline=false",
                   "task.goal_frames=2"],
}
#: Added for scenarios through pixels (per kind), where every reading renders a frame.
QUICK_PIXELS: dict[str, list[str]] = {
    # the planner stops on its iteration budget, not on the (wall-clock) time limit, so that a
    # plan that is not found is not found the same way twice
    "planning": ["database.samples=100", "controller.max_steps=20",
                 "experiment.solvable_goals=false", "experiment.time_limit=30.0",
                 "experiment.max_iterations=100"],
}

#: Keys that hold wall-clock measurements, which no seed can fix.
TIMING_KEY = re.compile(r"(^|_)time_((median|max)_)?(ms|s)$|_per_s$")

_REPO = Path(__file__).resolve().parent.parent


def strip_timing(x):
    """``x`` without the timing keys, at any depth."""
    if isinstance(x, dict):
        return {k: strip_timing(v) for k, v in x.items() if not TIMING_KEY.search(k)}
    if isinstance(x, list):
        return [strip_timing(v) for v in x]
    return x


def _run(args: tuple[str, int, int | None, Path]) -> dict:
    """One quick run; the stripped metrics.json it wrote.

    ``hash_seed`` None: in this interpreter; otherwise ``uvsopt run`` in a fresh interpreter
    with that PYTHONHASHSEED.
    """
    name, seed, hash_seed, out = args
    cfg = load_scenario(name)
    quick = QUICK[cfg["kind"]] + (
        QUICK_PIXELS.get(cfg["kind"], []) if cfg["pixels"]["enabled"] else [])
    if hash_seed is None:
        run_scenario(name, seed=seed, out=out, overrides=quick)
    else:
        env = dict(os.environ, PYTHONHASHSEED=str(hash_seed), MPLBACKEND="Agg")
        cmd = [sys.executable, "-m", "uvsopt.cli", "run", name, "--seed", str(seed),
               "--out", str(out)]
        for item in quick:
            cmd += ["--set", item]
        proc = subprocess.run(cmd, cwd=_REPO, env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}"
    return strip_timing(json.loads((out / "metrics.json").read_text()))


def _numbers(x) -> int:
    if isinstance(x, dict):
        return sum(_numbers(v) for v in x.values())
    if isinstance(x, list):
        return sum(_numbers(v) for v in x)
    return int(isinstance(x, (int, float)) and not isinstance(x, bool))


def _first_difference(a, b, path="") -> str:
    if type(a) is not type(b):
        return f"{path or 'metrics'}: {a!r} != {b!r}"
    if isinstance(a, dict):
        for k in a.keys() | b.keys():
            if k not in a or k not in b:
                return f"{path}.{k}: present in only one run"
            d = _first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return ""
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path}: lengths {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return ""
    return "" if a == b else f"{path}: {a!r} != {b!r}"


def test_strip_timing_removes_exactly_the_timing_keys():
    m = {"wall_time_s": 1.0, "median_step_time_ms": 2.0, "solve_time_s": 3.0,
         "timing": {"gm|10": {"time_ms": {"median": 1.0}, "iterations": {"median": 7.0}}},
         "batch_queries_per_s": 5.0, "steps": 30, "final_time_error": 1.0,
         "runs": [{"time_ms": 1.0, "status": "ok"}]}
    assert strip_timing(m) == {"timing": {"gm|10": {"iterations": {"median": 7.0}}},
                               "steps": 30, "final_time_error": 1.0,
                               "runs": [{"status": "ok"}]}


def test_every_runner_kind_has_a_quick_mode():
    missing = sorted(set(RUNNERS) - set(QUICK))
    assert not missing, (
        f"scenario kind(s) {missing} have no quick-mode overrides: add an entry to QUICK in "
        f"{__file__} (few trials, small databases, few steps) so the determinism test covers them"
    )


@pytest.mark.parametrize("name", list_scenarios())
def test_same_seed_gives_identical_metrics(name, tmp_path):
    kind = load_scenario(name)["kind"]
    if kind not in QUICK:
        pytest.fail(f"scenario {name!r} is of kind {kind!r}, which has no quick-mode entry in "
                    f"QUICK ({__file__}); add one")
    jobs = [(name, 3, None, tmp_path / "a"), (name, 3, 4242, tmp_path / "b")]
    with ThreadPoolExecutor(2) as ex:  # two interpreters at once: one per core
        a, b = map_trials(_run, jobs, executor=ex)
    assert _numbers(a) >= 5, f"{name}: metrics.json holds almost nothing to compare: {a}"
    assert a == b, f"{name}: same seed, different metrics: {_first_difference(a, b)}"
    # The same quick runs judge the claims: every success a bool, never true unless the
    # method's own status claims it (tests/runners/test_success_claims.py has the why).
    assert "success" in json.dumps(a), f"{name}: metrics.json has no success to judge"
    problems = claim_problems(a)
    assert not problems, f"{name}: {problems}"


def test_another_seed_gives_other_metrics(tmp_path):
    # The comparison above is not vacuous: the metrics do depend on the seed.
    name = "jacobian_vs_k"
    jobs = [(name, 3, None, tmp_path / "a"), (name, 4, 0, tmp_path / "b")]
    with ThreadPoolExecutor(2) as ex:
        a, b = map_trials(_run, jobs, executor=ex)
    a.pop("seed"), b.pop("seed")
    assert a != b
