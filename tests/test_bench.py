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
