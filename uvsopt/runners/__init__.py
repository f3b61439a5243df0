"""Scenario runners: one per scenario ``kind``, each returns the metrics of one run.

A runner takes the validated scenario table, a seed and an output folder, drives the simulated
world through the controller's protocols, judges the result from ground truth, and writes its
figures, ``trajectory.npz`` and ``scene.html``. Runners are imported lazily so that listing or
validating scenarios stays fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import Any

Runner = Callable[..., dict[str, Any]]

#: kind -> "module:function" under uvsopt.runners
_REGISTRY: dict[str, str] = {
    "servo": "servo:run",
    "jacobian": "jacobian:run",
    "planning": "planning:run",
    "trifocal": "trifocal_kind:run",
    "fault_campaign": "faults:run",
    "video": "video:run",
    "replanning": "replanning:run",
}


class _Runners(Mapping[str, Runner]):
    def __getitem__(self, kind: str) -> Runner:
        mod, fn = _REGISTRY[kind].split(":")
        return getattr(importlib.import_module(f"uvsopt.runners.{mod}"), fn)

    def __contains__(self, kind: object) -> bool:
        return kind in _REGISTRY

    def __iter__(self) -> Iterator[str]:
        return iter(_REGISTRY)

    def __len__(self) -> int:
        return len(_REGISTRY)


RUNNERS: Mapping[str, Runner] = _Runners()
