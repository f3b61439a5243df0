"""Start-up time of the ``uvsopt`` command against an older checkout, timed in the same run.

Each command (``uvsopt --help``, ``uvsopt list``) runs as a fresh interpreter with
``PYTHONPATH`` set to one source tree, so the time is what a user waits for: interpreter start,
imports and the command itself. The two trees alternate, one run each, for ``--repeats``
rounds (a loaded machine slows both alike); the report gives the median of each and the ratio
old / new. It also prints the ten slowest imports of the new tree's ``list`` (from
``python -X importtime``), the list to look at when start-up grows again.

Usage::

    git worktree add --detach /tmp/old 76f3de4
    python benchmarks/bench_cli_startup.py --old /tmp/old [--new .] [--repeats 15] [--out f.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = {"--help": ["--help"], "list": ["list"]}
_ENTRY = "import sys; from uvsopt.cli import main; sys.exit(main(sys.argv[1:]))"


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    return env


def time_command(tree: Path, argv: list[str]) -> float:
    """Wall time (s) of one ``uvsopt ARGV`` in a fresh interpreter importing from ``tree``."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _ENTRY, *argv], env=_env(tree), check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tree)
    return time.perf_counter() - t0


def slowest_imports(tree: Path, argv: list[str], n: int = 10) -> list[tuple[str, float]]:
    """The ``n`` imports with the largest cumulative time (ms) in ``uvsopt ARGV``."""
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", _ENTRY, *argv],
                          env=_env(tree), capture_output=True, text=True, cwd=tree, check=True)
    rows = []
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = (part.strip() for part in line[len("import time:"):].split("|"))
        rows.append((name, int(cumulative) / 1e3))
    return sorted(rows, key=lambda r: -r[1])[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="the older source tree")
    ap.add_argument("--new", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    old, new = args.old.resolve(), args.new.resolve()
    report: dict[str, object] = {"python": platform.python_version(), "old": str(old),
                                 "new": str(new), "repeats": args.repeats, "commands": {}}
    for name, argv in COMMANDS.items():
        for tree in (old, new):  # warm the file cache and the bytecode of both trees
            time_command(tree, argv)
        times: dict[str, list[float]] = {"old": [], "new": []}
        for _ in range(args.repeats):
            times["old"].append(time_command(old, argv))
            times["new"].append(time_command(new, argv))
        t_old, t_new = statistics.median(times["old"]), statistics.median(times["new"])
        report["commands"][name] = {"old_s": t_old, "new_s": t_new, "ratio": t_old / t_new}  # type: ignore[index]
        print(f"uvsopt {name:<7} old {t_old * 1e3:7.1f} ms   new {t_new * 1e3:7.1f} ms   "
              f"{t_old / t_new:5.1f}x faster")
    print("\nslowest imports of the new `uvsopt list` (cumulative ms):")
    for mod, ms in slowest_imports(new, COMMANDS["list"]):
        print(f"  {ms:7.1f}  {mod}")
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
