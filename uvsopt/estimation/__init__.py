"""Robust visual-motor Jacobian estimation and outlier replacement (docs/method.md §3-4).

Sees joint readings and image features only: no camera, depth or kinematics.
"""

from uvsopt.estimation.jacobian import (
    STATUSES,
    JacobianFit,
    broyden_update,
    jacobian_error,
    orthogonal_jacobian,
    robust_jacobian,
)
from uvsopt.estimation.mestimators import (
    ESTIMATORS,
    L1,
    Cauchy,
    GemanMcClure,
    Huber,
    LeastSquares,
    MEstimator,
    TukeyBiweight,
    get_estimator,
    mad_scale,
)
from uvsopt.estimation.outliers import (
    BatchEstimate,
    LocalEstimate,
    PointNeighbourhoodEstimate,
    local_estimate,
    local_estimate_batch,
    local_estimate_per_point,
    point_neighbourhoods,
)

__all__ = [
    "ESTIMATORS",
    "STATUSES",
    "BatchEstimate",
    "Cauchy",
    "GemanMcClure",
    "Huber",
    "JacobianFit",
    "L1",
    "LeastSquares",
    "LocalEstimate",
    "MEstimator",
    "PointNeighbourhoodEstimate",
    "TukeyBiweight",
    "broyden_update",
    "get_estimator",
    "jacobian_error",
    "local_estimate",
    "local_estimate_batch",
    "local_estimate_per_point",
    "mad_scale",
    "orthogonal_jacobian",
    "point_neighbourhoods",
    "robust_jacobian",
]
