"""Quick modes of E1-E6: the shipped scenarios with few trials still show the source's result."""

import json

import pytest

from uvsopt.run import run_scenario

QUICK = ["experiment.trials=8", "experiment.samples=3000"]


def _run(name, tmp_path, *extra, **kw):
    out = run_scenario(name, out=tmp_path / name, overrides=[*QUICK, *extra], **kw)
    return json.loads((out.out_dir / "metrics.json").read_text()), out.out_dir


def test_e2_robust_holds_at_30_percent_where_lls_does_not(tmp_path):
    m, out = _run("jacobian_vs_outliers", tmp_path, "experiment.fractions=[0.0, 0.3]")
    g = m["grid"]
    for kind in ("lost", "offset", "swap"):
        gm = g[f"gm|100|{kind}|0.3"]["normalized_error_true"]["median"]
        ls = g[f"ls|100|{kind}|0.3"]["normalized_error_true"]["median"]
        assert gm <= 1.5, (kind, gm)
        assert ls >= 3 * gm, (kind, ls, gm)
    # Efficiency on clean data: the robust default loses (almost) nothing against LLS.
    rel_gm = g["gm|100|clean|0"]["relative_error_true"]["median"]
    rel_ls = g["ls|100|clean|0"]["relative_error_true"]["median"]
    assert rel_gm <= 1.15 * rel_ls
    assert (out / "jacobian_vs_outliers.png").exists()
    # success is judged on the reported (first) estimator against the stated bars.
    assert m["success"] is True and m["bar_failures"] == []


def test_e2_success_is_false_for_a_non_robust_estimator(tmp_path):
    # The same experiment reported for least squares: 30 % outliers break it, and success
    # says so, naming every condition that missed the bar.
    m, _ = _run("jacobian_vs_outliers", tmp_path, "experiment.fractions=[0.0, 0.3]",
                "experiment.estimators=['ls']")
    assert m["success"] is False
    assert len(m["bar_failures"]) == 3  # lost, offset and swap at 30 %
    assert all("ls K=100" in f and "normalized error" in f for f in m["bar_failures"])


def test_e5_detection_and_replacement_at_30_percent(tmp_path):
    m, out = _run("outlier_replacement", tmp_path, "experiment.fractions=[0.3]",
                  "experiment.replacements=['transfer', 'median']")
    r = m["replacement"]
    for kind in ("lost", "offset", "swap"):
        gm = r[f"gm|transfer|{kind}|0.3"]
        assert gm["detection_rate"]["mean"] >= 0.95, kind
        # At ±0.1 rad every point is in view: the well-seen subset is every trial.
        assert gm["detection_rate_well_seen"] == gm["detection_rate"], kind
        assert gm["false_positive_rate"]["mean"] <= 0.02, kind
        assert gm["replacement_error_px"]["median"] <= 2.0, kind
        assert r[f"ls|transfer|{kind}|0.3"]["detection_rate"]["mean"] <= 0.1, kind
        # The first-order transfer beats the source's neighbour median (4.21).
        assert gm["replacement_error_px"]["median"] < (
            r[f"gm|median|{kind}|0.3"]["replacement_error_px"]["median"])
    assert (out / "outlier_replacement.png").exists()
    assert m["success"] is True


def test_e1_and_e4_quick(tmp_path):
    m, out = _run("jacobian_vs_k", tmp_path, "experiment.ks=[20, 100]")
    g = m["grid"]
    for k in (20, 100):
        assert g[f"gm|{k}|offset|0.3"]["normalized_error_true"]["median"] < (
            g[f"ls|{k}|offset|0.3"]["normalized_error_true"]["median"])
    assert (out / "jacobian_vs_k.png").exists()
    t, out = _run("jacobian_timing", tmp_path, "experiment.ks=[20, 100]",
                  "experiment.batch_queries=200")
    timing = t["timing"]
    assert timing["gm|100"]["iterations"]["median"] <= 20
    assert timing["batch_queries_per_s"] > 0
    assert (out / "jacobian_timing.png").exists()


@pytest.mark.parametrize("parallel", [{"workers": 2}])
def test_sweep_on_a_process_pool_gives_the_same_numbers(tmp_path, parallel):
    extra = ("experiment.fractions=[0.0, 0.3]", "experiment.types=['offset']",
             "experiment.trials=4")
    serial, _ = _run("jacobian_vs_outliers", tmp_path / "a", *extra)
    pooled, _ = _run("jacobian_vs_outliers", tmp_path / "b", *extra, **parallel)
    assert serial["grid"] == pooled["grid"]


def test_e5_wide_database_false_positives_counted_on_tracked_points(tmp_path):
    """On the ±0.3 rad database a third of the points are out of view: the false positives are
    counted among tracked points only, and the second-order model keeps them few where the
    first-order model labels more clean points outliers."""
    args = ("experiment.radius=0.3", "experiment.fractions=[0.3]", "experiment.types=['offset']",
            "experiment.estimators=['gm']", "experiment.replacements=['transfer']",
            "experiment.trials=20", "experiment.neighbourhood='shared'")
    auto, _ = _run("outlier_replacement", tmp_path / "auto", *args)
    lin, _ = _run("outlier_replacement", tmp_path / "lin", *args, "experiment.model='linear'")
    key = "gm|transfer|offset|0.3"
    a, b = auto["replacement"][key], lin["replacement"][key]
    assert a["false_positive_rate"]["mean"] <= 0.05
    assert a["detection_rate"]["mean"] >= 0.98
    assert a["false_positive_rate"]["mean"] < b["false_positive_rate"]["mean"]
    assert a["replacement_error_px"]["median"] < b["replacement_error_px"]["median"]
    # Detection over the queries whose corrupted points most neighbours track: a subset of
    # the trials (some points are out of view in most neighbours), at least as well detected.
    seen = a["detection_rate_well_seen"]
    assert 0 < seen["n"] < a["detection_rate"]["n"]
    assert seen["mean"] >= a["detection_rate"]["mean"]


def test_e5_per_point_neighbourhoods_find_the_swaps_of_sparsely_seen_points(tmp_path):
    """±0.3 rad, 40 % swaps: with the K nearest samples for every point the swapped point of a
    few queries is tracked in a handful of rows and its swaps are missed; fitted on the K
    nearest samples that track it, it is found, and every corrupted point is well seen."""
    args = ("experiment.radius=0.3", "experiment.fractions=[0.4]", "experiment.types=['swap']",
            "experiment.estimators=['gm']", "experiment.replacements=['transfer']",
            "experiment.trials=20")
    pp, _ = _run("outlier_replacement", tmp_path / "pp", *args)
    sh, _ = _run("outlier_replacement", tmp_path / "sh", *args,
                 "experiment.neighbourhood='shared'")
    key = "gm|transfer|swap|0.4"
    a, b = pp["replacement"][key], sh["replacement"][key]
    assert a["detection_rate"]["mean"] >= 0.98
    assert a["detection_rate"]["mean"] > b["detection_rate"]["mean"]
    assert a["false_positive_rate"]["mean"] <= 0.05
    assert a["replacement_error_px"]["median"] <= 1.0
    assert a["detection_rate_well_seen"]["n"] == a["detection_rate"]["n"]
    assert b["detection_rate_well_seen"]["n"] < b["detection_rate"]["n"]
    assert 0 < a["widened_points"]["mean"] < 0.5


def test_unknown_experiment_neighbourhood_is_refused(tmp_path):
    from uvsopt.errors import ScenarioError

    with pytest.raises(ScenarioError, match="experiment.neighbourhood"):
        _run("outlier_replacement", tmp_path, "experiment.neighbourhood='knn'")
    with pytest.raises(ScenarioError, match="experiment.pool_factor"):
        _run("outlier_replacement", tmp_path, "experiment.pool_factor=0")


def test_unknown_experiment_model_is_refused(tmp_path):
    from uvsopt.errors import ScenarioError

    with pytest.raises(ScenarioError, match="experiment.model"):
        _run("outlier_replacement", tmp_path, "experiment.model='cubic'")
