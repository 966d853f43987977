"""Input/output: netCDF archives (:mod:`.archive`) and importers of lab, DEM and AGS4 files.

Public names are imported from their submodule on first use.
"""

from __future__ import annotations

import importlib

# public name -> submodule of triaxds.io that defines it (filled in as the submodules land)
_EXPORTS = {
    "to_archive": "archive",
    "open_archive": "archive",
    "open_tests": "archive",
    "read_table": "tables",
    "read_ags4": "ags4",
    "read_gdslab": "gdslab",
    "write_netcdf": "archive",
    "ags4_to_archive": "ags4",
}
#: submodules that add CLI verbs through their own ``register_cli``
_CLI_SUBMODULES = ("archive", "tables", "ags4")


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"triaxds.io.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'triaxds.io' has no attribute {name!r}")


def register_cli(subparsers) -> None:
    """Add the I/O verbs (validate, info, import) of every submodule that defines some."""
    for sub in _CLI_SUBMODULES:
        try:
            mod = importlib.import_module(f"triaxds.io.{sub}")
        except ModuleNotFoundError as exc:
            if exc.name == f"triaxds.io.{sub}":
                continue
            raise
        if hasattr(mod, "register_cli"):
            mod.register_cli(subparsers)
