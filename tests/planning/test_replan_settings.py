"""ReplanSettings: its checks refuse bad values, naming the argument."""

from __future__ import annotations

import pytest

from uvsopt.errors import InputTypeError
from uvsopt.planning.detour import DetourSettings
from uvsopt.planning.replan import ReplanSettings


@pytest.mark.parametrize("kw, name", [
    ({"relax_radius": 0.0}, "relax_radius"),
    ({"local_radius": -0.1}, "local_radius"),
    ({"repair_radius": -0.1}, "repair_radius"),
    ({"warm_samples": -1}, "warm_samples"),
    ({"repair_time_limit": 0.0}, "repair_time_limit"),
    ({"joint_weight": -1.0}, "joint_weight"),
    ({"wait_steps": -1}, "wait_steps"),
    ({"stall_replans": -1}, "stall_replans"),
])
def test_bad_values_are_refused_by_name(kw, name):
    with pytest.raises(ValueError, match=name):
        ReplanSettings(**kw)


def test_a_float_sample_count_is_a_type_error():
    with pytest.raises(InputTypeError, match="warm_samples"):
        ReplanSettings(warm_samples=1.5)  # type: ignore[arg-type]


def test_the_detour_is_on_by_default_and_may_be_turned_off():
    assert isinstance(ReplanSettings().detour, DetourSettings)
    assert ReplanSettings(detour=None).detour is None
    with pytest.raises(InputTypeError, match="detour"):
        ReplanSettings(detour={"max_checks": 10})  # type: ignore[arg-type]


def test_the_probing_exploration_turns_away_from_a_narrowing_margin():
    # A target point at (100 + 50 q0, 100 + 50 q1) px and a new square 12 px to its right:
    # +q0 narrows the measured margin, q1 leaves it alone. The probe reverses joint 0 only;
    # each joint still moves delta in all, three steps a joint, and the margin never falls by
    # more than the quarter-step probe.
    from types import SimpleNamespace

    import numpy as np

    from uvsopt.planning.obstacle_model import ObstacleModelSettings
    from uvsopt.planning.replan import ReplanSettings, _Follower

    delta = 0.02
    square = np.array([112.0, 90.0, 122.0, 90.0, 122.0, 110.0, 112.0, 110.0])

    class World:
        def __init__(self):
            self.q = np.zeros(2)
            self.commands = []

        def read_joints(self):
            return self.q.copy()

        def command(self, dq):
            self.commands.append(np.round(dq / delta, 6).tolist())
            self.q = self.q + dq

        def read_features(self):
            return np.array([100.0 + 50.0 * self.q[0], 100.0 + 50.0 * self.q[1]])

        def read_obstacle_features(self):
            return (square.copy(),)

    world = World()
    margins = []

    class Source:
        last_s = None

        def estimate(self, q, s, so):
            margins.append(112.0 - s[0])

    f = _Follower.__new__(_Follower)
    f.problem = SimpleNamespace(n_joints=2, limits=(np.full(2, -1.0), np.full(2, 1.0)),
                                joint_margin=0.05)
    f.settings = ReplanSettings(explore_probe=True, max_exploration_steps=16,
                                model=ObstacleModelSettings(delta=delta))
    f.clock, f.camera, f.models, f.explored = world, world, [object()], 0
    assert f.explore(Source()) == 6
    assert world.commands == [[0.25, 0.0], [-1.0, 0.0], [0.75, 0.0],
                              [0.0, 0.25], [0.0, 0.75], [0.0, -1.0]]
    assert np.allclose(world.q, 0.0)
    assert min(margins) == pytest.approx(12.0 - 50.0 * 0.25 * delta)
    # Without the probe: +delta first, the margin falls by the whole step.
    world2, margins[:] = World(), []
    f.clock = f.camera = world2
    f.settings, f.explored = ReplanSettings(model=ObstacleModelSettings(delta=delta)), 0
    assert f.explore(Source()) == 4
    assert min(margins) == pytest.approx(12.0 - 50.0 * delta)


def test_explore_probe_must_be_a_bool():
    with pytest.raises(InputTypeError, match="explore_probe"):
        ReplanSettings(explore_probe=1)
