"""Tests of the QP servo step: closed forms, exactly linear visual-motor maps, infeasibility."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from uvsopt.constraints import fov_margins, polygon_signed_distance
from uvsopt.control.qp import SOLVERS, QPServo, QPSettings, QPStepResult
from uvsopt.errors import InputError, InputTypeError, SolverError

SIZE = (640, 480)


def _loads(solver: str) -> bool:
    try:
        QPServo(1, 2, [-1.0], [1.0], SIZE, settings=QPSettings(solver=solver))
    except SolverError:
        return False
    return True


LOADED = [name for name in SOLVERS if _loads(name)]


def test_qpoases_and_osqp_load_in_this_casadi_wheel() -> None:
    assert "qpoases" in LOADED and "osqp" in LOADED


def test_construction_and_steps_print_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    servo = QPServo(2, 2, [-1, -1], [1, 1], SIZE)  # qpOASES prints a banner unless caught
    servo.step(np.zeros(2), [320.0, 240.0], [330.0, 240.0], 100 * np.eye(2))
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def _random_problem(seed: int, n_joints: int = 4, n_points: int = 4):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    J = rng.normal(0.0, 300.0, (2 * n_points, n_joints))
    s = np.column_stack([rng.uniform(150, 490, n_points), rng.uniform(150, 330, n_points)])
    return rng, J, s.ravel()


# -------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("solver", LOADED)
def test_unconstrained_step_is_the_damped_least_squares_solution(solver: str) -> None:
    rng, J, s = _random_problem(0)
    s_goal = s + rng.normal(0.0, 3.0, s.size)  # small error: no bound is reached
    st_ = QPSettings(solver=solver)
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE, settings=st_)
    res = servo.step(np.zeros(4), s, s_goal, J)
    expected = -st_.lam * np.linalg.solve(J.T @ J + st_.mu * np.eye(4), J.T @ (s - s_goal))
    assert res.status == "ok"
    assert not res.engaged.any() and not res.bound_active.any()
    np.testing.assert_allclose(res.dq, expected, atol=1e-6)
    np.testing.assert_allclose(res.slack, 0.0, atol=1e-6)
    r = J @ res.dq + st_.lam * (s - s_goal)
    assert res.objective == pytest.approx(r @ r + st_.mu * res.dq @ res.dq, rel=1e-6)


def test_small_damping_gives_the_pseudo_inverse_law() -> None:
    rng, J, s = _random_problem(1)
    s_goal = s + rng.normal(0.0, 3.0, s.size)
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE, settings=QPSettings(mu=1e-6))
    res = servo.step(np.zeros(4), s, s_goal, J)
    np.testing.assert_allclose(res.dq, -0.3 * np.linalg.pinv(J) @ (s - s_goal), atol=1e-6)


def test_joint_centering_term_closed_form() -> None:
    _, J, s = _random_problem(2)
    lower, upper = np.array([-1.0, -2.0, -1.0, 0.0]), np.array([1.0, 2.0, 3.0, 2.0])
    q = np.array([0.3, -0.5, 1.5, 0.2])
    st_ = QPSettings(centering_weight=5e3)
    servo = QPServo(4, 8, lower, upper, SIZE, settings=st_)
    res = servo.step(q, s, s, J)  # no image error: only the secondary objective acts
    W = np.diag(st_.centering_weight / ((upper - lower) / 2) ** 2)
    expected = -np.linalg.solve(J.T @ J + st_.mu * np.eye(4) + W, W @ (q - (lower + upper) / 2))
    assert np.abs(expected).max() < st_.dq_max
    np.testing.assert_allclose(res.dq, expected, atol=1e-8)


# -------------------------------------------------------------------------- joint limits


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-1.0, 1.0), st.floats(0.0, 500.0))
def test_joint_limits_and_step_limits_are_never_exceeded(seed: int, q0: float, err: float) -> None:
    rng, J, s = _random_problem(seed, n_joints=3, n_points=2)
    lower, upper = np.array([-1.0, -0.5, -2.0]), np.array([1.0, 0.5, 0.0])
    q = lower + (upper - lower) * (q0 + 1.0) / 2.0 + rng.normal(0.0, 0.02, 3)
    q = np.clip(q, lower, upper)  # the arm cannot be outside its hard limits
    st_ = QPSettings(dq_max=(0.05, 0.02, 0.1))
    servo = QPServo(3, 4, lower, upper, SIZE, settings=st_)
    res = servo.step(q, s, s + rng.normal(0.0, err + 1e-9, s.size), J)
    dq_max = np.array(st_.dq_max)
    assert res.status in ("ok", "soft")
    assert (np.abs(res.dq) <= dq_max + 1e-12).all()
    lo, hi = lower + st_.joint_margin, upper - st_.joint_margin
    # inside the shrunk limits: stay inside; in the margin band: move back as fast as allowed
    assert (q + res.dq >= np.minimum(lo, q + dq_max) - 1e-12).all()
    assert (q + res.dq <= np.maximum(hi, q - dq_max) + 1e-12).all()


def test_a_joint_driven_at_its_limit_stops_there() -> None:
    J = np.array([[200.0], [0.0]])
    servo = QPServo(1, 2, [-1.0], [0.2], SIZE)
    q = np.zeros(1)
    for _ in range(30):
        s = np.array([320.0, 240.0]) + J @ q
        res = servo.step(q, s, [420.0, 240.0], J)  # needs q = 0.5, beyond 0.2 - 0.05
        q = q + res.dq
        assert q[0] <= 0.15 + 1e-12
    assert q[0] == pytest.approx(0.15) and res.bound_active[0]


def test_a_joint_at_its_hard_limit_moves_back_at_the_step_limit() -> None:
    # q = lower is 0.05 rad inside the margin band; the step limit 0.02 rad is all it may move
    J = np.array([[200.0, 0.0], [0.0, 200.0]])
    servo = QPServo(2, 2, [-1.0, -1.0], [1.0, 1.0], SIZE, settings=QPSettings(dq_max=0.02))
    res = servo.step([-1.0, 0.0], [320.0, 240.0], [0.0, 240.0], J)  # the goal pulls further out
    assert res.status == "ok"
    assert res.dq[0] == pytest.approx(0.02, abs=1e-12) and res.bound_active[0]


# -------------------------------------------------- image constraints on linear maps


def _servo_linear(servo, J, s0, s_goal, steps, J_o=None, so0=None, law="qp"):  # noqa: ANN001, ANN202
    """Close the loop on the exactly linear map s = s0 + J q (obstacle: so = so0 + J_o q)."""
    q = np.zeros(J.shape[1])
    trace = []
    for _ in range(steps):
        s = s0 + J @ q
        obstacles = {} if so0 is None else {
            "s_obstacles": [so0 + J_o @ q], "J_obstacles": [J_o]
        }
        if law == "qp":
            res = servo.step(q, s, s_goal, J, **obstacles)
            dq = res.dq
        else:  # the unconstrained pseudo-inverse law of docs/method.md §1, clipped the same way
            res = None
            dq = np.clip(-0.3 * np.linalg.pinv(J) @ (s - s_goal), -0.05, 0.05)
        trace.append((q.copy(), s, res))
        q = q + dq
    trace.append((q.copy(), s0 + J @ q, None))
    return trace


TRANSLATION = np.array([[200.0, 0.0], [0.0, 200.0], [200.0, 0.0], [0.0, 200.0]])


def test_a_point_near_the_border_is_kept_inside() -> None:
    s0 = np.array([60.0, 240.0, 260.0, 240.0])
    s_goal = s0 - [150.0, 0.0, 150.0, 0.0]  # would put point 0 at u = -90
    servo = QPServo(2, 4, [-3, -3], [3, 3], SIZE)
    trace = _servo_linear(servo, TRANSLATION, s0, s_goal, 60)
    u0 = np.array([s[0] for _, s, _ in trace])
    assert u0.min() >= 10.0 - 1e-6
    assert u0[-1] == pytest.approx(10.0, abs=0.5)
    last = trace[-2][2]
    i = last.constraint_names.index("fov:p0:left")
    assert last.engaged[i] and last.active[i] and last.status == "ok"
    # the direct law, on the same map, loses the point out of the image
    direct = _servo_linear(servo, TRANSLATION, s0, s_goal, 60, law="pinv")
    assert min(s[0] for _, s, _ in direct) < 0.0


SQUARE_OBSTACLE = np.array([300.0, 200.0, 400.0, 200.0, 400.0, 280.0, 300.0, 280.0])


def test_a_point_approaching_a_polygon_is_stopped_at_the_margin() -> None:
    J = 200.0 * np.eye(2)
    s0, s_goal = np.array([100.0, 240.0]), np.array([350.0, 240.0])  # goal inside the square
    servo = QPServo(2, 2, [-3, -3], [3, 3], SIZE, obstacle_sizes=(4,))
    trace = _servo_linear(servo, J, s0, s_goal, 80, np.zeros((8, 2)), SQUARE_OBSTACLE)
    d = np.array(
        [polygon_signed_distance(s[None], SQUARE_OBSTACLE.reshape(4, 2)).d[0] for _, s, _ in trace]
    )
    assert d.min() >= 10.0 - 1e-6
    assert d[-1] == pytest.approx(10.0, abs=0.5)
    assert trace[-2][2].active[trace[-2][2].constraint_names.index("vov:o0:p0")]
    direct = _servo_linear(servo, J, s0, s_goal, 80, law="pinv")
    assert min(
        polygon_signed_distance(s[None], SQUARE_OBSTACLE.reshape(4, 2)).d[0] for _, s, _ in direct
    ) < 0.0


def test_a_moving_obstacle_is_linearised_with_its_own_jacobian() -> None:
    # the target moves right with q0, the obstacle (a line, occupied side to the right) moves
    # left with q0: the margin closes twice as fast as the target alone moves
    J = 200.0 * np.eye(2)
    J_o = np.array([[-200.0, 0.0], [0.0, 0.0], [-200.0, 0.0], [0.0, 0.0]])
    line = np.array([400.0, 100.0, 400.0, 400.0])  # o1 -> o2 downwards: occupied side u > 400
    s0, s_goal = np.array([200.0, 240.0]), np.array([500.0, 240.0])
    servo = QPServo(2, 2, [-3, -3], [3, 3], SIZE, obstacle_sizes=(2,))
    trace = _servo_linear(servo, J, s0, s_goal, 60, J_o, line)
    d = [
        polygon_signed_distance(s[None], (line + J_o @ q).reshape(2, 2)).d[0]
        for q, s, _ in trace
    ]
    assert min(d) >= 10.0 - 1e-6 and d[-1] == pytest.approx(10.0, abs=0.5)


# ----------------------------------------------------------------------- infeasibility


def test_conflicting_constraints_give_soft_status_with_positive_slack() -> None:
    # two points 5 px from opposite borders move together: both cannot recover
    s = np.array([5.0, 240.0, 635.0, 240.0])
    servo = QPServo(2, 4, [-3, -3], [3, 3], SIZE)
    res = servo.step(np.zeros(2), s, s, TRANSLATION)
    assert res.status == "soft"
    left, right = (res.constraint_names.index(n) for n in ("fov:p0:left", "fov:p1:right"))
    # symmetric: each damper asks for 0.5 * (10 - 5) = 2.5 px of recovery, neither gets any
    np.testing.assert_allclose(res.slack[[left, right]], [2.5, 2.5], atol=1e-4)
    assert np.isfinite(res.dq).all() and np.abs(res.dq).max() < 1e-4


def test_solver_failure_is_a_safe_stop() -> None:
    s = np.array([5.0, 240.0, 635.0, 240.0])
    bad = QPSettings(solver="osqp", solver_options={"osqp": {"max_iter": 1, "polishing": False}})
    servo = QPServo(2, 4, [-3, -3], [3, 3], SIZE, settings=bad)
    res = servo.step(np.zeros(2), s, s + 50.0, TRANSLATION)
    assert res.status == "solver_failed"
    np.testing.assert_array_equal(res.dq, 0.0)
    assert isinstance(res, QPStepResult) and res.solver == "osqp"


def test_no_tracked_points_is_a_safe_stop() -> None:
    servo = QPServo(2, 4, [-3, -3], [3, 3], SIZE)
    res = servo.step(np.zeros(2), np.full(4, np.nan), np.zeros(4), TRANSLATION)
    assert res.status == "no_tracked_points"
    np.testing.assert_array_equal(res.dq, 0.0)


def test_bad_solver_options_raise_solver_error() -> None:
    with pytest.raises(SolverError, match="osqp"):
        QPServo(1, 2, [-1.0], [1.0], SIZE,
                settings=QPSettings(solver="osqp", solver_options={"osqp": {"no_such": 1}}))


# ---------------------------------------------------------------------- solver agreement


def _constrained_problem():  # noqa: ANN202
    """Points near the left border, the bottom border and a triangle, all driven toward them."""
    rng = np.random.default_rng(7)
    J = rng.normal(0.0, 100.0, (8, 4))
    J[:, 0], J[:, 1] = np.tile([200.0, 0.0], 4), np.tile([0.0, 200.0], 4)
    s = np.array([25.0, 100.0, 300.0, 250.0, 320.0, 460.0, 400.0, 120.0])
    s_goal = s + np.tile([-60.0, 60.0], 4)
    triangle = np.array([365.0, 140.0, 400.0, 160.0, 345.0, 190.0])
    return J, s, s_goal, triangle, rng.normal(0.0, 100.0, (6, 4))


@pytest.mark.parametrize("solver", LOADED)
def test_every_solver_gives_the_same_step(solver: str) -> None:
    J, s, s_goal, tri, J_o = _constrained_problem()
    kw = {"s_obstacles": [tri], "J_obstacles": [J_o]}
    ref = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,)).step(
        np.zeros(4), s, s_goal, J, **kw
    )
    assert ref.active.sum() >= 2  # the comparison is about a constrained solution
    servo = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,),
                    settings=QPSettings(solver=solver))
    for _ in range(3):  # warm-started re-solves give the same answer too
        res = servo.step(np.zeros(4), s, s_goal, J, **kw)
        assert res.status == ref.status
        np.testing.assert_allclose(res.dq, ref.dq, atol=1e-6)
        np.testing.assert_allclose(res.slack, ref.slack, atol=1e-5)


def _dampers_by_hand(
    s: np.ndarray, tri: np.ndarray, J: np.ndarray, J_o: np.ndarray, xi: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The damper rows of the constrained problem written out independently of the QP:
    gradients G (c, N), margins m (c,), which are engaged (below 40 px) and their bounds b."""
    fov = fov_margins(s, SIZE)
    occ = polygon_signed_distance(s.reshape(4, 2), tri.reshape(3, 2))
    G = np.vstack([
        fov.grad @ J,
        occ.grad_points[:, :1] * J[0::2] + occ.grad_points[:, 1:] * J[1::2]
        + occ.grad_polygon.reshape(4, 6) @ J_o,
    ])
    m = np.r_[fov.values, occ.d]
    return G, m, m < 40.0, -xi * (m - 10.0) / (40.0 - 10.0)


def test_constrained_step_matches_an_independent_slsqp_solution() -> None:
    # The same problem written from the module's equations, solved by scipy's SLSQP with the
    # engaged dampers as hard constraints (the slack is zero when they can all be met).
    J, s, s_goal, tri, J_o = _constrained_problem()
    st_ = QPSettings()
    res = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,)).step(
        np.zeros(4), s, s_goal, J, s_obstacles=[tri], J_obstacles=[J_o]
    )
    assert res.status == "ok"
    G, m, on, b = _dampers_by_hand(s, tri, J, J_o, st_.xi)
    e = s - s_goal

    def cost(dq: np.ndarray) -> float:
        r = J @ dq + st_.lam * e
        return float(r @ r + st_.mu * dq @ dq) / 1e3

    sol = minimize(
        cost, np.zeros(4),
        jac=lambda dq: (2 * J.T @ (J @ dq + st_.lam * e) + 2 * st_.mu * dq) / 1e3,
        bounds=[(-0.05, 0.05)] * 4, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500},
        constraints=[{"type": "ineq", "fun": lambda dq: G[on] @ dq - b[on],
                      "jac": lambda dq: G[on]}],
    )
    assert sol.success
    np.testing.assert_allclose(res.dq, sol.x, atol=1e-6)
    np.testing.assert_array_equal(res.engaged, on)


# ----------------------------------------------------------------------------- bad input


def _servo() -> QPServo:
    return QPServo(2, 4, [-1, -1], [1, 1], SIZE, obstacle_sizes=(3,))


_OK = {"q": np.zeros(2), "s": np.full(4, 100.0), "s_goal": np.full(4, 100.0),
       "J": np.ones((4, 2)), "s_obstacles": [np.arange(6.0)], "J_obstacles": [np.ones((6, 2))]}


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"q": np.zeros(3)}, InputError, r"q must have shape \(2,\)"),
        ({"s": np.zeros(5)}, InputError, r"s must have shape \(4,\)"),
        ({"s": np.array([1.0, np.nan, 2.0, 3.0])}, InputError, r"points \[0\].*replace"),
        ({"s_goal": np.array([1.0, np.nan, 2.0, 3.0])}, InputError, "s_goal must not"),
        ({"J": np.ones((2, 4))}, InputError, r"J must have shape \(4, 2\)"),
        ({"s_obstacles": []}, InputError, "s_obstacles must hold 1"),
        ({"s_obstacles": [np.zeros(4)]}, InputError, r"s_obstacles\[0\] must have shape \(6,\)"),
        ({"s_obstacles": [np.full(6, np.nan)]}, InputError, r"s_obstacles\[0\] must not"),
        ({"J_obstacles": [np.ones((6, 3))]}, InputError, r"J_obstacles\[0\].*\(6, 2\)"),
        ({"J_obstacles": 3}, InputTypeError, "J_obstacles must be a sequence"),
    ],
)
def test_bad_step_input_names_the_argument(change: dict, error: type, match: str) -> None:
    args = {**_OK, **change}
    with pytest.raises(error, match=match):
        _servo().step(args["q"], args["s"], args["s_goal"], args["J"],
                      s_obstacles=args["s_obstacles"], J_obstacles=args["J_obstacles"])


def test_coincident_line_points_are_rejected() -> None:
    servo = QPServo(2, 2, [-1, -1], [1, 1], SIZE, obstacle_sizes=(2,))
    with pytest.raises(InputError, match="coincide"):
        servo.step(np.zeros(2), [1.0, 2.0], [1.0, 2.0], np.eye(2),
                   s_obstacles=[[5.0, 5.0, 5.0, 5.0]], J_obstacles=[np.zeros((4, 2))])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"xi": 40.0}, InputError, "xi must be <="),
        ({"influence_fov": 10.0}, InputError, "influence_fov must be > zeta_fov"),
        ({"solver": "gurobi"}, InputError, "solver must be one of"),
        ({"lam": 0.0}, InputError, "lam must be > 0"),
        ({"mu": -1.0}, InputError, "mu must be > 0"),
        ({"dq_max": (0.1, -0.1)}, InputError, "dq_max"),
        ({"solver_options": 3}, InputTypeError, "solver_options"),
    ],
)
def test_bad_settings_name_the_setting(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        QPSettings(**kwargs)


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        ((2, 3, [-1, -1], [1, 1], SIZE), {}, "n_features must be even"),
        ((2, 4, [-1, -1], [1, -1], SIZE), {}, "q_upper - q_lower must exceed"),
        ((2, 4, [-1, -1, 0], [1, 1], SIZE), {}, r"q_lower must have shape \(2,\)"),
        ((2, 4, [-1, -1], [1, 1], (640, 0)), {}, "image_size"),
        ((2, 4, [-1, -1], [1, 1], SIZE), {"obstacle_sizes": (1,)}, r"obstacle_sizes\[0\]"),
        ((2, 4, [-1, -1], [1, 1], SIZE), {"settings": QPSettings(dq_max=(0.1,) * 3)}, "dq_max"),
    ],
)
def test_bad_construction_names_the_argument(args: tuple, kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        QPServo(*args, **kwargs)


# ------------------------------------------------------------------------ robust dampers


def test_robust_dampers_match_an_independent_slsqp_solution() -> None:
    # The robust counterpart G dq - r ||dq||_1 >= b of every engaged damper, from the module's
    # equations, with ||dq||_1 = sum a, a >= |dq| (cost mu a^2), solved by scipy's SLSQP.
    J, s, s_goal, tri, J_o = _constrained_problem()
    st_ = QPSettings(prediction_tol_px=1.0)
    servo = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,), settings=st_)
    r = np.full(len(servo.constraint_names), 300.0)
    res = servo.step(np.zeros(4), s, s_goal, J, s_obstacles=[tri], J_obstacles=[J_o],
                     gradient_error=r)
    G, m, on, b = _dampers_by_hand(s, tri, J, J_o, st_.xi)
    e = s - s_goal

    def cost(x: np.ndarray) -> float:
        res_ = J @ x[:4] + st_.lam * e
        return float(res_ @ res_ + st_.mu * (x @ x)) / 1e3

    cons = [{"type": "ineq", "fun": lambda x: G[on] @ x[:4] - 300.0 * x[4:].sum() - b[on]},
            {"type": "ineq", "fun": lambda x: x[4:] - x[:4]},
            {"type": "ineq", "fun": lambda x: x[4:] + x[:4]}]
    best = minimize(cost, np.zeros(8), bounds=[(-0.05, 0.05)] * 4 + [(0.0, 0.05)] * 4,
                    method="SLSQP", constraints=cons, options={"ftol": 1e-15, "maxiter": 1000})
    # (SLSQP may end on "positive directional derivative" at this nonsmooth-looking optimum:
    # judged by its point, which must be feasible and no better than the QP's.)
    assert res.status == "ok"
    assert min(c["fun"](best.x).min() for c in cons) > -1e-8
    x_qp = np.r_[res.dq, np.abs(res.dq)]
    assert cost(x_qp) <= best.fun + 1e-9
    np.testing.assert_allclose(res.dq, best.x[:4], atol=1e-5)
    np.testing.assert_allclose(res.tightening[on], 300.0 * np.abs(res.dq).sum(), rtol=1e-9)
    assert (res.tightening[~on] == 0).all()
    # The tightening is real: the nominal step differs and violates a robust constraint.
    nominal = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,)).step(
        np.zeros(4), s, s_goal, J, s_obstacles=[tri], J_obstacles=[J_o])
    assert (G[on] @ nominal.dq - 300.0 * np.abs(nominal.dq).sum() - b[on]).min() < -1e-3


def test_robust_dampers_with_zero_gradient_error_are_the_nominal_step() -> None:
    J, s, s_goal, tri, J_o = _constrained_problem()
    kw = {"s_obstacles": [tri], "J_obstacles": [J_o]}
    nominal = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,)).step(
        np.zeros(4), s, s_goal, J, **kw)
    robust = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,),
                     settings=QPSettings(prediction_tol_px=1.0)).step(
        np.zeros(4), s, s_goal, J, **kw)  # gradient_error omitted: zeros
    # Only the a-variables' tiny cost mu |dq|^2 separates the two problems.
    np.testing.assert_allclose(robust.dq, nominal.dq, atol=1e-4)
    assert (robust.tightening == 0).all()


@pytest.mark.parametrize(
    ("settings_", "r", "match"),
    [(QPSettings(), np.zeros(20), "prediction_tol_px"),
     (QPSettings(prediction_tol_px=1.0), np.zeros(19), r"gradient_error must have shape"),
     (QPSettings(prediction_tol_px=1.0), -np.ones(20), "gradient_error must be >= 0")],
)
def test_bad_gradient_error_names_the_argument(settings_, r, match) -> None:
    J, s, s_goal, tri, J_o = _constrained_problem()
    servo = QPServo(4, 8, -np.ones(4), np.ones(4), SIZE, obstacle_sizes=(3,), settings=settings_)
    with pytest.raises(InputError, match=match):
        servo.step(np.zeros(4), s, s_goal, J, s_obstacles=[tri], J_obstacles=[J_o],
                   gradient_error=r)
