"""The command line's one-screen summary."""

from __future__ import annotations

from pathlib import Path

from uvsopt.cli import _summary


def _metrics() -> dict:
    m = {"scenario": "demo", "seed": 3, "success": True, "status": "converged", "steps": 12,
         "final_image_error_px": 0.123456, "occluded_steps": 0,
         "baselines": {"direct gm+pinv": {"success": False, "status": "converged",
                                          "occluded_steps": 5}, "uvsrrt": {}}}
    m.update({f"extra_{i}": i for i in range(40)})  # what the screen leaves to metrics.json
    return m


def test_summary_fits_one_screen_and_names_the_headline(tmp_path: Path) -> None:
    (tmp_path / "metrics.json").write_text("{}")
    (tmp_path / "scene.html").write_text("")
    text = _summary(_metrics(), tmp_path)
    lines = text.splitlines()
    assert len(lines) <= 40
    assert lines[0] == "uvsopt run demo (seed 3)"
    assert any(line.split() == ["success", "True"] for line in lines)
    assert any(line.split() == ["final_image_error_px", "0.1235"] for line in lines)
    assert any("direct gm+pinv" in line and "occluded_steps 5" in line for line in lines)
    assert any(line.split() == ["uvsrrt", "not", "run"] for line in lines)
    assert "40 more in metrics.json" in text
    assert "extra_7" not in text
    assert "metrics.json" in lines[-1] and "scene.html" in lines[-1]


def test_an_experiment_without_headline_keys_shows_its_own_scalars(tmp_path: Path) -> None:
    text = _summary({"scenario": "e2", "seed": 0, "mode": "vs_k", "trials": 100,
                     "grid": {"a": 1}}, tmp_path)
    assert "mode" in text and "vs_k" in text and "trials" in text and "grid" not in text
