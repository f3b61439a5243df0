"""Robot arms for the simulator: URDF loading (Pinocchio), forward kinematics, frame Jacobians.

Ground truth only (docs/method.md §0): the controller and the planner never see these objects.
The shipped models are ``"wam4"`` (4-DOF Barrett WAM) and ``"puma560"`` (PUMA 560), written
from published kinematics in the repository's ``models/`` folder, and ``"ur5"`` from
example-robot-data; any other fixed-base URDF with 1-DOF joints loads from its path. Every
shipped model has an eye-in-hand camera frame called :data:`CAMERA_FRAME` whose +z is the
optical axis (x right, y down in the image).
"""

from __future__ import annotations

import functools
import importlib.metadata
import logging
import os
import sysconfig
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.errors import InputError, InputTypeError, UvsoptError
from uvsopt.resources import shipped_dir

__all__ = [
    "CAMERA_FRAME",
    "MODELS_DIR",
    "Robot",
    "RobotSpec",
    "example_robot_data_dir",
    "resolve_urdf",
]

logger = logging.getLogger(__name__)

MODELS_DIR: Path = shipped_dir("models")
"""The shipped ``models/`` folder (URDFs written from published kinematics), in the wheel or
the checkout (see :mod:`uvsopt.resources`)."""

CAMERA_FRAME: str = "camera_link"
"""Name of the eye-in-hand camera frame of every shipped model (+z optical axis)."""

_LOCAL_MODELS = ("wam4", "puma560")
# example-robot-data URDFs by name, relative to <share>/example-robot-data/robots
_ERD_MODELS = {"ur5": "ur_description/urdf/ur5_robot.urdf"}
KNOWN_ROBOTS: tuple[str, ...] = tuple(sorted((*_LOCAL_MODELS, *_ERD_MODELS)))

# example-robot-data's UR5 has no camera frame: its tool0 already has +z out of the flange
_CAMERA_PARENT = {"ur5": "tool0"}

# Default configurations by joint name, inside the limits, camera looking at the workspace in
# front of the arm. WAM: forearm bent forward, camera 42 deg below horizontal. PUMA: Corke's
# nominal pose qn = [0, pi/4, pi, 0, pi/4, 0] with q3 = pi written as -pi (his qlim for joint
# 3 is [-225, 45] deg). UR5: the usual upright pose, tool pointing down.
_NEUTRAL_BY_JOINT = {
    "wam_j1": 0.0,
    "wam_j2": 0.5,
    "wam_j3": 0.0,
    "wam_j4": 1.8,
    "puma_j1": 0.0,
    "puma_j2": np.pi / 4,
    "puma_j3": -np.pi,
    "puma_j4": 0.0,
    "puma_j5": np.pi / 4,
    "puma_j6": 0.0,
    "shoulder_pan_joint": 0.0,
    "shoulder_lift_joint": -np.pi / 2,
    "elbow_joint": np.pi / 2,
    "wrist_1_joint": -np.pi / 2,
    "wrist_2_joint": -np.pi / 2,
    "wrist_3_joint": 0.0,
}


@functools.cache
def example_robot_data_dir() -> Path:
    """Return the folder that holds ``example-robot-data/robots`` (``<prefix>/share``).

    example-robot-data 6 ships only data, installed under ``<site-packages>/cmeel.prefix/share``;
    this directory is also the package directory Pinocchio needs to resolve its
    ``package://example-robot-data/...`` mesh URIs.

    Raises
    ------
    UvsoptError
        When example-robot-data is not installed.
    """
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        candidates.append(Path(str(dist.locate_file("cmeel.prefix/share"))))
    paths = sysconfig.get_paths()
    candidates += [Path(paths[key]) / "cmeel.prefix" / "share" for key in ("purelib", "platlib")]
    for share in candidates:
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    raise UvsoptError(
        "example-robot-data is not installed (looked for example-robot-data/robots under "
        f"{sorted({str(c) for c in candidates})}); install it with "
        "`pip install example-robot-data`"
    )


def resolve_urdf(name_or_path: str | os.PathLike[str]) -> tuple[Path, list[Path]]:
    """Find the URDF file of a robot and the package directories its meshes need.

    Parameters
    ----------
    name_or_path : str or path-like
        A shipped robot name (``"wam4"``, ``"puma560"``, ``"ur5"``) or the path of a URDF file.

    Returns
    -------
    urdf : Path
        The URDF file.
    package_dirs : list of Path
        Directories in which ``package://`` URIs of the URDF are resolved.

    Examples
    --------
    >>> urdf, dirs = resolve_urdf("wam4")
    >>> urdf.name
    'wam4.urdf'
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise InputTypeError(
            f"name_or_path must be a robot name or a URDF path (str), got "
            f"{type(name_or_path).__name__}: {name_or_path!r:.60}"
        )
    key = os.fspath(name_or_path)
    if key in _LOCAL_MODELS:
        return MODELS_DIR / f"{key}.urdf", [MODELS_DIR]
    if key in _ERD_MODELS:
        share = example_robot_data_dir()
        return share / "example-robot-data" / "robots" / _ERD_MODELS[key], [share]
    path = Path(key).expanduser()
    if path.suffix.lower() == ".urdf" and path.is_file():
        path = path.resolve()
        # a URDF usually sits in <root>/<package>/urdf/, and package:// URIs resolve from <root>
        dirs = list(dict.fromkeys(path.parents[k] for k in range(min(3, len(path.parents)))))
        try:
            dirs.append(example_robot_data_dir())
        except UvsoptError:
            pass
        return path, dirs
    why = "no such file" if path.suffix.lower() == ".urdf" else "not a known robot name"
    raise InputError(
        f"name_or_path must be one of {list(KNOWN_ROBOTS)} or the path of an existing .urdf "
        f"file, got {key!r} ({why})"
    )


@dataclass(frozen=True)
class RobotSpec:
    """Which robot a scenario uses: a label, a URDF (name or path) and joints held fixed.

    Parameters
    ----------
    name : str
        Label of the robot in results and figures (e.g. ``"wam3"``).
    urdf : str
        Shipped robot name or URDF path, as accepted by :func:`resolve_urdf`.
    locked_joints : mapping of str to float
        Joints removed from the model, each held at the given angle (rad), e.g.
        ``{"wam_j3": 0.0}`` for the 3-DOF WAM of docs/method.md section 7, E9.
    """

    name: str
    urdf: str
    locked_joints: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for attr in ("name", "urdf"):
            value = getattr(self, attr)
            if not isinstance(value, str) or not value:
                raise InputError(f"RobotSpec.{attr} must be a non-empty str, got {value!r}")
        # a private copy, so the caller's dict cannot change a frozen spec afterwards
        locked = _check_locked_joints(self.locked_joints, "RobotSpec.locked_joints")
        object.__setattr__(self, "locked_joints", locked)


def _check_locked_joints(locked: Any, name: str) -> dict[str, float]:
    if not isinstance(locked, Mapping):
        raise InputTypeError(
            f"{name} must be a mapping of joint name to angle, got {type(locked).__name__}"
        )
    out: dict[str, float] = {}
    for joint, value in locked.items():
        if not isinstance(joint, str):
            raise InputTypeError(f"{name} keys must be joint names (str), got {joint!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputTypeError(
                f"{name}[{joint!r}] must be a number (rad), got {type(value).__name__}"
            )
        if not np.isfinite(value):
            raise InputError(f"{name}[{joint!r}] must be finite, got {value!r}")
        out[joint] = float(value)
    return out


def _default_configuration(model: pinocchio.Model) -> NDArray[np.float64]:
    """Neutral angles by joint name where known, else mid-range; always inside the limits."""
    lower = np.asarray(model.lowerPositionLimit, dtype=np.float64)
    upper = np.asarray(model.upperPositionLimit, dtype=np.float64)
    q = 0.5 * (lower + upper)
    for i, joint in enumerate(list(model.names)[1:]):
        q[i] = _NEUTRAL_BY_JOINT.get(joint, q[i])
    return np.clip(q, lower, upper)


class Robot:
    """A fixed-base serial arm: forward kinematics and frame Jacobians from a Pinocchio model.

    Build one with :meth:`load` (or :meth:`from_spec`); the constructor takes an existing
    Pinocchio model whose joints all have one degree of freedom (``nq == nv``) and finite
    position limits.

    Parameters
    ----------
    model : pinocchio.Model
        The kinematic model.
    name : str
        Label of the robot.
    urdf_path : Path
        The URDF it was built from.
    package_dirs : list of Path
        Directories in which the URDF's ``package://`` URIs resolve (for the viewer).
    visual_model, collision_model : pinocchio.GeometryModel, optional
        Geometry for the meshcat viewer and for collision queries.

    Attributes
    ----------
    name : str
    n_joints : int
        N, the number of joints (``model.nq``).
    joint_names : list of str
        The N joint names, in the order of ``q``.
    lower, upper : ndarray, shape (N,)
        Joint position limits (rad, or m for prismatic joints); read-only.
    model, data : pinocchio.Model, pinocchio.Data
    visual_model, collision_model : pinocchio.GeometryModel or None
    urdf_path : Path
    package_dirs : list of Path

    Examples
    --------
    >>> robot = Robot.load("wam4")
    >>> robot.frame_pose(robot.neutral(), "camera_link").shape
    (4, 4)
    """

    def __init__(
        self,
        model: pinocchio.Model,
        *,
        name: str,
        urdf_path: Path,
        package_dirs: list[Path],
        visual_model: pinocchio.GeometryModel | None = None,
        collision_model: pinocchio.GeometryModel | None = None,
    ) -> None:
        if not isinstance(model, pinocchio.Model):
            raise InputTypeError(f"model must be a pinocchio.Model, got {type(model).__name__}")
        joint_names = list(model.names)[1:]
        if model.nq != model.nv or model.nq != len(joint_names) or model.nq == 0:
            raise InputError(
                f"model must have only 1-DOF joints (revolute or prismatic with limits, no "
                f"continuous or floating joints) and at least one; got nq={model.nq}, "
                f"nv={model.nv} for joints {joint_names}"
            )
        lower = np.array(model.lowerPositionLimit, dtype=np.float64)
        upper = np.array(model.upperPositionLimit, dtype=np.float64)
        bad = [
            j for j, lo, hi in zip(joint_names, lower, upper, strict=True)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi)
        ]
        if bad:
            raise InputError(
                f"model must have finite joint limits with lower < upper; joints {bad} do not "
                f"(lower={lower.tolist()}, upper={upper.tolist()})"
            )
        lower.flags.writeable = False
        upper.flags.writeable = False
        self.name = name
        self.model = model
        self.data = model.createData()
        self.visual_model = visual_model
        self.collision_model = collision_model
        self.urdf_path = Path(urdf_path)
        self.package_dirs = [Path(p) for p in package_dirs]
        self.n_joints: int = int(model.nq)
        self.joint_names: list[str] = joint_names
        self.lower: NDArray[np.float64] = lower
        self.upper: NDArray[np.float64] = upper
        self._frame_ids: dict[str, int] = {}
        for i, frame in enumerate(model.frames):
            self._frame_ids.setdefault(frame.name, i)  # first match, as model.getFrameId

    @classmethod
    def load(
        cls,
        name_or_path: str | os.PathLike[str],
        *,
        locked_joints: Mapping[str, float] | None = None,
    ) -> Robot:
        """Load a robot from a shipped name or a URDF path, optionally with joints held fixed.

        Parameters
        ----------
        name_or_path : str or path-like
            ``"wam4"``, ``"puma560"``, ``"ur5"`` or the path of a URDF file.
        locked_joints : mapping of str to float, optional
            Joints removed from the model (``pinocchio.buildReducedModel``), each held at the
            given angle, which must lie within that joint's limits.

        Returns
        -------
        Robot
            Named after the shipped robot or the URDF file's stem.
        """
        return cls._from_urdf(name_or_path, locked_joints, None)

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> Robot:
        """Load the robot a :class:`RobotSpec` describes; the robot takes the spec's name."""
        if not isinstance(spec, RobotSpec):
            raise InputTypeError(f"spec must be a RobotSpec, got {type(spec).__name__}")
        return cls._from_urdf(spec.urdf, spec.locked_joints, spec.name)

    @classmethod
    def _from_urdf(
        cls,
        name_or_path: str | os.PathLike[str],
        locked_joints: Mapping[str, float] | None,
        label: str | None,
    ) -> Robot:
        urdf, package_dirs = resolve_urdf(name_or_path)
        key = os.fspath(name_or_path)
        if label is None:
            label = key if key in KNOWN_ROBOTS else urdf.stem
        locked = _check_locked_joints({} if locked_joints is None else locked_joints,
                                      "locked_joints")
        try:
            model, collision_model, visual_model = pinocchio.buildModelsFromUrdf(
                str(urdf), package_dirs=[str(p) for p in package_dirs]
            )
        except (ValueError, RuntimeError) as e:
            raise InputError(f"name_or_path: could not build a model from {urdf}: {e}") from e
        if key in _CAMERA_PARENT and not model.existFrame(CAMERA_FRAME):
            parent = model.frames[model.getFrameId(_CAMERA_PARENT[key])]
            model.addFrame(
                pinocchio.Frame(
                    CAMERA_FRAME,
                    parent.parentJoint,
                    model.getFrameId(_CAMERA_PARENT[key]),
                    parent.placement,
                    pinocchio.FrameType.OP_FRAME,
                )
            )
        if locked:
            model, collision_model, visual_model = _reduce(
                model, collision_model, visual_model, locked
            )
        robot = cls(
            model,
            name=label,
            urdf_path=urdf,
            package_dirs=package_dirs,
            visual_model=visual_model,
            collision_model=collision_model,
        )
        logger.debug(
            "loaded %s from %s: %d joints %s, locked %s",
            label, urdf, robot.n_joints, robot.joint_names, locked,
        )
        return robot

    def __repr__(self) -> str:
        return (
            f"Robot(name={self.name!r}, n_joints={self.n_joints}, "
            f"joint_names={self.joint_names}, urdf_path='{self.urdf_path}')"
        )

    def frame_names(self) -> list[str]:
        """Names of all frames of the model (links, joints, fixed frames), in model order."""
        return list(self._frame_ids)

    def frame_pose(self, q: Any, frame: str) -> NDArray[np.float64]:
        """Pose of a frame in the world (the URDF root): the homogeneous ``world_from_frame``.

        Parameters
        ----------
        q : array_like, shape (N,)
            Joint angles.
        frame : str
            A name from :meth:`frame_names`, e.g. ``"camera_link"``.

        Returns
        -------
        ndarray, shape (4, 4)
            ``T`` with ``p_world = T @ [p_frame, 1]``.
        """
        q = self._check_q(q)
        fid = self._frame_id(frame)
        pinocchio.forwardKinematics(self.model, self.data, q)
        return np.array(pinocchio.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def frame_jacobian(self, q: Any, frame: str) -> NDArray[np.float64]:
        """Jacobian of a frame's twist ``[v; w]``, both expressed in the frame itself.

        This is Pinocchio's ``LOCAL`` Jacobian: ``v`` is the velocity of the frame's origin and
        ``w`` its angular velocity, in the frame's axes, which is the camera twist that the IBVS
        interaction matrix multiplies (``J_u = L J`` for the camera frame).

        Parameters
        ----------
        q : array_like, shape (N,)
            Joint angles.
        frame : str
            A name from :meth:`frame_names`.

        Returns
        -------
        ndarray, shape (6, N)
        """
        q = self._check_q(q)
        fid = self._frame_id(frame)
        return np.array(
            pinocchio.computeFrameJacobian(
                self.model, self.data, q, fid, pinocchio.ReferenceFrame.LOCAL
            )
        )

    def within_limits(self, q: Any, margin: float = 0.0) -> bool:
        """Whether every joint lies within its limits shrunk by ``margin`` on both sides.

        Parameters
        ----------
        q : array_like, shape (N,)
        margin : float
            Safety margin (rad), >= 0.
        """
        q = self._check_q(q)
        lo, hi = self._bounds(margin)
        return bool(np.all((q >= lo) & (q <= hi)))

    def clip(self, q: Any, margin: float = 0.0) -> NDArray[np.float64]:
        """Return ``q`` with each joint clipped into its limits shrunk by ``margin``.

        Parameters
        ----------
        q : array_like, shape (N,)
        margin : float
            Safety margin (rad), >= 0 and less than half of every joint's range.

        Returns
        -------
        ndarray, shape (N,)
        """
        q = self._check_q(q)
        lo, hi = self._bounds(margin)
        return np.clip(q, lo, hi)

    def neutral(self) -> NDArray[np.float64]:
        """A default configuration inside the limits, shape (N,).

        The shipped robots start with the camera looking at the workspace in front of the arm;
        other robots at mid-range of every joint.
        """
        return _default_configuration(self.model)

    def _check_q(self, q: Any) -> NDArray[np.float64]:
        return as_array(q, "q", shape=(self.n_joints,))

    def _frame_id(self, frame: Any) -> int:
        if not isinstance(frame, str):
            raise InputTypeError(f"frame must be a frame name (str), got {type(frame).__name__}")
        try:
            return self._frame_ids[frame]
        except KeyError:
            raise InputError(
                f"frame must be one of the frames of {self.name}: {self.frame_names()}, "
                f"got {frame!r}"
            ) from None

    def _bounds(self, margin: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        check_positive(margin, "margin", allow_zero=True)
        half_range = 0.5 * float(np.min(self.upper - self.lower))
        if margin >= half_range:
            raise InputError(
                f"margin must be less than half of the smallest joint range ({half_range:.4g}), "
                f"got {margin!r}"
            )
        return self.lower + margin, self.upper - margin


def _reduce(
    model: pinocchio.Model,
    collision_model: pinocchio.GeometryModel,
    visual_model: pinocchio.GeometryModel,
    locked: dict[str, float],
) -> tuple[pinocchio.Model, pinocchio.GeometryModel, pinocchio.GeometryModel]:
    """Remove the locked joints from the model and its geometry, each held at its angle."""
    names = list(model.names)[1:]
    unknown = [j for j in locked if j not in names]
    if unknown:
        raise InputError(f"locked_joints: unknown joints {unknown}; the joints are {names}")
    if len(locked) == len(names):
        raise InputError(f"locked_joints must leave at least one of the joints {names} free")
    q_ref = _default_configuration(model)
    for joint, value in locked.items():
        i = names.index(joint)
        lo, hi = model.lowerPositionLimit[i], model.upperPositionLimit[i]
        if not lo <= value <= hi:
            raise InputError(
                f"locked_joints[{joint!r}] must lie within the joint's limits "
                f"[{lo:.6g}, {hi:.6g}], got {value!r}"
            )
        q_ref[i] = value
    ids = [model.getJointId(j) for j in locked]
    reduced, geometry = pinocchio.buildReducedModel(
        model, [collision_model, visual_model], ids, q_ref
    )
    return reduced, geometry[0], geometry[1]
