"""The examples in the package's docstrings are run, and must give what they show."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import uvsopt

MODULES = sorted(m.name for m in pkgutil.walk_packages(uvsopt.__path__, "uvsopt."))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                             report=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed"

