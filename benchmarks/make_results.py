"""Re-run the sweeps and benchmarks behind docs/results.md and rewrite its tables.

    python benchmarks/make_results.py                 # every section: run, then rewrite
    python benchmarks/make_results.py --only servo    # re-run one section, rewrite all tables
    python benchmarks/make_results.py --only e2 --only e5   # the Jacobian sections alone
    python benchmarks/make_results.py --render        # rewrite the tables from the data only
    python benchmarks/make_results.py --check         # exit 1 if a table differs from its data
    python benchmarks/make_results.py --list          # the sections and their commands

Every section runs shipped commands (``uvsopt run``, the ``benchmarks/sweep_*.py`` scripts,
``uvsopt bench``) and keeps their JSON output in ``docs/generated/``; the tables of
docs/results.md (and the campaign table of docs/fault_campaign.md) sit between
``<!-- table:NAME -->`` and ``<!-- /table:NAME -->`` markers and are rendered from those files
only, so every number in a table has a producer and a file. The text around the tables is
written by hand and says what the tables show.

Seeds. The reported seeds are fresh: 1000-1019 for the servo scenarios (1000-1049 for
servo_small_memory), 1000-1049 for the
planning sweeps (``planning_more``: 1000-1019 with outliers in the memories, 1000-1009 for
planning_wam3 and planning_line_obstacle; 1000-1019 for occlusion_demo_pixels and
servo_outliers_pixels), 1000-1009
for the three-view scenarios (beside them 0-9 for the ORB-driven ones), campaign
seed 1000 (20 seeds drawn from it) for the fault campaign and seed 1000 for the Jacobian
experiments. The servo tables show beside them seeds
0-19, on which the safety distance (14 px) and the robust dampers' tolerance (3 px) were tuned.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "generated"
RESULTS = ROOT / "docs" / "results.md"
FAULTS = ROOT / "docs" / "fault_campaign.md"

PY = sys.executable
FRESH = 1000
SERVO = ("servo_small_memory", "servo_outliers", "servo_fov", "servo_occlusion_local")
TRIFOCAL = ("trifocal_t1", "trifocal_t2", "trifocal_t3_b01", "trifocal_t3_b05",
            "trifocal_t3_b09", "trifocal_t4", "trifocal_t5")
#: The Jacobian experiments, one section each (the estimator may change on its own):
#: section -> {data name: (scenario, overrides)}.
JACOBIAN = {
    "e1": {"jacobian_vs_k": ("jacobian_vs_k", [])},
    "e2": {"jacobian_vs_outliers": ("jacobian_vs_outliers", []),
           "jacobian_vs_outliers_r03": ("jacobian_vs_outliers", ["experiment.radius=0.3"])},
    "e3": {"estimator_comparison": ("estimator_comparison", [])},
    "e4": {"jacobian_timing": ("jacobian_timing", [])},
    "e5": {"outlier_replacement": ("outlier_replacement", []),
           "outlier_replacement_r03": ("outlier_replacement", ["experiment.radius=0.3"])},
    "e6": {"outlier_replacement_robot": ("outlier_replacement_robot", [])},
}

#: The camera perturbation of the ``perturbed_camera`` section (scenario keys, sim side).
PERTURBED = ("camera.perturb_focal=0.25", "camera.perturb_center_px=15.0",
             "camera.perturb_mount_rad=0.1")

#: planning_wam4's triangle, 0.0045 m lower (the start inside the occlusion margin).
LOWER_OBSTACLE = ('[{shape="triangle", size=0.05, frame="start_camera", '
                  'center=[0.02, -0.0385, 0.2], normal=[0.0, 0.0, -1.0], tracked=[0, 1, 2]}]')

#: Names that stand for several sections.
ALIASES = {"jacobian": list(JACOBIAN)}


def _bench(name: str) -> str:
    return str(ROOT / "benchmarks" / f"{name}.py")


RUNS = ROOT / "runs" / "make_results"


def _uvsopt_run(scenario: str, data: str, overrides: Sequence[str] = (),
                seed: int = FRESH, extra: Sequence[str] = ()) -> list[str]:
    """``uvsopt run`` into ``runs/make_results/<data>``; :func:`run_section` keeps its
    metrics.json as ``docs/generated/<data>.json`` and its figures in docs/figures."""
    sets = [a for o in overrides for a in ("--set", o)]
    return [PY, "-m", "uvsopt.cli", "run", scenario, "--seed", str(seed), "--out",
            str(RUNS / data), *sets, *extra]


#: Figures of a run that docs/results.md shows: run folder -> [(file, docs/figures name)].
FIGURES: dict[str, list[tuple[str, str]]] = {
    "jacobian_vs_k": [("jacobian_vs_k.png", "jacobian_vs_k.png")],
    "jacobian_vs_outliers": [("jacobian_vs_outliers.png", "jacobian_vs_outliers.png")],
    "estimator_comparison": [("estimator_comparison_true_jacobian.png",
                              "estimator_comparison_true_jacobian.png")],
    "jacobian_timing": [("jacobian_timing.png", "jacobian_timing.png")],
    "outlier_replacement": [("outlier_replacement.png", "outlier_replacement.png")],
    **{f"figure_{sc}": [("servo.png", f"{sc}.png")] for sc in SERVO},
    "figure_occlusion_demo": [("planning_image.png", "occlusion_demo_image.png"),
                              ("planning_trees.png", "occlusion_demo_trees.png")],
    "figure_planning_wam4": [("planning_image.png", "planning_wam4_image.png"),
                             ("planning_trees.png", "planning_wam4_trees.png")],
    "figure_trifocal_t1": [("trifocal.png", "trifocal_t1.png")],
    "figure_trifocal_orb_servo": [("orb_frames.png", "trifocal_orb_servo_frames.png")],
    "figure_trifocal_t5": [("trifocal.png", "trifocal_t5.png"),
                           ("retreat.png", "trifocal_t5_retreat.png")],
}


def commands() -> dict[str, list[tuple[list[str], str]]]:
    """Section -> [(argv, the JSON file it leaves in docs/generated)]."""
    out: dict[str, list[tuple[list[str], str]]] = {}
    for section, runs in JACOBIAN.items():
        out[section] = [(_uvsopt_run(sc, key, ov), f"{key}.json")
                        for key, (sc, ov) in runs.items()]
    # Fresh seeds: 20 per scenario, 50 for the cheap small-memory one.
    fresh = {sc: 50 if sc == "servo_small_memory" else 20 for sc in SERVO}
    for section, first, tag in (("servo", FRESH, ""), ("servo_tuning", 0, "_tuning")):
        out[section] = [([PY, _bench("sweep_servo"), sc, "--seeds",
                          str(fresh[sc] if first == FRESH else 20), "--first-seed", str(first),
                          "--jobs", "1", "--out", str(DATA / f"{sc}{tag}.json")],
                         f"{sc}{tag}.json") for sc in SERVO]
    out["trifocal"] = [([PY, _bench("sweep_trifocal"), *TRIFOCAL, "--seeds", "10",
                         "--first-seed", str(FRESH), "--jobs", "1", "--out",
                         str(DATA / "trifocal.json")], "trifocal.json")]
    # The trifocal servo through ORB matches on rendered views (about 2 min a seed under
    # load, two at a time): fresh seeds, and the seeds it was tuned on.
    for section, first, tag in (("trifocal_orb", FRESH, ""), ("trifocal_orb_tuning", 0,
                                                               "_tuning")):
        out[section] = [([PY, _bench("sweep_trifocal"), "trifocal_orb_servo",
                          "trifocal_orb_servo_t2", "--seeds", "10", "--first-seed", str(first),
                          "--jobs", "2", "--out", str(DATA / f"trifocal_orb_servo{tag}.json")],
                         f"trifocal_orb_servo{tag}.json")]
    # The planner comparisons keep the oracle (the unfiltered sweep needs it goal by goal);
    # the single-tree UVSRRT is left to benchmarks/bench_planner.py (time on 2 shared cores).
    oracle_only = ["--set", 'experiment.baselines=["rrtconnect"]']
    outliers = ["--set", "database.outlier_fraction=0.2",
                "--set", 'database.outlier_types=["lost","offset","swap"]']
    plan_runs = [
        ("planning_wam4", 50, [], "planning_wam4.json"),
        # Every goal run, so failures dominate the time: 5 s for the planner and the oracle,
        # no direct-servo baselines.
        ("planning_wam4", 50, ["--set", "experiment.solvable_goals=false",
                               "--set", "experiment.direct_variants=[]",
                               "--set", "experiment.time_limit=5.0",
                               "--set", "experiment.oracle_time_limit=5.0"],
         "planning_wam4_unfiltered.json"),
        ("occlusion_demo", 1, [], "occlusion_demo.json"),
        ("occlusion_demo_ur5", 1, [], "occlusion_demo_ur5.json"),
    ]
    # Not in the default run (2 shared cores); ``--only planning_more`` runs them.
    more = [
        ("planning_wam4", 20, outliers, "planning_wam4_outliers.json"),
        ("planning_wam3", 10, [], "planning_wam3.json"),
        ("planning_line_obstacle", 10, [], "planning_line_obstacle.json"),
    ]
    def sweep(runs: list[tuple[str, int, list[str], str]]) -> list[tuple[list[str], str]]:
        return [([PY, _bench("sweep_planning"), sc, "--seeds", str(n), "--first-seed",
                  str(FRESH), "--jobs", "1", *oracle_only, *extra, "--out", str(DATA / f)], f)
                for sc, n, extra, f in runs]

    plan = sweep(plan_runs)
    # Through pixels: every reading a rendered frame tracked by the AprilTag front end (about
    # 3 min a seed under load: the 1,200 frames of the exploration dominate), two at a time.
    # The UR5's 1000-1019 were spent (its memory, goal-estimate restarts and goal filter were
    # set after looking at them), then 1020-1039 (the continuity rule was set after looking at
    # their failures): its fresh seeds are 1040-1059, the two earlier sets run beside them.
    out["pixels"] = [([PY, _bench("sweep_planning"), sc, "--seeds", "20",
                       "--first-seed", str(first), "--jobs", "2", "--out",
                       str(DATA / f"{sc}{tag}.json")], f"{sc}{tag}.json")
                     for sc, first, tag in (("occlusion_demo_pixels", FRESH, ""),
                                            ("occlusion_demo_ur5_pixels", FRESH + 40, "_1040"),
                                            ("occlusion_demo_ur5_pixels", FRESH + 20, "_1020"),
                                            ("occlusion_demo_ur5_pixels", FRESH, ""))]
    out["planning_more"] = sweep(more)
    # E8 through pixels: outliers born in the images (a strip over a tag's corner, a
    # look-alike tag), fresh seeds and the tuning seeds beside them, two at a time.
    # (Tuning seeds 0-9 only: the tuning stopped there so that the fresh seeds could run.)
    out["pixels_outliers"] = [
        ([PY, _bench("sweep_servo"), "servo_outliers_pixels", "--seeds", str(n),
          "--first-seed", str(first), "--jobs", "2", "--out",
          str(DATA / f"servo_outliers_pixels{tag}.json")], f"servo_outliers_pixels{tag}.json")
        for first, n, tag in ((FRESH, 20, ""), (0, 10, "_tuning"))]
    # Starts inside a margin: the camera's intrinsics and mount perturbed per seed (sim side),
    # the flagship and planning_wam4 on 20 fresh seeds; no planner comparisons (time).
    perturbed = [a for kv in PERTURBED for a in ("--set", kv)]
    out["perturbed_camera"] = [
        ([PY, _bench("sweep_planning"), sc, "--seeds", "20", "--first-seed", str(FRESH),
          "--jobs", "1", *perturbed, "--set", "experiment.baselines=[]",
          "--set", "experiment.direct_variants=[]", "--per-seed",
          "--out", str(DATA / f"{sc}_perturbed_camera.json")], f"{sc}_perturbed_camera.json")
        for sc in ("occlusion_demo", "planning_wam4")]
    # The same camera perturbation with the obstacle 0.0045 m lower at the start (about 14 px
    # in the image): most starts are then predicted inside the 14 px occlusion margin. With
    # the recovery, and without it (experiment.recover_start=false), on 10 fresh seeds. The
    # oracle's goal filter is off: its checker refuses a start inside the margin at the truth.
    for tag, extra in (("", []), ("_norecovery", ["--set", "experiment.recover_start=false"])):
        name = f"planning_wam4_start_in_margin{tag}.json"
        out["perturbed_camera"].append((
            [PY, _bench("sweep_planning"), "planning_wam4", "--seeds", "10", "--first-seed",
             str(FRESH), "--jobs", "1", *perturbed, "--set", f"obstacles={LOWER_OBSTACLE}",
             "--set", "experiment.baselines=[]", "--set", "experiment.direct_variants=[]",
             "--set", "experiment.solvable_goals=false", *extra, "--per-seed",
             "--out", str(DATA / name)], name))
    out["planning"] = plan
    # An obstacle with no memory appears (or moves) mid-run: the re-planning follower beside
    # its baseline on 20 fresh seeds each: the WAM scenario on 1180-1199, the moving square on
    # 1200-1219 (their re-plans bounded by iterations; the moving square's 1180-1199 were spent
    # on its 200-step wait), the UR5 on 1120-1139 (clock limits).
    # Lower seeds were spent on earlier versions (docs/generated/replan_spent/,
    # docs/results.md).
    out["replan"] = [([PY, _bench("sweep_replan"), sc, "--seeds", str(n), "--first-seed",
                       str(first), "--jobs", "2", "--out", str(DATA / f"{sc}.json")],
                      f"{sc}.json")
                     for sc, n, first in (("replan_obstacle_appears", 20, FRESH + 180),
                                          ("replan_obstacle_ur5", 20, FRESH + 120),
                                          ("moving_obstacle", 20, FRESH + 200))]
    out["faults"] = [(_uvsopt_run("fault_campaign", "fault_campaign", [],
                                  extra=["--workers", "1"]),
                      "fault_campaign.json")]
    # The campaign's timing faults alone (5 seeds drawn from the campaign seed), beside "none".
    timing_faults = ('experiment.faults=["none","latency=1","latency=2","latency=3",'
                     '"joint_lag=0.05","joint_lag=0.1","frame_drop=0.1","frame_drop=0.2",'
                     '"jitter=0.005"]')
    # The campaign's pixel runs alone (servo_pixels under the image faults, the first 4 seeds
    # drawn from the campaign seed: two rounds of the two workers).
    out["faults_pixels"] = [(_uvsopt_run("fault_campaign", "fault_campaign_pixels",
                                         ["experiment.scenarios=[]", "experiment.pixel_seeds=4"],
                                         extra=["--workers", "2"]),
                             "fault_campaign_pixels.json")]
    out["faults_timing"] = [(_uvsopt_run("fault_campaign", "fault_campaign_timing",
                                         [timing_faults, "experiment.seeds=5"],
                                         extra=["--workers", "1"]),
                             "fault_campaign_timing.json")]
    # Camera latency (2 frames) and joint lag (50 ms): latency-aware against blind.
    out["timing"] = [([PY, _bench("sweep_timing"), "--seeds", "20", "--first-seed", str(FRESH),
                       "--latency", "2", "--lag", "0.05", "--jobs", "1", "--out",
                       str(DATA / "timing.json")], "timing.json")]
    # The figures the docs show: one run of each, at the first fresh seed.
    out["figures"] = [(_uvsopt_run(sc, f"figure_{sc}"), f"figure_{sc}.json")
                      for sc in (*SERVO, "occlusion_demo", "planning_wam4",
                                 "trifocal_t1", "trifocal_t5", "trifocal_orb_servo")]
    # Quick mode (smaller problems, fewer repetitions): the full suite takes longer than 2
    # shared cores allow here; drop --quick for the full table.
    # The servo step as the scenarios run it, over the fresh seeds, one process at a time.
    out["step_time"] = [([PY, _bench("bench_loop"), "--seeds", "20", "--first-seed",
                          str(FRESH), "--out", str(DATA / "step_time.json")], "step_time.json")]
    out["bench"] = [([PY, "-m", "uvsopt.cli", "bench", "--quick", "--out",
                      str(DATA / "benchmarks.json")], "benchmarks.json")]
    return out


def run_section(name: str) -> None:
    """Run one section's commands (nice'd: the machine may be shared)."""
    DATA.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for argv, produced in commands()[name]:
        t0 = time.perf_counter()
        print(f"[{name}] {' '.join(argv)}", flush=True)
        subprocess.run(["nice", "-n", "10", *argv], check=True, env=env, cwd=ROOT)
        if "run" in argv[:5]:  # a scenario run: keep its metrics and the figures the docs show
            run_dir = Path(argv[argv.index("--out") + 1])
            shutil.copyfile(run_dir / "metrics.json", DATA / produced)
            for src, dst in FIGURES.get(run_dir.name, []):
                if (run_dir / src).exists():
                    shutil.copyfile(run_dir / src, ROOT / "docs" / "figures" / dst)
        print(f"[{name}] -> docs/generated/{produced} ({time.perf_counter() - t0:.0f} s)",
              flush=True)


# --------------------------------------------------------------------------- rendering


def load(name: str) -> Any:
    """A generated JSON file (``docs/generated/<name>``), or None if it is not there yet."""
    p = DATA / name
    return json.loads(p.read_text()) if p.exists() else None


RENDERERS: dict[str, Callable[[], str]] = {}


def renderer(name: str) -> Callable[[Callable[[], str]], Callable[[], str]]:
    def deco(fn: Callable[[], str]) -> Callable[[], str]:
        RENDERERS[name] = fn
        return fn
    return deco


def replace_tables(text: str, tables: dict[str, str]) -> str:
    """``text`` with every marked table replaced by its rendering (missing data: left as is)."""
    for name, body in tables.items():
        start, end = f"<!-- table:{name} -->", f"<!-- /table:{name} -->"
        i, j = text.find(start), text.find(end)
        if i < 0 or j < i:
            continue
        text = text[: i + len(start)] + "\n" + body.rstrip("\n") + "\n" + text[j:]
    return text


def render_all() -> dict[str, str]:
    out = {}
    for name, fn in RENDERERS.items():
        try:
            out[name] = fn()
        except (TypeError, KeyError) as e:  # data not produced yet, or partial
            out[name] = f"(not generated: {type(e).__name__} {e})\n"
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", action="append", default=[], metavar="SECTION",
                   help="re-run only this section (repeatable)")
    p.add_argument("--render", action="store_true", help="only rewrite the tables")
    p.add_argument("--no-render", action="store_true", help="only run the commands")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if a table in the docs differs from its data")
    p.add_argument("--list", action="store_true")
    args = p.parse_args(argv)
    sections = commands()
    if args.list:
        for name, cmds in sections.items():
            for argv_, produced in cmds:
                print(f"{name}: {' '.join(argv_)}  -> docs/generated/{produced}")
        return 0
    only = [x for name in args.only for x in ALIASES.get(name, [name])]
    for name in only:
        if name not in sections:
            p.error(f"--only must be one of {sorted([*sections, *ALIASES])}, got {name!r}")
    if not (args.render or args.check):
        for name in only or list(sections):
            run_section(name)
    if args.no_render:
        return 0
    import importlib

    # Run as a script this file is __main__; the renderers register on the importable module.
    module = importlib.import_module("make_results")
    importlib.import_module("results_tables")
    tables = module.render_all()
    stale = []
    for doc in (RESULTS, FAULTS):
        old = doc.read_text()
        new = replace_tables(old, tables)
        if new != old:
            stale.append(doc.name)
            if not args.check:
                doc.write_text(new)
    if args.check:
        if stale:
            print(f"tables out of date with docs/generated: {stale}; run "
                  f"`python benchmarks/make_results.py --render`")
            return 1
        print("every table matches its data")
    return 0


if __name__ == "__main__":
    sys.exit(main())
