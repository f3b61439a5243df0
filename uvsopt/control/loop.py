"""The closed servo loop, talking to the arm and the camera through two small protocols.

A real robot driver implements :class:`Arm` (read joints, command a joint step) and
:class:`Camera` (read features); so does the simulator. This module never imports it.

Each step: read (q, s); get a Jacobian (and, with memory, outlier-replaced features) from a
:class:`JacobianSource`; compute a step with a :class:`StepLaw`; command it; let the source
learn from the new reading. Stop when the image error is below tolerance or the budget ends.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.control.law import image_error_rms, uvs_step
from uvsopt.errors import InputError
from uvsopt.estimation.jacobian import broyden_update, orthogonal_jacobian

Array = NDArray[np.float64]
log = logging.getLogger(__name__)


@runtime_checkable
class Arm(Protocol):
    """A joint-space arm: read the joint vector, command a joint increment."""

    def read_joints(self) -> Array: ...

    def command(self, dq: Array) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A feature tracker: the current target features (M,), NaN where not tracked."""

    def read_features(self) -> Array: ...


@runtime_checkable
class ObstacleCamera(Protocol):
    """A tracker that also follows obstacles: each obstacle's tracked vertices (2 V_k,)."""

    def read_obstacle_features(self) -> tuple[Array, ...]: ...


@dataclass
class JacobianEstimate:
    """What a Jacobian source returns at a reading."""

    J: Array                     # (M, N)
    s: Array                     # (M,) features to servo on (outlier points replaced)
    replaced: NDArray[np.bool_]  # (m,) points of the reading replaced
    ok: bool = True
    status: str = "ok"
    s_obstacles: tuple[Array, ...] = ()   # each (2 V_k,), lost vertices replaced
    J_obstacles: tuple[Array, ...] = ()   # each (2 V_k, N)


class JacobianSource(Protocol):
    """Where the loop's Jacobian comes from: a secant update, or a memory of readings."""

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate: ...

    def observe(self, q: Array, s: Array) -> None: ...


class BroydenSource:
    """Broyden rank-one secant updates (2.17) from an initial Jacobian; no memory.

    Parameters
    ----------
    J0 : array (M, N)
        Initial estimate, e.g. from :func:`orthogonal_motions`.
    alpha : float
        Update rate, 0 < alpha <= 1.
    min_step : float
        Steps with a joint change (2-norm, radians) below this are not used for an update:
        on a tiny step the feature change is mostly tracker noise, and dividing it by
        ``dq^T dq`` would blow the estimate up.
    """

    def __init__(self, J0: Array, alpha: float = 0.5, min_step: float = 1e-2) -> None:
        self.J = as_array(J0, "J0", (None, None), copy=True)
        check_positive(alpha, "alpha")
        if alpha > 1:
            raise InputError(f"alpha must be in (0, 1], got {alpha!r}")
        self.alpha = float(alpha)
        self.min_step = float(check_positive(min_step, "min_step", allow_zero=True))
        self._prev: tuple[Array, Array] | None = None

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate:
        m = len(s) // 2
        return JacobianEstimate(J=self.J.copy(), s=s, replaced=np.zeros(m, bool))

    def observe(self, q: Array, s: Array) -> None:
        if self._prev is not None:
            q0, s0 = self._prev
            if np.linalg.norm(q - q0) < self.min_step:
                return  # keep the old reference: the secant grows until it is informative
            ds = s - s0
            rows = np.isfinite(ds)
            if rows.all():
                self.J = broyden_update(self.J, q - q0, ds, self.alpha)
            elif rows.any():
                # Update only the tracked rows: an untracked point says nothing about its motion.
                self.J[rows] = broyden_update(self.J[rows], q - q0, ds[rows], self.alpha)
        self._prev = (q.copy(), s.copy())


class MemorySource:
    """Robust Jacobians and outlier replacement from visual-motor memories (SPEC.md A.2-A.8).

    At each reading: the robust local Jacobian of the target (and of each obstacle) from the K
    nearest stored samples in joint space, the reading's outlier points labelled and replaced,
    and -- with ``grow`` -- the reading appended to the memories (with its outlier points
    replaced, so one mis-tracked frame does not become a stored outlier).

    Parameters
    ----------
    target_db : VisualMotorDatabase
        The target's memory (P, N) -> (P, M).
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, aligned with ``target_db`` on q.
    k : int
        Neighbours per estimate (SPEC.md: 100).
    estimator : str
        M-estimator name ("gm" default; "ls" is the LLS baseline).
    grow : bool
        Append every reading to the memories.
    """

    def __init__(
        self,
        target_db: Any,
        obstacle_dbs: Sequence[Any] = (),
        *,
        k: int = 100,
        estimator: str = "gm",
        grow: bool = True,
        replacement: str | None = None,
    ) -> None:
        self.target_db = target_db
        self.obstacle_dbs = tuple(obstacle_dbs)
        self.k = int(check_positive(k, "k", integer=True))
        self.estimator = estimator
        self.grow = grow
        self.replacement = replacement
        self._last_J: Array | None = None
        self._last_J_obstacles: tuple[Array, ...] = ()

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate:
        est = self.target_db.estimate(q, s, self.k, self.estimator,
                                      replacement=self.replacement)
        J, status = est.J, est.status
        if not est.ok or not np.isfinite(J).all():
            # Keep servoing on the last good Jacobian rather than on garbage; say so.
            status = f"{est.status}; last good Jacobian kept" if self._last_J is not None else (
                est.status)
            J = self._last_J if self._last_J is not None else np.zeros_like(J)
        else:
            self._last_J = J
        s_used = est.s if np.isfinite(est.s).all() else np.where(np.isfinite(est.s), est.s, s)
        so_used, J_obs = [], []
        for i, db in enumerate(self.obstacle_dbs):
            so = s_obstacles[i] if i < len(s_obstacles) else None
            eo = db.estimate(q, so, self.k, self.estimator, replacement=self.replacement)
            Jo = eo.J
            if not eo.ok or not np.isfinite(Jo).all():
                prev = self._last_J_obstacles
                Jo = prev[i] if i < len(prev) else np.zeros_like(Jo)
            so_used.append(eo.s)
            J_obs.append(Jo)
        self._last_J_obstacles = tuple(J_obs)
        if self.grow and np.isfinite(s_used).all():
            if self.target_db.add(q, s_used):
                for db, so in zip(self.obstacle_dbs, so_used, strict=True):
                    db.add(q, so)
        ok = bool(np.isfinite(J).all() and np.any(J))
        return JacobianEstimate(
            J=J, s=s_used, replaced=np.asarray(est.outlier_points, bool), ok=ok, status=status,
            s_obstacles=tuple(so_used), J_obstacles=tuple(J_obs),
        )

    def observe(self, q: Array, s: Array) -> None:
        """Nothing to do: the memory learns in :meth:`estimate`, once outliers are replaced."""


def orthogonal_motions(arm: Arm, camera: Camera, delta: float = 0.02) -> Array:
    """Estimate the Jacobian (M, N) by one small motion of each joint in turn (2.14)-(2.15).

    Each joint moves by ``delta`` radians and back. Not usable online (extra motions), but the
    classical initial estimate and the source's accuracy reference.
    """
    check_positive(delta, "delta")
    q0 = arm.read_joints()
    s0 = camera.read_features()
    rows = []
    for j in range(len(q0)):
        step = np.zeros(len(q0))
        step[j] = delta
        arm.command(step)
        rows.append(camera.read_features() - s0)
        arm.command(-step)
    return orthogonal_jacobian(np.array(rows), delta)


StepLaw = Callable[[Array, Array, Array, JacobianEstimate], tuple[Array, dict[str, Any]]]


def pinv_law(gain: float = 0.3, max_step: float | None = 0.05) -> StepLaw:
    """The unconstrained pseudo-inverse law of SPEC.md section 1 as a loop step law."""

    def law(q: Array, s: Array, s_goal: Array, est: JacobianEstimate) -> tuple[Array, dict]:
        if not est.ok:
            return np.zeros(len(q)), {"law_status": "no_jacobian"}
        return uvs_step(est.J, est.s, s_goal, gain, max_step=max_step), {"law_status": "ok"}

    return law


def qp_law(servo: Any) -> StepLaw:
    """The constrained QP step (:class:`uvsopt.control.qp.QPServo`) as a loop step law.

    Points the memory could not replace (still NaN) are held at their goal value, so they
    neither drive the step nor enter the QP as numbers.
    """

    def law(q: Array, s: Array, s_goal: Array, est: JacobianEstimate) -> tuple[Array, dict]:
        if not est.ok:
            return np.zeros(len(q)), {"law_status": "no_jacobian"}
        s_used = np.where(np.isfinite(est.s), est.s, s_goal)
        obstacles = [np.where(np.isfinite(so), so, 0.0) for so in est.s_obstacles]
        res = servo.step(q, s_used, s_goal, est.J, s_obstacles=obstacles,
                         J_obstacles=list(est.J_obstacles))
        info = {
            "law_status": res.status,
            "qp_solve_time": res.solve_time,
            "max_slack": float(np.max(res.slack)) if len(res.slack) else 0.0,
            "n_active": int(np.sum(res.active)),
        }
        return res.dq, info

    return law


@dataclass(frozen=True)
class LoopSettings:
    """When the loop stops."""

    max_steps: int = 300
    tol_px: float = 0.5
    settle_steps: int = 1
    lost_patience: int = 20

    def __post_init__(self) -> None:
        check_positive(self.max_steps, "max_steps", integer=True)
        check_positive(self.tol_px, "tol_px")
        check_positive(self.settle_steps, "settle_steps", integer=True)
        check_positive(self.lost_patience, "lost_patience", integer=True)


@dataclass
class LoopResult:
    """The closed loop's outcome and per-step log.

    ``status`` is "converged", "max_steps" or "lost_features" (every point untracked for
    ``lost_patience`` steps).
    """

    status: str
    steps: int
    q: Array                      # (T, N) joint readings per step
    s: Array                      # (T, M) measured features
    s_used: Array                 # (T, M) features servoed on (outliers replaced)
    error_px: Array               # (T,) RMS image error of s_used
    replaced: NDArray[np.bool_]   # (T, m)
    step_time: Array              # (T,) seconds of computation per step
    info: list[dict[str, Any]] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def run_servo(
    arm: Arm,
    camera: Camera,
    s_goal: Array,
    source: JacobianSource,
    law: StepLaw | None = None,
    settings: LoopSettings | None = None,
    *,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
) -> LoopResult:
    """Servo from the current reading to the goal image ``s_goal`` (M,), readings only.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The two protocols.
    s_goal : array (M,)
        The goal image (teach by showing), pixels.
    source : JacobianSource
        Broyden, or a visual-motor memory.
    law : StepLaw, optional
        Default: :func:`pinv_law`.
    settings : LoopSettings, optional
    """
    settings = settings or LoopSettings()
    law = law or pinv_law()
    s_goal = as_array(s_goal, "s_goal", (None,))
    qs, ss, used, errs, reps, times, infos = [], [], [], [], [], [], []
    status, settled, lost_for = "max_steps", 0, 0
    q = arm.read_joints()
    s = camera.read_features()
    if s.shape != s_goal.shape:
        raise InputError(
            f"s_goal must have shape {s.shape} like the features, got {s_goal.shape}"
        )
    source.observe(q, s)
    read_obstacles = camera.read_obstacle_features if isinstance(camera, ObstacleCamera) else (
        lambda: ())
    so = read_obstacles()
    for t in range(settings.max_steps + 1):
        t0 = time.perf_counter()
        est = source.estimate(q, s, so)
        err = image_error_rms(est.s, s_goal)
        tracked = bool(np.isfinite(est.s).any())
        lost_for = 0 if tracked else lost_for + 1
        settled = settled + 1 if (tracked and err < settings.tol_px) else 0
        qs.append(q)
        ss.append(s)
        used.append(est.s)
        errs.append(err)
        reps.append(est.replaced)
        if settled >= settings.settle_steps:
            status = "converged"
            times.append(time.perf_counter() - t0)
            infos.append({"status": est.status})
            break
        if lost_for >= settings.lost_patience:
            status = "lost_features"
            times.append(time.perf_counter() - t0)
            infos.append({"status": est.status})
            break
        if t == settings.max_steps:
            times.append(time.perf_counter() - t0)
            infos.append({"status": est.status})
            break
        dq, info = law(q, s, s_goal, est) if tracked else (np.zeros(len(q)), {"status": "hold"})
        times.append(time.perf_counter() - t0)
        infos.append({"status": est.status, **info})
        arm.command(dq)
        q = arm.read_joints()
        s = camera.read_features()
        so = read_obstacles()
        source.observe(q, s)
        for cb in callbacks:
            cb(t, q, s)
    log.info("servo ended: %s after %d steps, error %.3g px", status, len(errs) - 1, errs[-1])
    return LoopResult(
        status=status,
        steps=len(errs) - 1,
        q=np.array(qs),
        s=np.array(ss),
        s_used=np.array(used),
        error_px=np.array(errs),
        replaced=np.array(reps),
        step_time=np.array(times),
        info=infos,
    )
