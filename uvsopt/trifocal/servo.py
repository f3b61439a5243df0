"""Three-view uncalibrated visual servoing: the beta-weighted tensor-feature law (6.45)-(6.46).

The features come from the trifocal tensor of (start image, current image, goal image), with
the start and goal images fixed for the task (:mod:`uvsopt.trifocal.features`). The controller
sees joint readings and pixels only: the features are computed from pixels, and their
Jacobian ``J_tau(q) = d tau / d q`` is estimated by the robust estimator of docs/method.md section 3
from a tensor-joint memory of ``(q, tau)`` samples, filled by small motions around the start
(:func:`explore_start`) and grown by every executed step. One step (6.45)-(6.46)::

    J_beta = beta J_d + (1 - beta) J_tau(q)
    dq     = -lambda pinv(W J_beta) W (tau - tau_d)

The choices below were made by experiment on the PUMA 560 scenarios of docs/method.md section 7
(``uvsopt.runners.trifocal``; numbers in docs/results.md):

- **Structure, not per-frame estimation.** With 8 or more points the start-goal projective
  structure is fixed once and each frame only resects the current camera
  (:func:`~uvsopt.trifocal.features.tensor_features`); re-estimating the whole tensor per
  frame is undefined at the start view itself. With 6 or 7 points two views fix no structure,
  so :func:`tensor_task` fixes it from three: the six-point solver on (start, an explored
  view, goal), the up to three solutions told apart by how well each explains further
  explored views.
- **Scale.** The unit-norm tensor of a 170-degree rotation (T5) is nearly minus the start's,
  the sign and the sphere then dominate the error. The tensor is linear in the current camera
  P2, which is recovered exactly; scaling P2 so that the structure's points have, on average,
  the depths they have in the goal camera gives features linear in the depth-normalised
  camera, equal to the goal's at the goal, with no sign to choose. Such features can also be
  made smaller by moving away from the target (a camera-retreat mode for rotations beyond
  about 90 degrees), so one feature more, the logarithm of the tensor's norm, holds that
  scale at the goal's (with 0.5 px noise, in the experiment that chose it, T5 reached the goal
  in 6 of 12 seeds with it and in 1 of 12 without).
- **Metric W.** Far from the goal the law uses the features' own Euclidean metric: the camera
  moves as in position-based servoing and does not retreat. Near the goal it uses the goal
  image's metric (``TensorTask.metric``: the first-order image motion of the structure's
  points), in which the noise of the per-frame resection -- five of a projective camera's
  eleven parameters are intrinsics that a few points barely fix -- weighs as little as the
  tracker noise itself; with the Euclidean metric the final joint jitter is several times
  that of point features. The metric blends between ``2 switch_px`` and ``switch_px`` of
  error, the larger of the image-metric error and half the features' own error in the same
  pixel scale: the image metric is first order, and T4 (0.5 px noise, 1 seed in 20) drifted
  for 500 steps at about 10 px of it with the features far from the goal. The image metric
  everywhere (or the features whitened by their noise covariance) makes the camera retreat
  as image-based servoing does.
- **J_d, and how much it counts.** Nothing has been recorded at the goal, so J_d is the
  memory's estimate at its stored sample nearest tau_d in the goal image's metric, chosen again
  at every step as the memory grows. While that sample is far from the goal J_d is an
  extrapolation, and worse than J_tau(q): early on it is the estimate at the edge of the
  explored box (one-sided neighbourhood, about 30 % error against the true Jacobian there,
  against 6 % at the start), later a lagging estimate along the path. Its weight in (6.45) is
  therefore ``beta`` only once that sample is within ``switch_px / 2`` of the goal image, zero
  beyond ``switch_px``, linear between (:attr:`TrifocalStep.beta`). Measured over seeds 0-9
  (0.5 px noise / noise-free), T3 with beta = 0.9 reached the bars in 3/10 and 7/10 with J_d
  at full weight throughout, 10/10 and 10/10 with the weight; with the simulator's true
  Jacobian at the goal as J_d (a diagnostic, not a method) beta = 0.9 gave 10/10 on T3 but
  4/10 and 6/10 on T5, where the goal's Jacobian points the 170-degree roll the wrong way from
  the start. The price: beta changes the path only near the goal, so the source's "larger
  beta, longer path" is not reproduced. A J_d from small motions recorded at the goal while
  teaching it would need the goal's joint angles, which teach-by-showing does not give.
- **Joint limits.** Given the arm's limits (``q_limits``), a joint at a limit that the law
  pushes further is clamped and the step solved again for the others: with noise, T5 lost
  its features in 4 of seeds 10-19 after the wrist's joint 5 saturated while the law kept
  solving for a motion the arm could not make.
- **Probes.** Where the memory's Jacobian is wrong enough that the law's steps shrink while
  the error stays (a false equilibrium: readings then fall within ``repeat_tol`` of stored
  ones, the memory stops growing and the estimate never improves), the servo makes a probe:
  a short random walk in a small joint box around itself, recorded like the exploration
  around the start, then back (``stall_steps``, ``probe_samples``, ``probe_radius``). T4
  without noise stalled so, at 85 px, in seeds 4 and 6 of 0-9 before. A servo that still
  moves (T5's search for the direction of the roll, below) is not probed.
- **T5's start.** At the start the 170-degree roll is nearly invisible to first order: 99 %
  of the feature error is orthogonal to the range of the Jacobian there (the roll's effect
  on the features is ``cos(phi) - 1``, second order at phi = 0), so the law's direction is
  set by a small projection that Jacobian errors of a few per cent swamp. The servo wanders
  near the start until the dither and the growing memory break the symmetry (40-330 steps
  over seeds 0-9 without noise), then converges in about 200 steps; the T5 scenario's step
  budget is 900 for that (with 600, seed 1 of 0-9 ran out at 105 px with 0.5 px noise). It
  may turn either way: -190 degrees is the same camera pose.
- **Stopping.** Besides ``tol_px`` on every reading of ``settle_steps`` in a row (met only
  without noise), the servo stops converged when the mean features of ``average_steps``
  readings are within ``average_tol_px`` of the goal: with 0.5 px tracker noise single
  readings stay about 0.5 px off it.
- **Neighbourhoods and excitation.** A memory grown along the servo path is a curve in joint
  space, whose neighbourhoods are rank-deficient: each step adds a small random motion (a
  dither proportional to the step, ``settings.dither``). Neighbours are those within
  ``settings.radius`` of the query (up to ``k_max``), at least ``k``: near the start many
  samples average the noise out of the weak columns (rotation about the optical axis moves
  the features least), along the path a few keep the fit local.
- **No outlier replacement of the query.** The memory's outlier labelling flags nearly every
  reading once the robot leaves the explored region (the query lies outside its trailing
  neighbourhood), and servoing on the predictions stops short of the goal; readings are used
  as measured.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_choice, check_positive
from uvsopt.control.law import uvs_step
from uvsopt.control.loop import LoopSettings, run_servo
from uvsopt.control.protocols import Arm, Camera
from uvsopt.control.sources import JacobianEstimate
from uvsopt.control.step import StepReport
from uvsopt.control.stopping import ReadingSummary
from uvsopt.errors import InputError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.outliers import local_estimate
from uvsopt.memory import VisualMotorDatabase
from uvsopt.trifocal.exploration import ExplorationReadings, explore_start
from uvsopt.trifocal.task import TensorTask, tensor_task

__all__ = [
    "ExplorationReadings",
    "ProbingSupervisor",
    "TensorFeatures",
    "TensorLaw",
    "TensorSource",
    "TensorTask",
    "TrifocalResult",
    "TrifocalServo",
    "TrifocalSettings",
    "TrifocalStep",
    "explore_start",
    "tensor_task",
]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


# --------------------------------------------------------------------------- the servo


def _rms_px(e_px: Array) -> Array:
    """RMS image-metric error per point (pixels) of stacked errors (2 m,) or (2 m, P)."""
    return np.sqrt(2.0 * np.mean(e_px**2, axis=0))


def _fine_weight(rms_px: float, switch_px: float) -> float:
    """1 at and below ``switch_px`` of image-metric error, 0 from twice it up, linear between."""
    return float(np.clip(2.0 - rms_px / switch_px, 0.0, 1.0))


@dataclass(frozen=True)
class TrifocalSettings:
    """Settings of the tensor-feature servo (the module docstring says how they were chosen).

    Attributes
    ----------
    beta : float
        Weight of J_d in (6.45), in [0, 1]; the source: 0.5.
    gain : float
        lambda of (6.46), in (0, 1], while the features' own metric rules (far from the goal).
    fine_gain : float
        lambda once the goal image's metric rules, in (0, 1]: a smaller gain averages the
        tracker's noise over more frames in the final positioning.
    max_step : float
        Largest joint change per step (rad, infinity norm); a larger step is scaled down.
    k : int
        Fewest neighbours per robust estimate.
    k_max : int
        Most neighbours per robust estimate.
    radius : float
        Neighbours within this joint-space distance (rad) of the query are used, between
        ``k`` and ``k_max`` of them.
    estimator : str
        M-estimator of the robust fit ("gm": Geman-McClure).
    dither : float
        Random motion added to each step, as a fraction of the step's length (0: none).
    switch_px : float
        The law uses the goal image's metric alone below this RMS image-metric error
        (pixels), the features' own metric alone above twice it, a blend between.
    tol_px : float
        Converged when the RMS image-metric error stays below this (pixels) for
        ``settle_steps`` steps.
    settle_steps, max_steps : int
    lost_patience : int
        Give up after this many consecutive frames without a tensor (too few points).
    average_steps : int
        Also converged when the mean features of this many consecutive readings are within
        ``average_tol_px`` of the goal (0: only the per-reading rule).
    average_tol_px : float
        RMS image-metric error (pixels) of that mean.
    stall_steps : int
        A probe starts when the image-metric error, above ``2 switch_px``, has not fallen
        below 0.95 of its best for this many steps (0: never probe).
    probe_samples : int
        Readings of one probe: a random walk in ``q +- probe_radius`` around the stalled
        reading, each step at most ``max_step``, then back (the memory learns the Jacobian
        where its estimate failed).
    probe_radius : float
        Half-width (rad) of the probe's joint box.
    joint_margin : float
        Distance (rad) from a joint limit at which the joint counts as at it (with
        ``q_limits`` given to the servo).
    """

    beta: float = 0.5
    gain: float = 0.3
    fine_gain: float = 0.1
    max_step: float = 0.02
    k: int = 45
    k_max: int = 200
    radius: float = 0.06
    estimator: str = "gm"
    dither: float = 0.3
    switch_px: float = 10.0
    tol_px: float = 1e-3
    settle_steps: int = 3
    max_steps: int = 600
    lost_patience: int = 10
    average_steps: int = 30
    average_tol_px: float = 0.1
    stall_steps: int = 40
    probe_samples: int = 30
    probe_radius: float = 0.03
    joint_margin: float = 0.05

    def __post_init__(self) -> None:
        if isinstance(self.beta, bool) or not 0.0 <= float(self.beta) <= 1.0:
            raise InputError(f"beta must be in [0, 1], got {self.beta!r}")
        for name in ("gain", "fine_gain"):
            value = check_positive(getattr(self, name), name)
            if value > 1:
                raise InputError(f"{name} must be in (0, 1], got {value!r}")
        for name in ("max_step", "radius", "switch_px", "tol_px", "probe_radius",
                     "average_tol_px", "joint_margin"):
            check_positive(getattr(self, name), name)
        for name in ("k", "k_max", "settle_steps", "max_steps", "lost_patience",
                     "probe_samples"):
            check_positive(getattr(self, name), name, integer=True)
        for name in ("stall_steps", "average_steps"):
            check_positive(getattr(self, name), name, integer=True, allow_zero=True)
        if self.k_max < self.k:
            raise InputError(f"k_max must be >= k ({self.k}), got {self.k_max}")
        check_choice(self.estimator, "estimator", tuple(ESTIMATORS))
        check_positive(self.dither, "dither", allow_zero=True)


@dataclass(frozen=True)
class TrifocalStep:
    """One step of the law: the command and what it was computed from.

    Attributes
    ----------
    dq : ndarray, shape (N,)
        The command, dither included.
    tau : ndarray, shape (F,)
        The features of the reading.
    error : float
        ``||tau - tau_d||``.
    error_px : float
        RMS image-metric error, pixels.
    J : ndarray, shape (F, N)
        J_beta.
    beta : float
        The weight of J_d in J_beta: ``settings.beta`` times the weight of the memory's
        J_d (0 while no stored sample is near the goal; see the module docstring).
    jacobian_status : str
        ``"ok"``, ``"no_tensor"``, or the estimator's status and what was done about it.
    """

    dq: Array
    tau: Array
    error: float
    error_px: float
    J: Array
    beta: float
    jacobian_status: str


@dataclass
class TrifocalResult:
    """Outcome and per-step log of a tensor-feature servo run (T = steps + 1 readings).

    Attributes
    ----------
    status : str
        ``"converged"``, ``"max_steps"`` or ``"lost_features"`` (no tensor for
        ``lost_patience`` frames).
    steps : int
        Steps commanded.
    q : ndarray, shape (T, N)
        Joint readings.
    s : ndarray, shape (T, M)
        Image readings (pixels).
    tau : ndarray, shape (T, F)
        Features servoed on.
    error : ndarray, shape (T,)
        ``||tau - tau_d||``.
    error_px : ndarray, shape (T,)
        RMS image-metric error (pixels; see :attr:`TensorTask.metric`).
    beta : ndarray, shape (T,)
        The weight of J_d per step (:attr:`TrifocalStep.beta`).
    jacobian_status : list of str
        Per step, see :class:`TrifocalStep`.
    step_time : ndarray, shape (T,)
        Seconds of computation per step.
    step_cpu_time : ndarray, shape (T,)
        The same in the loop thread's CPU seconds.
    memory_size : int
        Samples in the tensor-joint memory at the end.
    probes : int
        Probes made (see :attr:`TrifocalSettings.stall_steps`); their readings are steps too.
    """

    status: str
    steps: int
    q: Array
    s: Array
    tau: Array
    error: Array
    error_px: Array
    beta: Array
    jacobian_status: list[str]
    step_time: Array
    memory_size: int
    probes: int = 0
    step_cpu_time: Array = field(default_factory=lambda: np.zeros(0))

    @property
    def converged(self) -> bool:
        """Whether the run ended converged."""
        return self.status == "converged"

    @property
    def normalized_error(self) -> Array:
        """``error / error[0]``: the source's normalised tensor-feature error."""
        e0 = float(self.error[0]) if len(self.error) and self.error[0] > 0 else 1.0
        return self.error / e0


class TensorFeatures:
    """The trifocal servo's feature model for :func:`~uvsopt.control.loop.run_servo`.

    A camera reading (image points) becomes the task's tensor features; a unit is one tensor
    element (the features of a frame without a tensor are all NaN). The error is the RMS
    image-metric error (:attr:`TensorTask.metric`); besides the per-reading tolerance, the
    features have settled when the mean of the last ``average_steps`` readings is within
    ``average_tol_px`` of the goal: tracker noise keeps every single reading off the goal by
    about its own level, their mean does not.
    """

    unit_size = 1

    def __init__(self, task: TensorTask, average_steps: int = 0,
                 average_tol_px: float = 0.1) -> None:
        self.task = task
        self.average_steps = int(average_steps)
        self.average_tol_px = float(average_tol_px)
        self.history: list[Array] = []
        self.readings: list[Array] = []

    def features(self, reading: Array) -> Array:
        """The task's features (F,) of an image (2n,); the image is kept in :attr:`readings`."""
        reading = np.asarray(reading, float)
        self.readings.append(reading.copy())
        return self.task.features(reading)

    def error_px(self, tau: Array) -> float:
        """RMS image-metric error (px) of features ``tau``; NaN without a tensor."""
        if not np.isfinite(tau).all():
            return float("nan")
        return float(_rms_px(self.task.metric @ (tau - self.task.tau_goal)))

    def summarize(self, f: Array, est: JacobianEstimate, f_goal: Array,
                  tol_px: float) -> ReadingSummary:
        """The reading as the stopping rules see it (see the class notes)."""
        self.history.append(f)
        err = self.error_px(f)
        n = self.average_steps
        average = False
        if n and len(self.history) >= n:
            taus = np.array(self.history[-n:])
            if np.isfinite(taus).all():
                average = bool(_rms_px(self.task.pixel_error(taus.mean(axis=0)))
                               < self.average_tol_px)
        known = int(np.isfinite(f).sum())
        return ReadingSummary(err, bool(known), known, f.size, bool(err < tol_px), average)


class TensorSource:
    """Jacobians of the tensor features from the tensor-joint memory (the source of the loop).

    At each reading with a tensor: ``J_tau(q)`` from the robust fit of the neighbours within
    ``settings.radius`` (at least ``k``, at most ``k_max``; the last good one is kept where a
    fit fails), ``J_d`` at the stored sample nearest the goal in the goal image's metric with
    its weight (the module notes), the blend ``J_beta`` returned; the reading is then appended
    to the memory. The weight of J_d at each reading is kept in :attr:`betas`.
    """

    def __init__(self, task: TensorTask, memory: VisualMotorDatabase,
                 settings: TrifocalSettings) -> None:
        self.task = task
        self.memory = memory
        self.settings = settings
        self.last_J: Array | None = None
        self.J_desired: Array | None = None
        self.J_desired_index = -1
        self.beta = 0.0
        self.betas: list[float] = []

    def _fit(self, q: Array, tau: Array | None) -> Any:
        st = self.settings
        idx, dist = self.memory.neighbours(q, st.k_max)
        idx = idx[: max(st.k, int(np.sum(dist <= st.radius)))]
        return local_estimate(q, tau, self.memory.q[idx], self.memory.s[idx],
                              estimator=st.estimator, pointwise=False)

    def _jacobian_current(self, q: Array, tau: Array) -> tuple[Array, str]:
        est = self._fit(q, tau)
        if est.ok and np.isfinite(est.J).all():
            self.last_J = est.J
            return est.J, "ok"
        if self.last_J is None:
            return np.zeros((len(tau), len(q))), est.status
        return self.last_J, f"{est.status}; last good Jacobian kept"

    def _jacobian_desired(self, J_current: Array) -> tuple[Array, float]:
        """J_d and its weight c in [0, 1]: ``beta c`` is the weight of J_d in (6.45)."""
        db = self.memory
        rms = _rms_px(self.task.metric @ (db.s - self.task.tau_goal).T)
        p = int(np.argmin(rms))
        if p != self.J_desired_index:
            est = self._fit(db.q[p], db.s[p])
            if est.ok and np.isfinite(est.J).all():
                self.J_desired, self.J_desired_index = est.J, p
        if self.J_desired is None:
            return J_current, 0.0
        # J_d stands for the Jacobian at the goal only once a stored sample is near it, well
        # inside the goal image's metric regime: full weight from switch_px / 2 down, none
        # from switch_px up (with switch_px .. 2 switch_px, T3 with beta 0.9 failed 1 in 10).
        return self.J_desired, _fine_weight(float(rms[self.J_desired_index]),
                                            0.5 * self.settings.switch_px)

    def estimate(self, q: Array, tau: Array,
                 s_obstacles: tuple[Array, ...] = ()) -> JacobianEstimate:
        """``J_beta`` at the reading (features ``tau``); the reading joins the memory."""
        N, F = len(q), self.task.n_features
        if not np.isfinite(tau).all():
            self.beta = 0.0
            self.betas.append(0.0)
            return JacobianEstimate(J=np.full((F, N), np.nan), s=tau,
                                    replaced=np.zeros(F, bool), ok=False, status="no_tensor")
        st = self.settings
        J, status = self._jacobian_current(q, tau)
        J_beta, beta = J, 0.0
        if st.beta > 0 and len(self.memory):
            J_d, c = self._jacobian_desired(J)
            beta = st.beta * c
            J_beta = beta * J_d + (1 - beta) * J
        self.memory.add(q, tau)
        self.beta = beta
        self.betas.append(beta)
        return JacobianEstimate(J=J_beta, s=tau, replaced=np.zeros(F, bool), status=status)

    def observe(self, q: Array, s: Array) -> None:
        """Nothing to do: the memory learns in :meth:`estimate`."""


class TensorLaw:
    """The beta-weighted law (6.46) in the blended metric, with joint-limit clamping and dither."""

    def __init__(self, task: TensorTask, settings: TrifocalSettings,
                 limits: tuple[Array, Array] | None, rng: np.random.Generator) -> None:
        self.task = task
        self.settings = settings
        self.limits = limits
        self.rng = rng
        # Scales the features' metric to pixels, so that the two metrics blend comparably.
        sv = np.linalg.svd(task.metric, compute_uv=False)
        self.feature_weight = float(np.median(sv[sv > 1e-12 * sv[0]]))

    def __call__(self, q: Array, tau: Array, tau_goal: Array,
                 est: JacobianEstimate) -> tuple[Array, StepReport]:
        """The command (N,) at a reading with features ``tau`` and the estimate's J_beta."""
        st = self.settings
        N, F = len(q), self.task.n_features
        e = tau - tau_goal
        rms_px = float(_rms_px(self.task.metric @ e))
        n_points = len(self.task.metric) // 2  # image points of the metric
        # The goal image's metric is first order: away from the goal it can miss a large
        # feature error (T4 drifted for hundreds of steps at ~10 px of it with the features
        # far off), so it rules only once the features' own error, in the same pixel scale,
        # is within twice the switch too.
        feature_px = 0.5 * self.feature_weight * float(np.linalg.norm(e)) / np.sqrt(n_points)
        gamma = _fine_weight(max(rms_px, feature_px), st.switch_px)
        W = np.vstack([(1.0 - gamma) * self.feature_weight * np.eye(F),
                       gamma * self.task.metric])
        gain = (1.0 - gamma) * st.gain + gamma * st.fine_gain
        WJ, We = W @ est.J, W @ e
        free = np.ones(N, bool)
        for _ in range(N):
            dq = uvs_step(WJ * free, We, np.zeros(len(W)), gain, max_step=st.max_step)
            blocked = free & self.pushed_out(q, dq)
            if not blocked.any():
                break
            free &= ~blocked
        if st.dither > 0:
            u = self.rng.normal(size=N)
            dq = dq + st.dither * float(np.linalg.norm(dq)) * u / np.linalg.norm(u)
        return self.clip(q, dq), StepReport("ok")

    def pushed_out(self, q: Array, dq: Array) -> NDArray[np.bool_]:
        """Joints at (within the margin of) a limit that ``dq`` moves further out."""
        if self.limits is None:
            return np.zeros(len(q), bool)
        lo, hi = self.limits
        return ((q >= hi) & (dq > 0)) | ((q <= lo) & (dq < 0))

    def clip(self, q: Any, dq: Any) -> Array:
        """``dq`` (N,) limited so that ``q + dq`` stays inside the margin-shrunk limits (a
        joint already outside them may only move back); unchanged without limits."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if self.limits is None:
            return dq
        lo, hi = self.limits
        return np.clip(q + dq, np.minimum(lo, q), np.maximum(hi, q)) - q


class _Probe:
    """A random walk in a joint box around ``centre``, ``samples`` moves, then back to it."""

    def __init__(self, centre: Array, samples: int) -> None:
        self.centre = centre.copy()
        self.left = samples
        self.target: Array | None = None
        self.done = False

    def move(self, q: Array, radius: float, max_step: float, rng: np.random.Generator) -> Array:
        """The next joint move (N,) from the reading ``q``."""
        if self.left <= 0:
            self.target = self.centre
        elif self.target is None:
            self.target = self.centre + rng.uniform(-radius, radius, q.shape)
        d = self.target - q
        peak = float(np.max(np.abs(d)))
        if peak <= max_step:
            if self.left <= 0:
                self.done = True
            self.target = None
            self.left -= 1
            return d
        self.left -= 1
        return d * (max_step / peak)


class ProbingSupervisor:
    """Probes where the servo is stuck (the loop's supervisor; see the module notes).

    Stuck, not searching: the law's steps have shrunk below a quarter of ``max_step`` on
    average while the image-metric error, above ``2 switch_px``, has not fallen below 0.95 of
    its best for ``stall_steps`` steps; the memory then stops growing (repeats) and its
    Jacobian can no longer improve. A probe walks ``probe_samples`` moves in
    ``q +- probe_radius`` and back, recorded like the exploration, in place of the law's steps.
    """

    def __init__(self, law: TensorLaw, settings: TrifocalSettings,
                 rng: np.random.Generator) -> None:
        self.law = law
        self.settings = settings
        self.rng = rng
        self.best, self.progress_t = np.inf, 0
        self.moved: list[float] = []
        self.probe: _Probe | None = None
        self.n_probes = 0

    def adjust(self, t: int, q: Array, dq: Array, summary: ReadingSummary) -> Array:
        """The probe's move while probing, else the law's step."""
        st = self.settings
        err = summary.error_px
        if self.probe is None and err < 0.95 * self.best:
            self.best, self.progress_t = err, t
        self.moved.append(float(np.max(np.abs(dq))))
        stalled = (st.stall_steps > 0 and t - self.progress_t >= st.stall_steps
                   and err > st.switch_px
                   and float(np.mean(self.moved[-st.stall_steps:])) < 0.25 * st.max_step)
        if self.probe is None and stalled:
            self.probe = _Probe(q, st.probe_samples)
            self.n_probes += 1
            logger.debug("trifocal servo: no progress for %d steps at %.3g px; probing",
                         st.stall_steps, err)
        if self.probe is None:
            return dq
        move = self.law.clip(q, self.probe.move(q, st.probe_radius, st.max_step, self.rng))
        if self.probe.done:
            self.probe, self.best, self.progress_t = None, err, t
        return move


class TrifocalServo:
    """The beta-weighted tensor-feature servo (6.45)-(6.46) on a tensor-joint memory.

    Parameters
    ----------
    task : TensorTask
        Start and goal images and the feature map (:func:`tensor_task`).
    memory : VisualMotorDatabase
        Tensor-joint memory (N joints, ``task.n_features`` features), e.g. from
        :meth:`memory_from_readings`; every step is appended to it.
    settings : TrifocalSettings, optional
    q_limits : (array_like, array_like), optional
        The arm's joint limits (lower (N,), upper (N,), rad): a joint within
        ``settings.joint_margin`` of a limit that the law pushes further is clamped, and the
        step solved again without it (a command into the limit is not executed, so the
        other joints would be solved for a motion that does not happen). None: no limits.
    rng : numpy.random.Generator, int or None
        Randomness of the dither.

    Examples
    --------
    ``tests/trifocal/test_servo.py`` servos a simulated arm with it; in short::

        task = tensor_task(s_start, s_goal)
        memory = TrifocalServo.memory_from_readings(task, explored.q, explored.s)
        result = TrifocalServo(task, memory, rng=0).run(arm, camera)
    """

    def __init__(
        self,
        task: TensorTask,
        memory: VisualMotorDatabase,
        settings: TrifocalSettings | None = None,
        *,
        q_limits: tuple[Any, Any] | None = None,
        rng: Any = None,
    ) -> None:
        if not isinstance(task, TensorTask):
            raise InputError(f"task must be a TensorTask (from tensor_task), got "
                             f"{type(task).__name__}")
        if memory.n_features != task.n_features:
            raise InputError(
                f"memory must store {task.n_features} features like the task, got "
                f"{memory.n_features}"
            )
        self.task = task
        self.memory = memory
        self.settings = settings or TrifocalSettings()
        self._rng = as_rng(rng)
        limits: tuple[Array, Array] | None = None
        if q_limits is not None:
            N = memory.n_joints
            lo = as_array(q_limits[0], "q_limits[0]", shape=(N,), copy=True)
            hi = as_array(q_limits[1], "q_limits[1]", shape=(N,), copy=True)
            if not np.all(hi - lo > 2 * self.settings.joint_margin):
                j = int(np.argmin(hi - lo))
                raise InputError(
                    f"q_limits must leave more than 2 joint_margin "
                    f"({2 * self.settings.joint_margin:g}) between lower and upper, got "
                    f"{lo[j]!r} and {hi[j]!r} for joint {j}"
                )
            limits = (lo + self.settings.joint_margin, hi - self.settings.joint_margin)
        self.source = TensorSource(task, memory, self.settings)
        self.law = TensorLaw(task, self.settings, limits, self._rng)

    @staticmethod
    def memory_from_readings(
        task: TensorTask, q: Any, s: Any, *, repeat_tol: float = 5e-3
    ) -> VisualMotorDatabase:
        """A tensor-joint memory of joint readings (P, N) and images (P, M).

        Frames without a tensor are left out; a sample within ``repeat_tol`` (rad, infinity
        norm) of a stored one is a repeat (near the goal, where steps shrink below the noise,
        such samples would only feed noise into the fits).
        """
        Q = as_array(q, "q", shape=(None, None))
        taus = task.features_batch(s)
        if len(taus) != len(Q):
            raise InputError(f"s must have one image per joint reading ({len(Q)}), got "
                             f"{len(taus)}")
        db = VisualMotorDatabase(Q.shape[1], task.n_features, repeat_tol=repeat_tol)
        ok = np.isfinite(taus).all(axis=1)
        db.extend(Q[ok], taus[ok])
        return db

    # ------------------------------------------------------------------ Jacobians

    def step(self, q: Any, s: Any) -> TrifocalStep:
        """The command at a reading: joints ``q`` (N,), image ``s`` (M,) in pixels.

        The reading is appended to the memory (when it has a tensor).
        """
        q = as_array(q, "q", shape=(self.memory.n_joints,))
        tau = self.task.features(s)
        N, F = len(q), self.task.n_features
        if not np.isfinite(tau).all():
            self.source.estimate(q, tau)
            return TrifocalStep(np.zeros(N), tau, np.nan, np.nan, np.full((F, N), np.nan),
                                0.0, "no_tensor")
        est = self.source.estimate(q, tau)
        dq, _ = self.law(q, tau, self.task.tau_goal, est)
        rms_px = float(_rms_px(self.task.metric @ (tau - self.task.tau_goal)))
        return TrifocalStep(dq, tau, float(np.linalg.norm(tau - self.task.tau_goal)), rms_px,
                            est.J, self.source.beta, est.status)

    def clip(self, q: Any, dq: Any) -> Array:
        """``dq`` (N,) limited so that ``q + dq`` stays inside the margin-shrunk limits (a
        joint already outside them may only move back); unchanged without limits."""
        return self.law.clip(q, dq)

    def run(self, arm: Arm, camera: Camera) -> TrifocalResult:
        """Servo from the current reading until the features reach tau_d or the budget ends.

        The loop is :func:`~uvsopt.control.loop.run_servo` with the trifocal parts plugged in:
        :class:`TensorFeatures`, :class:`TensorSource`, :class:`TensorLaw` and the
        :class:`ProbingSupervisor`.

        Parameters
        ----------
        arm, camera : Arm, Camera
            The protocols of :mod:`uvsopt.control.protocols`.

        Returns
        -------
        TrifocalResult
        """
        st = self.settings
        model = TensorFeatures(self.task, st.average_steps, st.average_tol_px)
        supervisor = ProbingSupervisor(self.law, st, self._rng)
        start_beta = len(self.source.betas)
        loop = LoopSettings(max_steps=st.max_steps, tol_px=st.tol_px,
                            settle_steps=st.settle_steps, lost_patience=st.lost_patience,
                            stall_steps=0, infeasible_patience=0)
        res = run_servo(arm, camera, self.task.tau_goal, self.source, self.law, loop,
                        features=model, supervisor=supervisor)
        tau = res.s
        logger.info("trifocal servo: %s after %d steps, image-metric error %.3g px",
                    res.status, res.steps, res.error_px[-1])
        return TrifocalResult(
            status=res.status,
            steps=res.steps,
            q=res.q,
            s=np.array(model.readings),
            tau=tau,
            error=np.array([float(np.linalg.norm(x - self.task.tau_goal))
                            if np.isfinite(x).all() else np.nan for x in tau]),
            error_px=res.error_px,
            beta=np.array(self.source.betas[start_beta:]),
            jacobian_status=[r.estimate_status for r in res.records],
            step_time=res.step_time,
            memory_size=len(self.memory),
            probes=supervisor.n_probes,
            step_cpu_time=res.step_cpu_time,
        )
