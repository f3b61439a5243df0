"""Where the shipped robot models and scenarios are, in a wheel and in a source checkout.

The repository keeps them at its top level (``models/``, ``scenarios/``); the wheel and the
sdist carry the same files as package data under ``uvsopt/data/``. Both the robot loader
(:mod:`uvsopt.sim.robot`) and the scenario finder (:mod:`uvsopt.scenario`) ask this module, so
an installed package and an editable checkout find the same files. A user's own URDF or TOML
file is loaded by its path and never goes through here.

Examples
--------
>>> from uvsopt.resources import shipped_dir
>>> (shipped_dir("models") / "wam4.urdf").is_file()
True
>>> "broyden_wam4.toml" in {p.name for p in shipped_dir("scenarios").iterdir()}
True
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

from uvsopt.errors import InputError, UvsoptError

__all__ = ["SHIPPED_KINDS", "shipped_dir"]

ShippedKind = Literal["models", "scenarios"]

#: The folders of shipped files, by the name they have in the repository and in the wheel.
SHIPPED_KINDS: tuple[str, ...] = ("models", "scenarios")


def shipped_dir(kind: ShippedKind) -> Path:
    """The folder of the shipped ``models`` (URDFs) or ``scenarios`` (TOML files).

    Parameters
    ----------
    kind : {"models", "scenarios"}
        Which folder.

    Returns
    -------
    Path
        ``<site-packages>/uvsopt/data/<kind>`` when installed from a wheel, else the
        repository's top-level ``<kind>/`` (a source checkout or an editable install).

    Raises
    ------
    InputError
        ``kind`` is not one of :data:`SHIPPED_KINDS`.
    UvsoptError
        Neither place holds the folder (a broken installation).
    """
    if kind not in SHIPPED_KINDS:
        raise InputError(f"kind must be one of {list(SHIPPED_KINDS)}, got {kind!r}")
    packaged = resources.files("uvsopt") / "data" / kind
    # pinocchio and tomllib need real files: an installed wheel is a directory on disk
    # (a zip import would not be, and is not supported).
    if isinstance(packaged, Path) and packaged.is_dir():
        return packaged
    checkout = Path(__file__).resolve().parent.parent / kind
    if checkout.is_dir():
        return checkout
    raise UvsoptError(
        f"the shipped {kind} are missing: neither {packaged} (an installed wheel) nor "
        f"{checkout} (a source checkout) exists; reinstall uvsopt"
    )
