"""What the fits and calibrations of triaxds return: one kind of result object.

Every fit (:func:`triaxds.fit_M`, :func:`~triaxds.fit_csl`, :func:`~triaxds.fit_grading_law`,
:func:`~triaxds.fit_csl_joint`, :func:`triaxds.models.ig_fits.fit_csl_ig`, :func:`~triaxds.fit_isotropic`
...), every calibration (:func:`triaxds.calibrate`, :func:`triaxds.calibrate_paper_recipe`) and the
programme of fits :func:`triaxds.critical_state.fit_csl_all` return a :class:`Result`:

``.dataset``
    an :class:`xarray.Dataset` of the estimates (``<name>``, ``<name>_stderr``, statistics, correlations),
    with the units and long names of the schema registry; storable with :meth:`Result.to_archive`;
``.lmfit``
    the lmfit result objects (``ModelResult`` / ``MinimizerResult``) keyed by the fitted group, e.g.
    ``("hostun", 2.5)`` or ``("calibration",)``;
``.report()``
    lmfit's fit reports as text; in Jupyter the result shows itself as an HTML table
    (``_repr_html_``) of the estimates, "not determined" where the data do not determine one.

Functions that take a fit accept a :class:`Result` or its dataset (:func:`as_dataset`), e.g. a group read
back from an archive.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from typing import Any

import lmfit
import numpy as np
import xarray as xr

from . import schema
from .exceptions import FitError
from .io import to_archive


class Result:
    """Base of every result triaxds fits and calibrations return (module docstring).

    Subclasses provide :attr:`dataset` and :attr:`lmfit`; :attr:`group` is the archive group
    :meth:`to_archive` writes by default.
    """

    # provided by every subclass, as a field or a property
    dataset: xr.Dataset
    lmfit: dict

    @property
    def group(self) -> str:
        """Default archive group of :meth:`to_archive`: the registry's path of the dataset's kind
        (``fits/csl`` for :func:`~triaxds.fit_csl` ...), else ``fits``."""
        kind = self.dataset.attrs.get(schema.KIND_ATTR)
        groups = schema.load_group_registry()["groups"]
        if kind in groups and "<" not in groups[kind]["path"]:
            return groups[kind]["path"].strip("/")
        return "fits"

    def report(self) -> str:
        """All lmfit fit reports, one block per fitted group."""
        blocks = []
        for k, r in self.lmfit.items():
            text = r.fit_report() if hasattr(r, "fit_report") else lmfit.fit_report(r)
            label = k if isinstance(k, str) else ", ".join(map(str, k))  # a test id, or (material, Cu)
            blocks.append(f"[{label}]\n{text}")
        return "\n\n".join(blocks)

    def to_archive(self, path, group: str | None = None, *, force: bool = False):
        """Write :attr:`dataset` to the group ``group`` (default :attr:`group`) of the archive ``path``
        (``force``: replace a group of another kind, :func:`triaxds.io.to_archive`)."""
        return to_archive(self.dataset, path, group=(group or self.group).strip("/"), force=force)

    # ------------------------------------------------------------------ Jupyter
    def _summary_rows(self) -> list[tuple[str, str, str, str]]:
        """(name, value, standard error or 'not determined (why)', units) of the scalar estimates."""
        return estimate_rows(self.dataset)

    def _repr_html_(self) -> str:
        ds = self.dataset
        title = html.escape(str(ds.attrs.get("title", type(self).__name__)))
        rows = self._summary_rows()
        body = "".join(
            f"<tr><td><code>{html.escape(n)}</code></td><td>{html.escape(v)}</td><td>{html.escape(e)}</td>"
            f"<td>{html.escape(u)}</td></tr>"
            for n, v, e, u in rows
        )
        table = (
            (
                f"<table><thead><tr><th>parameter</th><th>value</th><th>standard error</th><th>units</th></tr>"
                f"</thead><tbody>{body}</tbody></table>"
            )
            if rows
            else ""
        )
        extra = self._html_extra()
        return (
            f"<div class='triaxds-result'><strong>{html.escape(type(self).__name__)}</strong>: {title}"
            f"{extra}{table}<details><summary>dataset</summary>{ds._repr_html_()}</details></div>"
        )

    def _html_extra(self) -> str:
        return ""


def _fmt(x: float) -> str:
    return f"{x:.5g}" if np.isfinite(x) else "NaN"


def estimate_rows(ds: xr.Dataset, limit: int = 40) -> list[tuple[str, str, str, str]]:
    """Rows (name, value, error, units) of the estimates of a fit dataset: every variable with a
    ``<name>_stderr`` companion, one row per entry (labelled by its coordinates), at most ``limit``."""
    rows = []
    for name in ds.data_vars:
        n = str(name)
        if n.endswith("_stderr") or f"{n}_stderr" not in ds:
            continue
        val, err = ds[n], ds[f"{n}_stderr"]
        det = ds[f"{n}_determined"] if f"{n}_determined" in ds else None
        units = str(ds[n].attrs.get("units", ""))
        for idx in np.ndindex(val.shape):
            label = n
            if val.ndim:
                where = ", ".join(f"{d}={val[d].values[i]}" for d, i in zip(val.dims, idx) if d in val.coords)
                label = f"{n} [{where}]" if where else f"{n} {idx}"
            v = float(np.asarray(val.values)[idx])
            e = float(np.asarray(err.values)[idx])
            if det is not None and not int(np.asarray(det.values)[idx]) and np.isfinite(v):
                rows.append((label, "not determined", "", units))
            else:
                rows.append((label, _fmt(v), _fmt(e), units))
            if len(rows) >= limit:
                return rows
    return rows


@dataclass(frozen=True)
class FitResult(Result):
    """Result of a triaxds fit.

    Attributes
    ----------
    dataset : xarray.Dataset
        Parameters, ``<name>_stderr``, fit statistics, ``correlation`` and the lmfit reports (attrs
        ``fit_report_<group>``); storable with :func:`triaxds.to_archive`.
    lmfit : dict
        lmfit ``ModelResult`` / ``MinimizerResult`` per fitted group, keyed ``(material,)``,
        ``(material, Cu)`` or ``(material, law)``.
    """

    dataset: xr.Dataset
    lmfit: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        return f"FitResult({len(self.lmfit)} lmfit result(s))\n{self.dataset!r}"


def as_dataset(obj: Any) -> xr.Dataset:
    """The dataset of a :class:`Result`, or ``obj`` itself when it is a Dataset (e.g. read from an archive)."""
    if isinstance(obj, Result):
        return obj.dataset
    if isinstance(obj, xr.Dataset):
        return obj
    raise FitError(
        f"expected a triaxds result (FitResult, CalibrationResult ...) or an xarray.Dataset, got {type(obj).__name__}"
    )


__all__ = ["FitResult", "Result", "as_dataset", "estimate_rows"]
