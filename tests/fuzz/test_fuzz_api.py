"""Bad-input fuzzing of the public API.

The contract under test: every call either works correctly -- a property of the result is
checked: a finite Jacobian, or a status that says why not -- or raises one of the package's
documented errors (``InputError``, ``InputTypeError``, ``ScenarioError``) with a message naming
the argument. Never another exception type, never a hang, never silent garbage.

Bugs found in other modules are kept as ``xfail(strict=True)`` tests that state the bug and
where it is, so a fix turns them into failures that ask for the marker to be removed.

Hypothesis runs derandomized with bounded example counts, so the suite is reproducible and
fast; a SIGALRM guard turns a hang into a failure.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hang import no_hang
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from uvsopt.errors import InputError, InputTypeError, ScenarioError, UvsoptError
from uvsopt.estimation.jacobian import STATUSES, robust_jacobian
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.memory import VisualMotorDatabase
from uvsopt.runners import RUNNERS
from uvsopt.scenario import SCHEMA, load_scenario
from uvsopt.trifocal.tensor import estimate_tensor, estimate_tensor_full, tensor_from_cameras

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
FEW = settings(FUZZ, max_examples=15)

#: Seconds after which a single call counts as hung.

DOCUMENTED = (InputError, InputTypeError)
ESTIMATOR_NAMES = sorted(ESTIMATORS)
TENSOR_STATUSES = ("ok", "too_few_points", "degenerate", "ransac_failed")


def outcome(call: Callable[[], Any], *names: str, errors: tuple = DOCUMENTED) -> Any:
    """``call()``'s result, or None when it raised a documented error naming one of ``names``.

    Any other exception propagates and fails the test.
    """
    with no_hang(), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            return call()
        except errors as e:
            assert any(n in str(e) for n in names), (
                f"{type(e).__name__} does not name {' or '.join(names)}: {e}"
            )
            return None


def raises_named(call: Callable[[], Any], *names: str, errors: tuple = DOCUMENTED) -> str:
    """Assert ``call()`` raises a documented error naming one of ``names``; the message."""
    with no_hang(), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(errors) as info:
            call()
    msg = str(info.value)
    assert any(n in msg for n in names), f"{type(info.value).__name__} names none of {names}: {msg}"
    return msg


def linear_data(seed: int, K: int, N: int, M: int, dq_scale: float = 1.0,
                j_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(M, N)) * j_scale
    dq = rng.normal(size=(K, N)) * dq_scale
    return dq, dq @ J.T, J


def bad_arrays(shape: tuple[int, ...]) -> list[Any]:
    """Values an argument expected as a real float array of ``shape`` must refuse, naming it.

    None of them is NaN-based: NaN is a valid entry of some arguments ("not tracked").
    """
    ragged = [[0.1] * shape[-1]] * max(shape[0] - 1, 1) + [[0.1] * (shape[-1] + 1)]
    return [
        "0.1, 0.2",
        b"\x00\x01",
        None,
        {"a": 1},
        {1.0, 2.0},
        object(),
        ragged,
        np.full(shape, "x"),  # strings that are not numbers
        np.full(shape, {}, dtype=object),  # objects that are not numbers
        3.0,  # a scalar
        np.zeros((2,) + shape),  # one dimension too many
        np.full(shape, np.inf),
        np.full(shape, -np.inf),
    ]


N_BAD = len(bad_arrays((2, 2)))


# =============================================================================================
# robust_jacobian


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(1, 6), m=st.integers(1, 6),
       extra=st.integers(1, 40), dup=st.integers(1, 3),
       dq_exp=st.integers(-6, 6), j_exp=st.integers(-3, 6),
       estimator=st.sampled_from(ESTIMATOR_NAMES), pointwise=st.booleans())
def test_robust_jacobian_recovers_an_exact_linear_map(seed, N, m, extra, dup, dq_exp, j_exp,
                                                      estimator, pointwise):
    # Repeated neighbours (dup) and any units of q and s: the exact map is still recovered.
    dq, ds, J = linear_data(seed, N + extra, N, 2 * m, 10.0**dq_exp, 10.0**j_exp)
    dq, ds = np.repeat(dq, dup, axis=0), np.repeat(ds, dup, axis=0)
    fit = outcome(lambda: robust_jacobian(dq, ds, estimator, pointwise))
    assert fit is not None
    tol = 1e-6
    if dup > 1 and extra <= N:
        # A known limit, reported, not garbage: with barely N + 1 distinct motions, each
        # repeated, the half-sample start (LTS) may keep copies of only N (or fewer) of them;
        # the fit is then rank deficient, or exact data get a whole motion labelled outlier
        # and J loses digits (e.g. seed=4193154, N=2, m=2, extra=1, dup=2: 7e-5 with 'bw').
        if fit.status == "rank_deficient":
            return
        tol = 1e-3
    assert fit.status in ("ok", "max_iter"), fit.status
    assert fit.J.shape == (2 * m, N)
    np.testing.assert_allclose(fit.J, J, atol=tol * 10.0**j_exp * math.sqrt(N))


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(1, 5), m=st.integers(1, 5),
       K=st.integers(1, 30), p_nan=st.sampled_from([0.0, 0.1, 0.5, 0.9]),
       pointwise=st.booleans(), estimator=st.sampled_from(ESTIMATOR_NAMES))
def test_robust_jacobian_untracked_points_exact_or_too_few(seed, N, m, K, p_nan, pointwise,
                                                           estimator):
    dq, ds, J = linear_data(seed, K, N, 2 * m)
    rng = np.random.default_rng(seed + 1)
    lost = rng.random((K, m)) < p_nan
    ds[np.repeat(lost, 2, axis=1)] = np.nan
    fit = outcome(lambda: robust_jacobian(dq, ds, estimator, pointwise))
    assert fit is not None
    # Usable rows per group: point-wise, the neighbours that track the point; otherwise the
    # neighbours that track every point.
    usable = (~lost).sum(axis=0) if pointwise else np.array([(~lost.any(axis=1)).sum()])
    if (usable >= N + 1).all():
        assert fit.status in ("ok", "max_iter"), fit.status
        np.testing.assert_allclose(fit.J, J, atol=1e-6 * math.sqrt(N))
    else:
        assert fit.status == "too_few_neighbours", fit.status
        assert np.isnan(fit.J).any()


finite_floats = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False,
                          allow_subnormal=True)
# Joint differences of ordinary size (or exactly 0): 1e-300 rad would make J overflow, which
# is tested on its own below.
joint_floats = st.floats(-1e6, 1e6, allow_nan=False).filter(lambda x: x == 0 or abs(x) >= 1e-6)


def check_fit(fit: Any, K: int, M: int, N: int, pointwise: bool) -> None:
    """The documented shape and value contract of a JacobianFit."""
    assert fit.status in STATUSES
    assert fit.J.shape == (M, N)
    groups = M // 2 if pointwise else 1
    assert fit.weights.shape == ((K, groups) if pointwise else (K,))
    assert fit.inliers.shape == fit.weights.shape and fit.inliers.dtype == bool
    assert np.isfinite(fit.weights).all()
    if fit.ok:
        assert (fit.weights >= 0).all() and (fit.weights <= 1 + 1e-12).all()
        assert np.isfinite(fit.J).all()
    else:
        assert np.isnan(fit.J).any(axis=1).any(), "a failed fit must mark its rows NaN"
    assert np.isfinite(fit.solve_time) and fit.solve_time >= 0


@FUZZ
@given(data=st.data(), N=st.integers(1, 5), M=st.integers(1, 8), K=st.integers(1, 25),
       estimator=st.sampled_from(ESTIMATOR_NAMES), pointwise=st.booleans())
def test_robust_jacobian_any_finite_data_gives_a_valid_fit(data, N, M, K, estimator, pointwise):
    # Arbitrary numbers (repeats, zeros, rank-deficient dq, exact ties) with NaN in ds.
    assume(not pointwise or M % 2 == 0)
    dq = data.draw(hnp.arrays(np.float64, (K, N), elements=joint_floats), label="dq")
    ds = data.draw(hnp.arrays(np.float64, (K, M), elements=finite_floats | st.just(np.nan)),
                   label="ds")
    fit = outcome(lambda: robust_jacobian(dq, ds, estimator, pointwise))
    assert fit is not None
    check_fit(fit, K, M, N, pointwise)


def test_robust_jacobian_l1_rank_deficient_is_a_status():
    dq = np.array([[0.0, 0.0]] * 6 + [[1.0, 1.0]])
    fit = outcome(lambda: robust_jacobian(dq, np.zeros((7, 1)), "l1"))
    assert fit is not None and fit.status == "rank_deficient"


def test_robust_jacobian_l1_too_few_rows_is_a_status():
    dq = np.random.default_rng(0).normal(size=(4, 3))
    fit = outcome(lambda: robust_jacobian(dq, [[0.0], [np.nan], [np.nan], [np.nan]], "l1"))
    assert fit is not None and fit.status == "too_few_neighbours"


@pytest.mark.parametrize("case", ["too_few", "ok_fit"])
def test_robust_jacobian_l1_weights_stay_in_unit_interval(case):
    if case == "too_few":
        dq, ds = [[0.0]], [[0.0]]
    else:
        dq = np.random.default_rng(0).normal(size=(8, 3))
        ds = [[np.nan], [np.nan], [1.0], [np.nan], [1.0], [1.0], [1.0], [1.0]]
    fit = outcome(lambda: robust_jacobian(dq, ds, "l1"))
    assert fit is not None
    assert (fit.weights >= 0).all() and (fit.weights <= 1).all(), (fit.status, fit.weights)


@FUZZ
@given(dtype=st.one_of(hnp.integer_dtypes(endianness="="), hnp.floating_dtypes(endianness="="),
                       hnp.boolean_dtypes(), hnp.unicode_string_dtypes(max_len=4),
                       st.just(np.dtype(object))),
       seed=st.integers(0, 2**16), which=st.sampled_from(["dq", "ds"]))
def test_robust_jacobian_dtypes_convert_like_float64_or_are_refused(dtype, seed, which):
    dq, ds, _ = linear_data(seed, 20, 3, 4)
    rng = np.random.default_rng(seed)
    raw = rng.normal(size=(20, 3) if which == "dq" else (20, 4)) * 10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        weird = raw.astype(dtype)
    args = {"dq": dq, "ds": ds, which: weird}
    fit = outcome(lambda: robust_jacobian(args["dq"], args["ds"]), which)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            as_float = np.asarray(weird, dtype=np.float64)
    except (TypeError, ValueError):
        as_float = None
    if fit is None:
        # Refused: fine when the values are not finite numbers (or NaN where not allowed).
        assert as_float is None or not np.isfinite(as_float).all()
        return
    assert as_float is not None
    ref = robust_jacobian(**{**args, which: as_float})
    assert fit.status == ref.status
    np.testing.assert_array_equal(fit.J, ref.J)


@pytest.mark.parametrize("case", range(N_BAD))
@pytest.mark.parametrize("which", ["dq", "ds"])
def test_robust_jacobian_refuses_non_arrays_naming_them(case, which):
    dq, ds, _ = linear_data(0, 10, 3, 6)
    bad = bad_arrays(dq.shape if which == "dq" else ds.shape)[case]
    args = {"dq": dq, "ds": ds, which: bad}
    raises_named(lambda: robust_jacobian(args["dq"], args["ds"]), which)


def test_robust_jacobian_refuses_nan_in_dq_and_mismatched_rows():
    dq, ds, _ = linear_data(0, 10, 3, 6)
    dq[4, 1] = np.nan
    raises_named(lambda: robust_jacobian(dq, ds), "dq")
    raises_named(lambda: robust_jacobian(np.ones((10, 3)), ds[:9]), "ds")
    raises_named(lambda: robust_jacobian(np.ones((10, 3)), ds[:, :5], pointwise=True), "ds")


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"estimator": "tukey"}, "estimator"),
        ({"estimator": 3}, "estimator"),
        ({"estimator": None}, "estimator"),
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"max_iter": True}, "max_iter"),
        ({"max_iter": "20"}, "max_iter"),
        ({"tol": -1.0}, "tol"),
        ({"tol": float("nan")}, "tol"),
        ({"tol": "small"}, "tol"),
        ({"sigma_update": "median"}, "sigma_update"),
        ({"init": 1}, "init"),
        ({"refine": "irls"}, "refine"),
    ],
)
def test_robust_jacobian_refuses_bad_settings_naming_them(kwargs, name):
    dq, ds, _ = linear_data(0, 10, 3, 6)
    raises_named(lambda: robust_jacobian(dq, ds, **kwargs), name)


@FEW
@given(seed=st.integers(0, 2**32 - 1), estimator=st.sampled_from(ESTIMATOR_NAMES),
       exp=st.integers(100, 150))
def test_robust_jacobian_large_but_squarable_values(seed, estimator, exp):
    # 1e100-1e150 pixels still square to finite numbers: the fit must stay exact.
    dq, ds, J = linear_data(seed, 30, 4, 8)
    fit = outcome(lambda: robust_jacobian(dq, ds * 10.0**exp, estimator))
    assert fit is not None and fit.ok, fit and fit.status
    np.testing.assert_allclose(fit.J / 10.0**exp, J, rtol=1e-6, atol=1e-6)


def test_robust_jacobian_empty_neighbourhood_is_a_status():
    fit = outcome(lambda: robust_jacobian(np.zeros((0, 4)), np.zeros((0, 8))))
    assert fit is not None and fit.status == "too_few_neighbours"


def test_robust_jacobian_zero_joints_is_refused_or_trivial():
    for pointwise in (False, True):
        fit = outcome(lambda pw=pointwise: robust_jacobian(np.zeros((10, 0)), np.ones((10, 4)),
                                                           pointwise=pw), "dq")
        assert fit is None or fit.J.shape == (4, 0)


def test_robust_jacobian_no_features_pointwise():
    dq, _, _ = linear_data(0, 10, 3, 2)
    fit = outcome(lambda: robust_jacobian(dq, np.zeros((10, 0)), pointwise=True), "ds")
    assert fit is None or fit.J.shape == (0, 3)


def test_robust_jacobian_no_features():
    dq, _, _ = linear_data(0, 10, 3, 2)
    fit = outcome(lambda: robust_jacobian(dq, np.zeros((10, 0))), "ds")
    assert fit is None or fit.J.shape == (0, 3)


@pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
@pytest.mark.parametrize("pointwise", [False, True])
def test_robust_jacobian_huge_feature_differences(estimator, pointwise):
    # |ds| ~ 1e300: the squares overflow, the fit must not (exact, or a status).
    dq, ds, J = linear_data(0, 30, 4, 8)
    fit = outcome(lambda: robust_jacobian(dq, ds * 1e300, estimator, pointwise))
    assert fit is not None
    if fit.ok:
        np.testing.assert_allclose(fit.J / 1e300, J, rtol=1e-6, atol=1e-6)


def test_robust_jacobian_huge_joint_differences():
    dq, ds, J = linear_data(0, 30, 4, 8)
    fit = outcome(lambda: robust_jacobian(dq * 1e300, ds))
    assert fit is not None
    if fit.ok:
        np.testing.assert_allclose(fit.J * 1e300, J, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("estimator", ["bw", "ls"])
def test_robust_jacobian_overflowing_jacobian_is_not_ok(estimator):
    fit = outcome(lambda: robust_jacobian([[5.1e-308], [5.1e-308], [1.02e-307]],
                                          [[3542.0], [3542.0], [7084.0]], estimator))
    assert fit is not None
    assert not fit.ok or np.isfinite(fit.J).all(), (fit.status, fit.J)


def test_robust_jacobian_motionless_neighbourhood_is_rank_deficient():
    _, ds, _ = linear_data(0, 30, 4, 8)
    fit = outcome(lambda: robust_jacobian(np.zeros((30, 4)), ds))
    assert fit is not None and fit.status == "rank_deficient"


def test_robust_jacobian_refuses_complex():
    dq, ds, _ = linear_data(0, 10, 3, 6)
    raises_named(lambda: robust_jacobian(dq + 1j, ds), "dq")


# =============================================================================================
# VisualMotorDatabase.add / extend / estimate

grid_q = st.integers(-3, 3).map(lambda i: i * 0.1)  # coarse values: repeats are common


@FUZZ
@given(data=st.data(), N=st.integers(1, 4), M=st.integers(1, 6), B=st.integers(0, 40),
       repeat_tol=st.sampled_from([0.0, 1e-6, 0.05, 0.15, 1.0]),
       buffer_size=st.sampled_from([1, 3, 1024]))
def test_extend_is_a_loop_of_add_and_stores_no_repeats(data, N, M, B, repeat_tol, buffer_size):
    Q = data.draw(hnp.arrays(np.float64, (B, N), elements=grid_q | finite_floats), label="Q")
    S = data.draw(hnp.arrays(np.float64, (B, M), elements=finite_floats | st.just(np.nan)),
                  label="S")
    a = VisualMotorDatabase(N, M, repeat_tol=repeat_tol, buffer_size=buffer_size)
    b = VisualMotorDatabase(N, M, repeat_tol=repeat_tol, buffer_size=buffer_size)
    with no_hang():
        n_ext = a.extend(Q, S)
        added = [b.add(q, s) for q, s in zip(Q, S, strict=True)]
    assert n_ext == sum(added) == len(a) == len(b)
    np.testing.assert_array_equal(a.q, Q[np.array(added, dtype=bool)])
    np.testing.assert_array_equal(a.s, S[np.array(added, dtype=bool)])  # NaN where NaN
    np.testing.assert_array_equal(a.q, b.q)
    if len(a) > 1:
        gaps = np.abs(a.q[:, None, :] - a.q[None, :, :]).max(axis=-1)
        np.fill_diagonal(gaps, np.inf)
        assert gaps.min() > repeat_tol, "two stored samples repeat each other"
    # Every rejected row repeats a stored one.
    for q, ok in zip(Q, added, strict=True):
        if not ok:
            assert np.abs(a.q - q).max(axis=1).min() <= repeat_tol


@pytest.mark.parametrize("case", range(N_BAD))
@pytest.mark.parametrize("which", ["q", "s"])
def test_add_refuses_bad_readings_and_leaves_the_database_unchanged(case, which):
    db = VisualMotorDatabase(3, 4)
    db.extend([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], [[1.0, 2, 3, 4], [5.0, 6, 7, 8]])
    args = {"q": [0.5, 0.5, 0.5], "s": [1.0, 1.0, 1.0, 1.0]}
    args[which] = bad_arrays((3,) if which == "q" else (4,))[case]
    assert outcome(lambda: db.add(args["q"], args["s"]), which) is None
    assert len(db) == 2 and db.q.shape == (2, 3)


def test_none_entries_read_as_untracked():
    # An object array of None converts to NaN: refused in q, "not tracked" in s.
    db = VisualMotorDatabase(2, 4)
    raises_named(lambda: db.add(np.array([None, None]), [1.0, 2, 3, 4]), "q")
    assert db.add([0.0, 0.0], np.array([None] * 4))
    assert np.isnan(db.s).all()


def test_add_refuses_nan_and_inf_where_they_mean_nothing():
    db = VisualMotorDatabase(2, 4)
    raises_named(lambda: db.add([np.nan, 0.0], [1, 2, 3, 4]), "q")
    raises_named(lambda: db.add([np.inf, 0.0], [1, 2, 3, 4]), "q")
    raises_named(lambda: db.add([0.0, 0.0], [1, 2, np.inf, 4]), "s")
    raises_named(lambda: db.add([0.0, 0.0], [1, 2, 3, 4], occupied=1), "occupied")
    assert len(db) == 0
    assert db.add([0.0, 0.0], [np.nan] * 4)  # a reading with nothing tracked is a reading


@pytest.mark.parametrize(
    ("Q", "S", "name"),
    [
        ([], [], "Q"),  # shape (0,), not (0, N)
        ([0.0, 0.0], [1.0, 2, 3, 4], "Q"),
        (np.zeros((3, 2)), np.zeros((2, 4)), "S"),
        (np.zeros((3, 2)), np.zeros((3, 5)), "S"),
        (np.zeros((3, 3)), np.zeros((3, 4)), "Q"),
        ([[0.0, np.nan]], [[1.0, 2, 3, 4]], "Q"),
        ([[0.0, 0.0]], [[1.0, 2, -np.inf, 4]], "S"),
        ("Q", [[1.0, 2, 3, 4]], "Q"),
        ([[0.0, "a"]], [[1.0, 2, 3, 4]], "Q"),
        (np.zeros((2, 2), dtype=object), np.zeros((2, 4)), None),  # object zeros are numbers
    ],
)
def test_extend_refuses_bad_batches_and_changes_nothing(Q, S, name):
    db = VisualMotorDatabase(2, 4, fields={"occupied": 1})
    db.add([5.0, 5.0], [1.0, 1, 1, 1])
    if name is None:
        assert db.extend(Q, S) == 1  # the two zero rows repeat each other
        return
    raises_named(lambda: db.extend(Q, S), name)
    assert len(db) == 1


def test_extend_refuses_bad_field_values_and_changes_nothing():
    db = VisualMotorDatabase(2, 4, fields={"occupied": 1, "inlier": 2})
    Q, S = np.arange(6.0).reshape(3, 2), np.ones((3, 4))
    raises_named(lambda: db.extend(Q, S, occupied=[1, 0]), "occupied")
    raises_named(lambda: db.extend(Q, S, inlier=np.ones((3, 3))), "inlier")
    raises_named(lambda: db.extend(Q, S, inlier="yes"), "inlier")
    raises_named(lambda: db.extend(Q, S, unknown=np.ones(3)), "unknown")
    assert len(db) == 0
    assert db.extend(Q, S, occupied=[True, False, True]) == 3
    np.testing.assert_array_equal(db.field("occupied")[:, 0], [1.0, 0.0, 1.0])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_joints": 0, "n_features": 4}, "n_joints"),
        ({"n_joints": 2.0, "n_features": 4}, "n_joints"),
        ({"n_joints": "2", "n_features": 4}, "n_joints"),
        ({"n_joints": 2, "n_features": -4}, "n_features"),
        ({"n_joints": 2, "n_features": None}, "n_features"),
        ({"n_joints": 2, "n_features": 4, "repeat_tol": -1.0}, "repeat_tol"),
        ({"n_joints": 2, "n_features": 4, "repeat_tol": float("nan")}, "repeat_tol"),
        ({"n_joints": 2, "n_features": 4, "buffer_size": 0}, "buffer_size"),
        ({"n_joints": 2, "n_features": 4, "fields": ["occupied"]}, "fields"),
        ({"n_joints": 2, "n_features": 4, "fields": {"q": 1}}, "q"),
        ({"n_joints": 2, "n_features": 4, "fields": {"not valid": 1}}, "not valid"),
        ({"n_joints": 2, "n_features": 4, "fields": {"occ": 0}}, "occ"),
    ],
)
def test_database_settings_are_checked(kwargs, name):
    raises_named(lambda: VisualMotorDatabase(**kwargs), name)


@st.composite
def database_and_query(draw):
    N = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    P = draw(st.integers(1, 60))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["linear", "noise", "constant", "collinear"]))
    Q = rng.normal(size=(P, N)) * 0.1
    if kind == "collinear":
        Q = np.outer(np.linspace(-1, 1, P), rng.normal(size=N))
    if kind == "linear":
        S = 300 + Q @ rng.normal(size=(2 * m, N)).T * 100
    elif kind == "constant":
        S = np.full((P, 2 * m), 320.0)
    else:
        S = rng.uniform(0, 640, size=(P, 2 * m))
    S[rng.random(S.shape) < draw(st.sampled_from([0.0, 0.2, 0.6]))] = np.nan
    db = VisualMotorDatabase(N, 2 * m)
    db.extend(Q, S)
    far = draw(st.sampled_from([0.0, 1.0, 1e6]))
    q = rng.normal(size=N) * 0.1 + far
    s = draw(st.none() | st.just("reading"))
    if s == "reading":
        s = 300 + rng.normal(size=2 * m) * 50
        s[rng.random(2 * m) < 0.3] = np.nan
    return db, q, s


@FUZZ
@given(case=database_and_query(), k=st.integers(1, 200),
       estimator=st.sampled_from(ESTIMATOR_NAMES), pointwise=st.booleans())
def test_estimate_on_any_database_returns_a_usable_estimate_or_a_status(case, k, estimator,
                                                                        pointwise):
    db, q, s = case
    est = outcome(lambda: db.estimate(q, s, k=k, estimator=estimator, pointwise=pointwise))
    assert est is not None
    M, N = db.n_features, db.n_joints
    assert est.status in STATUSES
    assert est.J.shape == (M, N) and est.s.shape == (M,)
    assert est.outlier_points.shape == (M // 2,) and est.outlier_points.dtype == bool
    if est.ok:
        assert np.isfinite(est.J).all()
    else:
        assert np.isnan(est.J).any()
    if s is not None:
        kept = ~np.repeat(est.outlier_points, 2)
        # Points not labelled outliers keep the reading as it was.
        np.testing.assert_array_equal(est.s[kept], np.asarray(s)[kept])


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        (([0.0],), {}, "q"),
        (([0.0, np.nan],), {}, "q"),
        (("q",), {}, "q"),
        (([0.0, 0.0], [1.0, 2.0]), {}, "s"),
        (([0.0, 0.0], [1.0, 2.0, np.inf, 4.0]), {}, "s"),
        (([0.0, 0.0],), {"k": 0}, "k"),
        (([0.0, 0.0],), {"k": -3}, "k"),
        (([0.0, 0.0],), {"k": 2.5}, "k"),
        (([0.0, 0.0],), {"k": "10"}, "k"),
        (([0.0, 0.0],), {"k": None}, "k"),
        (([0.0, 0.0],), {"estimator": "lms"}, "estimator"),
        (([0.0, 0.0],), {"replacement": "mean"}, "replacement"),
        (([0.0, 0.0],), {"max_iter": 0}, "max_iter"),
        (([0.0, 0.0],), {"bogus": 1}, "bogus"),
    ],
)
def test_estimate_refuses_bad_arguments_naming_them(args, kwargs, name):
    rng = np.random.default_rng(0)
    db = VisualMotorDatabase(2, 4)
    db.extend(rng.normal(size=(30, 2)), rng.normal(size=(30, 4)))
    raises_named(lambda: db.estimate(*args, **kwargs), name)


def test_estimate_with_a_k_beyond_int64():
    rng = np.random.default_rng(0)
    db = VisualMotorDatabase(2, 4)
    db.extend(rng.normal(size=(30, 2)), rng.normal(size=(30, 4)))
    est = outcome(lambda: db.estimate([0.0, 0.0], k=10**30), "k")
    assert est is None or est.ok


def test_estimate_on_an_empty_database_is_a_status():
    db = VisualMotorDatabase(2, 4)
    est = outcome(lambda: db.estimate([0.0, 0.0]))
    assert est is not None and est.status == "too_few_neighbours"


def test_estimate_on_an_empty_database_with_a_reading_is_a_status():
    db = VisualMotorDatabase(2, 4)
    est = outcome(lambda: db.estimate([0.0, 0.0], [1.0, 2.0, 3.0, 4.0]))
    assert est is not None and est.status == "too_few_neighbours"


def test_neighbours_beyond_overflowing_distances_are_real_samples():
    db = VisualMotorDatabase(1, 2, buffer_size=1)  # buffer_size=1: the samples go to the tree
    db.extend([[0.0], [1e300], [1.0]], np.ones((3, 2)))
    idx, dist = db.neighbours([0.0], 3)
    assert set(idx.tolist()) <= {0, 1, 2}, idx
    idx_b, _ = db.neighbours_batch([[0.0]], 3)
    assert set(idx_b.ravel().tolist()) <= {0, 1, 2}, idx_b
    est = outcome(lambda: db.estimate([0.0], [1.0, 1.0], k=3))
    assert est is not None and est.status in STATUSES


def test_huge_joint_values_are_stored_and_found():
    db = VisualMotorDatabase(2, 2)
    assert db.extend([[1e300, 0.0], [-1e300, 0.0], [0.0, 1e308]], np.ones((3, 2))) == 3
    idx, dist = db.neighbours([1e300, 1.0], 1)
    assert idx.tolist() == [0] and dist.tolist() == [1.0]
    est = outcome(lambda: db.estimate([1e300, 0.5], [1.0, 1.0]))
    assert est is not None and est.status in STATUSES and est.J.shape == (2, 2)


# =============================================================================================
# estimate_tensor

_K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(axis_angle)
    if th == 0:
        return np.eye(3)
    k = axis_angle / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx


def three_views(seed: int, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Pixels of n points in general position in three views, and the cameras."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(2.0, 4.0, n), np.ones(n)]
    Ps = [_K @ np.eye(3, 4)]
    for _ in range(2):
        R = _rot(rng.normal(size=3) * 0.1)
        t = rng.normal(size=3) * 0.3
        Ps.append(_K @ np.c_[R, t])
    xs = []
    for P in Ps:
        h = X @ P.T
        xs.append(h[:, :2] / h[:, 2:])
    return xs, Ps


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(7, 30), n_nan=st.integers(0, 5),
       ransac=st.booleans())
def test_estimate_tensor_recovers_the_cameras_tensor(seed, n, n_nan, ransac):
    xs, Ps = three_views(seed, n + n_nan)
    rng = np.random.default_rng(seed)
    for i in rng.choice(n + n_nan, n_nan, replace=False):  # untracked in one view
        xs[rng.integers(3)][i] = np.nan
    fit = outcome(lambda: estimate_tensor_full(*xs, ransac=ransac, rng=seed, max_trials=200))
    assert fit is not None
    assert fit.status == "ok", fit.status
    T0 = tensor_from_cameras(*Ps)
    T0 = T0 / np.linalg.norm(T0)
    err = min(np.abs(fit.T - T0).max(), np.abs(fit.T + T0).max())
    assert err < 1e-6
    assert fit.n_inliers == n


triplet_floats = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False) | st.just(np.nan)


@FUZZ
@given(data=st.data(), n=st.integers(0, 25), ransac=st.booleans(),
       scale=st.sampled_from([1.0, 1e-300, 1e150, 1e300]))
def test_estimate_tensor_any_triplets_give_a_tensor_or_a_status(data, n, ransac, scale):
    xs = [data.draw(hnp.arrays(np.float64, (n, 2), elements=triplet_floats), label=f"x{i}")
          * scale for i in (1, 2, 3)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        xs = [np.where(np.isinf(x), np.nan, x) for x in xs]
    fit = outcome(lambda: estimate_tensor_full(*xs, ransac=ransac, rng=0, max_trials=30))
    assert fit is not None
    assert fit.status in TENSOR_STATUSES
    assert fit.T.shape == (3, 3, 3) and fit.inliers.shape == (n,)
    if fit.ok:
        assert np.isfinite(fit.T).all() and abs(np.linalg.norm(fit.T) - 1) < 1e-9
        assert fit.n_inliers >= 7
    else:
        assert np.isnan(fit.T).all()
    short = outcome(lambda: estimate_tensor(*xs, ransac=ransac, rng=0, max_trials=30),
                    fit.status)
    assert (short is not None) == fit.ok  # the short form raises exactly when it fails
    if fit.ok:
        np.testing.assert_array_equal(short, fit.T)


@pytest.mark.parametrize("case", range(N_BAD))
@pytest.mark.parametrize("which", ["x1", "x2", "x3"])
def test_estimate_tensor_refuses_non_arrays_naming_them(case, which):
    xs, _ = three_views(0, 8)
    args = dict(zip(["x1", "x2", "x3"], xs, strict=True))
    args[which] = bad_arrays((8, 2))[case]
    raises_named(lambda: estimate_tensor_full(**args), which)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"threshold": 0.0}, "threshold"),
        ({"threshold": float("nan")}, "threshold"),
        ({"threshold": "2"}, "threshold"),
        ({"max_trials": 0}, "max_trials"),
        ({"max_trials": 10.0}, "max_trials"),
        ({"confidence": 1.0}, "confidence"),
        ({"confidence": 0.0}, "confidence"),
        ({"confidence": -0.5}, "confidence"),
        ({"rng": "seed"}, "rng"),
        ({"rng": 1.5}, "rng"),
    ],
)
def test_estimate_tensor_refuses_bad_settings_naming_them(kwargs, name):
    xs, _ = three_views(0, 10)
    raises_named(lambda: estimate_tensor_full(*xs, ransac=True, **kwargs), name)


# =============================================================================================
# load_scenario with overrides

BASE = "broyden_wam4"


def _leaves(schema: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """Dotted keys of every typed leaf of SCHEMA, with its default."""
    out = []
    for k, v in schema.items():
        if not k:
            continue
        key = f"{prefix}{k}"
        if key in ("robot.locked_joints", "experiment", "obstacles"):
            continue  # open tables and the list of tables: tested on their own
        if isinstance(v, dict):
            out += _leaves(v, key + ".")
        else:
            out.append((key, v))
    return out


LEAVES = _leaves(SCHEMA)

toml_bare_keys = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True)
toml_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 5e-324]),
    # Control characters have no raw form in a TOML string; the rest of Unicode does.
    st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=8),
    st.dates(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.lists(inner, max_size=3)
    | st.dictionaries(toml_bare_keys, inner, max_size=2),
    max_leaves=6,
)


def to_toml(v: Any) -> str:
    """A Python value as a TOML value (the syntax of ``--set key=value``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's escapes are TOML's
    if isinstance(v, dt.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(to_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {to_toml(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)  # pragma: no cover


def fits(value: Any, default: Any) -> bool:
    """Whether a parsed TOML value has the scenario type of ``default``."""
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, list):
        item = default[0] if default else 0.0
        return isinstance(value, list) and all(fits(x, item) for x in value)
    return False  # pragma: no cover


def _get(cfg: dict, key: str) -> Any:
    for part in key.split("."):
        cfg = cfg[part]
    return cfg


@FUZZ
@given(leaf=st.sampled_from(LEAVES), value=toml_values)
def test_override_of_any_type_is_taken_or_refused_naming_the_key(leaf, value):
    key, default = leaf
    cfg = outcome(lambda: load_scenario(BASE, [f"{key}={to_toml(value)}"]), key,
                  errors=(ScenarioError,))
    # kind must also name a runner.
    expect = fits(value, default) and (key != "kind" or value in RUNNERS)
    assert (cfg is not None) == expect, f"{key}={to_toml(value)}"
    if cfg is not None:
        got = _get(cfg, key)
        assert fits(got, default)
        if isinstance(default, float):
            assert isinstance(got, float)  # integers are widened
            assert got == float(value) or (math.isnan(got) and math.isnan(value))


@FUZZ
@given(key=st.lists(toml_bare_keys, min_size=1, max_size=3).map(".".join),
       value=toml_scalars)
def test_unknown_keys_are_refused_naming_them(key, value):
    known = {k for k, _ in LEAVES} | set(SCHEMA)
    assume(key not in known and key.split(".")[0] not in ("experiment",))
    assume(not key.startswith("robot.locked_joints."))
    cfg = outcome(lambda: load_scenario(BASE, [f"{key}={to_toml(value)}"]),
                  *key.split("."), errors=(ScenarioError,))
    if cfg is not None:
        # Only a prefix that is a whole leaf could make sense of it, and no leaf takes subkeys.
        raise AssertionError(f"unknown key {key!r} was accepted")


@FUZZ
@given(text=st.text(max_size=40))
def test_any_override_text_is_taken_or_refused(text):
    cfg = outcome(lambda: load_scenario(BASE, [text]), "", errors=(ScenarioError,))
    if cfg is not None:
        assert "=" in text


@FUZZ
@given(leaf=st.sampled_from(LEAVES), value=st.one_of(
    st.none(), st.builds(object), st.just(np.float64(1.5)), st.just(np.int64(3)),
    st.just(np.zeros(3)), st.just((1.0, 2.0)), st.just(b"bytes"), st.just(1 + 2j),
    st.just(float("nan")), st.just({"x": 1})))
def test_mapping_overrides_with_python_values(leaf, value):
    key, default = leaf
    cfg = outcome(lambda: load_scenario(BASE, {key: value}), key, errors=(ScenarioError,))
    if cfg is not None:
        assert fits(_get(cfg, key), default)


def test_open_tables_check_their_values():
    cfg = load_scenario(BASE, ["robot.locked_joints={wam_j3=0.5}"])
    assert cfg["robot"]["locked_joints"] == {"wam_j3": 0.5}
    raises_named(lambda: load_scenario(BASE, ["robot.locked_joints={wam_j3='a'}"]),
                 "robot.locked_joints.wam_j3", errors=(ScenarioError,))
    raises_named(lambda: load_scenario(BASE, ["obstacles=[{size='big'}]"]),
                 "obstacles[0].size", errors=(ScenarioError,))
    raises_named(lambda: load_scenario(BASE, ["obstacles=[1, 2]"]), "obstacles",
                 errors=(ScenarioError,))
    raises_named(lambda: load_scenario(BASE, ["camera=3"]), "camera", errors=(ScenarioError,))
    raises_named(lambda: load_scenario(BASE, ["kind='planner9000'"]), "kind",
                 errors=(ScenarioError,))


@pytest.mark.parametrize("overrides", [None, 3, [3], [None], {1: 2.0}])
def test_overrides_of_the_wrong_container_type(overrides):
    raises_named(lambda: load_scenario(BASE, overrides), "override", errors=(ScenarioError,))


@pytest.mark.parametrize("name", [None, 3, 2.5])
def test_scenario_name_of_the_wrong_type(name):
    raises_named(lambda: load_scenario(name), "scenario", errors=(ScenarioError,))


def test_build_world_refuses_bad_values_naming_them():
    from uvsopt.sim.setup import build_world

    for item, name in [("camera.fx=nan", "camera.fx"), ("camera.fx=-600.0", "camera.fx"),
                       ("camera.width=0", "camera.width"), ("tracker.noise_px=-1.0", "noise_px"),
                       ("robot.start=[0.0,0.0]", "robot.start"),
                       ("robot.start=[1e300,0,0,0]", "robot.start"),
                       ("target.center=[0,0]", "target.center"),
                       ("camera.mount_link='nope'", "camera.mount_link"),
                       ("tracker.outlier_rate=2.0", "outlier_rate")]:
        cfg = load_scenario(BASE, [item])
        raises_named(lambda cfg=cfg: build_world(cfg), name)


def test_every_documented_error_is_a_uvsopt_error():
    # The contract's error set: a caller may catch UvsoptError or the built-in.
    for e in (InputError, InputTypeError, ScenarioError):
        assert issubclass(e, UvsoptError)
    assert issubclass(InputError, ValueError) and issubclass(InputTypeError, TypeError)
