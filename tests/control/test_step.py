"""Typed step reports, the QP's constraint rows as arrays, and the stopping rules."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uvsopt.control.qp import QPServo
from uvsopt.control.step import ConstraintEvent, StepReport
from uvsopt.control.stopping import LoopSettings, ReadingSummary, StopRules


@pytest.mark.parametrize("m, sizes", [(1, ()), (3, (2,)), (4, (4, 2, 3))])
def test_constraint_row_arrays_say_what_the_names_say(m, sizes):
    servo = QPServo(2, 2 * m, [-1, -1], [1, 1], (640, 480), obstacle_sizes=sizes)
    sides = ("left", "right", "top", "bottom")
    for i, name in enumerate(servo.constraint_names):
        parts = name.split(":")
        if parts[0] == "fov":
            assert servo.constraint_is_fov[i]
            assert servo.constraint_point[i] == int(parts[1][1:])
            assert servo.constraint_side[i] == sides.index(parts[2])
            assert servo.constraint_obstacle[i] == -1
        else:
            assert parts[0] == "vov" and not servo.constraint_is_fov[i]
            assert servo.constraint_obstacle[i] == int(parts[1][1:])
            assert servo.constraint_point[i] == int(parts[2][1:])
            assert servo.constraint_side[i] == -1
    assert len(servo.constraint_point) == 4 * m + m * len(sizes)
    with pytest.raises(ValueError):
        servo.constraint_point[0] = 5  # read-only


@given(
    status=st.sampled_from(["ok", "soft", "solver_failed", "hold", "no_jacobian"]),
    n_active=st.one_of(st.none(), st.integers(0, 9)),
    margin=st.one_of(st.none(), st.floats(-50, 50)),
    unknown=st.lists(st.integers(0, 3), max_size=2).map(tuple),
    events=st.lists(st.tuples(st.text("fovp:0123", min_size=1, max_size=8),
                              st.floats(-20, 20), st.floats(-20, 20)), max_size=2),
)
def test_a_report_survives_its_plain_mapping(status, n_active, margin, unknown, events):
    report = StepReport(status, n_active=n_active, min_fov_margin_px=margin,
                        obstacles_unknown=unknown,
                        constraint_events=tuple(ConstraintEvent(*e) for e in events))
    info = report.as_info()
    assert StepReport.from_info(info) == report
    assert ("n_active" in info) == (n_active is not None)
    assert ("constraint_events" in info) == bool(events)
    assert report.soft == (status in ("soft", "solver_failed"))


def _reading(err, measured=2, units=2, tracked=True, tol=0.5):
    return ReadingSummary(err, tracked, measured, units, measured > 0 and err < tol)


def test_rules_converge_after_settle_steps_in_a_row():
    rules = StopRules(LoopSettings(settle_steps=3, tol_px=0.5))
    verdicts = [rules.check(t, _reading(e)) for t, e in enumerate([2.0, 0.4, 0.3, 0.6, 0.4,
                                                                     0.3, 0.2])]
    assert [v is not None for v in verdicts] == [False] * 6 + [True]
    assert verdicts[-1][0] == "converged"


def test_rules_stop_lost_after_lost_patience_untracked_readings():
    rules = StopRules(LoopSettings(lost_patience=3, stall_steps=0))
    out = [rules.check(t, _reading(np.nan, 0, 2, tracked=False)) for t in range(3)]
    assert out[:2] == [None, None] and out[2][0] == "lost_features"


def test_rules_call_a_stall_with_binding_constraints_blocked():
    rules = StopRules(LoopSettings(stall_steps=4, max_steps=100))
    for t in range(10):
        verdict = rules.check(t, _reading(5.0))
        if verdict:
            break
        rules.stepped(StepReport("ok", n_active=1))
    assert verdict[0] == "blocked" and t == 4


def test_rules_stop_infeasible_after_soft_steps_and_at_the_budget():
    rules = StopRules(LoopSettings(infeasible_patience=2, stall_steps=0, max_steps=50))
    assert rules.check(0, _reading(10.0)) is None
    rules.stepped(StepReport("soft"))
    assert rules.check(1, _reading(9.0)) is None
    rules.stepped(StepReport("solver_failed"))
    status, reason = rules.check(2, _reading(8.0))
    assert status == "infeasible" and "solver_failed" in reason
    budget = StopRules(LoopSettings(max_steps=2, stall_steps=0))
    assert [budget.check(t, _reading(9.0 - t)) is None for t in range(3)] == [True, True, False]
