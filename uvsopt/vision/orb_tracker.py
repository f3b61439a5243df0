"""Three-view servo features from ORB matches alone: task points, and a per-frame tracker
made robust by RANSAC on the trifocal point transfer.

The task's points are chosen from the two images the servo is given, the start and the goal
(:func:`orb_task_points`): ORB keypoints matched start <-> goal (ratio test and cross-check),
the matches consistent with one fundamental matrix (RANSAC), spread over the image. Their
start-goal projective structure (:func:`~uvsopt.trifocal.features.fixed_normalization`) is
fixed for the task.

Each frame (:class:`OrbTrifocalTracker`) is matched against the task's start descriptors and
against its goal descriptors; a task point's candidate is the current keypoint either match
finds (both, when they agree). With the structure X fixed, the trifocal transfer of a task
point (x_start, x_goal) into the current view is ``P2 X``: the current camera P2 is fitted by
RANSAC (six-point DLT samples, drawn first from the candidates both matches agree on) to the
candidates, and a candidate counts only within ``inlier_px`` of its transfer. The tracker
reports the inliers' measured keypoint pixels, NaN for every other task point, and keeps the
counts of the frame (:class:`OrbTrackStats`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng, check_positive
from uvsopt.errors import InputError
from uvsopt.projective import resect
from uvsopt.trifocal.features import TensorNormalization, fixed_normalization
from uvsopt.vision.orb import OrbKeypoints, detect_orb, match_orb

__all__ = [
    "OrbTaskPoints",
    "OrbTrackStats",
    "OrbTrackerSettings",
    "OrbTrifocalTracker",
    "orb_task_points",
]

Array = NDArray[np.float64]

_SAMPLE = 6  # points of a minimal DLT resection sample


@dataclass(frozen=True)
class OrbTrackerSettings:
    """How task points are chosen and frames matched.

    Attributes
    ----------
    n_features : int
        ORB keypoints per image.
    ratio : float
        Lowe's ratio test, in (0, 1].
    max_points : int
        Most task points (spread over a ``grid`` x ``grid`` bucketing of the start image).
    grid : int
        Buckets per image side for spreading the task points.
    border_px : float
        Task points keep at least this distance (pixels) from the image border in both the
        start and the goal image, so that a path that strays (a roll about the optical axis
        on the way moves the image's periphery most) keeps them in view.
    fundamental_px : float
        RANSAC threshold (pixels, the point-to-epipolar-line distance) of the start-goal
        fundamental matrix.
    inlier_px : float
        A frame's candidate is an inlier within this many pixels of its trifocal transfer.
    min_inliers : int
        Fewer inliers than this (at least 6): the frame reports no point (all NaN).
    trials : int
        Most RANSAC samples per frame.
    """

    n_features: int = 2000
    ratio: float = 0.8
    max_points: int = 80
    grid: int = 8
    border_px: float = 0.0
    fundamental_px: float = 1.0
    inlier_px: float = 2.0
    min_inliers: int = 10
    trials: int = 200

    def __post_init__(self) -> None:
        for name in ("n_features", "max_points", "grid", "trials", "min_inliers"):
            check_positive(getattr(self, name), name, integer=True)
        for name in ("fundamental_px", "inlier_px"):
            check_positive(getattr(self, name), name)
        check_positive(self.border_px, "border_px", allow_zero=True)
        if not 0.0 < self.ratio <= 1.0:
            raise InputError(f"ratio must be in (0, 1], got {self.ratio!r}")
        if self.min_inliers < _SAMPLE or self.max_points < 8:
            raise InputError(
                f"min_inliers must be >= {_SAMPLE} and max_points >= 8, got "
                f"{self.min_inliers} and {self.max_points}"
            )


@dataclass(frozen=True)
class OrbTaskPoints:
    """The task's points: ORB matches between the start and goal images.

    Attributes
    ----------
    x_start, x_goal : ndarray, shape (n, 2)
        Pixels in the start and goal images.
    start, goal : OrbKeypoints
        Their keypoints (descriptors matched against every frame).
    norm : TensorNormalization
        The start-goal normalisation and projective structure (``norm.X`` (n, 4)).
    keypoints : (int, int)
        ORB keypoints found in the start and goal images.
    matches : int
        Start-goal matches (ratio test and cross-check).
    fundamental_inliers : int
        Of those, consistent with the RANSAC fundamental matrix.
    """

    x_start: Array
    x_goal: Array
    start: OrbKeypoints
    goal: OrbKeypoints
    norm: TensorNormalization
    keypoints: tuple[int, int]
    matches: int
    fundamental_inliers: int

    @property
    def n_points(self) -> int:
        return len(self.x_start)

    @property
    def s_start(self) -> Array:
        """The start image as features (2 n,)."""
        return self.x_start.ravel().copy()

    @property
    def s_goal(self) -> Array:
        """The goal image as features (2 n,)."""
        return self.x_goal.ravel().copy()


def _spread(pts: Array, octave: NDArray[np.int_], size: tuple[int, int], grid: int,
            n: int) -> NDArray[np.int_]:
    """Up to n indices spread over a grid x grid bucketing; finer keypoints first per bucket."""
    w, h = size
    cell = (np.clip(pts[:, 0] * grid // max(w, 1), 0, grid - 1) * grid
            + np.clip(pts[:, 1] * grid // max(h, 1), 0, grid - 1)).astype(int)
    buckets: dict[int, list[int]] = {}
    for i in np.lexsort((np.arange(len(pts)), octave)):
        buckets.setdefault(int(cell[i]), []).append(int(i))
    chosen: list[int] = []
    depth = 0
    while len(chosen) < n and any(len(b) > depth for b in buckets.values()):
        for key in sorted(buckets):
            if len(buckets[key]) > depth and len(chosen) < n:
                chosen.append(buckets[key][depth])
        depth += 1
    return np.array(sorted(chosen), int)


def orb_task_points(
    start_image: Any, goal_image: Any, settings: OrbTrackerSettings | None = None,
    *, seed: int = 0,
) -> OrbTaskPoints:
    """The task points of a start and a goal image (pixels only).

    Parameters
    ----------
    start_image, goal_image : ndarray (H, W[, 3]) uint8
    settings : OrbTrackerSettings, optional
    seed : int
        Seeds the fundamental matrix's RANSAC (OpenCV's generator).

    Returns
    -------
    OrbTaskPoints

    Raises
    ------
    InputError
        Fewer than 8 consistent matches, or a start-goal pair without a projective
        structure (a planar scene, no translation between the views).
    """
    st = settings or OrbTrackerSettings()
    ka = detect_orb(start_image, st.n_features)
    kb = detect_orb(goal_image, st.n_features)
    pairs = match_orb(ka, kb, ratio=st.ratio, cross_check=True)
    if len(pairs) < 8:
        raise InputError(f"start and goal images share {len(pairs)} ORB matches, need 8 or more")
    pa, pb = ka.pts[pairs[:, 0]], kb.pts[pairs[:, 1]]
    cv2.setRNGSeed(int(seed))
    _, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, st.fundamental_px, 0.9999, 5000)
    ok = np.zeros(len(pairs), bool) if inl is None else inl.ravel().astype(bool)
    if ok.sum() < 8:
        raise InputError(
            f"only {int(ok.sum())} start-goal ORB matches agree on a fundamental matrix, need 8"
        )
    h, w = np.asarray(start_image).shape[:2]
    b = st.border_px

    def inside(x: Array) -> NDArray[np.bool_]:
        return ((x[:, 0] >= b) & (x[:, 1] >= b) & (x[:, 0] <= w - 1 - b)
                & (x[:, 1] <= h - 1 - b))

    ok &= inside(pa) & inside(pb)
    if ok.sum() < 8:
        raise InputError(
            f"only {int(ok.sum())} consistent start-goal ORB matches lie {b:g} px inside both "
            f"images, need 8 (border_px)"
        )
    good = np.flatnonzero(ok)
    pick = good[_spread(pa[good], np.maximum(ka.octave[pairs[good, 0]],
                                             kb.octave[pairs[good, 1]]),
                        (w, h), st.grid, st.max_points)]
    x_start, x_goal = pa[pick], pb[pick]
    norm = fixed_normalization(x_start, x_goal)
    if norm.X is None:
        raise InputError("the start and goal images determine no projective structure "
                         "(a planar scene or no translation between them)")
    return OrbTaskPoints(
        x_start, x_goal, ka.subset(pairs[pick, 0]), kb.subset(pairs[pick, 1]), norm,
        (len(ka), len(kb)), int(len(pairs)), int(ok.sum()),
    )


@dataclass(frozen=True)
class OrbTrackStats:
    """What one frame's tracking found.

    Attributes
    ----------
    keypoints : int
        ORB keypoints in the frame.
    matches : int
        Task points with a candidate (matched from the start or the goal descriptors).
    agreeing : int
        Task points whose start and goal matches found the same keypoint.
    inliers : int
        Task points reported (within ``inlier_px`` of their transfer).
    residual_px : float
        RMS distance of the inliers to their transfer (NaN: no fit).
    transfer : ndarray, shape (n, 2)
        Every task point's trifocal transfer into the frame (``P2 X``; NaN: no fit).
    """

    keypoints: int
    matches: int
    agreeing: int
    inliers: int
    residual_px: float
    transfer: Array


class OrbTrifocalTracker:
    """Frames in, the task points' pixels out: ORB matching and RANSAC on the transfer.

    Implements the :class:`uvsopt.vision.tracker.FeatureTracker` protocol (``track(image)``
    -> s (2 n,), NaN for a point not found or rejected). Stateless between frames: each frame
    is matched afresh, so a point lost in one frame returns in the next.

    Parameters
    ----------
    points : OrbTaskPoints
    settings : OrbTrackerSettings, optional
    rng : numpy.random.Generator or int, optional
        Seeds the RANSAC samples.

    Attributes
    ----------
    last : OrbTrackStats or None
        The last frame's counts.
    """

    def __init__(self, points: OrbTaskPoints, settings: OrbTrackerSettings | None = None,
                 rng: Any = None) -> None:
        if not isinstance(points, OrbTaskPoints):
            raise InputError(f"points must be OrbTaskPoints (from orb_task_points), got "
                             f"{type(points).__name__}")
        self.points = points
        self.settings = settings or OrbTrackerSettings()
        self.rng = as_rng(rng)
        norm = points.norm
        assert norm.X is not None
        scale = np.sqrt(np.mean(norm.X**2, axis=0))
        self._X = norm.X / scale  # columns at unit RMS: better conditioned DLT rows
        self._T2 = norm.T2
        self._px_per_unit = 1.0 / norm.T2[0, 0]
        self.last: OrbTrackStats | None = None

    @property
    def n_features(self) -> int:
        return 2 * self.points.n_points

    def _to_norm(self, x: Array) -> Array:
        return x * self._T2[0, 0] + self._T2[:2, 2]

    def transfer(self, P: Array) -> Array:
        """Every task point's trifocal transfer (n, 2) into the frame of camera ``P``."""
        return self._project(P, np.arange(self.points.n_points))

    def _project(self, P: Array, idx: NDArray[np.int_]) -> Array:
        z = self._X[idx] @ P.T
        with np.errstate(divide="ignore", invalid="ignore"):
            y = z[:, :2] / z[:, 2:]
        return (y - self._T2[:2, 2]) / self._T2[0, 0]

    def candidates(self, image: Any) -> tuple[NDArray[np.int_], Array, NDArray[np.bool_], int]:
        """Every task point's candidate keypoints in a frame.

        Returns
        -------
        point : ndarray (c,) int
            The task point of each candidate (a point has at most two).
        px : ndarray (c, 2)
            The candidate's pixel.
        agree : ndarray (c,) bool
            The start and the goal matches found this same keypoint.
        keypoints : int
            Keypoints in the frame.
        """
        st = self.settings
        kc = detect_orb(image, st.n_features)
        ms = dict(map(tuple, match_orb(self.points.start, kc, ratio=st.ratio)))
        mg = dict(map(tuple, match_orb(self.points.goal, kc, ratio=st.ratio)))
        point, px, agree = [], [], []
        for i in sorted(set(ms) | set(mg)):
            js = {ms.get(i), mg.get(i)} - {None}
            for j in sorted(js):
                point.append(i)
                px.append(kc.pts[j])
                agree.append(len(js) == 1 and i in ms and i in mg)
        return (np.array(point, int), np.array(px, float).reshape(-1, 2),
                np.array(agree, bool), len(kc))

    def fit_transfer(self, point: Any, px: Any, agree: Any = None
                     ) -> tuple[Array | None, NDArray[np.bool_]]:
        """RANSAC fit of the current camera to candidates; which candidates are inliers.

        Parameters
        ----------
        point : array_like (c,) int
            Each candidate's task point.
        px : array_like (c, 2)
            Each candidate's pixel in the frame.
        agree : array_like (c,) bool, optional
            Candidates both matches found; samples are drawn from these when there are at
            least 12 of them (default: none).

        Returns
        -------
        P : ndarray (3, 4) or None
            The current camera in the task's normalised frame (None: no fit).
        inliers : ndarray (c,) bool
            At most one per task point, each within ``inlier_px`` of its transfer.
        """
        point = np.asarray(point, int).reshape(-1)
        px = np.asarray(px, float).reshape(len(point), 2)
        agree = (np.zeros(len(point), bool) if agree is None
                 else np.asarray(agree, bool).reshape(len(point)))
        if len(point) and (point.min() < 0 or point.max() >= self.points.n_points):
            raise InputError(f"point must index the {self.points.n_points} task points, got "
                             f"values in [{point.min()}, {point.max()}]")
        st = self.settings
        y = self._to_norm(px)
        best: tuple[float, Array | None, NDArray[np.bool_]] = (np.inf, None,
                                                               np.zeros(len(point), bool))
        pool = np.flatnonzero(agree) if agree.sum() >= 2 * _SAMPLE else np.arange(len(point))
        if len(np.unique(point[pool])) < _SAMPLE:
            return None, best[2]
        trials, t = st.trials, 0
        thr2 = st.inlier_px**2
        while t < trials:
            t += 1
            sample = self.rng.choice(pool, _SAMPLE, replace=False)
            if len(np.unique(point[sample])) < _SAMPLE:
                continue
            P = resect(self._X[point[sample]], y[sample])
            if P is None:
                continue
            e2 = np.sum((self._project(P, point) - px) ** 2, axis=1)
            e2 = np.nan_to_num(e2, nan=np.inf)
            cost = float(np.sum(np.minimum(e2, thr2)))  # MSAC
            if cost < best[0]:
                inl = e2 < thr2
                best = (cost, P, inl)
                ratio = inl[pool].mean()
                if 0 < ratio < 1:
                    need = np.log(1e-3) / np.log(max(1e-12, 1.0 - ratio**_SAMPLE))
                    trials = int(min(st.trials, max(20, np.ceil(need))))
                elif ratio == 1:
                    trials = min(trials, 20)
        P, inl = best[1], best[2]
        for _ in range(2):  # refit on the inliers, one candidate per point
            if P is None or inl.sum() < _SAMPLE:
                break
            inl = self._one_per_point(point, px, P, inl)
            P2 = resect(self._X[point[inl]], y[inl])
            if P2 is None:
                break
            P = P2
            e2 = np.nan_to_num(np.sum((self._project(P, point) - px) ** 2, axis=1), nan=np.inf)
            inl = e2 < thr2
        if P is not None:
            inl = self._one_per_point(point, px, P, inl)
        return P, inl

    def _one_per_point(self, point: NDArray[np.int_], px: Array, P: Array,
                       inl: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Of a point's inlying candidates keep the one nearest its transfer."""
        e2 = np.nan_to_num(np.sum((self._project(P, point) - px) ** 2, axis=1), nan=np.inf)
        keep = np.zeros_like(inl)
        for i in np.unique(point[inl]):
            c = np.flatnonzero(inl & (point == i))
            keep[c[np.argmin(e2[c])]] = True
        return keep

    def track(self, image: Any) -> Array:
        """The task points' pixels (2 n,) in ``image``; NaN where not found or rejected."""
        n = self.points.n_points
        point, px, agree, n_kp = self.candidates(image)
        s = np.full((n, 2), np.nan)
        P, inl = self.fit_transfer(point, px, agree) if len(point) else (None, np.zeros(0, bool))
        transfer = np.full((n, 2), np.nan)
        residual = float("nan")
        if P is not None and inl.sum() >= self.settings.min_inliers:
            s[point[inl]] = px[inl]
            transfer = self._project(P, np.arange(n))
            residual = float(np.sqrt(np.mean(np.sum((transfer[point[inl]] - px[inl]) ** 2, 1))))
        n_in = int(np.isfinite(s).all(axis=1).sum())
        self.last = OrbTrackStats(
            keypoints=n_kp, matches=int(len(np.unique(point))),
            agreeing=int(agree.sum()), inliers=n_in, residual_px=residual, transfer=transfer,
        )
        return s.ravel()
