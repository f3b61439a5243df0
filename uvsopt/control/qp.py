"""The constrained servo step: one quadratic program per control step, built with CasADi.

The step replaces the pseudo-inverse law ``dq = -lam J^+ e`` (docs/method.md section 1) by

    minimise   ||J_t dq + lam e||^2 + mu ||dq||^2 + w_c ||(q + dq - q_c) / r||^2
               + rho * sum_i (sl_i + sl_i^2 / 2)
    over       dq (N,), sl (c,) >= 0
    subject to max(-dq_max, q_lo - q) <= dq <= min(dq_max, q_hi - q)         (hard)
               G_i dq + sl_i >= -xi (m_i - zeta_i) / (delta_i - zeta_i)   (soft; if m_i < delta_i)

with ``e = s - s_goal`` (px), ``J_t`` the estimated target Jacobian (M, N), ``q_lo, q_hi`` the
joint limits shrunk by ``joint_margin``, ``q_c`` and ``r`` the centre and half range of the
joint limits (optional joint-centring term, ``w_c = centering_weight``) and ``rho`` the slack
weight.

Image constraints as velocity dampers
-------------------------------------
Every image margin ``m_i`` (px; :mod:`uvsopt.constraints`) is linearised with the estimated
Jacobians: one step changes it by ``dm_i ~ G_i dq`` with

- FOV margins of a target coordinate: ``G_i = g_i J_t`` (``g_i`` = +-1 on one coordinate);
- occlusion margins of target point ``p`` to obstacle polygon ``o``: ``G_i = g_t J_t + g_o J_o``
  (``g_t`` (1, M) and ``g_o`` (1, 2V) the gradients of the signed distance with respect to the
  target point and to the obstacle's vertices, ``J_o`` (2V, N) the obstacle's estimated
  Jacobian: the obstacle's image moves with the camera too).

The damper of Faverjon and Tournassoud, as used for the image constraints of
jrl-umi3218/Tasks and in Robotics Toolbox for Python (``-dm/dt <= xi (m - ds)/(di - ds)``),
written per control step:

    symbol    setting                          meaning
    m_i       -                                current margin (px)
    zeta_i    zeta_fov / zeta_vov              safety distance: the margin must stay above it
    delta_i   influence_fov / influence_vov    influence distance: the damper is on below it
    xi        xi                               largest approach per step (px) at m_i = delta_i

With exact linearisation the margin obeys ``m_{t+1} - zeta >= (1 - kappa) (m_t - zeta)``,
``kappa = xi / (delta - zeta)``: the approach slows geometrically and never crosses ``zeta``
as long as ``kappa <= 1`` (checked by :class:`QPSettings`); a margin already below ``zeta`` is
pushed back at the same rate. ``kappa < 1`` leaves room for Jacobian error: the bound still
holds when the true change of the margin is up to ``1 / kappa`` times the predicted one.

Robust dampers: the estimated gradients' error
----------------------------------------------
``G_i`` comes from estimated Jacobians, so the true one-step change of a margin misses
``G_i dq`` (measured on the servo scenarios: 10-25 px per rad of ``||dq||_1``, about 3 px at a
full step, more where the memory is sparse or corrupted). Two guards, chosen by experiment
on tuning seeds 0-19 of ``servo_occlusion_local`` and ``servo_fov`` and the fault campaign at
campaign seed 0 (the figures below are from those seeds; docs/results.md reports fresh seeds,
1000 on, beside them):

1. The scenarios set the safety distance ``zeta`` 4 px above the source's 10 px: the worst-case
   tightening ``r ||dq||_1`` at the largest step (``r`` ~ 20 px/rad, ``||dq||_1 <= 0.2``),
   spent once as a band rather than at every step. Spending it at every step, as the robust
   counterpart with a constant ``r`` below, was measured and rejected: a point sliding along an
   edge must move tangentially, which costs ``r ||dq||_1`` whatever its direction, so the
   steps shrink toward the edge and 2-4 runs of 20 end ``blocked`` (``r`` = 20-40 px/rad).
2. With ``prediction_tol_px > 0`` each engaged damper is tightened by the *observed* error of
   its point's last prediction (robust counterpart for an error of at most ``r_i`` px/rad in
   every entry of ``G_i``):

       G_i dq - r_i ||dq||_1 + sl_i >= -xi (m_i - zeta_i) / (delta_i - zeta_i)

   written with ``a_j >= |dq_j|`` (N more variables, cost ``mu a^2``, 2N more rows) so the
   step stays a QP. :func:`uvsopt.control.loop.qp_law` sets ``r_i`` from the last step: the
   miss of a point's displacement beyond the tracker-noise tolerance, per rad of the step
   (at least 0.01 rad), halved at every step without new evidence. Well-predicted points are
   not slowed (their miss is noise, ``r_i = 0``); a point whose Jacobian rows are wrong is
   kept from a large step toward its limit. Measured with a 3 px tolerance (the scenarios'):
   all 20 runs of each scenario converge, the smallest true occlusion margin goes from 9.9 to
   10.5 px and the FOV margin from 10.9 to 11.4 px; 2 px also stopped the fault campaign's
   40 %-corrupted-memory exit but blocked one occlusion run. Rows far off in direction can
   still take a point out (the tightening then pushes along the wrong gradient): the loop
   reports that as a constraint event (:func:`uvsopt.control.loop.qp_law`). Correcting
   the margin by the last step's miss itself (a disturbance estimate) was rejected: on these
   runs the misses of consecutive steps are anti-correlated (the tracker noise of the margin,
   ~1 px, enters one step's miss and the next with opposite signs).

Infeasibility
-------------
The joint bounds always admit ``lo <= hi`` (they are clipped to the step limit), so the QP is
always feasible: the image constraints are soft, each with its own slack ``sl_i`` weighted by
``rho`` (an exact L1 penalty: zero slack whenever the dampers can be met and ``rho`` exceeds
their multipliers; the small quadratic part keeps the Hessian positive definite). A step with
slack above ``slack_tol`` has status ``"soft"``. If the solver still fails, the step is a safe
stop (``dq = 0``) with status ``"solver_failed"``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.constraints import border_distances, fov_margins, signed_distance_unchecked
from uvsopt.errors import InputError, InputTypeError, SolverError
from uvsopt.problem import VisualMotorProblem

__all__ = ["SOLVERS", "QPServo", "QPSettings", "QPStepResult"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

SOLVERS: tuple[str, ...] = ("qpoases", "osqp", "proxqp", "daqp")
"""The ``casadi.conic`` plugins a :class:`QPServo` can use."""

# Tight tolerances: the step must respect the hard joint bounds and the dampers to well below
# a pixel, and the solvers must agree with each other; these problems are tiny.
_DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "qpoases": {"printLevel": "none"},
    "osqp": {
        "osqp": {
            "verbose": False,
            "eps_abs": 1e-9,
            "eps_rel": 1e-9,
            "polishing": True,
            "max_iter": 20000,
        }
    },
    "proxqp": {"proxqp": {"eps_abs": 1e-9, "verbose": False}},
    "daqp": {},
}


def _merged_options(solver: str, user: Mapping[str, Any] | None) -> dict[str, Any]:
    opts: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v)
                            for k, v in _DEFAULT_OPTIONS[solver].items()}
    opts["error_on_fail"] = False
    for key, value in (user or {}).items():
        if isinstance(value, Mapping) and isinstance(opts.get(key), dict):
            opts[key].update(value)
        else:
            opts[key] = value
    return opts


@dataclass(frozen=True)
class QPSettings:
    """Settings of the QP servo step (symbols as in the module docstring).

    Attributes
    ----------
    lam : float
        Gain of the image error per step, ``lam`` in ``||J dq + lam e||^2`` (the law's lambda).
    mu : float
        Damping of ``||dq||^2`` in px^2/rad^2. Image Jacobians of an arm seen from its hand are
        hundreds of px/rad, so ``mu = 1`` changes a well-conditioned step by < 1e-4 relative,
        yet keeps the Hessian positive definite when the estimated Jacobian loses rank.
    dq_max : float or tuple of float
        Largest joint step per control step (rad), one value or one per joint.
    joint_margin : float
        Safety margin (rad) by which the joint limits are shrunk.
    zeta_fov, zeta_vov : float
        Safety distances (px) to the image border and to obstacle polygons (the source: 10 px).
        The shipped QP scenarios use 14 px, tuned on seeds 0-19 of ``servo_occlusion_local``
        and ``servo_fov`` (the reported numbers use seeds 1000 on, docs/results.md).
    influence_fov, influence_vov : float
        Influence distances (px): a damper is switched on when its margin is below this.
    xi : float
        Largest approach (px per step) allowed at the influence distance. The default 15 px
        gives ``kappa = 0.5`` with the default distances: above ``lam`` (so a goal inside the
        influence band is approached at the law's own rate) and half the ``kappa = 1`` limit (so
        a Jacobian estimate that is off by up to 100 % still does not cross the safety distance).
    slack_weight : float
        ``rho``, the weight of each constraint's slack (per px). It must exceed the damper's
        multiplier, about ``2 lam ||e||`` px: 1e4 covers image errors of thousands of pixels.
    slack_tol : float
        Largest slack (px) still reported as status ``"ok"``.
    centering_weight : float
        ``w_c`` of the optional joint-centring term (0: off); a secondary objective that pulls
        toward the middle of the joint range, traded off against the image error.
    solver : str
        ``casadi.conic`` plugin, one of :data:`SOLVERS`.
    solver_options : dict or None
        Extra plugin options, merged over the defaults (nested dicts such as ``{"osqp": {...}}``
        are merged one level deep).
    prediction_tol_px : float
        0: the nominal dampers. Above 0: robust dampers, tightened by ``r_i ||dq||_1``, with
        ``r_i`` (px/rad) a bound on the error of each entry of ``G_i`` given to
        :meth:`QPServo.step` as ``gradient_error``; :func:`uvsopt.control.loop.qp_law` sets
        it from each point's observed one-step prediction error beyond this tolerance (px:
        the tracker noise of a displacement between two readings). The shipped 3 px was tuned
        on seeds 0-19 of ``servo_occlusion_local`` and ``servo_fov`` (and checked against the
        fault campaign at campaign seed 0); docs/results.md reports seeds 1000 on.
    """

    lam: float = 0.3
    mu: float = 1.0
    dq_max: float | tuple[float, ...] = 0.05
    joint_margin: float = 0.05
    zeta_fov: float = 10.0
    zeta_vov: float = 10.0
    influence_fov: float = 40.0
    influence_vov: float = 40.0
    xi: float = 15.0
    slack_weight: float = 1e4
    slack_tol: float = 1e-3
    centering_weight: float = 0.0
    solver: str = "qpoases"
    solver_options: Mapping[str, Any] | None = None
    prediction_tol_px: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self.lam, "lam")
        check_positive(self.mu, "mu")
        dq_max = as_array(self.dq_max, "dq_max")
        if dq_max.ndim > 1 or dq_max.size == 0 or (dq_max <= 0).any():
            raise InputError(
                f"dq_max must be a positive number or one positive number per joint, "
                f"got {self.dq_max!r}"
            )
        check_positive(self.joint_margin, "joint_margin", allow_zero=True)
        check_positive(self.xi, "xi")
        for kind in ("fov", "vov"):
            zeta = check_positive(getattr(self, f"zeta_{kind}"), f"zeta_{kind}", allow_zero=True)
            influence = check_positive(getattr(self, f"influence_{kind}"), f"influence_{kind}")
            if not influence > zeta:
                raise InputError(
                    f"influence_{kind} must be > zeta_{kind} (the damper acts between them), "
                    f"got influence_{kind} = {influence!r}, zeta_{kind} = {zeta!r}"
                )
            if self.xi > influence - zeta:
                raise InputError(
                    f"xi must be <= influence_{kind} - zeta_{kind} = {influence - zeta!r} px, "
                    f"or one step may cross the safety distance; got xi = {self.xi!r}"
                )
        check_positive(self.prediction_tol_px, "prediction_tol_px", allow_zero=True)
        check_positive(self.slack_weight, "slack_weight")
        check_positive(self.slack_tol, "slack_tol")
        check_positive(self.centering_weight, "centering_weight", allow_zero=True)
        check_choice(self.solver, "solver", SOLVERS)
        if self.solver_options is not None and not isinstance(self.solver_options, Mapping):
            raise InputTypeError(
                f"solver_options must be a dict or None, got {type(self.solver_options).__name__}"
            )


@dataclass(frozen=True)
class QPStepResult:
    """One QP servo step.

    Attributes
    ----------
    dq : ndarray, shape (N,)
        The joint step to command (zeros on ``"solver_failed"`` and ``"no_tracked_points"``).
    status : str
        ``"ok"``; ``"soft"`` (some image constraint needed slack above ``slack_tol``: the
        dampers could not all be met); ``"solver_failed"`` (safe stop); ``"no_tracked_points"``
        (every target point is NaN: safe stop).
    slack : ndarray, shape (c,)
        Slack of each image constraint (px).
    margins : ndarray, shape (c,)
        Each image constraint's margin before the step (px).
    tightening : ndarray, shape (c,)
        How much each engaged damper was tightened for gradient error, ``r ||dq||_1`` (px;
        0 for the nominal dampers and for constraints that were not engaged).
    constraint_names : tuple of str, length c
        ``"fov:p<i>:<side>"`` for the 4 FOV margins of each target point, then
        ``"vov:o<k>:p<i>"`` for each obstacle ``k`` and target point ``i``.
    engaged : ndarray of bool, shape (c,)
        The damper was on (margin below its influence distance).
    active : ndarray of bool, shape (c,)
        The damper was binding at the solution (engaged and met with equality, or slack > 0).
    bound_active : ndarray of bool, shape (N,)
        ``dq`` at its joint-limit or step-limit bound.
    objective : float
        Value of the QP objective at ``dq`` (including the constant ``lam^2 ||e||^2``).
    solve_time : float
        Wall time of the solver call (s).
    build_time : float
        Wall time spent formulating the QP once, at construction (s).
    solver : str
        The plugin used.
    solver_status : str
        The plugin's own return status (for diagnosis).
    """

    dq: Array
    status: str
    slack: Array
    margins: Array
    tightening: Array
    constraint_names: tuple[str, ...]
    engaged: NDArray[np.bool_]
    active: NDArray[np.bool_]
    bound_active: NDArray[np.bool_]
    objective: float
    solve_time: float
    build_time: float
    solver: str
    solver_status: str


def _as_count(value: Any, name: str, minimum: int) -> int:
    check_positive(value, name, integer=True, allow_zero=True)
    if value < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


class QPServo:
    """Constrained uncalibrated servo step: a QP formulated once, re-solved every step.

    Parameters
    ----------
    n_joints : int
        N, the number of joints.
    n_features : int
        M = 2m, the length of the target feature vector ``[u1, v1, ...]``.
    q_lower, q_upper : array_like, shape (N,)
        Joint limits (rad); the QP keeps ``q + dq`` inside them shrunk by ``joint_margin``.
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.
    obstacle_sizes : sequence of int
        Number of tracked vertices of each obstacle's image polygon (2 for a line).
    settings : QPSettings, optional
        Gains, margins and the solver; ``QPSettings()`` when omitted.

    Attributes
    ----------
    constraint_names : tuple of str, length c
        ``"fov:p<i>:<side>"`` for the 4 FOV margins of each target point, then
        ``"vov:o<k>:p<i>"`` for each obstacle ``k`` and target point ``i``.
    constraint_is_fov : ndarray of bool, shape (c,)
        Whether each row is a FOV margin (else an occlusion margin).
    constraint_point : ndarray of int, shape (c,)
        The target point of each row.
    constraint_side : ndarray of int, shape (c,)
        FOV rows: 0 left, 1 right, 2 top, 3 bottom; -1 for occlusion rows.
    constraint_obstacle : ndarray of int, shape (c,)
        Occlusion rows: the obstacle; -1 for FOV rows.

    Raises
    ------
    SolverError
        If the CasADi plugin cannot be loaded or the QP cannot be built.

    Notes
    -----
    The QP's sparsity is fixed here for the sizes given; :meth:`step` only refills its numbers
    and warm-starts from the previous solution. One instance holds one solver memory and its
    buffers: use one instance per thread.

    Examples
    --------
    >>> import numpy as np
    >>> servo = QPServo(2, 2, [-1, -1], [1, 1], (640, 480))
    >>> J = np.array([[100.0, 0.0], [0.0, 100.0]])
    >>> res = servo.step(np.zeros(2), [320, 240], [330, 240], J)
    >>> res.status
    'ok'
    """

    def __init__(
        self,
        n_joints: int,
        n_features: int,
        q_lower: Any,
        q_upper: Any,
        image_size: Any,
        obstacle_sizes: Sequence[int] = (),
        settings: QPSettings | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.settings = QPSettings() if settings is None else settings
        if not isinstance(self.settings, QPSettings):
            raise InputTypeError(
                f"settings must be a QPSettings, got {type(self.settings).__name__}"
            )
        self.n_joints = N = _as_count(n_joints, "n_joints", 1)
        self.n_features = M = _as_count(n_features, "n_features", 2)
        if M % 2:
            raise InputError(f"n_features must be even ([u1, v1, ...]), got {M}")
        self.q_lower = as_array(q_lower, "q_lower", shape=(N,), copy=True)
        self.q_upper = as_array(q_upper, "q_upper", shape=(N,), copy=True)
        span = self.q_upper - self.q_lower
        if not (span > 2.0 * self.settings.joint_margin).all():
            j = int(np.flatnonzero(~(span > 2.0 * self.settings.joint_margin))[0])
            raise InputError(
                f"q_upper - q_lower must exceed 2 * joint_margin for every joint, got "
                f"q_lower[{j}] = {self.q_lower[j]!r}, q_upper[{j}] = {self.q_upper[j]!r}, "
                f"joint_margin = {self.settings.joint_margin!r}"
            )
        size = as_array(image_size, "image_size", shape=(2,))
        if (size <= 0).any():
            raise InputError(f"image_size must be (width, height) > 0, got {tuple(size)}")
        self.image_size = (float(size[0]), float(size[1]))
        if isinstance(obstacle_sizes, (str, bytes)) or not isinstance(obstacle_sizes, Sequence):
            raise InputTypeError(
                f"obstacle_sizes must be a sequence of ints, got {type(obstacle_sizes).__name__}"
            )
        self.obstacle_sizes = tuple(
            _as_count(v, f"obstacle_sizes[{k}]", 2) for k, v in enumerate(obstacle_sizes)
        )
        dq_max = as_array(self.settings.dq_max, "settings.dq_max").reshape(-1)
        if dq_max.size not in (1, N):
            raise InputError(
                f"settings.dq_max must be one number or {N} numbers (one per joint), got "
                f"{dq_max.size}"
            )
        dq_max = np.broadcast_to(dq_max, (N,)).copy()
        self._dq_max = dq_max
        self._tol_b = 1e-8 * (1.0 + dq_max)
        self._diag = np.arange(N)

        m = M // 2
        self._c = c = 4 * m + m * len(self.obstacle_sizes)
        # Row of J and sign of each FOV margin: u, -u, v, -v per point.
        self._fov_row = np.repeat(np.arange(M), 2)
        self._fov_sign = np.tile([1.0, -1.0], M)
        self.constraint_names: tuple[str, ...] = fov_margins(
            np.zeros(M), self.image_size
        ).names + tuple(
            f"vov:o{k}:p{i}" for k in range(len(self.obstacle_sizes)) for i in range(m)
        )
        # What each constraint row is, as arrays (nothing needs to parse the names): FOV rows
        # are point i's four sides in the order of fov_margins, occlusion rows obstacle k's
        # distance to point i.
        n_obs = len(self.obstacle_sizes)
        self.constraint_is_fov: NDArray[np.bool_] = np.r_[np.ones(4 * m, bool),
                                                          np.zeros(n_obs * m, bool)]
        self.constraint_point: NDArray[np.intp] = np.r_[np.repeat(np.arange(m), 4),
                                                        np.tile(np.arange(m), n_obs)]
        self.constraint_side: NDArray[np.intp] = np.r_[np.tile(np.arange(4), m),
                                                       np.full(n_obs * m, -1)]
        self.constraint_obstacle: NDArray[np.intp] = np.r_[np.full(4 * m, -1),
                                                           np.repeat(np.arange(n_obs), m)]
        for a in (self.constraint_is_fov, self.constraint_point, self.constraint_side,
                  self.constraint_obstacle):
            a.flags.writeable = False
        st = self.settings
        self._zeta = np.r_[np.full(4 * m, st.zeta_fov), np.full(c - 4 * m, st.zeta_vov)]
        self._influence = np.r_[
            np.full(4 * m, st.influence_fov), np.full(c - 4 * m, st.influence_vov)
        ]
        self._q_lo = self.q_lower + st.joint_margin
        self._q_hi = self.q_upper - st.joint_margin
        self._q_mid = 0.5 * (self.q_lower + self.q_upper)
        self._w_center = st.centering_weight / (0.5 * span) ** 2
        #: The joint reference term (see :meth:`set_joint_reference`): off until set.
        self._q_ref = np.zeros(N)
        self._w_ref = 0.0
        self._fade_px = 0.0

        self._build(N, c)
        self.build_time = time.perf_counter() - t0

    @classmethod
    def from_problem(cls, problem: VisualMotorProblem,
                     settings: QPSettings | None = None) -> QPServo:
        """The QP for a problem: its sizes, limits and image, and its margins (``zeta_fov``,
        ``zeta_vov``, ``joint_margin`` replace those of ``settings``)."""
        if not isinstance(problem, VisualMotorProblem):
            raise InputTypeError(
                f"problem must be a VisualMotorProblem, got {type(problem).__name__}"
            )
        settings = QPSettings() if settings is None else settings
        if not isinstance(settings, QPSettings):
            raise InputTypeError(f"settings must be a QPSettings, got {type(settings).__name__}")
        settings = dataclasses.replace(settings, zeta_fov=problem.zeta_fov,
                                       zeta_vov=problem.zeta_vov,
                                       joint_margin=problem.joint_margin)
        return cls(problem.n_joints, problem.n_features, problem.q_lower, problem.q_upper,
                   problem.image_size, obstacle_sizes=list(problem.obstacle_sizes),
                   settings=settings)

    def _build(self, N: int, c: int) -> None:
        # Variables x = [dq (N), a (n_a), sl (c)]; a_j >= |dq_j| exists only for the robust
        # dampers (prediction_tol_px > 0), so the nominal QP is the one documented above.
        self._n_a = n_a = N if self.settings.prediction_tol_px > 0 else 0
        nx = N + n_a + c
        self._nc = nc = c + 2 * n_a
        s0 = N + n_a  # first slack
        # Sparsity fixed once: dense in dq (J^T J is dense), one slack per image constraint.
        h_rows = [i for j in range(N) for i in range(N)] + list(range(N, nx))
        h_cols = [j for j in range(N) for _ in range(N)] + list(range(N, nx))
        a_rows = [i for j in range(N + n_a) for i in range(c)] + list(range(c))
        a_cols = [j for j in range(N + n_a) for _ in range(c)] + list(range(s0, nx))
        # |dq_j| <= a_j as two rows: a_j - dq_j >= 0 and a_j + dq_j >= 0.
        for j in range(n_a):
            a_rows += [c + j, c + j, c + n_a + j, c + n_a + j]
            a_cols += [j, N + j, j, N + j]
        self._sp_h = ca.Sparsity.triplet(nx, nx, h_rows, h_cols)
        self._sp_a = ca.Sparsity.triplet(nc, nx, a_rows, a_cols)
        self._h_idx = tuple(np.asarray(v, dtype=np.intp) for v in self._sp_h.get_triplet())
        self._a_idx = tuple(np.asarray(v, dtype=np.intp) for v in self._sp_a.get_triplet())
        self._H = np.zeros((nx, nx))
        # a costs mu a^2 like dq: it keeps the Hessian definite, and a = |dq| at the optimum.
        self._H[np.arange(N, s0), np.arange(N, s0)] = 2.0 * self.settings.mu
        self._H[np.arange(s0, nx), np.arange(s0, nx)] = self.settings.slack_weight
        self._A = np.zeros((nc, nx))
        self._A[np.arange(c), np.arange(s0, nx)] = 1.0
        rows = np.arange(n_a)
        self._A[c + rows, rows], self._A[c + rows, N + rows] = -1.0, 1.0
        self._A[c + n_a + rows, rows], self._A[c + n_a + rows, N + rows] = 1.0, 1.0
        self._g = np.zeros(nx)
        self._g[s0:] = self.settings.slack_weight
        self._lba = np.zeros(nc)
        self._lbx = np.zeros(nx)
        self._ubx = np.full(nx, np.inf)
        if n_a:
            self._ubx[N:s0] = self._dq_max

        solver = self.settings.solver
        opts = _merged_options(solver, self.settings.solver_options)
        # All numbers of one step travel as one vector into an MX wrapper around the conic:
        # one conversion instead of ten, which is most of the Python-side cost of a solve.
        sizes = (self._sp_h.nnz(), nx, self._sp_a.nnz(), nc, nx, nx, nx, nx, nc)
        self._offsets = np.cumsum((0,) + sizes)
        P = ca.MX.sym("p", int(self._offsets[-1]))
        h_nz, g, a_nz, lba, lbx, ubx, x0, lam_x0, lam_a0 = (
            P[int(self._offsets[i]) : int(self._offsets[i + 1])] for i in range(len(sizes))
        )
        banner = io.StringIO()
        try:
            # qpOASES prints its licence banner for every new solver memory whatever printLevel
            # says; CasADi routes it through sys.stdout, so it is caught here and logged.
            with contextlib.redirect_stdout(banner):
                conic = ca.conic(
                    "uvsopt_qp_step", solver, {"h": self._sp_h, "a": self._sp_a}, opts
                )
                out = conic(
                    h=ca.MX(self._sp_h, h_nz), g=g, a=ca.MX(self._sp_a, a_nz), lba=lba,
                    uba=ca.inf, lbx=lbx, ubx=ubx, x0=x0, lam_x0=lam_x0, lam_a0=lam_a0,
                )
                self._solve = ca.Function(
                    "uvsopt_qp_solve", [P], [ca.vertcat(out["x"], out["lam_x"], out["lam_a"])]
                )
                # The plugin creates its solver object (and qpOASES its banner) at the first
                # solve: do a trivial one here (dq = 0, slack = 0) so that no step prints.
                self._solve(self._trivial_problem())
        except RuntimeError as e:
            raise SolverError(
                f"could not build the QP with the casadi.conic plugin {solver!r} "
                f"(options {opts!r}): {e}"
            ) from e
        if banner.getvalue().strip():
            logger.debug("%s printed at construction: %s", solver, banner.getvalue().strip())
        self._p = np.zeros(int(self._offsets[-1]))
        # CasADi's buffer interface reads self._p and writes self._sol in place: no conversion
        # to and from DM at each call (a third of the solver call's wall time).
        self._sol = np.zeros(self._solve.size1_out(0))
        self._buffer, self._trigger = self._solve.buffer()
        # The status string of a successful qpOASES solve, once seen (see step_unchecked).
        self._ok_status: str | None = None
        self._buffer.set_arg(0, memoryview(self._p))
        self._buffer.set_res(0, memoryview(self._sol))

    def _trivial_problem(self) -> Array:
        p = np.zeros(int(self._offsets[-1]))
        o = self._offsets
        p[o[0] : o[1]] = np.eye(self._H.shape[0])[self._h_idx]
        p[o[3] : o[4]] = -np.inf
        return p

    def _check_step_inputs(
        self, q: Any, s: Any, s_goal: Any, J: Any, s_obstacles: Sequence[Any],
        J_obstacles: Sequence[Any],
    ) -> tuple[Array, Array, Array, Array, list[Array], list[Array]]:
        N, M = self.n_joints, self.n_features
        q = as_array(q, "q", shape=(N,))
        s = as_array(s, "s", shape=(M,), allow_nan=True)
        s_goal = as_array(s_goal, "s_goal", shape=(M,))
        J = as_array(J, "J", shape=(M, N))
        n_obs = len(self.obstacle_sizes)
        for name, seq in (("s_obstacles", s_obstacles), ("J_obstacles", J_obstacles)):
            if isinstance(seq, (str, bytes)) or not hasattr(seq, "__len__"):
                raise InputTypeError(
                    f"{name} must be a sequence of {n_obs} arrays (one per obstacle), got "
                    f"{type(seq).__name__}"
                )
            if len(seq) != n_obs:
                raise InputError(
                    f"{name} must hold {n_obs} arrays (obstacle_sizes = {self.obstacle_sizes}), "
                    f"got {len(seq)}"
                )
        s_obs = [
            as_array(x, f"s_obstacles[{k}]", shape=(2 * v,))
            for k, (x, v) in enumerate(zip(s_obstacles, self.obstacle_sizes, strict=True))
        ]
        J_obs = [
            as_array(x, f"J_obstacles[{k}]", shape=(2 * v, N))
            for k, (x, v) in enumerate(zip(J_obstacles, self.obstacle_sizes, strict=True))
        ]
        return q, s, s_goal, J, s_obs, J_obs

    def step(
        self,
        q: Any,
        s: Any,
        s_goal: Any,
        J: Any,
        *,
        s_obstacles: Sequence[Any] = (),
        J_obstacles: Sequence[Any] = (),
        gradient_error: Any = None,
    ) -> QPStepResult:
        """Solve one constrained servo step.

        Parameters
        ----------
        q : array_like, shape (N,)
            Current joint reading (rad).
        s : array_like, shape (M,)
            Current target features (px), with lost points already replaced: a NaN entry is an
            error, unless every entry is NaN (status ``"no_tracked_points"``, ``dq = 0``).
        s_goal : array_like, shape (M,)
            Goal features (px).
        J : array_like, shape (M, N)
            Estimated target Jacobian ``ds/dq`` (px/rad).
        s_obstacles : sequence of array_like, each shape (2V_k,)
            Current features of each obstacle's polygon vertices, in the order of
            ``obstacle_sizes``.
        J_obstacles : sequence of array_like, each shape (2V_k, N)
            Estimated Jacobian of each obstacle's features.
        gradient_error : array_like, shape (c,), optional
            ``r_i`` (px/rad, >= 0) of the robust dampers, one per constraint in the order of
            ``constraint_names``; only with ``settings.prediction_tol_px > 0``. None: zeros.

        Returns
        -------
        QPStepResult
        """
        q, s, s_goal, J, s_obs, J_obs = self._check_step_inputs(
            q, s, s_goal, J, s_obstacles, J_obstacles
        )
        r = None
        if gradient_error is not None:
            if not self._n_a:
                raise InputError(
                    "gradient_error needs robust dampers: set QPSettings(prediction_tol_px > 0)"
                )
            r = as_array(gradient_error, "gradient_error", shape=(self._c,))
            if (r < 0).any():
                raise InputError(f"gradient_error must be >= 0, got {r.min()!r}")
        return self.step_unchecked(q, s, s_goal, J, s_obs, J_obs, r)

    def set_joint_reference(self, q_ref: Any, weight: float, fade_px: float = 0.0) -> None:
        """Add ``w_r ||dq + lam (q - q_ref)||^2`` to every following step's objective.

        A secondary task in joint space: alone it would move the joints toward ``q_ref`` at
        the image error's rate ``lam``. A plan follower gives the joints of the waypoint whose
        image it servoes to: where the image term leaves a direction nearly free (the
        estimated Jacobian near rank-deficient), the arm then stays on the planned joints,
        where the plan's checks were made. ``weight`` in px^2/rad^2 (the image term's units:
        an estimated Jacobian of a few hundred px/rad has ``J^T J`` of order 1e4-1e5, so a
        weight of 1e3 leaves well-determined directions to the image); 0 turns it off.

        ``fade_px > 0``: near the goal image the term gives way to the image alone, so that
        a reference that is only an estimate of the goal's joints cannot hold the image
        error above the tolerance: ``w_r = weight`` while the RMS image error is at least
        ``fade_px``, falling linearly to 0 at ``fade_px / 4``.
        """
        w = float(check_positive(weight, "weight", allow_zero=True))
        self._fade_px = float(check_positive(fade_px, "fade_px", allow_zero=True))
        if w == 0.0:
            self._w_ref = 0.0
            return
        self._q_ref = as_array(q_ref, "q_ref", (self.n_joints,)).copy()
        self._w_ref = w

    def step_unchecked(
        self, q: Array, s: Array, s_goal: Array, J: Array, s_obs: Sequence[Array],
        J_obs: Sequence[Array], r: Array | None = None,
        ds_obs: Sequence[Array] | None = None,
    ) -> QPStepResult:
        """:meth:`step` on checked float arrays of the right shapes (the loop's fast path).

        ``ds_obs`` (one (2V_k,) per obstacle, px per step) is each obstacle's own image motion
        at ``dq = 0`` (a moving obstacle: the ``ds/dt`` term of dynamic UVS); it enters each
        occlusion damper as ``G_i dq + g_o ds_o``, so the step keeps the margin against where
        the obstacle will be, not where it is.
        """
        N, c, st = self.n_joints, self._c, self.settings
        nan = np.isnan(s)
        if nan.all():
            return self._stop("no_tracked_points", np.full(c, np.nan), "not solved", 0.0)
        if nan.any():
            lost = np.flatnonzero(np.isnan(s[0::2]) | np.isnan(s[1::2])).tolist()
            raise InputError(
                f"s must not contain NaN: points {lost} are untracked; replace lost points "
                f"(the database's outlier replacement) before the QP step"
            )

        width, height = self.image_size
        u, v = s[0::2], s[1::2]
        margins = [border_distances(u, v, width, height).reshape(-1)]
        # FOV margins are +-1 times one coordinate: their gradient rows are rows of +-J.
        G = [self._fov_sign[:, None] * J[self._fov_row]]
        points = s.reshape(-1, 2)
        drift = [np.zeros(4 * len(points))]
        for k, (s_o, J_o) in enumerate(zip(s_obs, J_obs, strict=True)):
            occ = signed_distance_unchecked(points, s_o.reshape(-1, 2))
            if np.isnan(occ.d).any():
                raise InputError(
                    f"s_obstacles[{k}] does not define a polygon (a line's two points "
                    f"coincide): {s_o.tolist()}"
                )
            margins.append(occ.d)
            # d(margin) = g_t J_t dq + g_o J_o dq: the target point and the obstacle both move.
            G.append(
                occ.grad_points[:, 0:1] * J[0::2]
                + occ.grad_points[:, 1:2] * J[1::2]
                + occ.grad_polygon.reshape(len(occ.d), -1) @ J_o
            )
            if ds_obs is not None:
                drift.append(occ.grad_polygon.reshape(len(occ.d), -1) @ ds_obs[k])
        m_all = np.concatenate(margins)
        G_all = np.vstack(G)

        engaged = m_all < self._influence
        b = -st.xi * (m_all - self._zeta) / (self._influence - self._zeta)
        if ds_obs is not None:
            b = b - np.concatenate(drift)
        self._lba[:c] = np.where(engaged, b, -np.inf)
        if self._n_a:
            r = np.zeros(c) if r is None else r
            self._A[:c, N:N + self._n_a] = -r[:, None]

        # (np.minimum/np.maximum: np.clip's dispatch costs more than the arithmetic here)
        lb = np.minimum(np.maximum(self._q_lo - q, -self._dq_max), self._dq_max)
        ub = np.minimum(np.maximum(self._q_hi - q, -self._dq_max), self._dq_max)
        self._lbx[:N] = lb
        self._ubx[:N] = ub

        e = s - s_goal
        w_ref = self._w_ref
        if w_ref and self._fade_px > 0.0:
            rms = float(np.sqrt(np.mean(e * e)))
            w_ref *= min(1.0, max(0.0, (rms - 0.25 * self._fade_px) / (0.75 * self._fade_px)))
        H = self._H
        H[:N, :N] = 2.0 * (J.T @ J)
        H[self._diag, self._diag] += 2.0 * (st.mu + self._w_center + w_ref)
        g = self._g
        g[:N] = 2.0 * st.lam * (J.T @ e) + 2.0 * self._w_center * (q - self._q_mid)
        if w_ref:
            g[:N] += 2.0 * w_ref * st.lam * (q - self._q_ref)
        A = self._A
        A[:c, :N] = G_all

        p, o = self._p, self._offsets
        p[o[0] : o[1]] = H[self._h_idx]
        p[o[1] : o[2]] = g
        p[o[2] : o[3]] = A[self._a_idx]
        p[o[3] : o[4]] = self._lba
        p[o[4] : o[5]] = self._lbx
        p[o[5] : o[6]] = self._ubx
        # p[o[6]:] keeps the previous solution and multipliers: the warm start.
        t0 = time.perf_counter()
        try:
            self._trigger()
            solve_time = time.perf_counter() - t0
            if self._ok_status is not None and self._buffer.ret() == 0:
                # qpOASES: a zero return code is its one success status (the solver's stats,
                # a dictionary built at every call, are read only when it failed).
                success, solver_status = True, self._ok_status
            else:
                stats = self._buffer.stats()
                success = bool(stats.get("success", False))
                solver_status = str(stats.get("return_status", ""))
                if success and st.solver == "qpoases" and self._buffer.ret() == 0:
                    self._ok_status = solver_status
        except RuntimeError as err:
            logger.warning("QP solver %s raised, safe stop: %s", st.solver, err)
            p[o[6] :] = 0.0
            return self._stop(
                "solver_failed", m_all, f"error: {err}", time.perf_counter() - t0, engaged
            )
        sol = self._sol
        x = sol[: o[5] - o[4]]
        s0 = N + self._n_a
        if not success or not np.isfinite(sol).all():
            logger.warning("QP solver %s failed (%s), safe stop", st.solver, solver_status)
            p[o[6] :] = 0.0
            return self._stop("solver_failed", m_all, solver_status, solve_time, engaged)
        p[o[6] :] = sol

        # Iterative solvers meet the bounds to their tolerance only; the joint bounds are hard.
        dq = np.minimum(np.maximum(x[:N], lb), ub)
        slack = np.maximum(x[s0:], 0.0)
        tightening = (np.zeros(c) if r is None else r) * np.abs(dq).sum()
        residual = G_all @ dq - tightening + slack - b
        active = engaged & ((residual <= 1e-6 * (1.0 + np.abs(b))) | (slack > st.slack_tol))
        tol_b = self._tol_b
        bound_active = (dq <= lb + tol_b) | (dq >= ub - tol_b)
        r = J @ dq + st.lam * e
        d_center = q + dq - self._q_mid
        objective = float(
            r @ r
            + st.mu * dq @ dq
            + d_center @ (self._w_center * d_center)
            + (w_ref * float(np.sum((dq + st.lam * (q - self._q_ref)) ** 2))
               if w_ref else 0.0)
            + (st.mu * dq @ dq if self._n_a else 0.0)
            + st.slack_weight * (slack.sum() + 0.5 * slack @ slack)
        )
        status = "soft" if slack.max(initial=0.0) > st.slack_tol else "ok"
        return QPStepResult(
            dq=dq,
            status=status,
            slack=slack,
            margins=m_all,
            tightening=np.where(engaged, tightening, 0.0),
            constraint_names=self.constraint_names,
            engaged=engaged,
            active=active,
            bound_active=bound_active,
            objective=objective,
            solve_time=solve_time,
            build_time=self.build_time,
            solver=st.solver,
            solver_status=solver_status,
        )

    def _stop(
        self,
        status: str,
        margins: Array,
        solver_status: str,
        solve_time: float,
        engaged: NDArray[np.bool_] | None = None,
    ) -> QPStepResult:
        c, N = self._c, self.n_joints
        return QPStepResult(
            dq=np.zeros(N),
            status=status,
            slack=np.zeros(c),
            margins=margins,
            tightening=np.zeros(c),
            constraint_names=self.constraint_names,
            engaged=np.zeros(c, dtype=bool) if engaged is None else engaged,
            active=np.zeros(c, dtype=bool),
            bound_active=np.zeros(N, dtype=bool),
            objective=float("nan"),
            solve_time=solve_time,
            build_time=self.build_time,
            solver=self.settings.solver,
            solver_status=solver_status,
        )
