"""The ``uvsopt`` command: list, run, bench, view."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from uvsopt.errors import UvsoptError

#: The metrics a one-screen summary shows first, when a scenario has them (the rest are in
#: metrics.json).
_HEADLINE = (
    "success", "status", "stop_reason", "steps", "final_image_error_px",
    "final_position_error_m", "final_rotation_error_deg", "min_fov_margin_px",
    "min_occlusion_margin_px", "occluded_steps", "fov_exit_steps", "joint_limit_violations",
    "constraint_events", "planning_status", "planning_time_s", "waypoints",
    "goal_estimate_error_deg", "direct_servo_status", "median_step_time_ms", "wall_time_s",
)


def _shown(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v)[:60]
    return str(v)


def _summary(metrics: dict, out_dir: Path) -> str:
    """One screen: the headline metrics, one line per baseline, the files written."""
    lines = [f"uvsopt run {metrics.get('scenario')} (seed {metrics.get('seed')})", ""]
    keys = [k for k in _HEADLINE if k in metrics]
    if not keys:  # an experiment runner: its own top-level scalars
        keys = [k for k, v in metrics.items() if not isinstance(v, (dict, list))
                and k not in ("scenario", "seed")][:20]
    width = max([len(k) for k in keys] + [8])
    for k in keys:
        lines.append(f"  {k:<{width}}  {_shown(metrics[k])}")
    baselines = metrics.get("baselines")
    if isinstance(baselines, dict) and baselines:
        lines += ["", "  baselines (same world, same goal):"]
        for name, b in baselines.items():
            if not isinstance(b, dict):
                continue
            parts = [f"{k} {_shown(b[k])}" for k in ("success", "status", "steps",
                                                     "final_image_error_px", "occluded_steps",
                                                     "fov_exit_steps") if k in b]
            lines.append(f"    {name:<18} " + (", ".join(parts) or "not run"))
    rest = len(metrics) - len(keys) - 2 - ("baselines" in metrics)
    if rest > 0:
        lines.append(f"  ... and {rest} more in metrics.json")
    lines += ["", f"written to {out_dir}/:"]
    files = sorted(p.name for p in out_dir.iterdir() if p.is_file())
    lines.append("  " + "  ".join(files))
    return "\n".join(lines)


def _cmd_list(args: argparse.Namespace) -> int:
    import tomllib

    from uvsopt.scenario import list_scenarios, resolve_scenario_path

    for name in list_scenarios():
        desc = tomllib.loads(resolve_scenario_path(name).read_text()).get("description", "")
        print(f"{name:<28} {desc}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from uvsopt.scenario import run_scenario

    out = run_scenario(args.scenario, seed=args.seed, out=args.out, overrides=args.set or (),
                       view=args.view, progress=True, workers=args.workers, dask=args.dask)
    if args.summary:
        print(_summary(out.metrics, out.out_dir))
    else:
        print(json.dumps({k: out.metrics[k] for k in ("scenario", "seed", "success")
                          if k in out.metrics}))
        print(f"written to {out.out_dir}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from uvsopt.bench import run_bench

    run_bench(quick=args.quick, out=Path(args.out))
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from uvsopt.viz.meshcat import replay

    replay(Path(args.dir))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uvsopt", description="Uncalibrated visual servoing and planning for robot arms."
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the shipped scenarios").set_defaults(func=_cmd_list)
    r = sub.add_parser("run", help="run a scenario (a shipped name or a TOML path)")
    r.add_argument("scenario")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key with a TOML value, e.g. camera.fx=480")
    r.add_argument("--view", action="store_true", help="show the run in a live meshcat viewer")
    r.add_argument("--summary", action="store_true", help="print a one-screen summary")
    r.add_argument("--workers", type=int, default=None,
                   help="run a sweep's trials on a local process pool of N workers")
    r.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run a sweep's trials on Dask: 'local' or a scheduler address")
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="benchmarks, reported as ratios against peers")
    b.add_argument("--quick", action="store_true")
    b.add_argument("--out", default="bench.json")
    b.set_defaults(func=_cmd_bench)
    v = sub.add_parser("view", help="replay a finished run in the live viewer")
    v.add_argument("dir")
    v.set_defaults(func=_cmd_view)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except UvsoptError as e:
        print(f"uvsopt: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
