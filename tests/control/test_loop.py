"""The closed loop on systems with known answers: a linear visual-motor map."""

import numpy as np
import pytest

from uvsopt.control.law import image_error_rms, uvs_step
from uvsopt.control.loop import (
    Arm,
    BroydenSource,
    Camera,
    LoopSettings,
    MemorySource,
    orthogonal_motions,
    pinv_law,
    run_servo,
)
from uvsopt.errors import InputError, InputTypeError


class LinearSystem:
    """s = A q + b: an arm and a camera whose visual-motor map is exactly linear."""

    def __init__(self, A, b, q0, noise=0.0, seed=0):
        self.A, self.b, self.q = A, b, np.array(q0, float)
        self.noise, self.rng = noise, np.random.default_rng(seed)

    def read_joints(self):
        return self.q.copy()

    def command(self, dq):
        self.q = self.q + dq

    def read_features(self):
        return self.A @ self.q + self.b + self.rng.normal(0, self.noise, len(self.b)) * (
            self.noise > 0)


@pytest.fixture
def linear():
    rng = np.random.default_rng(3)
    A = rng.normal(0, 300, (8, 4))
    return LinearSystem(A, rng.uniform(100, 500, 8), np.zeros(4)), A


def test_protocols_are_satisfied_by_a_plain_object(linear):
    system, _ = linear
    assert isinstance(system, Arm) and isinstance(system, Camera)


def test_orthogonal_motions_recover_linear_map_exactly(linear):
    system, A = linear
    J = orthogonal_motions(system, system, delta=0.01)
    np.testing.assert_allclose(J, A, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(system.q, 0.0, atol=1e-15)  # moved back


def test_uvs_step_with_true_jacobian_is_exact_newton_step(linear):
    _, A = linear
    q_goal = np.array([0.1, -0.2, 0.05, 0.3])
    s = np.zeros(8) + 7.0
    s_goal = s + A @ q_goal
    dq = uvs_step(A, s, s_goal, gain=1.0)
    np.testing.assert_allclose(dq, q_goal, atol=1e-10)


def test_uvs_step_skips_untracked_rows_and_caps_step(linear):
    _, A = linear
    e_goal = A @ np.array([0.1, -0.2, 0.05, 0.3])
    s = np.full(8, 7.0)
    s[:2] = np.nan  # point 1 lost: 6 rows still determine the 4 joints
    dq = uvs_step(A, s, np.full(8, 7.0) + e_goal, gain=1.0)
    np.testing.assert_allclose(dq, [0.1, -0.2, 0.05, 0.3], atol=1e-10)
    capped = uvs_step(A, s, np.full(8, 7.0) + e_goal, gain=1.0, max_step=0.01)
    assert np.max(np.abs(capped)) == pytest.approx(0.01)
    np.testing.assert_allclose(capped / np.linalg.norm(capped), dq / np.linalg.norm(dq))


def test_broyden_loop_converges_on_linear_map_from_a_wrong_start(linear):
    system, A = linear
    q_goal = np.array([0.2, -0.1, 0.15, -0.25])
    s_goal = A @ q_goal + system.b
    J0 = A + np.random.default_rng(1).normal(0, 60, A.shape)  # ~20 % wrong
    res = run_servo(system, system, s_goal, BroydenSource(J0, alpha=1.0, min_step=0.0),
                    pinv_law(0.5, max_step=0.1), LoopSettings(max_steps=200, tol_px=1e-6))
    assert res.converged
    np.testing.assert_allclose(system.q, q_goal, atol=1e-6)
    assert image_error_rms(system.read_features(), s_goal) < 1e-6


def test_loop_reports_lost_features():
    class Blind(LinearSystem):
        def read_features(self):
            return np.full(8, np.nan)

    sys_ = Blind(np.eye(8, 4), np.zeros(8), np.zeros(4))
    res = run_servo(sys_, sys_, np.zeros(8), BroydenSource(np.eye(8, 4)),
                    settings=LoopSettings(max_steps=100, lost_patience=5))
    assert res.status == "lost_features"
    np.testing.assert_allclose(sys_.q, 0.0)  # never moved blind


def test_bad_goal_shape(linear):
    system, A = linear
    with pytest.raises(InputError, match="s_goal must have shape"):
        run_servo(system, system, np.zeros(6), BroydenSource(A))


def test_bad_alpha():
    with pytest.raises(InputError, match="alpha"):
        BroydenSource(np.eye(2), alpha=1.5)


# ------------------------------------------------------------------ memory source


def _linear_memories(seed=0, n=400, obstacle_nan_vertex=None):
    """Target (8 features) and obstacle (6 features) memories of exactly linear maps."""
    from uvsopt.memory import VisualMotorDatabase

    rng = np.random.default_rng(seed)
    A, b = rng.normal(0, 300, (8, 4)), rng.uniform(150, 450, 8)
    Ao, bo = rng.normal(0, 500, (6, 4)), rng.uniform(150, 450, 6)
    Q = rng.uniform(-0.2, 0.2, (n, 4))
    target = VisualMotorDatabase(4, 8)
    target.extend(Q, Q @ A.T + b)
    So = Q @ Ao.T + bo
    if obstacle_nan_vertex is not None:
        So[:, 2 * obstacle_nan_vertex: 2 * obstacle_nan_vertex + 2] = np.nan
    obstacle = VisualMotorDatabase(4, 6)
    obstacle.extend(Q, So)
    return target, obstacle, (A, b, Ao, bo)


def test_memory_source_recovers_linear_maps_and_replaces_a_lost_point():
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=60, grow=False)
    q = np.array([0.05, -0.03, 0.02, 0.01])
    s = A @ q + b
    s[2:4] = np.nan  # point 2 untracked
    est = src.estimate(q, s, (Ao @ q + bo,))
    np.testing.assert_allclose(est.J, A, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(est.J_obstacles[0], Ao, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(est.s, A @ q + b, atol=1e-6)  # transfer is exact here
    assert est.replaced.tolist() == [False, True, False, False]
    assert est.ok


def test_batched_fit_equals_one_fit_per_memory():
    target, obstacle, (A, b, Ao, bo) = _linear_memories(seed=2)
    rng = np.random.default_rng(5)
    q = np.array([0.01, 0.02, -0.04, 0.03])
    s = A @ q + b + rng.normal(0, 2.0, 8)
    so = Ao @ q + bo + rng.normal(0, 2.0, 6)
    so[0] += 100.0  # an outlier vertex
    batched = MemorySource(target.copy(), [obstacle.copy()], k=80, grow=False)
    separate = MemorySource(target.copy(), [obstacle.copy()], k=80, grow=False)
    separate._aligned = False
    e1, e2 = batched.estimate(q, s, (so,)), separate.estimate(q, s, (so,))
    np.testing.assert_allclose(e1.J, e2.J, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(e1.J_obstacles[0], e2.J_obstacles[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(e1.s_obstacles[0], e2.s_obstacles[0], rtol=1e-9, atol=1e-9)
    assert abs(e1.s_obstacles[0][0] - (Ao @ q + bo)[0]) < 10  # the outlier was replaced


def test_unaligned_memories_fall_back_to_separate_fits():
    target, obstacle, _ = _linear_memories()
    target.add(np.full(4, 0.3), np.zeros(8))  # the target memory grew alone
    src = MemorySource(target, [obstacle], k=50, grow=False)
    assert not src._aligned
    est = src.estimate(np.zeros(4), None, ())
    assert est.J.shape == (8, 4) and est.J_obstacles[0].shape == (6, 4)


def test_an_unreplaceable_obstacle_vertex_keeps_its_last_position():
    target, obstacle, (A, b, Ao, bo) = _linear_memories(obstacle_nan_vertex=1)
    src = MemorySource(target, [obstacle], k=50, grow=False)
    q = np.zeros(4)
    first = src.estimate(q, A @ q + b, (Ao @ q + bo,))
    np.testing.assert_allclose(first.s_obstacles[0], Ao @ q + bo, atol=1e-6)
    blind = np.full(6, np.nan)
    second = src.estimate(q, A @ q + b, (blind,))
    np.testing.assert_allclose(second.s_obstacles[0][2:4], (Ao @ q + bo)[2:4])  # held
    assert "held" in second.status
    assert np.isfinite(second.J_obstacles[0]).all()  # failed rows: last good / zero, not NaN


def test_memory_stores_what_was_measured_and_nan_for_replaced_points():
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=50, grow=True)
    q = np.full(4, 0.011)
    s = A @ q + b
    s[0:2] = 0.0  # type-1 outlier (lost as zeros)
    so = Ao @ q + bo
    est = src.estimate(q, s, (so,))
    np.testing.assert_allclose(est.s, A @ q + b, atol=1e-6)  # servoed on the replacement
    assert len(target) == len(obstacle) == 401  # still aligned on q
    assert np.isnan(target.s[-1][0:2]).all()  # stored as unknown, not as the prediction
    np.testing.assert_array_equal(target.s[-1][2:], s[2:])  # the measured points as read
    np.testing.assert_array_equal(obstacle.s[-1], so)


def test_a_reading_with_every_point_replaced_is_not_stored():
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=50, grow=True)
    q = np.full(4, 0.013)
    src.estimate(q, np.full(len(b), np.nan), (Ao @ q + bo,))
    assert len(target) == len(obstacle) == 400


# ------------------------------------------------------------------ statuses and guard


def _law(dq_fn, info=None):
    def law(q, s, s_goal, est):
        return dq_fn(q), dict(info or {"law_status": "ok"})

    return law


def test_a_servo_that_stops_moving_is_stalled(linear):
    system, A = linear
    s_goal = A @ np.full(4, 0.1) + system.b
    res = run_servo(system, system, s_goal, BroydenSource(A), _law(lambda q: np.zeros(4)),
                    LoopSettings(max_steps=500, stall_steps=25))
    assert res.status == "stalled" and res.steps == 25
    assert "has not fallen" in res.reason


def test_stalling_against_binding_constraints_is_blocked(linear):
    system, A = linear
    s_goal = A @ np.full(4, 0.1) + system.b
    res = run_servo(system, system, s_goal, BroydenSource(A),
                    _law(lambda q: np.zeros(4), {"law_status": "ok", "n_active": 2}),
                    LoopSettings(max_steps=500, stall_steps=25))
    assert res.status == "blocked" and "binding" in res.reason


def test_a_law_that_stays_soft_is_infeasible(linear):
    system, A = linear
    s_goal = A @ np.full(4, 0.1) + system.b
    res = run_servo(system, system, s_goal, BroydenSource(A),
                    _law(lambda q: np.full(4, 1e-4), {"law_status": "soft"}),
                    LoopSettings(max_steps=500, infeasible_patience=7))
    assert res.status == "infeasible" and res.steps == 7


def test_every_command_is_kept_inside_the_joint_limits(linear):
    system, A = linear
    lo, hi = np.full(4, -0.05), np.full(4, 0.05)
    commanded = []

    class Recording(LinearSystem):
        def command(self, dq):
            commanded.append(self.q + dq)
            super().command(dq)

    rec = Recording(A, system.b, np.zeros(4))
    s_goal = A @ np.array([0.5, -0.5, 0.5, 0.2]) + system.b  # far outside the limits
    res = run_servo(rec, rec, s_goal, BroydenSource(A), pinv_law(1.0, max_step=None),
                    LoopSettings(max_steps=40), q_limits=(lo, hi))
    reached = np.array(commanded)
    assert np.all(reached >= lo - 1e-12) and np.all(reached <= hi + 1e-12)
    assert any(i.get("clipped") for i in res.info)
    assert res.status in ("stalled", "max_steps")


def test_a_non_finite_step_is_never_commanded(linear):
    system, A = linear
    s_goal = A @ np.full(4, 0.1) + system.b
    res = run_servo(system, system, s_goal, BroydenSource(A),
                    _law(lambda q: np.full(4, np.nan)), LoopSettings(max_steps=5))
    np.testing.assert_allclose(system.q, 0.0)
    assert "non-finite" in res.info[0]["guard"]


def test_qp_law_stops_at_the_fov_margin_of_a_goal_too_close_to_the_border():
    from uvsopt.control.loop import qp_law
    from uvsopt.control.qp import QPServo, QPSettings

    A = np.kron(np.ones((4, 1)), np.eye(2, 4)) * 400.0  # each joint pair moves all points
    A[:, 2:] = np.random.default_rng(0).normal(0, 50, (8, 2))
    b = np.array([300.0, 200, 340, 200, 340, 240, 300, 240])
    sys_ = LinearSystem(A, b, np.zeros(4))
    s_goal = b.copy()
    s_goal[0::2] -= 295.0  # point 1 would end 5 px from the left border: inside zeta = 10
    servo = QPServo(4, 8, -np.ones(4), np.ones(4), (640, 480), settings=QPSettings(lam=0.3))
    res = run_servo(sys_, sys_, s_goal, BroydenSource(A), qp_law(servo),
                    LoopSettings(max_steps=300, stall_steps=30, tol_px=0.5))
    final = sys_.read_features()
    assert res.status == "blocked"
    assert final[0::2].min() >= 10.0 - 1e-6
    assert res.error_px[-1] > 4.0  # it could not get closer than the margin allows
    log = res.log_arrays()
    assert np.nanmin(log["min_fov_margin_px"]) >= 10.0 - 1e-6
    assert log["active"][-2].startswith("fov:")


def test_qp_law_leaves_out_an_obstacle_with_unknown_vertices():
    from uvsopt.control.loop import JacobianEstimate, qp_law
    from uvsopt.control.qp import QPServo

    servo = QPServo(2, 2, [-1, -1], [1, 1], (640, 480), obstacle_sizes=(3,))
    est = JacobianEstimate(J=100 * np.eye(2), s=np.array([320.0, 240.0]),
                           replaced=np.zeros(1, bool), s_obstacles=(np.full(6, np.nan),),
                           J_obstacles=(np.full((6, 2), np.nan),))
    dq, info = qp_law(servo)(np.zeros(2), est.s, np.array([330.0, 240.0]), est)
    assert info.obstacles_unknown == (0,) and np.isnan(info.min_occlusion_margin_px)
    np.testing.assert_allclose(dq, 0.3 * np.array([0.1, 0.0]), atol=1e-3)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [({"stall_steps": -1}, InputError, "stall_steps"),
     ({"stall_improvement": 1.5}, InputError, "stall_improvement"),
     ({"infeasible_patience": 0.5}, InputTypeError, "infeasible_patience must be an int")],
)
def test_bad_loop_settings_name_the_setting(kwargs, error, match):
    with pytest.raises(error, match=match):
        LoopSettings(**kwargs)


def test_bad_joint_limits_shape(linear):
    system, A = linear
    with pytest.raises(InputError, match="q_limits"):
        run_servo(system, system, A @ np.zeros(4) + system.b, BroydenSource(A),
                  q_limits=(np.zeros(3), np.ones(3)))


def test_a_reading_that_outvotes_the_memory_is_kept_and_stored():
    # Every point (target and obstacle) read at q + dq_err, as with a wrong joint reading: the
    # memory's prediction at q disagrees with all of them, and a robust fit cannot label a
    # majority of its data outliers, so the reading is kept (and learnt), not replaced.
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=60, grow=True)
    q = np.array([0.05, -0.03, 0.02, 0.01])
    q_true = q + np.array([0.02, -0.02, 0.02, 0.02])
    s, so = A @ q_true + b, Ao @ q_true + bo
    size = len(target)
    est = src.estimate(q, s, (so,))
    assert "reading kept" in est.status
    np.testing.assert_array_equal(est.s, s)
    np.testing.assert_array_equal(est.s_obstacles[0], so)
    assert not est.replaced.any()
    assert len(target) == size + 1  # the kept reading is stored: the memory learns the region
    np.testing.assert_array_equal(target.s[-1], s)


def test_a_gross_fault_on_an_outvoting_reading_is_still_replaced():
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=60, grow=False)
    q = np.array([0.05, -0.03, 0.02, 0.01])
    q_true = q + np.array([0.02, -0.02, 0.02, 0.02])
    s, so = A @ q_true + b, Ao @ q_true + bo
    s[6:8] += 100.0  # a tracker fault on top of the shifted reading
    est = src.estimate(q, s, (so,))
    assert "reading kept" in est.status
    np.testing.assert_array_equal(est.replaced, [False, False, False, True])
    np.testing.assert_array_equal(est.s[:6], s[:6])
    assert np.abs(est.s[6:8] - s[6:8]).min() > 50.0  # not the faulty reading


def test_a_minority_of_outlying_points_is_replaced_as_before():
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [obstacle], k=60, grow=False)
    q = np.array([0.05, -0.03, 0.02, 0.01])
    s, so = A @ q + b, Ao @ q + bo
    s[0:2] += 100.0
    s[4:6] -= 80.0
    est = src.estimate(q, s, (so,))
    assert "reading kept" not in est.status
    np.testing.assert_array_equal(est.replaced, [True, False, True, False])
    np.testing.assert_allclose(est.s, A @ q + b, atol=1e-6)


def _est(s):
    from uvsopt.control.loop import JacobianEstimate

    return JacobianEstimate(J=np.tile(100 * np.eye(2), (len(s) // 2, 1)), s=s,
                            replaced=np.zeros(len(s) // 2, bool))


@pytest.mark.parametrize(
    ("u0", "du", "expected"),
    [(8.0, -10.0, ["fov:p0:left"]),  # the image moved it out: an exit
     (12.0, -10.0, ["fov:p0:left"]),  # 2 px inside: within zeta_fov / 2 = 5 px, probably out
     (8.0, 0.0, []),                 # 8 px inside, the image did not move: a dropout
     (300.0, -10.0, [])],            # far from any limit
)
def test_qp_law_reports_a_point_lost_across_the_border_as_a_constraint_event(u0, du, expected):
    from uvsopt.control.loop import qp_law
    from uvsopt.control.qp import QPServo

    servo = QPServo(2, 6, [-1, -1], [1, 1], (640, 480))
    law = qp_law(servo)
    s_goal = np.array([320.0, 240.0, 360.0, 240.0, 400.0, 260.0])
    s = np.array([u0, 240.0, 360.0, 240.0, 400.0, 260.0])
    _, first = law(np.zeros(2), s, s_goal, _est(s))
    assert first.constraint_events == ()  # nothing lost yet
    moved = s + np.tile([du, 0.0], 3)
    moved[0:2] = np.nan  # the tracker lost point 0
    _, info = law(np.zeros(2), moved, s_goal, _est(np.where(np.isnan(moved), s, moved)))
    events = [ev.as_dict() for ev in info.constraint_events]
    assert [e["constraint"] for e in events] == expected
    if expected:
        assert events[0]["margin_px"] == pytest.approx(u0)
        assert events[0]["estimated_margin_px"] == pytest.approx(u0 + du)  # a translation


class BorderSystem(LinearSystem):
    """A linear system whose tracker, like a real one, loses points outside the image."""

    def read_features(self):
        s = super().read_features()
        out = (s[0::2] < 0) | (s[0::2] > 640) | (s[1::2] < 0) | (s[1::2] > 480)
        return np.where(np.repeat(out, 2), np.nan, s)


class DroppingSystem(BorderSystem):
    """... and that also drops point 0 in the reading after the first command."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.n_commands = 0

    def command(self, dq):
        super().command(dq)
        self.n_commands += 1

    def read_features(self):
        s = super().read_features()
        if self.n_commands == 1:
            s[0:2] = np.nan
        return s


@pytest.mark.parametrize("exits", [True, False])
def test_a_converged_run_with_a_constraint_event_says_so(exits):
    from uvsopt.control.loop import STATUSES, qp_law
    from uvsopt.control.qp import QPServo, QPSettings

    A = np.tile(200.0 * np.eye(2), (3, 1))
    if exits:
        # A Jacobian 0.3 times the true one: one step overshoots 1.7 times, taking point 0
        # from 60 px to 15 px beyond the left border before the servo brings it back.
        b = np.array([60.0, 240.0, 160.0, 240.0, 260.0, 260.0])
        system, J, shift = BorderSystem(A, b, np.zeros(2)), 0.3 * A, -45.0
    else:
        # Exact Jacobian, point 0 starting 8 px from the border (inside zeta_fov = 10) and
        # servoed away from it, but dropped by the tracker at the next reading: a dropout.
        b = np.array([8.0, 240.0, 108.0, 240.0, 208.0, 260.0])
        system, J, shift = DroppingSystem(A, b, np.zeros(2)), A, 30.0
    s_goal = b + np.tile([shift, 0.0], 3)
    servo = QPServo(2, 6, [-2, -2], [2, 2], (640, 480),
                    settings=QPSettings(lam=0.5, dq_max=1.0))
    res = run_servo(system, system, s_goal, BroydenSource(J, min_step=1e9), qp_law(servo),
                    LoopSettings(max_steps=100, tol_px=0.1))
    status = "converged_after_violation" if exits else "converged"
    assert res.status == status and status in STATUSES
    assert res.converged == (not exits)
    assert np.isnan(res.s[1:, 0]).any()  # point 0 was lost in both cases
    assert len(res.constraint_events) == int(exits)
    if exits:
        assert res.constraint_events[0]["constraint"] == "fov:p0:left"
        assert res.constraint_events[0]["step"] == 1
        assert res.constraint_events[0]["estimated_margin_px"] == pytest.approx(-15.0, abs=0.1)
        assert res.log_arrays()["constraint_events"].sum() == 1


@pytest.mark.parametrize("wrong", [False, True])
def test_qp_law_tightens_the_dampers_of_a_point_whose_prediction_missed(wrong):
    from uvsopt.control.loop import JacobianEstimate, qp_law
    from uvsopt.control.qp import QPServo, QPSettings

    A = np.tile(np.array([[200.0, 0.0], [0.0, 200.0]]), (2, 1))  # the true map
    J = A.copy()
    if wrong:
        J[0:2] = 0.1 * A[0:2]  # point 0's rows ten times too small
    servo = QPServo(2, 4, [-1, -1], [1, 1], (640, 480),
                    settings=QPSettings(prediction_tol_px=3.0))
    law = qp_law(servo)
    s0 = np.array([30.0, 240.0, 300.0, 240.0])  # point 0 inside the FOV damper's band
    s_goal = s0 + np.array([20.0, 0.0, 20.0, 0.0])

    def est(s):
        return JacobianEstimate(J=J, s=s, replaced=np.zeros(2, bool))

    dq, first = law(np.zeros(2), s0, s_goal, est(s0))
    assert first.max_tightening_px == 0.0  # no evidence yet
    s1 = s0 + A @ dq  # what the arm really did
    _, second = law(dq, s1, s_goal, est(s1))
    miss = np.linalg.norm(((A - J) @ dq)[0:2])  # point 0's prediction error (px)
    if wrong:
        assert miss > 3.0 and second.max_tightening_px > 0.0
    else:
        assert second.max_tightening_px == 0.0


def test_two_disagreeing_points_do_not_outvote_the_memory():
    # Half the frame lost; of the two tracked points one is a gross fault: no majority of
    # three, so both keep the fit's labels and are replaced.
    target, obstacle, (A, b, Ao, bo) = _linear_memories()
    src = MemorySource(target, [], k=60, grow=False)
    q = np.array([0.05, -0.03, 0.02, 0.01])
    s = A @ (q + np.array([0.02, -0.02, 0.02, 0.02])) + b
    s[0:4] = np.nan
    s[4:6] += 150.0
    est = src.estimate(q, s)
    assert "reading kept" not in est.status
    assert est.replaced.all()


def test_mis_tracked_points_neither_move_nor_follow_a_lost_point():
    # E8's outliers read a lost point as (0, 0): labelled and replaced, it is no position. A
    # point read so and then lost, and a motion fitted through such a point, raise no event.
    from uvsopt.control.loop import JacobianEstimate, qp_law
    from uvsopt.control.qp import QPServo

    servo = QPServo(2, 8, [-1, -1], [1, 1], (640, 480))
    law = qp_law(servo)
    s_goal = np.array([320.0, 240.0, 360.0, 240.0, 400.0, 260.0, 380.0, 300.0])
    J = np.tile(100 * np.eye(2), (4, 1))
    s = s_goal.copy()
    s[2:4] = 0.0  # point 1 mis-tracked at the image corner
    replaced = np.array([False, True, False, False])
    law(np.zeros(2), s, s_goal, JacobianEstimate(J=J, s=s_goal, replaced=replaced))
    now = s_goal.copy()
    now[0:4] = np.nan  # point 0 dropped mid-image, point 1 lost after its (0, 0) reading
    _, info = law(np.zeros(2), now, s_goal,
                  JacobianEstimate(J=J, s=s_goal, replaced=np.array([True, True, False, False])))
    assert info.constraint_events == ()


class _OffPredictions:
    """A source that replaces the first n points by predictions 3 px off (joint noise)."""

    def __init__(self, A, n):
        self.A, self.n = A, n

    def estimate(self, q, s, s_obstacles=()):
        from uvsopt.control.loop import JacobianEstimate

        used = s.copy()
        used[: 2 * self.n : 2] += 3.0
        replaced = np.arange(len(s) // 2) < self.n
        return JacobianEstimate(J=self.A, s=used, replaced=replaced)

    def observe(self, q, s):
        pass


@pytest.mark.parametrize(("n_replaced", "status"), [(1, "converged"), (3, "stalled")])
def test_predictions_of_a_minority_do_not_veto_convergence(linear, n_replaced, status):
    # Measured points at the goal are the evidence; with at least half of them measured, the
    # memory's (here 3 px off) predictions of the others neither count nor veto. With most
    # points predicted, the features servoed on must be at the goal too.
    system, A = linear
    s_goal = system.read_features()  # at the goal, and a law that holds still there
    res = run_servo(system, system, s_goal, _OffPredictions(A, n_replaced),
                    _law(lambda q: np.zeros(4)),
                    LoopSettings(max_steps=40, tol_px=1.2, settle_steps=3, stall_steps=20))
    assert res.error_px[-1] > 1.2  # the features servoed on are off by the predictions
    assert res.status == status
