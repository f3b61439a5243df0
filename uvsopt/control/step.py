"""What one servo step reports, and the unconstrained step law.

A step law maps a reading to a joint step: ``law(q, s, s_goal, estimate) -> (dq, StepReport)``.
:func:`pinv_law` is the pseudo-inverse law; :class:`uvsopt.control.qp_law.QPLaw` the QP's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt.control.law import uvs_step
from uvsopt.control.sources import JacobianEstimate

__all__ = ["ConstraintEvent", "StepLaw", "StepReport", "pinv_law"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ConstraintEvent:
    """A probable margin violation the controller inferred from the readings alone.

    Attributes
    ----------
    constraint : str
        The constraint's name (``"fov:p<i>:<side>"`` or ``"vov:o<k>:p<i>"``).
    margin_px : float
        Its margin at the last reading that tracked the point (px).
    estimated_margin_px : float
        Where the image motion puts the lost point now, as a margin (px).
    """

    constraint: str
    margin_px: float
    estimated_margin_px: float

    def as_dict(self) -> dict[str, Any]:
        """The event as the loop's log records it."""
        return {"constraint": self.constraint, "margin_px": self.margin_px,
                "estimated_margin_px": self.estimated_margin_px}


@dataclass(frozen=True)
class StepReport:
    """What a step law reports about one step (fields a law does not compute stay None).

    Attributes
    ----------
    law_status : str
        ``"ok"``, ``"hold"`` (nothing tracked: no step), ``"no_jacobian"``, or the QP's status
        (``"soft"``, ``"solver_failed"``, ``"no_tracked_points"``).
    qp_solve_time : float or None
        Seconds of the QP solver call.
    max_slack : float or None
        Largest slack of the QP's image constraints (px).
    n_active : int or None
        Binding constraints.
    active : tuple of str
        Their names.
    min_fov_margin_px, min_occlusion_margin_px : float or None
        Smallest FOV and occlusion margins of the points as servoed on (px; NaN: none).
    max_tightening_px : float or None
        Largest tightening of an engaged robust damper (px).
    obstacles_unknown : tuple of int
        Obstacles left out of the step because a vertex was unknown.
    constraint_events : tuple of ConstraintEvent
        Probable margin violations seen at this reading.
    """

    law_status: str
    qp_solve_time: float | None = None
    max_slack: float | None = None
    n_active: int | None = None
    active: tuple[str, ...] | None = None
    min_fov_margin_px: float | None = None
    min_occlusion_margin_px: float | None = None
    max_tightening_px: float | None = None
    obstacles_unknown: tuple[int, ...] = ()
    constraint_events: tuple[ConstraintEvent, ...] = ()

    @property
    def soft(self) -> bool:
        """Whether the law could not meet its constraints (QP soft or failed)."""
        return self.law_status in ("soft", "solver_failed")

    def as_info(self) -> dict[str, Any]:
        """The report as a plain mapping of the fields it holds (the log's per-step info)."""
        out: dict[str, Any] = {"law_status": self.law_status}
        for key in ("qp_solve_time", "max_slack", "n_active", "active", "min_fov_margin_px",
                    "min_occlusion_margin_px"):
            value = getattr(self, key)
            if value is not None:
                out[key] = list(value) if key == "active" else value
        if self.obstacles_unknown:
            out["obstacles_unknown"] = list(self.obstacles_unknown)
        if self.constraint_events:
            out["constraint_events"] = [ev.as_dict() for ev in self.constraint_events]
        if self.max_tightening_px is not None:
            out["max_tightening_px"] = self.max_tightening_px
        return out

    @classmethod
    def from_info(cls, info: Any) -> StepReport:
        """A report from a law's plain mapping (laws written before :class:`StepReport`)."""
        if isinstance(info, StepReport):
            return info
        info = dict(info)
        events = tuple(ConstraintEvent(str(e["constraint"]), float(e["margin_px"]),
                                       float(e["estimated_margin_px"]))
                       for e in info.get("constraint_events", ()))
        active = info.get("active")
        return cls(
            law_status=str(info.get("law_status", "")),
            qp_solve_time=info.get("qp_solve_time"),
            max_slack=info.get("max_slack"),
            n_active=info.get("n_active"),
            active=None if active is None else tuple(active),
            min_fov_margin_px=info.get("min_fov_margin_px"),
            min_occlusion_margin_px=info.get("min_occlusion_margin_px"),
            max_tightening_px=info.get("max_tightening_px"),
            obstacles_unknown=tuple(info.get("obstacles_unknown", ())),
            constraint_events=events,
        )


StepLaw = Callable[[Array, Array, Array, JacobianEstimate], tuple[Array, StepReport]]


def pinv_law(gain: float = 0.3, max_step: float | None = 0.05) -> StepLaw:
    """The unconstrained pseudo-inverse law (docs/method.md) as a loop step law."""

    def law(q: Array, s: Array, s_goal: Array, est: JacobianEstimate) -> tuple[Array,
                                                                              StepReport]:
        if not est.ok:
            return np.zeros(len(q)), StepReport("no_jacobian")
        return uvs_step(est.J, est.s, s_goal, gain, max_step=max_step), StepReport("ok")

    return law
