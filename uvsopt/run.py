"""Run a scenario: load it, hand it to its runner, write metrics.json and the scenario used.

The top of the package: :func:`run_scenario` joins the scenario table
(:mod:`uvsopt.scenario`) and the runner of its kind (:mod:`uvsopt.runners`).
"""

from __future__ import annotations

import inspect
import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.runners import RUNNERS
from uvsopt.scenario import load_scenario

__all__ = ["RunOutput", "jsonable", "run_scenario", "write_metrics"]

log = logging.getLogger(__name__)


@dataclass
class RunOutput:
    """What :func:`run_scenario` returns: the metrics and where the files went."""

    metrics: dict[str, Any]
    out_dir: Path
    files: list[Path]


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python values, NaN and infinity as None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if np.isfinite(v) else None
    return x


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    """Write metrics.json (NaN and infinity written as null, keys in insertion order)."""
    path.write_text(json.dumps(jsonable(dict(metrics)), indent=2) + "\n")


def run_scenario(
    name_or_path: str | Path,
    *,
    seed: int = 0,
    out: str | Path | None = None,
    overrides: Sequence[str] | Mapping[str, Any] = (),
    progress: bool = False,
    workers: int | None = None,
    dask: str | None = None,
) -> RunOutput:
    """Run a scenario and write ``metrics.json``, figures and the recorded scene to ``out``.

    ``workers`` (a local process pool) and ``dask`` (``"local"`` or a scheduler address) run a
    sweep's trials in parallel where the runner has trials (see :mod:`uvsopt.sweep`); the
    numbers do not depend on them. To watch a finished run, pass ``out_dir`` of the result to
    :func:`uvsopt.viz.replay.replay` (``uvsopt run --replay`` does).
    """
    cfg = load_scenario(name_or_path, overrides)
    out_dir = Path(out) if out is not None else Path("runs") / cfg["name"]
    out_dir.mkdir(parents=True, exist_ok=True)
    runner: Callable[..., dict[str, Any]] = RUNNERS[cfg["kind"]]
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if "sweep" in inspect.signature(runner).parameters:
        extra["sweep"] = {"workers": workers, "dask": dask, "progress": progress}
    elif workers not in (None, 1) or dask is not None:
        log.warning("scenario kind %r has no parallel trials; --workers/--dask ignored",
                    cfg["kind"])
    metrics = runner(cfg, seed=seed, out_dir=out_dir, progress=progress, **extra)
    wall = time.perf_counter() - t0
    ordered = {"scenario": cfg["name"], "seed": seed, **metrics, "wall_time_s": wall}
    write_metrics(out_dir / "metrics.json", ordered)
    (out_dir / "scenario.json").write_text(json.dumps(jsonable(cfg), indent=2) + "\n")
    files = sorted(p for p in out_dir.iterdir() if p.is_file())
    return RunOutput(metrics=ordered, out_dir=out_dir, files=files)

