"""The ``trifocal`` scenario kind: which of its two runners a scenario runs.

The three-view servo on projected (or tracked) points and the static ORB estimate are
:mod:`uvsopt.runners.trifocal`; with ``experiment.orb_servo`` the servo runs through ORB
matches on rendered views, :mod:`uvsopt.runners.trifocal_orb`, which builds on the first
one's setup, servo and judge. Choosing here keeps the two modules free of an import cycle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uvsopt.runners import trifocal, trifocal_orb

__all__ = ["run"]


def run(
    cfg: dict[str, Any],
    *,
    seed: int,
    out_dir: Path,
    view: bool = False,
    progress: bool = False,
    figures: bool = True,
    baselines: bool = True,
) -> dict[str, Any]:
    """Run one ``trifocal`` scenario: :func:`uvsopt.runners.trifocal_orb.run_orb_servo` when
    ``experiment.orb_servo`` is set, else :func:`uvsopt.runners.trifocal.run` (same arguments,
    same metrics)."""
    exp = trifocal.experiment_settings(cfg)
    if exp["orb_servo"]:
        return trifocal_orb.run_orb_servo(cfg, exp, seed=seed, out_dir=out_dir,
                                          figures=figures, baselines=baselines)
    return trifocal.run(cfg, seed=seed, out_dir=out_dir, view=view, progress=progress,
                        figures=figures, baselines=baselines)
