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
