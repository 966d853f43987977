"""Optional dependencies: imported where they are needed, with an error naming the extra that brings them.

The extras of ``pyproject.toml``: ``[dem]`` (dask.distributed, DEM campaigns), ``[ags4]`` (python-ags4,
AGS4 files), ``[mcmc]`` (emcee, posterior sampling) and ``[all]`` (all three).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .exceptions import MissingDependencyError

#: import name -> (distribution on PyPI, extra of triaxds that installs it)
EXTRAS = {
    "distributed": ("distributed", "dem"),
    "dask.distributed": ("distributed", "dem"),
    "python_ags4": ("python-ags4", "ags4"),
    "python_ags4.AGS4": ("python-ags4", "ags4"),
    "emcee": ("emcee", "mcmc"),
}


def require(module: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise :class:`~triaxds.exceptions.MissingDependencyError` naming its extra.

    Parameters
    ----------
    module : str
        Import name (a key of :data:`EXTRAS`).
    purpose : str
        What needs it, for the message ("reading AGS4 files").
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        dist, extra = EXTRAS[module]
        raise MissingDependencyError(
            f"{purpose} needs the optional package {dist!r}, which is not installed: "
            f'pip install "triaxds[{extra}]" (or "triaxds[all]")'
        ) from exc
