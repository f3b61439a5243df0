"""Peer robust regressors on the same neighbourhoods as uvsopt's estimator (dev/bench only).

statsmodels ``RLM`` and scikit-learn's ``HuberRegressor``, ``RANSACRegressor`` and
``TheilSenRegressor`` are scalar regressions: each fits ``s_k ~ b + J (q_k - q)`` one feature
coordinate at a time. They are imported on first use (``pip install -e .[dev]``).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

PeerFit = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _per_coordinate(fit_one: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> PeerFit:
    """Fit s_k ~ b + J (q_k - q) one feature coordinate at a time (the peers are scalar)."""

    def fit(q: np.ndarray, q_nb: np.ndarray, s_nb: np.ndarray) -> np.ndarray:
        X = q_nb - q
        ok = ~np.isnan(s_nb).any(axis=1)
        return np.stack([fit_one(X[ok], s_nb[ok, i]) for i in range(s_nb.shape[1])])

    return fit


def statsmodels_rlm(norm_name: str) -> PeerFit:
    """statsmodels RLM with the named norm ("TukeyBiweight", "HuberT", ...)."""
    import statsmodels.api as sm

    norm = getattr(sm.robust.norms, norm_name)()

    def one(X: np.ndarray, y: np.ndarray) -> np.ndarray:
        res = sm.RLM(y, sm.add_constant(X, has_constant="add"), M=norm).fit()
        return np.asarray(res.params[1:])

    return _per_coordinate(one)


def sklearn_regressor(name: str) -> PeerFit:
    """scikit-learn's HuberRegressor, RANSACRegressor or TheilSenRegressor."""
    from sklearn.linear_model import HuberRegressor, RANSACRegressor, TheilSenRegressor

    def one(X: np.ndarray, y: np.ndarray) -> np.ndarray:
        # Standardised data, as scikit-learn expects, and no ridge term (alpha=0).
        scale = X.std(axis=0)
        Xs = X / scale
        y_scale = max(float(np.std(y)), 1e-12)
        y = (y - np.median(y)) / y_scale
        model: HuberRegressor | RANSACRegressor | TheilSenRegressor
        if name == "HuberRegressor":
            model = HuberRegressor(alpha=0.0, max_iter=500)
        elif name == "RANSACRegressor":
            model = RANSACRegressor(random_state=0)
        else:
            model = TheilSenRegressor(random_state=0, max_subpopulation=2000)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(Xs, y)
        est = model.estimator_ if name == "RANSACRegressor" else model
        return np.asarray(est.coef_) * y_scale / scale

    return _per_coordinate(one)


#: display name -> factory of the peer's fit(q, q_nb, s_nb) -> J (M, N)
PEERS: dict[str, Callable[[], PeerFit]] = {
    "statsmodels RLM TukeyBiweight": lambda: statsmodels_rlm("TukeyBiweight"),
    "statsmodels RLM Huber": lambda: statsmodels_rlm("HuberT"),
    "sklearn HuberRegressor": lambda: sklearn_regressor("HuberRegressor"),
    "sklearn RANSACRegressor": lambda: sklearn_regressor("RANSACRegressor"),
    "sklearn TheilSenRegressor": lambda: sklearn_regressor("TheilSenRegressor"),
}
