"""triaxds: grading-dependent behaviour of granular materials, from DEM to lab tests to models.

Implements Li, Liu, Dano & Hicher, "Grading-Dependent Behavior of Granular Materials: From Discrete
to Continuous Modeling", J. Eng. Mech. (ASCE).  Triaxial tests live in labelled xarray datasets
(schema ``triaxds-1.0``) exchanged as netCDF archives; critical states, the CSL (Eq. 3) and its
grading law (Eq. 4) are fitted with lmfit; Model-Cu and Model-Ig simulate element tests; DEM runs
on YADE.

Public names are imported on first use, so ``import triaxds`` stays fast.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

from . import accessor as _accessor  # noqa: F401,E402  (registers ds.triax)
from .exceptions import (  # noqa: E402
    ArchiveError,
    CalibrationError,
    DEMError,
    FitError,
    ModelError,
    ReadError,
    SchemaError,
    TriaxdsError,
)
from .schema import SCHEMA_VERSION, build_tests, combine, validate  # noqa: E402

# public name -> module that defines it
_EXPORTS = {
    "to_archive": "triaxds.io",
    "open_archive": "triaxds.io",
    "open_tests": "triaxds.io",
    "read_table": "triaxds.io",
    "read_ags4": "triaxds.io",
    "read_gdslab": "triaxds.io",
    "write_netcdf": "triaxds.io",
    "ags4_to_archive": "triaxds.io",
    "extract_critical_state": "triaxds.critical_state",
    "fit_M": "triaxds.critical_state",
    "fit_csl": "triaxds.critical_state",
    "fit_grading_law": "triaxds.critical_state",
    "fit_csl_joint": "triaxds.critical_state",
    "compare_csl_routes": "triaxds.critical_state",
    "state_parameter": "triaxds.critical_state",
    "stress_ratio": "triaxds.critical_state",
    "FitResult": "triaxds.critical_state",
    "plot_csl": "triaxds.figures.csl",
    "plot_grading_law": "triaxds.figures.csl",
    "ModelCu": "triaxds.models",
    "ModelIg": "triaxds.models",
    "CuParameters": "triaxds.models",
    "IgParameters": "triaxds.models",
    "fit_csl_ig": "triaxds.models.ig_fits",
    "fit_vref_ig": "triaxds.models.ig_fits",
    "PRESETS": "triaxds.presets",
    "ranked_table": "triaxds.compare",
    "plot_comparison": "triaxds.figures.compare",
    "combine_sources": "triaxds.figures.compare",
    "test_programme": "triaxds.drivers",
    "simulate": "triaxds.drivers",
    "compare": "triaxds.compare",
    "calibrate": "triaxds.calibration",
    "calibrate_paper_recipe": "triaxds.calibration",
    "CalibrationResult": "triaxds.calibration",
    "RecipeResult": "triaxds.calibration",
    "fit_isotropic": "triaxds.calibration",
    "build_report": "triaxds.report",
}
_SUBMODULES = {"schema", "io", "grading", "critical_state", "models", "presets", "drivers", "calibration",
               "compare", "report", "dem", "cli", "plotting", "reproduce", "datasets"}

__all__ = sorted(
    set(_EXPORTS)
    | {"ArchiveError", "CalibrationError", "DEMError", "FitError", "ModelError", "ReadError", "SchemaError",
       "TriaxdsError", "SCHEMA_VERSION", "build_tests", "combine", "validate"}
)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"triaxds.{name}")
    raise AttributeError(f"module 'triaxds' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__) | _SUBMODULES)
