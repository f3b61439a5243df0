"""merge_experiment: the [experiment] table onto a runner's defaults, typed by the defaults."""

from __future__ import annotations

import pytest

from uvsopt.errors import ScenarioError
from uvsopt.runners._settings import merge_experiment

DEFAULTS = {"trials": 10, "radius": 0.1, "quick": False, "fractions": [0.0, 0.3],
            "names": ["gm"], "empty": [], "mode": "vs_k"}


def test_values_replace_defaults_and_ints_become_floats() -> None:
    exp = merge_experiment({"trials": 3, "radius": 1, "fractions": [0, 0.5]}, DEFAULTS)
    assert exp["trials"] == 3 and exp["radius"] == 1.0 and isinstance(exp["radius"], float)
    assert exp["fractions"] == [0, 0.5] and exp["mode"] == "vs_k" and exp["quick"] is False


def test_lists_are_never_shared_with_the_defaults() -> None:
    exp = merge_experiment({}, DEFAULTS)
    exp["names"].append("ls")
    table = {"fractions": [0.1]}
    other = merge_experiment(table, DEFAULTS)
    other["fractions"].append(0.2)
    assert DEFAULTS["names"] == ["gm"] and table["fractions"] == [0.1]


@pytest.mark.parametrize(("table", "words"), [
    ({"trails": 3}, ["experiment.trails", "trials"]),        # unknown key lists the valid ones
    ({"trials": 2.5}, ["experiment.trials", "int"]),
    ({"trials": True}, ["experiment.trials", "int"]),        # a bool is no number
    ({"quick": 1}, ["experiment.quick", "bool"]),
    ({"radius": "0.1"}, ["experiment.radius", "float"]),
    ({"names": ["gm", 3]}, ["experiment.names", "list of str"]),
    ({"fractions": [0.1, True]}, ["experiment.fractions", "list of float"]),
    ({"mode": ["vs_k"]}, ["experiment.mode", "str"]),
])
def test_wrong_keys_and_types_are_refused_by_name(table: dict, words: list[str]) -> None:
    with pytest.raises(ScenarioError) as err:
        merge_experiment(table, DEFAULTS)
    for w in words:
        assert w in str(err.value)


def test_an_empty_default_list_takes_any_list() -> None:
    assert merge_experiment({"empty": [1, "a"]}, DEFAULTS)["empty"] == [1, "a"]
