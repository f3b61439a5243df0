"""The package's exceptions.

Every error a user can provoke derives from :class:`UvsoptError` *and* from the built-in
exception a Python user would expect (``ValueError``, ``TypeError``), so callers may catch
either. Errors from OMPL, CasADi or zmq are re-raised from these at the adapter, never leaked.
"""

from __future__ import annotations

__all__ = [
    "UvsoptError",
    "InputError",
    "InputTypeError",
    "DatabaseFileError",
    "ScenarioError",
    "SolverError",
]


class UvsoptError(Exception):
    """Base class of every exception raised by uvsopt."""


class InputError(UvsoptError, ValueError):
    """An argument has the wrong shape or value; the message names it and says what was expected."""


class InputTypeError(UvsoptError, TypeError):
    """An argument has the wrong type; the message names it and says what was expected."""


class DatabaseFileError(UvsoptError, ValueError):
    """A file given to :meth:`VisualMotorDatabase.load` is not a valid database."""


class ScenarioError(InputError):
    """A scenario file or ``--set`` override is invalid (unknown key, wrong type, bad value)."""


class SolverError(UvsoptError, RuntimeError):
    """A numerical back end (CasADi, OMPL) failed in a way that is not an expected status."""
