"""``uvsopt bench``: run the benchmark scripts of ``benchmarks/`` and merge their ratios.

Each script measures its subject against a baseline timed in the same run (these machines are
shared and noisy: never an absolute time alone) and writes
``{"results": [{"name", "value", "unit", "baseline", "baseline_value", "ratio"}, ...]}``.
This command runs them one after the other, each in its own process, then writes one
``bench.json`` and prints one table.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from uvsopt.errors import UvsoptError

BENCH_DIR = Path(__file__).resolve().parent.parent / "benchmarks"

#: The suite, in the order data flows; scripts that are not present are reported as missing.
SUITE = ("bench_memory", "bench_jacobian", "bench_qp", "bench_loop", "bench_loop_scaling",
         "bench_planner", "bench_trifocal")


def _table(rows: list[dict[str, Any]]) -> str:
    head = f"{'benchmark':<44} {'value':>12} {'unit':<8} {'baseline':<34} {'ratio':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        v, ratio = r.get("value"), r.get("ratio")
        lines.append(
            f"{str(r.get('name'))[:44]:<44} "
            f"{(f'{v:.4g}' if isinstance(v, (int, float)) else str(v)):>12} "
            f"{str(r.get('unit', ''))[:8]:<8} {str(r.get('baseline', ''))[:34]:<34} "
            f"{(f'{ratio:.3g}' if isinstance(ratio, (int, float)) else '-'):>9}"
        )
    return "\n".join(lines)


def run_bench(quick: bool = False, out: Path = Path("bench.json"),
              suite: tuple[str, ...] = SUITE,
              extra_args: dict[str, list[str]] | None = None) -> dict[str, Any]:
    """Run every benchmark script (``--quick`` where asked) and merge their results.

    ``extra_args`` maps a script's name to more arguments for it (e.g. ``bench_planner``:
    ``["--baseline-tree", DIR]``).
    """
    unknown = sorted(set(suite) - set(SUITE))
    if unknown:
        raise UvsoptError(f"benchmarks must be among {', '.join(SUITE)}, got "
                          f"{', '.join(unknown)}")
    if not BENCH_DIR.is_dir():
        raise UvsoptError(
            f"the benchmark scripts are not installed (looked in {BENCH_DIR}); run "
            "`uvsopt bench` from a source checkout"
        )
    results: list[dict[str, Any]] = []
    runs: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in suite:
            script = BENCH_DIR / f"{name}.py"
            if not script.exists():
                runs[name] = {"status": "missing"}
                continue
            part = Path(tmp) / f"{name}.json"
            cmd = [sys.executable, str(script), "--out", str(part)] + (["--quick"] if quick
                                                                        else [])
            cmd += (extra_args or {}).get(name, [])
            print(f"running {name} ...", flush=True)
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0 or not part.exists():
                runs[name] = {"status": "failed", "wall_time_s": wall,
                              "stderr": proc.stderr[-2000:]}
                print(f"  {name} failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
                continue
            data = json.loads(part.read_text())
            for r in data.get("results", []):
                results.append({"suite": name, **r})
            runs[name] = {"status": "ok", "wall_time_s": wall}
    report = {"quick": quick, "runs": runs, "results": results}
    Path(out).write_text(json.dumps(report, indent=2) + "\n")
    print(_table(results))
    print(f"\nwritten to {out}")
    failed = [n for n, r in runs.items() if r["status"] == "failed"]
    if failed:
        raise UvsoptError(f"benchmarks failed: {', '.join(failed)}")
    return report
