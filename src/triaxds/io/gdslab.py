"""GDSLAB-style triaxial test exports (comma-separated, header lines, then one named column each).

Columns used, found by their standard names (case-insensitive; the unit in parentheses is read and
converted with pint, so "(MPa)" works as well as "(kPa)"):

- ``Axial Displacement (mm)`` -> eps_a = (z - z0) / H0, H0 = ``height_mm`` (the specimen height at
  the start of shearing, i.e. after consolidation), z0 the first displacement of the stage;
- ``Volume Change (mm³)`` (or ``Back Volume (mm³)``) -> eps_v = sign (V - V_first) / V0, V0 = pi D0² H0 / 4
  (``volume_sign = +1``: an increase of the recorded volume is specimen compression, i.e. water
  expelled into the back-pressure controller; pass ``volume_sign=-1`` for the other convention);
- ``Radial Pressure (kPa)`` (cell) and ``Pore Pressure (kPa)`` (or, without a pore-pressure
  transducer, ``Back Pressure (kPa)``) -> sigma_3' = cell - pore; ``confinement`` is sigma_3' at the
  first sample of the stage (effective confining stress at the start of shearing);
- ``Deviator Stress (kPa)`` -> q as exported (GDSLAB applies its own area correction).  Without it,
  q = F / A from ``Axial Force (kN)`` (or ``Load Cell (kN)``) with the right-cylinder area correction
  A = A0 (1 - eps_v) / (1 - eps_a), A0 = pi D0² / 4;
- u = pore - pore at the first sample (excess pore pressure; 0 for drained tests);
- p' = sigma_3'(t) + q/3 with the current sigma_3' = cell - pore (so a drifting cell pressure is
  accounted for); e = e0 - (1 + e0) eps_v when ``e0`` is given.

Only the rows of one stage are read when a ``Stage Number`` column exists: ``stage`` (default: the
last stage, usually the shearing).  Axial-strain noise and reversals are handled as by
:func:`triaxds.io.tables.read_table` (``strain_tolerance``, ``strain_noise``, ``on_reversal``; what was
dropped is recorded in the per-test coordinate ``dropped_samples``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import xarray as xr

from .. import schema
from ..equations import void_ratio_from_strain
from ..exceptions import ReadError, SchemaError
from .tables import DEFAULT_STRAIN_TOLERANCE, monotonic_strain, parse_table
from .units import as_kpa, convert

_UNIT = re.compile(r"^(.*?)\s*\(([^)]*)\)\s*$")


def _columns(names):
    """{lower-case stem: (index, unit)} from names like 'Radial Pressure (kPa)'."""
    out = {}
    for i, n in enumerate(names):
        m = _UNIT.match(n.strip().strip('"'))
        stem, unit = (m.group(1), m.group(2)) if m else (n.strip().strip('"'), None)
        out[stem.strip().lower()] = (i, unit)
    return out


def _get(path, cols, data, stems, target, required=True):
    for stem in stems:
        if stem.lower() in cols:
            j, unit = cols[stem.lower()]
            if unit is None:
                raise ReadError(path, f"column {stem!r} has no unit in parentheses", stem)
            return convert(data[:, j], unit, target, path=path, field=stem)
    if required:
        raise ReadError(path, f"column {' or '.join(repr(s) for s in stems)} not found; available columns: "
                              f"{sorted(cols)}", stems[0])
    return None


def read_gdslab(path, *, height_mm: float, diameter_mm: float, e0: float | None = None, stage: int | None = None,
                volume_sign: int = 1, strain_tolerance: float = DEFAULT_STRAIN_TOLERANCE, strain_noise: str = "drop",
                on_reversal: str = "error", **test_metadata) -> xr.Dataset:
    """Read one stage of a GDSLAB-style export into a validated one-test schema dataset.

    Parameters
    ----------
    path : str or Path
    height_mm, diameter_mm : float
        Specimen height H0 and diameter D0 at the start of shearing [mm].
    e0 : float, optional
        Void ratio at the start of shearing (gives ``e``).
    stage : int, optional
        Stage number to read (default: the last one).
    volume_sign : {1, -1}
        Sign of the volume-change column for specimen compression (see the module docstring).
    strain_tolerance, strain_noise, on_reversal
        Axial-strain noise and reversals, as in :func:`triaxds.io.tables.read_table`.
    **test_metadata
        ``material``, ``Cu``, ``drainage`` (required), ``source`` (default ``experiment``),
        ``test_id`` (default: file stem), ``confinement`` (kPa; default: measured cell - pore at the start).
    """
    path = Path(path)
    for field, value in (("height_mm", height_mm), ("diameter_mm", diameter_mm)):
        # inf would give eps_a = 0 everywhere; NaN or <= 0 no specimen at all
        if not (np.isfinite(float(value)) and float(value) > 0):
            raise ReadError(path, f"specimen dimensions must be positive and finite: {field} = {value} "
                                  "(an infinite height would give zero strain everywhere)", field)
    if e0 is not None and not np.isfinite(float(e0)):
        raise ReadError(path, f"e0 must be finite, got {e0}", "e0")
    for key in ("material", "Cu", "drainage"):
        if test_metadata.get(key) is None:
            raise ReadError(path, f"test metadata '{key}' is required", key)
    names, _, data, lines, _ = parse_table(path, delimiter=",")
    if names is None:
        raise ReadError(path, "no column header line found (expected GDSLAB column names)")
    cols = _columns(names)
    if "stage number" in cols:
        st = data[:, cols["stage number"][0]]
        want = float(np.nanmax(st)) if stage is None else float(stage)
        rows = st == want
        if not rows.any():
            raise ReadError(path, f"no rows of stage {stage} (stages: {sorted(set(st[np.isfinite(st)].tolist()))})",
                            "Stage Number")
        data, lines = data[rows], lines[rows]
    if data.shape[0] < 2:
        raise ReadError(path, "fewer than two samples in the stage")
    h0, d0 = float(height_mm), float(diameter_mm)
    a0 = np.pi * d0**2 / 4.0  # mm²
    v0 = a0 * h0  # mm³
    z = _get(path, cols, data, ["Axial Displacement"], "mm")
    cell = _get(path, cols, data, ["Radial Pressure", "Cell Pressure"], "kPa")
    pore = _get(path, cols, data, ["Pore Pressure"], "kPa", required=False)
    if pore is None:
        pore = _get(path, cols, data, ["Back Pressure"], "kPa")
    vol = _get(path, cols, data, ["Volume Change", "Back Volume"], "mm**3", required=False)
    for name, arr in (("Axial Displacement", z), ("Radial Pressure", cell), ("Pore Pressure", pore)):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise ReadError(path, f"{int(bad.sum())} missing value(s) at line(s) {lines[bad][:5].tolist()}", name)
    eps_a = (z - z[0]) / h0
    keep, eps_a, dropped, _ = monotonic_strain(eps_a, tolerance=float(strain_tolerance), noise=strain_noise,
                                               on_reversal=on_reversal, path=path, lines=lines,
                                               field="Axial Displacement")
    z, cell, pore, data, lines = z[keep], cell[keep], pore[keep], data[keep], lines[keep]
    vol = vol[keep] if vol is not None else None
    eps_v = volume_sign * (vol - vol[0]) / v0 if vol is not None else None
    drained = test_metadata["drainage"] == "drained"
    if eps_v is None and not drained:
        eps_v = np.zeros_like(eps_a)
    q = _get(path, cols, data, ["Deviator Stress"], "kPa", required=False)
    q_comment = "Deviator Stress column as exported"
    if q is None:
        force = _get(path, cols, data, ["Axial Force", "Load Cell"], "kN", required=False)
        if force is None:
            raise ReadError(path, f"neither 'Deviator Stress' nor 'Axial Force'/'Load Cell' found; available columns: "
                                  f"{sorted(cols)}", "Deviator Stress")
        ev = eps_v if eps_v is not None else np.zeros_like(eps_a)
        area = a0 * (1.0 - ev) / (1.0 - eps_a)  # mm², right-cylinder correction
        q = force * 1e3 / area * 1e3  # kN -> N; N/mm² = MPa -> kPa
        q_comment = "q = F / A, A = A0 (1 - eps_v)/(1 - eps_a)"
    sigma3 = cell - pore
    u = pore - pore[0]
    p = sigma3 + q / 3.0
    test = dict(material=test_metadata.pop("material"), Cu=float(test_metadata.pop("Cu")),
                drainage=test_metadata.pop("drainage"), source=test_metadata.pop("source", "experiment"),
                test_id=test_metadata.pop("test_id", path.stem),
                confinement=as_kpa(test_metadata.pop("confinement", float(sigma3[0])), path=path),
                e0=float("nan") if e0 is None else float(e0), eps_a=eps_a, q=q, p=p)
    if not drained:
        test["u"] = u
    if eps_v is not None:
        test["eps_v"] = eps_v
        if e0 is not None:
            test["e"] = void_ratio_from_strain(float(e0), eps_v)
    test.update({k: v for k, v in test_metadata.items()})
    test["source_file"] = path.name
    test["dropped_samples"] = dropped
    try:
        ds = schema.build_tests([test])
    except SchemaError as exc:
        raise ReadError(path, "; ".join(exc.violations)) from None
    ds["q"].attrs["comment"] = q_comment
    ds["eps_a"].attrs["comment"] = f"eps_a = (z - z0)/H0, H0 = {h0:g} mm"
    if "eps_v" in ds:
        ds["eps_v"].attrs["comment"] = (f"eps_v = {volume_sign:+d} (V - V0')/V0, V0 = {v0:.6g} mm3" if vol is not None
                                        else "eps_v = 0 (undrained)")
    ds["p"].attrs["comment"] = "p = (cell - pore) + q/3"
    ds["source_file"].attrs = {"long_name": "file the test was imported from"}
    ds["dropped_samples"].attrs = {"long_name": "samples the axial-strain check dropped or held, and why "
                                                "('' when none)"}
    ds.attrs["specimen_height_mm"] = h0
    ds.attrs["specimen_diameter_mm"] = d0
    return ds


__all__ = ["read_gdslab"]
