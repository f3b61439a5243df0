"""The ``uvsopt`` command: list, run, bench, view.

It starts without numpy: ``--help``, ``--version`` and ``list`` import nothing numerical, and
each command imports what it needs when it runs. Output into a closed pipe
(``uvsopt list | head -3``) ends quietly.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from uvsopt import __version__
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

#: Scenario kinds whose runs record a trajectory (``trajectory.npz``) that ``--replay`` shows;
#: the jacobian experiments and the fault campaign record none, nor does a trifocal scenario
#: with ``experiment.orb`` (a static three-view estimate).
_REPLAYABLE_KINDS = ("servo", "planning", "trifocal")

#: Exit status of a process whose standard output was closed under it (128 + SIGPIPE).
_EXIT_BROKEN_PIPE = 141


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

    from uvsopt.resources import shipped_dir

    # The shipped folder directly, not uvsopt.scenario (which loads numpy): listing is instant.
    for path in sorted(shipped_dir("scenarios").glob("*.toml")):
        desc = tomllib.loads(path.read_text(encoding="utf-8")).get("description", "")
        print(f"{path.stem:<28} {desc}")
    return 0


def _refusal(cfg: dict, args: argparse.Namespace) -> str | None:
    """Why ``run`` cannot honour its options for this scenario, before anything runs."""
    import inspect

    from uvsopt.runners import RUNNERS

    kind = cfg["kind"]
    if args.replay:
        orb = False
        if kind == "trifocal":
            from uvsopt.runners.trifocal import EXPERIMENT_KEYS

            orb = bool((cfg.get("experiment") or {}).get("orb", EXPERIMENT_KEYS["orb"]))
        if kind not in _REPLAYABLE_KINDS or orb:
            what = "a static ORB estimate (experiment.orb)" if orb else f"kind {kind!r}"
            return (f"--replay: scenario {cfg['name']!r} is {what} and records no trajectory "
                    f"to replay; --replay works for the kinds {list(_REPLAYABLE_KINDS)}")
    if args.workers not in (None, 1) or args.dask is not None:
        runner = RUNNERS[kind]
        if "sweep" not in inspect.signature(runner).parameters:
            return (f"--workers/--dask: the {kind} runner ({runner.__module__}) runs a single "
                    f"trial and has no trials to spread; drop --workers/--dask for "
                    f"scenario {cfg['name']!r}")
    return None


def _cmd_run(args: argparse.Namespace) -> int:
    from uvsopt.run import run_scenario
    from uvsopt.scenario import load_scenario

    if args.view:
        print("uvsopt: warning: --view is deprecated and will be removed; use --replay (it "
              "replays the finished run)", file=sys.stderr)
        args.replay = True
    overrides = args.set or ()
    refusal = _refusal(load_scenario(args.scenario, overrides), args)
    if refusal is not None:
        print(f"uvsopt: error: {refusal}", file=sys.stderr)
        return 2
    out = run_scenario(args.scenario, seed=args.seed, out=args.out, overrides=overrides,
                       progress=True, workers=args.workers, dask=args.dask)
    if args.summary:
        print(_summary(out.metrics, out.out_dir))
    else:
        print(json.dumps({k: out.metrics[k] for k in ("scenario", "seed", "success")
                          if k in out.metrics}))
        print(f"written to {out.out_dir}")
    if args.replay:
        sys.stdout.flush()
        _replay(out.out_dir)
    return 0


def _replay(run_dir: Path) -> None:
    """Replay a finished run in the meshcat viewer; wait for Ctrl-C only at a terminal."""
    from uvsopt.viz.replay import replay

    interactive = sys.stdin.isatty()
    viewer = replay(run_dir, block=interactive)
    if not interactive:
        viewer.close()


def _cmd_bench(args: argparse.Namespace) -> int:
    from uvsopt.bench import SUITE, run_bench

    extra = {"bench_planner": ["--baseline-tree", args.planner_baseline]} \
        if args.planner_baseline else None
    run_bench(quick=args.quick, out=Path(args.out), suite=tuple(args.only or SUITE),
              extra_args=extra)
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from uvsopt.viz.replay import replay

    replay(Path(args.dir))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``uvsopt`` command (no heavy imports)."""
    p = argparse.ArgumentParser(
        prog="uvsopt", description="Uncalibrated visual servoing and planning for robot arms."
    )
    p.add_argument("--version", action="version", version=f"uvsopt {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the shipped scenarios").set_defaults(func=_cmd_list)
    r = sub.add_parser("run", help="run a scenario (a shipped name or a TOML path)")
    r.add_argument("scenario")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key with a TOML value, e.g. camera.fx=480")
    r.add_argument("--replay", action="store_true",
                   help="after the run, replay it in a meshcat viewer (kinds servo, planning, "
                        "trifocal; refused up front for the others)")
    r.add_argument("--view", action="store_true",
                   help="deprecated alias of --replay")
    r.add_argument("--summary", action="store_true", help="print a one-screen summary")
    r.add_argument("--workers", type=int, default=None,
                   help="run a sweep's trials on a local process pool of N workers (kinds "
                        "with trials: jacobian, fault_campaign)")
    r.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run a sweep's trials on Dask: 'local' or a scheduler address")
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="benchmarks, reported as ratios against peers")
    b.add_argument("--quick", action="store_true")
    b.add_argument("--out", default="bench.json")
    b.add_argument("--only", action="append", default=[], metavar="SCRIPT",
                   help="run only this script of the suite, e.g. bench_planner (repeatable)")
    b.add_argument("--planner-baseline", default=None, metavar="DIR",
                   help="bench_planner also times the UVSBiRRT of this checkout (an earlier "
                        "commit: git worktree add DIR COMMIT) on the same problems")
    b.set_defaults(func=_cmd_bench)
    v = sub.add_parser("view", help="replay a finished run in the live viewer")
    v.add_argument("dir")
    v.set_defaults(func=_cmd_view)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``uvsopt`` command; returns its exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        status = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below
        return status
    except UvsoptError as e:
        print(f"uvsopt: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (``uvsopt list | head -3``): stop quietly, as Unix tools do.
        # Python flushes stdout again at exit; point it at /dev/null so that flush is silent.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return _EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
