"""Input/output: netCDF archives (:mod:`.archive`), importers of lab, DEM and AGS4 files, exports (:mod:`.export`).

Public names are imported from their submodule on first use.
"""

from __future__ import annotations

import importlib

# public name -> submodule of triaxds.io that defines it
_EXPORTS = {
    "to_archive": "archive",
    "append_tests": "archive",
    "open_archive": "archive",
    "open_tests": "archive",
    "read_table": "tables",
    "read_ags4": "ags4",
    "read_gdslab": "gdslab",
    "write_netcdf": "archive",
    "ags4_to_archive": "ags4",
    "to_csv": "export",
    "to_xlsx": "export",
    "to_ags4": "export",
    "read_csv_long": "export",
    "read_xlsx": "export",
}


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"triaxds.io.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'triaxds.io' has no attribute {name!r}")


#: the public names, each loaded from its submodule on first use (:data:`_EXPORTS`)
__all__ = [
    "ags4_to_archive",
    "append_tests",
    "open_archive",
    "open_tests",
    "read_ags4",
    "read_csv_long",
    "read_gdslab",
    "read_table",
    "read_xlsx",
    "to_ags4",
    "to_archive",
    "to_csv",
    "to_xlsx",
    "write_netcdf",
]
