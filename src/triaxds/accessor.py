"""The ``ds.triax`` accessor: a thin layer over triaxds' plain functions (cf-xarray style).

Each method calls a function of the module that owns the computation, so the two never drift apart.

``import triaxds`` imports this module to register ``ds.triax``; it imports only :mod:`triaxds.schema` at
the top.  The analyses (:mod:`triaxds.critical_state`, :mod:`triaxds.compression`) are imported in the methods
that use them: they bring numba, scipy and lmfit (about a second), which registering the accessor does not need.
"""

from __future__ import annotations

import xarray as xr

from . import schema

__all__ = ["TriaxAccessor"]


@xr.register_dataset_accessor("triax")
class TriaxAccessor:
    """Triaxial-test helpers on a triaxds tests dataset (``ds.triax``)."""

    def __init__(self, ds: xr.Dataset):
        self._ds = ds

    def validate(self) -> xr.Dataset:
        """Validate against the schema (:func:`triaxds.schema.validate`); returns the dataset."""
        return schema.validate(self._ds)

    def sel_tests(self, **keys) -> xr.Dataset:
        """Select tests by their coordinates (:func:`triaxds.schema.sel_tests`)."""
        return schema.sel_tests(self._ds, **keys)

    def to_grid(self, step: float = 0.001, eps_max: float | None = None) -> xr.Dataset:
        """Gridded view indexed by test keys and axial strain (:func:`triaxds.schema.to_grid`)."""
        return schema.to_grid(self._ds, step=step, eps_max=eps_max)

    def critical_state(self, window: float = 0.05, **kwargs) -> xr.Dataset:
        """Critical states of every test (:func:`triaxds.critical_state.extract_critical_state`)."""
        from .critical_state import extract_critical_state  # on first use: see the module docstring

        return extract_critical_state(self._ds, window=window, **kwargs)

    def ncl(self, form: str = "log", **kwargs):
        """Normal compression lines of the compression tests (:func:`triaxds.compression.fit_ncl`)."""
        from .compression import fit_ncl  # on first use: see the module docstring

        return fit_ncl(self._ds, form, **kwargs)

    def select(self, *test_types: str) -> xr.Dataset:
        """The tests of the given test types (:func:`triaxds.schema.select_test_types`)."""
        return schema.select_test_types(self._ds, test_types)

    @property
    def eta(self) -> xr.DataArray:
        """Stress ratio eta = q / p' [1] (:func:`triaxds.critical_state.stress_ratio`)."""
        from .critical_state import stress_ratio  # on first use: see the module docstring

        return stress_ratio(self._ds)
