"""The tables of docs/results.md and docs/fault_campaign.md, rendered from docs/generated/.

Used by ``benchmarks/make_results.py`` (which registers nothing else): each function reads the
JSON files that the section's commands left in ``docs/generated`` and returns the Markdown that
goes between the ``<!-- table:NAME -->`` markers. Nothing here runs an experiment.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from make_results import load, renderer

# --------------------------------------------------------------------------- helpers


def fmt(x: Any, nd: int = 2) -> str:
    """A number for a table: ``-`` for None/NaN, else ``nd`` decimals (3 significant if small)."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return f"{x:,}" if abs(x) >= 10000 else str(x)
    if abs(x) >= 100:
        return f"{x:.0f}"
    if 0 < abs(x) < 0.1:
        return f"{x:.2g}"
    return f"{x:.{nd}f}"


def table(head: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def statuses(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(d.items(), key=lambda kv: -kv[1]))


def seeds_label(seeds: Sequence[int]) -> str:
    return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])


def med(xs: Iterable[Any]) -> float | None:
    a = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(a)) if a else None


def grid_value(m: dict[str, Any], est: str, k: int, kind: str, f: float, key: str,
               stat: str = "median") -> float | None:
    g = m["grid"].get(f"{est}|{k}|{kind}|{f:g}")
    return None if g is None else g[key][stat]


# --------------------------------------------------------------------------- E1-E6


@renderer("e1")
def e1() -> str:
    m = load("jacobian_vs_k.json")
    ks = sorted({g["k"] for g in m["grid"].values()})
    f = 0.3
    rows = []
    for k in ks:
        row = [k, f"{fmt(grid_value(m, 'gm', k, 'clean', 0, 'relative_error_true'), 3)} / "
                  f"{fmt(grid_value(m, 'ls', k, 'clean', 0, 'relative_error_true'), 3)}"]
        for kind in ("lost", "offset", "swap"):
            row.append(f"{fmt(grid_value(m, 'gm', k, kind, f, 'normalized_error_orth'))} / "
                       f"{fmt(grid_value(m, 'ls', k, kind, f, 'normalized_error_orth'))}")
        rows.append(row)
    return (f"Seed {m['seed']}, {m['trials']} trials; success (the bars: GM's median "
            f"normalized error <= {m['bars']['bar_normalized_error']:g} for K >= "
            f"{m['bars']['bar_k_min']}): **{fmt(m['success'])}**.\n\n"
            + table(["K", "clean: relative error vs true J, GM / LLS",
                     "lost 30 %: GM / LLS (vs J_R)", "offset 30 %: GM / LLS (vs J_R)",
                     "swap 30 %: GM / LLS (vs J_R)"], rows))


@renderer("e2")
def e2() -> str:
    rows = []
    clean = []
    for name, label in (("jacobian_vs_outliers.json", "±0.1 rad"),
                        ("jacobian_vs_outliers_r03.json", "±0.3 rad")):
        m = load(name)
        k = next(iter(m["grid"].values()))["k"]
        for f in (0.3, 0.45):
            for key, ref in (("normalized_error_orth", "vs J_R"),
                             ("normalized_error_true", "vs true J")):
                row = [label, f"{f:.0%} ({ref})"]
                for kind in ("lost", "offset", "swap"):
                    row.append(f"{fmt(grid_value(m, 'gm', k, kind, f, key))} / "
                               f"{fmt(grid_value(m, 'ls', k, kind, f, key))}")
                rows.append(row)
        clean.append([label, fmt(grid_value(m, "gm", k, "clean", 0, "relative_error_true"), 3),
                      fmt(grid_value(m, "ls", k, "clean", 0, "relative_error_true"), 3),
                      fmt(m["success"]), len(m["bar_failures"])])
    return (table(["database", "outliers", "lost: GM / LLS", "offset: GM / LLS",
                   "swap: GM / LLS"], rows)
            + "\nClean data (efficiency) and the bars (GM's median normalized error vs J_R "
              "<= 1.5 up to 40 %):\n\n"
            + table(["database", "relative error vs true J, GM", "LLS", "success",
                     "conditions missing the bar"], clean))


@renderer("e3")
def e3() -> str:
    m = load("estimator_comparison.json")
    ests = list(dict.fromkeys(g["estimator"] for g in m["grid"].values()))
    conds = sorted({(g["type"], g["fraction"]) for g in m["grid"].values()
                    if g["type"] != "clean"})
    k = next(iter(m["grid"].values()))["k"]
    rows = [[e] + [fmt(grid_value(m, e, k, t, f, "normalized_error_true")) for t, f in conds]
            for e in ests]
    head = ["estimator"] + [f"{t} {f:.0%}" for t, f in conds]
    out = (f"Median normalized error against the true J, {m['trials']} trials, K = {k}:\n\n"
           + table(head, rows))
    peers = m.get("peers") or {}
    names = list(dict.fromkeys(p["peer"] for p in peers.values()))
    prow = []
    for n in names:
        cells = [n]
        for t, f in conds:
            p = peers.get(f"{n}|{k}|{t}|{f:g}")
            cells.append("-" if p is None else fmt(p["normalized_error_true"]["median"]))
        cells.append(fmt(med(p["time_ms"]["median"] for p in peers.values() if p["peer"] == n)))
        prow.append(cells)
    out += (f"\nThe peers on the first {m.get('peer_trials')} trials (same neighbourhoods, "
            f"the same random point of each corrupted neighbour), normalized by their own clean "
            f"error, and their median time per estimate:\n\n"
            + table(["peer"] + [f"{t} {f:.0%}" for t, f in conds] + ["time (ms)"], prow))
    return out


@renderer("e4")
def e4() -> str:
    m = load("jacobian_timing.json")
    t = m["timing"]
    ests = list(dict.fromkeys(v["estimator"] for v in t.values()
                              if isinstance(v, dict) and "estimator" in v))
    ks = sorted({v["k"] for v in t.values() if isinstance(v, dict) and "estimator" in v})
    rows = [[k] + [f"{fmt(t[f'{e}|{k}']['time_ms']['median'], 3)} "
                   f"({fmt(t[f'{e}|{k}']['iterations']['median'], 0)})" for e in ests]
            for k in ks]
    db = t["db_estimate_gm"]
    return (table(["K"] + [f"{e}: ms (iterations)" for e in ests], rows)
            + f"\nOnline path `db.estimate` (kNN + fit + replacement) at K = {db['k']}: "
              f"**{fmt(db['time_ms']['median'], 3)} ms** median; batch "
              f"{fmt(t['batch_queries_per_s'])} queries/s (`local_estimate_batch`), "
              f"{fmt(t['db_estimate_batch_queries_per_s'])} queries/s "
              f"(`db.estimate_batch`), {t['batch_size']} queries; success (median online time "
              f"<= {m['bars']['bar_time_ms']:g} ms): {fmt(m['success'])}.\n")


def _replacement_rows(m: dict[str, Any], est: str, repl: str) -> list[list[str]]:
    rows = []
    for r in m["replacement"].values():
        if r["estimator"] != est or r["replacement"] != repl:
            continue
        seen = r.get("detection_rate_well_seen", {})
        rows.append([f"{r['fraction']:.0%}", r["type"], f"{est} / {repl}",
                     f"{r['detection_rate']['mean']:.1%}",
                     (f"{seen['mean']:.1%} ({seen['n']})" if seen.get("n") else "-"),
                     f"{r['false_positive_rate']['mean']:.1%}",
                     fmt(r["replacement_error_px"]["median"]),
                     fmt(r["normalized_error_orth"]["median"])])
    return rows


_REPL_HEAD = ["outliers", "type", "estimator / replacement", "detection (mean)",
              "detection, points tracked in >= 30 rows (trials)",
              "false positives", "replacement error (median px)", "normalized J error"]


@renderer("e5")
def e5() -> str:
    out = ""
    for name, label in (("outlier_replacement.json", "±0.1 rad"),
                        ("outlier_replacement_r03.json", "±0.3 rad")):
        m = load(name)
        rows = (_replacement_rows(m, "gm", "transfer") + _replacement_rows(m, "gm", "median")
                + _replacement_rows(m, "ls", "transfer"))
        out += (f"{label}, {m['trials']} trials, K = 100; success (GM with transfer: detection "
                f">= {m['bars']['bar_detection_rate']:.0%}, replacement <= "
                f"{m['bars']['bar_replacement_error_px']:g} px, normalized error <= "
                f"{m['bars']['bar_normalized_error']:g}): **{fmt(m['success'])}**"
                + (f" ({len(m['bar_failures'])} conditions miss a bar)"
                   if m["bar_failures"] else "") + "\n\n" + table(_REPL_HEAD, rows) + "\n")
    return out


@renderer("e6")
def e6() -> str:
    m = load("outlier_replacement_robot.json")
    rows = _replacement_rows(m, "gm", "transfer") + _replacement_rows(m, "gm", "median")
    return (f"{m['database_samples']} samples, {m['trials']} trials; success: "
            f"**{fmt(m['success'])}**\n\n" + table(_REPL_HEAD, rows))


# --------------------------------------------------------------------------- servo


def _servo_row(sc: str, v: str, r: dict[str, Any]) -> list[str]:
    return [f"`{sc}`", v, f"**{r['success']}/{r['seeds']}**", statuses(r["statuses"]),
            r["fov_viol"], r["occluded"], r["margin_viol"], r["guard_clip"],
            fmt(r["min_fov"], 1), fmt(r["min_occ"], 1), fmt(r["median_steps"], 1)]


_SERVO_HEAD = ["scenario", "variant", "success", "statuses", "runs with a point out of the "
               "image", "runs occluded", "runs with a margin violation", "guard-clipped steps",
               "smallest true FOV margin (px)", "smallest true occlusion margin (px)",
               "median steps"]


def _servo(scenarios: Sequence[str]) -> str:
    fresh, tune = [], []
    fresh_seeds, tune_seeds = [], []
    for sc in scenarios:
        a, b = load(f"{sc}.json"), load(f"{sc}_tuning.json")
        fresh_seeds.append(seeds_label(a["seeds"]))
        for v, r in a["table"].items():
            fresh.append(_servo_row(sc, v, r))
        if b is not None:
            tune_seeds.append(seeds_label(b["seeds"]))
            for v, r in b["table"].items():
                tune.append(_servo_row(sc, v, r))
    out = (f"Fresh seeds {' and '.join(dict.fromkeys(fresh_seeds))}:\n\n"
           + table(_SERVO_HEAD, fresh))
    if tune:
        out += (f"\nBeside them, seeds {' and '.join(dict.fromkeys(tune_seeds))}, judged the "
                f"same way (the "
                f"seeds the previous tables reported, and those on which the QP scenarios' "
                f"safety distance and damper tolerance were tuned):\n\n"
                + table(_SERVO_HEAD, tune))
    return out


@renderer("e7")
def e7() -> str:
    out = _servo(["servo_small_memory"])
    r = load("servo_small_memory.json")
    fewer = more = same = 0
    for res in r["per_seed"].values():
        a, b = res["gm+qp"]["steps"], res["ls+qp"]["steps"]
        fewer += a < b
        more += a > b
        same += a == b
    return out + (f"\nSeeds {seeds_label(r['seeds'])}: IRLS+QP needs fewer steps than LLS+QP "
                  f"in {fewer} seeds, as many in {same}, more in {more}.\n")


@renderer("e8")
def e8() -> str:
    return _servo(["servo_outliers"])


@renderer("constrained")
def constrained() -> str:
    return _servo(["servo_fov", "servo_occlusion_local"])


# --------------------------------------------------------------------------- trifocal


@renderer("trifocal")
def trifocal() -> str:
    r = load("trifocal.json")
    rows, base = [], []
    for name, sc in r["scenarios"].items():
        t = sc["table"]
        noisy, quiet = t["trifocal"], t.get("trifocal, noise-free")
        row = [name.removeprefix("trifocal_"),
               f"{noisy['converged']} / {noisy['at_budget']} / {noisy['failed']}",
               f"{fmt(noisy['median_position_error_mm'])} mm / "
               f"{fmt(noisy['median_rotation_error_deg'], 3)}°"]
        if quiet:
            row += [f"{quiet['converged']} / {quiet['at_budget']} / {quiet['failed']}",
                    f"{fmt(quiet['median_position_error_mm'], 3)} mm / "
                    f"{fmt(quiet['median_rotation_error_deg'], 3)}°",
                    f"{fmt(noisy['median_steps'], 0)} / {fmt(quiet['median_steps'], 0)}"]
        else:
            row += ["-", "-", fmt(noisy["median_steps"], 0)]
        row.append(noisy["fov_exit"])
        rows.append(row)
        b = [name.removeprefix("trifocal_")]
        for ctl in ("ibvs", "uvs_points", "trifocal_six_point"):
            x = t.get(ctl)
            b.append("-" if x is None else f"{x['converged']} / {x['at_budget']} / "
                                           f"{x['failed']}")
        b.append(fmt(t["ibvs"]["max_retreat_m"]) if "ibvs" in t else "-")
        b.append(fmt(noisy["max_retreat_m"]))
        base.append(b)
    n = next(iter(r["scenarios"].values()))["table"]["trifocal"]["seeds"]
    conv = sum(sc["table"]["trifocal"]["converged"] for sc in r["scenarios"].values())
    conv_q = sum(sc["table"].get("trifocal, noise-free", {}).get("converged", 0)
                 for sc in r["scenarios"].values())
    budget = sum(sc["table"]["trifocal"]["at_budget"] + sc["table"].get(
        "trifocal, noise-free", {}).get("at_budget", 0) for sc in r["scenarios"].values())
    total = n * len(r["scenarios"])
    has_base = any(ctl in sc["table"] for sc in r["scenarios"].values()
                   for ctl in ("ibvs", "uvs_points", "trifocal_six_point"))
    base_text = ("Baselines on the same seeds (converged / at budget / failed; the largest "
                 "retreat beyond the start and goal distances):\n\n"
                 + table(["scenario", "IBVS (true depths)", "point-feature UVS",
                          "trifocal, six points", "IBVS largest retreat (m)",
                          "trifocal largest retreat (m)"], base)) if has_base else ""
    return (f"Seeds {seeds_label(r['seeds'])}; each cell counts converged (the servo's own "
            f"`converged` and the pose within the bars) / within the bars when the step budget "
            f"ran out (not a success) / failed:\n\n"
            + table(["scenario", "0.5 px noise: converged / at budget / failed",
                     "median final error", "noise-free: converged / at budget / failed",
                     "median final error", "median steps (noisy / noise-free)",
                     "noisy runs with a point out of the image"], rows)
            + f"\n**{conv} of {total} noisy and {conv_q} of {total} noise-free runs converge "
              f"within the bars**; {budget} more end within the bars at the step budget.\n\n"
            + base_text)


@renderer("trifocal_orb_servo")
def trifocal_orb_servo() -> str:
    """T1 and T2 through ORB matches: fresh seeds, the tuning seeds beside them."""
    rows = []
    for data in ("trifocal_orb_servo.json", "trifocal_orb_servo_tuning.json"):
        r = load(data)
        if r is None:
            continue
        for name, sc in r["scenarios"].items():
            ms = [res["trifocal"] for res in sc["per_seed"].values()]
            conv = sum(bool(m["success"]) for m in ms)
            budget = sum(bool(m["within_bars_at_budget"]) for m in ms)
            task = "T2" if name.endswith("_t2") else "T1"
            te_max = [m["transfer_error_max_px"] for m in ms
                      if m["transfer_error_max_px"] is not None]
            rows.append([
                f"{task} (`{name}`)", seeds_label(r["seeds"]),
                f"{conv} / {budget} / {len(ms) - conv - budget}",
                f"{fmt(med(m['final_position_error_m'] for m in ms) * 1e3)} mm / "
                f"{fmt(med(m['final_rotation_error_deg'] for m in ms), 3)}°",
                fmt(med(m["steps"] for m in ms), 0),
                f"{fmt(med(m['task_points_genuine'] for m in ms), 0)} of "
                f"{fmt(med(m['task_points'] for m in ms), 0)}",
                f"{fmt(med(m['matches_median'] for m in ms), 0)} / "
                f"{fmt(med(m['inliers_median'] for m in ms), 0)} "
                f"(min {fmt(min(m['inliers_min'] for m in ms), 0)})",
                f"{fmt(med(m['transfer_error_median_px'] for m in ms))} / "
                f"{fmt(max(te_max) if te_max else None)}",
                str(sum(int(m.get("image_outliers_genuine", 0)) for m in ms)),
                str(sum(m["fov_exit_steps"] > 0 for m in ms)),
                ", ".join(sorted({m["renderer"] for m in ms})),
            ])
    if not rows:
        raise KeyError("trifocal_orb_servo.json")
    return ("Each cell of the third column counts converged (the servo's own `converged` and the "
            "final pose within 5 mm and 0.5°) / within the bars when the step budget ran out "
            "(not a success) / failed. Per run the medians over its servo steps are taken, then "
            "the median over seeds; the transfer error is each genuine task point's trifocal "
            "transfer (the fitted current camera on the start-goal structure) against its true "
            "projection:\n\n"
            + table(["task", "seeds", "converged / at budget / failed", "median final error",
                     "median steps", "genuine task points (median)",
                     "matches / inliers per step (median)",
                     "transfer error: median / largest (px)",
                     "reported genuine points > 3 px off (all steps, all seeds)",
                     "runs with a point out of the image", "renderer"], rows))


# --------------------------------------------------------------------------- planning


def _plan_row(label: str, s: dict[str, Any], per_seed: dict[str, Any]) -> list[str]:
    n = s["seeds"]
    oracle = s["baselines"].get("oracle rrtconnect", {})
    direct = s["baselines"].get("direct gm+qp", {})
    pinv = s["baselines"].get("direct gm+pinv", {})
    return [label, f"{s['goals_drawn']} ({s['refused_goals_obstacle_view']} / "
                   f"{s['refused_goals_oracle']})",
            f"{s['planning_solved']}/{n}", f"**{s['success']}/{n}**", statuses(s["statuses"]),
            s["occluded"], s["margin_violation"], s["guard_clipped_steps"],
            fmt(s["min_fov_margin_px"], 1), fmt(s["min_occlusion_margin_px"], 1),
            fmt(s["median_planning_time_s"]), fmt(s["median_final_rms_px"]),
            f"{oracle['solved']}/{n}" if oracle else "not run",
            f"{direct['success']}/{n} ({direct['occluded']} occluded)" if direct else "not run",
            f"{pinv['occluded']}/{n}" if pinv else "not run"]


_PLAN_HEAD = ["memories", "goals drawn (refused: obstacle out of view / oracle)",
              "planned", "success", "statuses", "occluded runs", "runs with a margin violation",
              "guard-clipped steps", "smallest true FOV margin (px)",
              "smallest true occlusion margin (px)", "median planning time (s)",
              "median final RMS (px)", "oracle RRTConnect solved",
              "direct QP success", "direct pinv occluded"]


@renderer("planning_sweep")
def planning_sweep() -> str:
    rows = []
    for name, what in (("planning_wam4.json", "oracle-filtered goals"),
                       ("planning_wam4_outliers.json", "oracle-filtered goals"),
                       ("planning_wam4_unfiltered.json", "unfiltered goals")):
        x = load(name)
        if x is None:
            continue
        for c in x["conditions"].values():
            mem = ("20 % outliers (lost, offset, swap)" if "outlier" in name
                   else "clean memories")
            rows.append(_plan_row(f"{what}, {mem}, seeds {seeds_label(x['seeds'])}",
                                  c["summary"], c["per_seed"]))
    u = load("planning_wam4_unfiltered.json")
    extra = []
    for sc in ("planning_wam3", "planning_line_obstacle"):
        x = load(f"{sc}.json")
        if x is not None:
            for c in x["conditions"].values():
                extra.append(_plan_row(f"`{sc}`, seeds {seeds_label(x['seeds'])}",
                                       c["summary"], c["per_seed"]))
    out = "`planning_wam4`:\n\n" + table(_PLAN_HEAD, rows)
    if u is not None:
        out += _oracle_beside_ours(u)
    if extra:
        out += "\nThe other E9/E10 scenarios:\n\n" + table(_PLAN_HEAD, extra)
    return out


@renderer("perturbed_camera")
def perturbed_camera() -> str:
    """Starts inside a margin: the flagship and planning_wam4 with the camera perturbed."""
    rows = []
    for sc, name in (("`occlusion_demo`", "occlusion_demo_perturbed_camera.json"),
                     ("`planning_wam4`", "planning_wam4_perturbed_camera.json"),
                     ("`planning_wam4`, obstacle lowered (start in the margin)",
                      "planning_wam4_start_in_margin.json"),
                     ("the same without the recovery",
                      "planning_wam4_start_in_margin_norecovery.json")):
        x = load(name)
        if x is None:
            continue
        for c in x["conditions"].values():
            s = c["summary"]
            n = s["seeds"]
            rec = s.get("recovery_statuses", {})
            margins = [v for v in s.get("recovery_final_predicted_min_occlusion_margin_px", [])
                       if v is not None]
            per = c.get("per_seed", {}).values()
            sides = [m for m in per if m.get("goal_side")]
            rows.append([
                f"{sc}, seeds {seeds_label(x['seeds'])}", f"**{s['success']}/{n}**",
                statuses(s["statuses"]), statuses(s["planning_statuses"]),
                f"{len(sides)} ({sum(bool(m.get('success')) for m in sides)} succeeded)"
                if sides else "0",
                rec.get("recovered", 0), rec.get("unrecoverable", 0),
                fmt(s.get("median_recovery_steps"), 0),
                fmt(s.get("median_recovery_motion_rad"), 3),
                fmt(min(margins), 1) if margins else "-",
                s["occluded"], s["margin_violation"],
                fmt(s["min_occlusion_margin_px"], 1), s.get("camera_perturbation_redraws", 0),
            ])
    head = ["scenario", "success", "statuses", "planner statuses",
            "goals approached from the goal side", "starts recovered",
            "unrecoverable starts", "median recovery steps", "median recovery motion (rad)",
            "smallest predicted occlusion margin after recovery (px)", "occluded runs",
            "runs with a margin violation", "smallest true occlusion margin (px)",
            "perturbations drawn again"]
    return table(head, rows)


def _pixels_block(name: str) -> str:
    """A pixel flagship's sweep: its planning row, what the recoveries did, the image errors."""
    x = load(name)
    if x is None:
        return "(not run)\n"
    c = next(iter(x["conditions"].values()))
    s, per = c["summary"], c["per_seed"]
    sc = x.get("scenario") or name.removesuffix(".json")
    rows = [_plan_row(f"`{sc}`, seeds {seeds_label(x['seeds'])}", s, per)]
    ms = list(per.values())
    med_err = med(m.get("pixel_error_median_px") for m in ms)
    worst = max((m.get("pixel_error_max_px") or 0.0) for m in ms)
    outl = sum(m.get("image_outliers") or 0 for m in ms)
    lost = sum(m.get("image_lost_points") or 0 for m in ms)
    frames = sum(m.get("pixel_frames") or 0 for m in ms)
    backends = sorted({str(m.get("pixel_renderer")) for m in ms})
    starts = Counter(str(m.get("recovery_status", "not recorded")) for m in ms)
    goals = Counter(str(m.get("goal_recovery_status", "not recorded")) for m in ms)
    won = sum(1 for m in ms if m.get("goal_recovery_status") == "recovered" and m["success"])
    return (table(_PLAN_HEAD, rows)
            + f"\nEvery reading of these runs is a rendered frame ({frames} frames, renderer "
              f"{', '.join(backends)}) tracked by the AprilTag front end: tracked points a "
              f"median {fmt(med_err, 3)} px from their true projections (the seeds' medians' "
              f"median; largest {fmt(worst, 2)} px), {outl} tracked point-steps more than 3 px "
              f"off (image-born outliers), {lost} point-steps lost while visible. Starts: "
              f"{statuses(dict(starts))}; goal estimates: {statuses(dict(goals))} "
              f"({won} of the recovered goals reached).\n")


@renderer("pixels_planning")
def pixels_planning() -> str:
    return _pixels_block("occlusion_demo_pixels.json")


@renderer("pixels_planning_ur5")
def pixels_planning_ur5() -> str:
    # Fresh seeds (1040-1059, with the continuity rule) first, then 1020-1039 (before it, and
    # looked at for it) and 1000-1019 (before the memory and goal-estimate changes).
    return (_pixels_block("occlusion_demo_ur5_pixels_1040.json") + "\n"
            + _pixels_block("occlusion_demo_ur5_pixels_1020.json") + "\n"
            + _pixels_block("occlusion_demo_ur5_pixels.json"))


_PIX_HEAD = ["seeds", "variant", "success", "statuses", "runs with image-born outliers",
             "image-born outlier point-steps (> 3 px)", "tracked point-steps labelled",
             "labelled and true", "label precision", "label recall", "lost point-steps",
             "smallest true FOV margin (px)", "median steps"]


def _pixel_outlier_rows(x: dict[str, Any]) -> list[list[Any]]:
    rows = []
    for v, r in x["table"].items():
        ms = [x["per_seed"][s][v] for s in sorted(x["per_seed"], key=int)]
        true = sum(m["image_outliers"] for m in ms)
        said = sum(m["labelled_outliers"] for m in ms)
        tp = sum(m["labelled_true_outliers"] for m in ms)
        rows.append([seeds_label(x["seeds"]), v, f"**{r['success']}/{r['seeds']}**",
                     statuses(r["statuses"]), sum(m["image_outliers"] > 0 for m in ms), true,
                     said, tp, fmt(tp / said if said else None), fmt(tp / true if true else None),
                     sum(m["lost_point_steps"] for m in ms), fmt(r["min_fov"], 1),
                     fmt(r["median_steps"], 1)])
    return rows


@renderer("pixels_outliers")
def pixels_outliers() -> str:
    x, tune = load("servo_outliers_pixels.json"), load("servo_outliers_pixels_tuning.json")
    rows = _pixel_outlier_rows(x) + ([] if tune is None else _pixel_outlier_rows(tune))
    return ("Fresh seeds first, then the seeds the scene was tuned on; a point-step is one "
            "target point at one loop step (4 points per step):\n\n"
            + table(_PIX_HEAD, rows))


@renderer("faults_pixels")
def faults_pixels() -> str:
    x = load("fault_campaign_pixels.json")
    s = x["summary"]
    head = ["scenario", "fault", "variant", "success", "statuses", "frames faulted",
            "image-born outlier point-steps", "labelled and true / labelled", "lost point-steps",
            "false successes", "violations in reported successes"]
    rows = []
    by = {}
    for r in x["runs"]:
        by.setdefault((r["scenario"], r["fault"], r["variant"]), []).append(r)
    for (sc, f, v), rs in by.items():
        ok = [r for r in rs if r["status"] != "crash"]
        t = next(row for row in x["table"] if (row["scenario"], row["fault"], row["variant"])
                 == (sc, f, v))
        rows.append([f"`{sc}`", f"`{f}`", v, f"**{t['successes']}/{t['runs']}**",
                     statuses({st: sum(r["status"] == st for r in rs)
                               for st in {r["status"] for r in rs}}),
                     sum(r.get("faulted_frames") or 0 for r in ok),
                     sum(r.get("image_outliers", 0) for r in ok),
                     f"{sum(r.get('labelled_true_outliers', 0) for r in ok)} / "
                     f"{sum(r.get('labelled_outliers', 0) for r in ok)}",
                     sum(r.get("lost_point_steps", 0) for r in ok), t["false_successes"],
                     t["occluded_steps_in_reported_successes"]
                     + t["fov_exit_steps_in_reported_successes"]
                     + t["margin_violation_steps_in_reported_successes"]])
    return (f"Campaign seed {x['seed']}, "
            f"{x['settings']['pixel_seeds']} seeds; {s['runs']} runs, {s['crashes']} crashes, "
            f"{s['false_successes']} false successes, {s['unreported_violations']} unreported "
            f"violations:\n\n" + table(head, rows))


def _oracle_beside_ours(u: dict[str, Any]) -> str:
    """UVSBiRRT + QP and the oracle on the same unfiltered goals, goal by goal."""
    c = next(iter(u["conditions"].values()))
    both = ours_only = oracle_only = neither = 0
    for m in c["per_seed"].values():
        o = bool(m["baselines"].get("oracle rrtconnect", {}).get("solved"))
        w = bool(m["success"])
        both += o and w
        ours_only += w and not o
        oracle_only += o and not w
        neither += not (o or w)
    return (f"\nOn the {c['summary']['seeds']} unfiltered goals: UVSBiRRT + QP succeeds and the "
            f"oracle solves {both}; only ours {ours_only}; only the oracle {oracle_only}; "
            f"neither {neither}.\n")


@renderer("planning_seed")
def planning_seed() -> str:
    rows = []
    for sc in ("occlusion_demo", "occlusion_demo_ur5", "planning_wam4", "planning_wam3",
               "planning_line_obstacle"):
        x = load(f"{sc}.json")
        if x is None:
            continue
        c = next(iter(x["conditions"].values()))
        seed = x["seeds"][0]
        m = c["per_seed"][str(seed)]
        b = m.get("baselines", {})
        rows.append([f"`{sc}`", seed, f"**{fmt(m['success'])}** ({m['status']})",
                     m["planning_status"], fmt(m["planning_time_s"]), m["tree_nodes"],
                     m["waypoints"], fmt(m.get("goal_estimate_error_deg")), m["occluded_steps"],
                     m["margin_violation_steps"], fmt(m["min_fov_margin_px"], 1),
                     fmt(m["min_occlusion_margin_px"], 1), fmt(m["final_image_error_px"]),
                     b.get("direct gm+qp", {}).get("status", "-"),
                     "occludes" if b.get("direct gm+pinv", {}).get("occluded_steps") else
                     b.get("direct gm+pinv", {}).get("status", "-")])
    return table(["scenario", "seed", "success (status)", "planning", "time (s)", "tree nodes",
                  "waypoints", "goal estimate error (deg, worst joint)", "occluded steps",
                  "margin-violation steps", "min true FOV margin (px)",
                  "min true occlusion margin (px)", "final RMS (px)", "direct QP",
                  "direct pinv"], rows)


# --------------------------------------------------------------------------- re-planning

REPLAN = ("replan_obstacle_appears", "replan_obstacle_ur5", "moving_obstacle")


@renderer("replan")
def replan() -> str:
    rows = []
    for sc in REPLAN:
        x = load(f"{sc}.json")
        if x is None:
            continue
        for label, s in (("re-planning + QP", x["method"]), ("baseline", x["baseline"])):
            if s is None:
                continue
            rows.append([f"`{sc}`", seeds_label(x["seeds"]), label,
                         f"**{s['success']}** / {s['seeds']}", s["occluded_after_view"],
                         s["violation_after_view"], fmt(s["min_margin_after_view_px"], 1),
                         s["replanned"], s["blocked"], blocked_claims(s), s["replans"],
                         fmt(s["median_replan_time_s"]), fmt(s["max_replan_time_s"]),
                         fmt(s.get("median_replan_cpu_s")),
                         methods(s.get("replans_by_method")),
                         fmt(s["median_delay_steps"], 0)])
    return table(["scenario", "seeds", "follower", "success", "seeds occluded after view",
                  "seeds below 8.5 px after view", "min true occlusion margin after view (px)",
                  "replanned", "blocked", "blocked by the new obstacle (truly)", "re-plans",
                  "median re-plan time (s)",
                  "max re-plan time (s)", "median re-plan CPU (s)", "re-plans by method",
                  "median detection-to-plan delay (steps)"], rows)


def blocked_claims(s: dict[str, Any]) -> str:
    """``2 (1)``: seeds ended ``blocked_by_new_obstacle`` and those where the goal truly was
    within the safety distance at the end (- where the sweep predates the count)."""
    if "blocked_claims_true" not in s:
        return "-"
    return f"{s['blocked_by_new_obstacle']} ({s['blocked_claims_true']})"


def methods(counts: dict[str, int] | None) -> str:
    """``detour 40, full 2`` from the sweep's counts (- for none)."""
    return ", ".join(f"{k} {v}" for k, v in counts.items()) if counts else "-"


# --------------------------------------------------------------------------- faults, bench


@renderer("faults_summary")
def faults_summary() -> str:
    m = load("fault_campaign.json")
    s = m["summary"]
    rows = [["runs", s["runs"]], ["successes", s["successes"]], ["crashes", s["crashes"]],
            ["commanded steps outside the joint limits", s["joint_limit_steps"]],
            ["guard-clipped steps (all variants / QP variants)",
             f"{s['guard_clipped_steps']} / {s['guard_clipped_steps_qp']}"],
            ["occluded or out-of-image steps in reported successes (QP variants)",
             s["violations_in_reported_successes"]],
            ["margin-violation steps in reported successes (QP variants)",
             s["margin_violation_steps_in_reported_successes"]],
            ["false successes", s["false_successes"]],
            ["runs breaking a campaign goal", s["unreported_violations"]],
            ["statuses", statuses(s["statuses"])]]
    return (f"Campaign seed {m['seed']} ({m['settings']['seeds']} seeds per scenario drawn from "
            f"it):\n\n" + table(["", "count"], rows))


@renderer("faults_table")
def faults_table() -> str:
    from uvsopt.runners.faults import markdown_table

    m = load("fault_campaign.json")
    return markdown_table(m["table"])


@renderer("faults_violations")
def faults_violations() -> str:
    m = load("fault_campaign.json")
    if not m["violations"]:
        return "None.\n"
    return table(["scenario", "fault", "variant", "seed index", "status", "what"],
                 [[v["scenario"], v["fault"], v["variant"], v["seed_index"], v["status"],
                   "; ".join(v["violations"])] for v in m["violations"]])


@renderer("faults_timing")
def faults_timing() -> str:
    from uvsopt.runners.faults import markdown_table

    m = load("fault_campaign_timing.json")
    s = m["summary"]
    return (f"Campaign seed {m['seed']} ({m['settings']['seeds']} seeds per scenario drawn from "
            f"it); {s['runs']} runs, {s['crashes']} crashes, {s['false_successes']} false "
            f"successes, {s['violations_in_reported_successes']} occluded or out-of-image steps "
            f"and {s['margin_violation_steps_in_reported_successes']} margin-violation steps "
            f"in reported successes of QP variants:\n\n" + markdown_table(m["table"]))


@renderer("timing")
def timing_table() -> str:
    d = load("timing.json")
    rows = []
    for sc, by in d["table"].items():
        for name, r in by.items():
            rows.append([f"`{sc}`", name, f"{r['success']}/{r['seeds']}", r["margin_viol"],
                         r["occluded"], fmt(r["median_steps"], 0), r["stale_steps"],
                         r["held_steps"], r["watchdog_trips"], statuses(r["statuses"])])
    head = (f"Latency {d['latency_frames']} frames (1/30 s frames), joint lag tau = "
            f"{d['joint_lag_s'] * 1e3:g} ms; seeds {seeds_label(d['seeds'])} (fresh):\n\n")
    return head + table(["scenario", "controller", "success", "margin viol. (seeds)",
                         "occluded (seeds)", "median steps", "stale readings", "held steps",
                         "watchdog trips", "statuses"], rows)


@renderer("bench")
def bench() -> str:
    b = load("benchmarks.json")
    rows = []
    for r in b["results"]:
        def num(x: Any) -> str:
            return f"{x:.4g}" if isinstance(x, (int, float)) else str(x)
        rows.append([r["suite"].removeprefix("bench_"), r["name"],
                     f"{num(r['value'])} {r.get('unit', '')}", r.get("baseline", ""),
                     f"{num(r.get('baseline_value'))} {r.get('unit', '')}",
                     num(r.get("ratio"))])
    return table(["suite", "measurement", "value", "baseline (same run)", "baseline value",
                  "ratio"], rows)


@renderer("step_time")
def step_time() -> str:
    r = load("step_time.json")
    runs, res = r["meta"]["per_run_median_step_s"], {x["name"]: x for x in r["results"]}
    seeds = r["meta"]["seeds"]
    rows = []
    for sc, m in runs.items():
        wall, cpu = np.array(m["wall"]) * 1e3, np.array(m["cpu"]) * 1e3
        rows.append([f"`{sc}`", f"{len(wall)} (seeds {seeds_label(seeds)})",
                     f"{np.median(wall):.2f}", f"{np.percentile(wall, 90):.2f}",
                     f"{np.median(cpu):.2f}", f"{np.max(cpu):.2f}", "2"])
    pooled = res["loop_step_pooled servo_outliers"]
    body = table(["scenario", "runs", "median step (ms, wall)", "p90 of the runs (ms, wall)",
                  "median step (ms, CPU)", "slowest run (ms, CPU)", "bar (ms)"], rows)
    return body + (
        f"\nThe same `servo_outliers` code driven by the benchmark step by step: "
        f"{pooled['value'] * 1e3:.2f} ms, {pooled['ratio']:.2f}x the runner's median. "
        f"Estimate alone {res['memory_estimate']['value'] * 1e3:.2f} ms, QP step "
        f"{res['qp_step']['value'] * 1e3:.2f} ms, against the bare LLS + pinv step "
        f"{res['loop_step']['baseline_value'] * 1e3:.3f} ms in the same run.\n")


# --------------------------------------------------------------------------- what changed

#: Headline figures of docs/results.md before success needed the controller's own status and
#: the margins (``git show 76f3de4:docs/results.md``; servo seeds 0-19, three-view seeds 0-9,
#: planning seeds 0-49, campaign seed 0): quoted, not re-run.
PREVIOUS = {
    "e7": "IRLS+QP 20/20, LLS+QP 20/20",
    "e8": "IRLS+QP 20/20, LLS+QP 0/20",
    "fov": "QP 20/20 (FOV 11.4 px), pinv 6/20",
    "occ": "QP 20/20 (occlusion 10.5 px), pinv 0/20",
    "tri": "140 of 140 runs meet the bars (final pose only)",
    "plan": "50/50 clean, 50/50 with 20 % outliers (smallest occlusion margin 9.1 px)",
    "faults": "977 successes of 1,960 runs; 0 occlusions or FOV exits in reported successes",
}


def _servo_headline(sc: str, names: Sequence[str]) -> str:
    r = load(f"{sc}.json")
    if r is None:
        return "(not run)"
    t = r["table"]
    parts = []
    for v, label in zip(t, names, strict=False):
        x = t[v]
        parts.append(f"{label} {x['success']}/{x['seeds']}")
    return ", ".join(parts) + f" (seeds {seeds_label(r['seeds'])})"


@renderer("changes")
def changes() -> str:
    rows = [
        ["E7 `servo_small_memory`", PREVIOUS["e7"],
         _servo_headline("servo_small_memory", ["IRLS+QP", "LLS+QP"])],
        ["E8 `servo_outliers`", PREVIOUS["e8"],
         _servo_headline("servo_outliers", ["IRLS+QP", "LLS+QP"])],
        ["`servo_fov`", PREVIOUS["fov"], _servo_headline("servo_fov", ["QP", "pinv"])],
        ["`servo_occlusion_local`", PREVIOUS["occ"],
         _servo_headline("servo_occlusion_local", ["QP", "pinv"])],
    ]
    tri = load("trifocal.json")
    if tri is not None:
        conv = sum(sc["table"][c]["converged"] for sc in tri["scenarios"].values()
                   for c in ("trifocal", "trifocal, noise-free") if c in sc["table"])
        budget = sum(sc["table"][c]["at_budget"] for sc in tri["scenarios"].values()
                     for c in ("trifocal", "trifocal, noise-free") if c in sc["table"])
        total = sum(sc["table"][c]["seeds"] for sc in tri["scenarios"].values()
                    for c in ("trifocal", "trifocal, noise-free") if c in sc["table"])
        rows.append(["T1–T5 (noisy and noise-free)", PREVIOUS["tri"],
                     f"{conv} of {total} converge within the bars, {budget} within the bars "
                     f"at the step budget (seeds {seeds_label(tri['seeds'])})"])
    plan, plan_o = load("planning_wam4.json"), load("planning_wam4_outliers.json")
    if plan is not None:
        a = next(iter(plan["conditions"].values()))["summary"]
        now = (f"{a['success']}/{a['seeds']} clean (seeds {seeds_label(plan['seeds'])}; "
               f"smallest occlusion margin {fmt(a['min_occlusion_margin_px'], 1)} px)")
        if plan_o is not None:
            b = next(iter(plan_o["conditions"].values()))["summary"]
            now += (f", {b['success']}/{b['seeds']} with 20 % outliers (seeds "
                    f"{seeds_label(plan_o['seeds'])}; smallest occlusion margin "
                    f"{fmt(b['min_occlusion_margin_px'], 1)} px)")
        else:
            now += "; 20 % outliers not re-run (`--only planning_more`)"
        rows.append(["E9 `planning_wam4`, oracle-filtered goals", PREVIOUS["plan"], now])
    u = load("planning_wam4_unfiltered.json")
    if u is not None:
        c = next(iter(u["conditions"].values()))["summary"]
        o = c["baselines"].get("oracle rrtconnect", {})
        rows.append(["E9 `planning_wam4`, unfiltered goals", "not measured",
                     f"{c['success']}/{c['seeds']} (the oracle solves {o.get('solved', '-')}/"
                     f"{c['seeds']} of the same goals)"])
    f = load("fault_campaign.json")
    if f is not None:
        s = f["summary"]
        rows.append(["fault campaign", PREVIOUS["faults"],
                     f"{s['successes']} successes of {s['runs']} runs; "
                     f"{s['violations_in_reported_successes']} occlusions or FOV exits and "
                     f"{s['margin_violation_steps_in_reported_successes']} margin-violation "
                     f"steps in reported successes (campaign seed {f['seed']})"])
    return table(["experiment", "before (previous judgement, tuning seeds)",
                  "now (this judgement, fresh seeds)"], rows)
