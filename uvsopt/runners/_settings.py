"""The ``[experiment]`` table of a scenario, merged onto a runner's defaults and type-checked."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from uvsopt.errors import ScenarioError


def _same_type(value: Any, default: Any) -> bool:
    """Whether ``value`` may stand where ``default`` does (an int for a float; never a bool for
    a number, nor a number for a bool)."""
    if isinstance(value, bool) != isinstance(default, bool):
        return False
    return isinstance(value, type(default)) or (
        isinstance(default, float) and isinstance(value, int)
    )


def merge_experiment(table: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``defaults`` updated with ``table``; unknown keys and values of the wrong type refused.

    A default's type is the key's type; a non-empty list default also types its items. Floats
    given as ints are stored as floats; lists are copied, so the defaults are never shared.

    Raises
    ------
    ScenarioError
        Naming the key (``experiment.<key>``) and the expected type or the valid keys.
    """
    exp = {k: (list(v) if isinstance(v, list) else v) for k, v in defaults.items()}
    for key, value in table.items():
        if key not in defaults:
            raise ScenarioError(
                f"unknown scenario key 'experiment.{key}'; valid keys here: "
                f"{', '.join(sorted(defaults))}"
            )
        default = defaults[key]
        ok = _same_type(value, default)
        if ok and isinstance(default, list) and default:
            ok = all(_same_type(v, default[0]) for v in value)
        if not ok:
            raise ScenarioError(
                f"experiment.{key} must be of type {type(default).__name__}"
                + (f" of {type(default[0]).__name__}" if isinstance(default, list) and default
                   else "")
                + f", got {value!r}"
            )
        exp[key] = float(value) if isinstance(default, float) else (
            list(value) if isinstance(value, list) else value)
    return exp
