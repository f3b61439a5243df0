"""`uvsopt bench --quick` in the test suite: every benchmark script runs and reports ratios.

Speed itself is not asserted here (these machines are shared and noisy): the numbers are read
from the written table, and docs/results.md holds a full run's.
"""

import json

from uvsopt.bench import SUITE, run_bench


def test_quick_bench_runs_every_script_and_writes_ratios(tmp_path, capsys):
    out = tmp_path / "bench.json"
    report = run_bench(quick=True, out=out)
    assert json.loads(out.read_text()) == report
    assert {name: r["status"] for name, r in report["runs"].items()} == dict.fromkeys(SUITE, "ok")
    rows = report["results"]
    assert {r["suite"] for r in rows} == set(SUITE)
    for r in rows:
        assert {"name", "value", "unit", "baseline", "baseline_value", "ratio"} <= set(r), r
        assert isinstance(r["baseline"], str) and r["baseline"]
    table = capsys.readouterr().out
    assert "benchmark" in table and "ratio" in table and str(out) in table


def test_loop_benchmark_drives_the_servo_runner_exactly(tmp_path, monkeypatch):
    """The step the benchmark times step by step is the runner's own run, reading for reading."""
    import sys
    from pathlib import Path

    import numpy as np

    from uvsopt.runners import servo as servo_runner
    from uvsopt.scenario import load_scenario

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import bench_loop

    seed = 3
    driven = bench_loop.driven_runs([seed])
    cfg = load_scenario("servo_outliers", bench_loop.SCENARIOS["servo_outliers"][1])
    servo_runner.run(cfg, seed=seed, out_dir=tmp_path, figures=False)
    logged = np.load(tmp_path / "trajectory.npz")
    q_driven = np.array([q for q, *_ in driven["readings"]])
    # The runner's log has one more reading (the last, at which it stopped).
    np.testing.assert_array_equal(q_driven, logged["loop_q"][:-1])
    assert len(driven["step"]) == len(logged["loop_step_time"])
    sys.modules.pop("bench_loop", None)
