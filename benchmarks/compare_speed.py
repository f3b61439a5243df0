"""Time the loop step and the planner of two checkouts in one run: did a change slow them?

    python benchmarks/compare_speed.py OLD_CHECKOUT NEW_CHECKOUT [--rounds 3] [--quick]

Each round runs ``benchmarks/bench_loop.py`` and ``benchmarks/bench_planner.py`` of the old
checkout, then of the new one (each with its own code on ``PYTHONPATH``), so both see the same
machine load. Reported: per round and as the median over rounds, the loop step (its median
over all steps) and UVSBiRRT's median planning time, and the ratio new / old of each.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: (benchmark script, the row whose value is compared)
MEASURES = (("bench_loop.py", "loop_step"), ("bench_planner.py", "uvsbirrt_planning_time"))


def measure(checkout: Path, script: str, row: str, quick: bool) -> float:
    """One run of ``script`` from ``checkout``: the value of its row ``row`` (seconds)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        cmd = [sys.executable, str(checkout / "benchmarks" / script), "--out", str(out)]
        if quick:
            cmd.append("--quick")
        env = dict(os.environ, PYTHONPATH=str(checkout), MPLBACKEND="Agg")
        subprocess.run(cmd, check=True, env=env, cwd=tmp, capture_output=True, text=True)
        data = json.loads(out.read_text())
    rows = data["results"] if isinstance(data, dict) else data
    return float(next(r["value"] for r in rows if r["name"] == row))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="the benchmarks' quick modes")
    args = parser.parse_args(argv)
    values: dict[tuple[str, str], list[float]] = {}
    for k in range(args.rounds):
        for script, row in MEASURES:
            for label, checkout in (("old", args.old), ("new", args.new)):
                v = measure(checkout.resolve(), script, row, args.quick)
                values.setdefault((row, label), []).append(v)
                print(f"round {k}: {row:24s} {label}: {v * 1e3:9.3f} ms", flush=True)
    print()
    for _, row in MEASURES:
        old = float(np.median(values[(row, "old")]))
        new = float(np.median(values[(row, "new")]))
        print(f"{row:24s} old {old * 1e3:9.3f} ms  new {new * 1e3:9.3f} ms  "
              f"new/old {new / old:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
