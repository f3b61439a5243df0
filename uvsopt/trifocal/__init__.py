"""Three-view geometry for uncalibrated servoing: the trifocal tensor and tensor features.

:mod:`uvsopt.trifocal.tensor` builds the tensor from cameras or estimates it from pixel
triplets (normalised linear algorithm with the constraints enforced, six-point solver, RANSAC,
Gold Standard); :mod:`uvsopt.trifocal.features` turns the tensor of (start, current, goal)
into servo features with a fixed normalisation, scale and sign; :mod:`uvsopt.trifocal.servo`
is the tensor-feature servo with its tensor-joint memory (the beta-weighted law (6.45)-(6.46)).
"""

from uvsopt.trifocal.features import (
    TensorNormalization,
    fixed_normalization,
    nonzero_mask,
    tensor_features,
)
from uvsopt.trifocal.servo import (
    ExplorationReadings,
    TensorTask,
    TrifocalResult,
    TrifocalServo,
    TrifocalSettings,
    TrifocalStep,
    explore_start,
    tensor_task,
)
from uvsopt.trifocal.tensor import (
    MIN_TRIPLETS,
    CameraPair,
    Epipoles,
    TensorFit,
    cameras_from_tensor,
    canonical_transform,
    canonicalize,
    epipoles,
    estimate_tensor,
    estimate_tensor_full,
    six_point_tensors,
    tensor_from_cameras,
    tensor_to_vector,
    transfer_point,
    vector_to_tensor,
)

__all__ = [
    "MIN_TRIPLETS",
    "ExplorationReadings",
    "TensorTask",
    "TrifocalResult",
    "TrifocalServo",
    "TrifocalSettings",
    "TrifocalStep",
    "explore_start",
    "tensor_task",
    "CameraPair",
    "Epipoles",
    "TensorFit",
    "TensorNormalization",
    "cameras_from_tensor",
    "canonical_transform",
    "canonicalize",
    "epipoles",
    "estimate_tensor",
    "estimate_tensor_full",
    "fixed_normalization",
    "nonzero_mask",
    "six_point_tensors",
    "tensor_features",
    "tensor_from_cameras",
    "tensor_to_vector",
    "transfer_point",
    "vector_to_tensor",
]
