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
from typing import Any

import numpy as np
import xarray as xr

from .. import schema
from ..equations import void_ratio_from_strain
from ..exceptions import ReadError, SchemaError
from .records import DEFAULT_STRAIN_TOLERANCE, DEFAULT_STRESS_TOLERANCE, monotonic_strain
from .tables import _compression_test, parse_table
from .units import as_kpa, convert

_UNIT = re.compile(r"^(.*?)\s*\(([^)]*)\)\s*$")


#: the largest specimen dimension [mm] read as a laboratory specimen's (a 1 m triaxial cell is the largest built)
MAX_SPECIMEN_MM = 2000.0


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
        raise ReadError(
            path, f"column {' or '.join(repr(s) for s in stems)} not found; available columns: {sorted(cols)}", stems[0]
        )
    return None


def _check_specimen(path, height_mm, diameter_mm, e0):
    for field, value in (("height_mm", height_mm), ("diameter_mm", diameter_mm)):
        # inf would give eps_a = 0 everywhere; NaN or <= 0 no specimen at all
        if not (np.isfinite(float(value)) and float(value) > 0):
            raise ReadError(
                path,
                f"specimen dimensions must be positive and finite: {field} = {value} "
                "(an infinite height would give zero strain everywhere)",
                field,
            )
        if float(value) > MAX_SPECIMEN_MM:
            raise ReadError(
                path,
                f"specimen dimensions above {MAX_SPECIMEN_MM:g} mm are no laboratory specimen's: {field} = {value} mm "
                "(the strains would be near zero; give the dimensions in mm)",
                field,
            )
    if e0 is not None and not np.isfinite(float(e0)):
        raise ReadError(path, f"e0 must be finite, got {e0}", "e0")


def _stage_rows(path, stage):
    """(columns, data, lines, stages) of one stage of the export (default: the last one)."""
    names, _, data, lines, _ = parse_table(path, delimiter=",")
    if names is None:
        raise ReadError(path, "no column header line found (expected GDSLAB column names)")
    cols = _columns(names)
    stages = []
    if "stage number" in cols:
        st = data[:, cols["stage number"][0]]
        stages = sorted(set(st[np.isfinite(st)].tolist()))
        want = float(np.nanmax(st)) if stage is None else float(stage)
        rows = st == want
        if not rows.any():
            raise ReadError(
                path,
                f"no rows of stage {stage} (stages: {[int(s) if s == int(s) else s for s in stages]})",
                "Stage Number",
            )
        data, lines = data[rows], lines[rows]
    elif stage is not None and int(stage) != 1:
        raise ReadError(path, f"stage {stage} asked for, but the export has no 'Stage Number' column", "Stage Number")
    if data.shape[0] < 2:
        raise ReadError(path, "fewer than two samples in the stage")
    return cols, data, lines, stages


def read_gdslab(
    path,
    *,
    height_mm: float,
    diameter_mm: float,
    e0: float | None = None,
    stage: int | None = None,
    volume_sign: int = 1,
    strain_tolerance: float = DEFAULT_STRAIN_TOLERANCE,
    strain_noise: str = "drop",
    on_reversal: str = "error",
    test_type: str = "triaxial_compression",
    stress_tolerance: float = DEFAULT_STRESS_TOLERANCE,
    **test_metadata,
) -> xr.Dataset:
    """Read one stage of a GDSLAB-style export into a validated one-test schema dataset.

    Parameters
    ----------
    path : str or Path
    height_mm, diameter_mm : float
        Specimen height H0 and diameter D0 at the start of the stage [mm] (of shearing, for a shearing stage).
    e0 : float, optional
        Void ratio at the start of the stage (gives ``e``; required for a compression stage).
    stage : int, optional
        Stage number to read (default: the last one).
    volume_sign : {1, -1}
        Sign of the volume-change column for specimen compression (see the module docstring).
    strain_tolerance, strain_noise, on_reversal
        Axial-strain noise and reversals, as in :func:`triaxds.io.tables.read_table`.
    test_type : str
        ``"triaxial_compression"`` (default), ``"triaxial_extension"`` (the axial displacement shortens
        the specimen's... decreases: eps_a < 0), ``"isotropic_compression"`` or ``"oedometer"`` (K0
        consolidation in the cell: eps_r = 0) for a consolidation stage, first loading only.
    stress_tolerance : float
        Compression stages: step back of the loading stress read as noise (:func:`~triaxds.io.tables.first_loading`).
    **test_metadata
        ``material``, ``Cu``, ``drainage`` (required for shearing), ``source`` (default ``experiment``),
        ``test_id`` (default: file stem), ``confinement`` (kPa; default: measured cell - pore at the start),
        and further scalars stored as per-test coordinates (:func:`read_gdslab_stages` reads the
        consolidation and shearing stages of one specimen).
    """
    path = Path(path)
    _check_specimen(path, height_mm, diameter_mm, e0)
    if test_type not in schema.TEST_TYPES:
        raise ReadError(path, f"test_type must be one of {list(schema.TEST_TYPES)}, got {test_type!r}", "test_type")
    compression = test_type in schema.COMPRESSION_TYPES
    if compression:
        test_metadata.setdefault("drainage", "drained")
    for key in ("material", "Cu", "drainage"):
        if test_metadata.get(key) is None:
            raise ReadError(path, f"test metadata '{key}' is required", key)
    cols, data, lines, _ = _stage_rows(path, stage)
    h0, d0 = float(height_mm), float(diameter_mm)
    a0 = np.pi * d0**2 / 4.0  # mm²
    v0 = a0 * h0  # mm³
    z, cell, pore, vol = _gdslab_channels(path, cols, data, lines)
    if compression:
        return _compression_stage(
            path,
            cols,
            data,
            lines,
            z,
            cell,
            pore,
            vol,
            h0,
            a0,
            v0,
            e0,
            volume_sign,
            test_type,
            test_metadata,
            strain_tolerance=strain_tolerance,
            strain_noise=strain_noise,
            on_reversal=on_reversal,
            stress_tolerance=stress_tolerance,
        )
    sign = -1.0 if test_type == "triaxial_extension" else 1.0
    keep, eps_s, dropped, _ = monotonic_strain(
        sign * (z - z[0]) / h0,
        tolerance=float(strain_tolerance),
        noise=strain_noise,
        on_reversal=on_reversal,
        path=path,
        lines=lines,
        field="Axial Displacement",
    )
    eps_a = sign * eps_s
    cell, pore, data = cell[keep], pore[keep], data[keep]
    vol = vol[keep] if vol is not None else None
    eps_v = volume_sign * (vol - vol[0]) / v0 if vol is not None else None
    drained = test_metadata["drainage"] == "drained"
    if eps_v is None and not drained:
        eps_v = np.zeros_like(eps_a)
    q, q_comment = _deviator(path, cols, data, eps_a, eps_v, a0)
    test = _shearing_test(path, test_type, test_metadata, eps_a, eps_v, q, cell - pore, pore - pore[0], e0)
    test["dropped_samples"] = dropped
    try:
        ds = schema.build_tests([test])
    except SchemaError as exc:
        raise ReadError(path, "; ".join(exc.violations)) from None
    ds["q"].attrs["comment"] = q_comment
    ds["eps_a"].attrs["comment"] = f"eps_a = (z - z0)/H0, H0 = {h0:g} mm"
    if "eps_v" in ds:
        ds["eps_v"].attrs["comment"] = (
            f"eps_v = {volume_sign:+d} (V - V0')/V0, V0 = {v0:.6g} mm3" if vol is not None else "eps_v = 0 (undrained)"
        )
    ds["p"].attrs["comment"] = "p = (cell - pore) + q/3"
    ds["source_file"].attrs = {"long_name": "file the test was imported from"}
    ds["dropped_samples"].attrs = {
        "long_name": "samples the axial-strain check dropped or held, and why ('' when none)"
    }
    ds.attrs["specimen_height_mm"] = h0
    ds.attrs["specimen_diameter_mm"] = d0
    return ds


def _gdslab_channels(path: Path, cols, data, lines):
    """(axial displacement [mm], cell pressure [kPa], pore pressure [kPa], volume change [mm3] or None):
    the channels of a GDSLAB stage; a missing reading is an error naming its lines."""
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
    return z, cell, pore, vol


def _shearing_test(path: Path, test_type: str, test_metadata: dict, eps_a, eps_v, q, sigma3, u, e0) -> dict:
    """The test dict of :func:`triaxds.schema.build_tests` of a shearing stage: p = sigma_3' + q/3, the
    excess pore pressure of an undrained test, e from e0 and eps_v, and the caller's test keys."""
    drained = test_metadata["drainage"] == "drained"
    test = dict(
        material=test_metadata.pop("material"),
        Cu=float(test_metadata.pop("Cu")),
        drainage=test_metadata.pop("drainage"),
        source=test_metadata.pop("source", "experiment"),
        test_id=test_metadata.pop("test_id", path.stem),
        test_type=test_type,
        confinement=as_kpa(test_metadata.pop("confinement", float(sigma3[0])), path=path),
        e0=float("nan") if e0 is None else float(e0),
        eps_a=eps_a,
        q=q,
        p=sigma3 + q / 3.0,
    )
    if not drained:
        test["u"] = u
    if eps_v is not None:
        test["eps_v"] = eps_v
        if e0 is not None:
            test["e"] = void_ratio_from_strain(float(e0), eps_v)
    test.update({k: v for k, v in test_metadata.items()})
    test["source_file"] = path.name
    return test


def _deviator(path, cols, data, eps_a, eps_v, a0):
    """q [kPa] of the stage: the exported deviator stress, else the axial force over the corrected area."""
    q = _get(path, cols, data, ["Deviator Stress"], "kPa", required=False)
    if q is not None:
        return q, "Deviator Stress column as exported"
    force = _get(path, cols, data, ["Axial Force", "Load Cell"], "kN", required=False)
    if force is None:
        raise ReadError(
            path,
            f"neither 'Deviator Stress' nor 'Axial Force'/'Load Cell' found; available columns: {sorted(cols)}",
            "Deviator Stress",
        )
    ev = eps_v if eps_v is not None else np.zeros_like(eps_a)
    area = a0 * (1.0 - ev) / (1.0 - eps_a)  # mm², right-cylinder correction
    return force * 1e3 / area * 1e3, "q = F / A, A = A0 (1 - eps_v)/(1 - eps_a)"  # kN -> N; N/mm² = MPa -> kPa


def _compression_stage(
    path, cols, data, lines, z, cell, pore, vol, h0, a0, v0, e0, volume_sign, test_type, meta, **checks
):
    """A consolidation (compression) stage: isotropic, or K0 (eps_r = 0, an ``oedometer`` test in the cell)."""
    if e0 is None:
        raise ReadError(path, f"a {test_type} stage needs e0, the void ratio at its start", "e0")
    if vol is None:
        raise ReadError(
            path, "a consolidation stage needs the 'Volume Change' (or 'Back Volume') column", "Volume Change"
        )
    eps_a = (z - z[0]) / h0
    eps_v = volume_sign * (vol - vol[0]) / v0
    q, q_comment = _deviator(path, cols, data, eps_a, eps_v, a0)
    sr = cell - pore
    if test_type == "isotropic_compression":
        vals = {"p": sr + q / 3.0, "q": q, "eps_a": eps_a, "eps_v": eps_v}
    else:
        vals = {"sigma_a": sr + q, "sigma_r": sr, "eps_a": eps_a, "eps_v": eps_v}
    meta = dict(meta)
    meta.setdefault("test_id", path.stem)
    meta["e0"] = float(e0)
    ds = _compression_test(path, vals, {}, lines, meta, test_type, list(vals), back_pressure=None, **checks)
    ds["eps_a"].attrs["comment"] = f"eps_a = (z - z0)/H0, H0 = {h0:g} mm"
    ds["eps_v"].attrs["comment"] = f"eps_v = {volume_sign:+d} (V - V0')/V0, V0 = {v0:.6g} mm3"
    if "q" in ds:
        ds["q"].attrs["comment"] = q_comment
    ds.attrs["specimen_height_mm"] = h0
    ds.attrs["specimen_diameter_mm"] = float(np.sqrt(4.0 * a0 / np.pi))
    return ds


def read_gdslab_stages(
    path,
    *,
    height_mm: float,
    diameter_mm: float,
    e0: float,
    consolidation_stage: int = 1,
    shearing_stage: int | None = None,
    consolidation: str = "isotropic",
    volume_sign: int = 1,
    strain_tolerance: float = DEFAULT_STRAIN_TOLERANCE,
    strain_noise: str = "drop",
    on_reversal: str = "error",
    stress_tolerance: float = DEFAULT_STRESS_TOLERANCE,
    test_type: str = "triaxial_compression",
    **test_metadata,
) -> xr.Dataset:
    """Read a consolidation stage and the shearing that follows it as two stages of one specimen.

    The consolidation (``consolidation="isotropic"``, or ``"k0"``: eps_r = 0, an ``oedometer`` test) is
    read with the specimen's size and void ratio *before* consolidation; the shearing starts from the
    state the consolidation ended in, measured rather than assumed: height H1 = H0 (1 - eps_a), volume
    V1 = V0 (1 - eps_v), diameter from V1 and H1, e0 of the shearing = the final void ratio of the
    consolidation, and its confinement the final sigma_r' measured.

    Parameters
    ----------
    height_mm, diameter_mm : specimen size before consolidation [mm]
    e0 : void ratio before consolidation [1]
    consolidation_stage, shearing_stage : stage numbers (default 1, and the last stage)
    consolidation : ``"isotropic"`` or ``"k0"``
    test_type : of the shearing stage (``"triaxial_compression"`` or ``"triaxial_extension"``)
    **test_metadata : ``material``, ``Cu``, ``drainage`` of the shearing (required), ``source``,
        ``test_id`` (the specimen's name; default: the file stem)

    Returns
    -------
    xarray.Dataset with two tests: ``<specimen>/consolidation`` (``stage = "consolidation"``) and
    ``<specimen>`` (``stage = "shearing"``), both with ``specimen = <specimen>``.
    """
    path = Path(path)
    if consolidation not in ("isotropic", "k0"):
        raise ReadError(path, f"consolidation must be 'isotropic' or 'k0', got {consolidation!r}", "consolidation")
    if test_type not in schema.SHEAR_TYPES:
        raise ReadError(
            path, f"the shearing stage is a triaxial test ({list(schema.SHEAR_TYPES)}), not {test_type!r}", "test_type"
        )
    _check_specimen(path, height_mm, diameter_mm, e0)
    spec = str(test_metadata.pop("test_id", path.stem))
    common = {k: test_metadata[k] for k in ("material", "Cu", "source") if k in test_metadata}
    checks: dict[str, Any] = dict(
        strain_tolerance=strain_tolerance,
        strain_noise=strain_noise,
        on_reversal=on_reversal,
        stress_tolerance=stress_tolerance,
        volume_sign=volume_sign,
    )
    cons = read_gdslab(
        path,
        height_mm=height_mm,
        diameter_mm=diameter_mm,
        e0=e0,
        stage=consolidation_stage,
        test_type="isotropic_compression" if consolidation == "isotropic" else "oedometer",
        test_id=f"{spec}/consolidation",
        **common,
        **checks,
    )
    cons = _as_stage(cons, spec, "consolidation")
    _, _, _, stages = _stage_rows(path, shearing_stage)
    if shearing_stage is None and stages and float(stages[-1]) == float(consolidation_stage):
        raise ReadError(
            path, f"the last stage is the consolidation stage {consolidation_stage}: no shearing stage", "Stage Number"
        )
    c = cons.isel(test=0)
    ea, ev = float(c["eps_a"].dropna("step")[-1]), float(c["eps_v"].dropna("step")[-1])
    e1 = float(c["e"].dropna("step")[-1])
    h1 = float(height_mm) * (1.0 - ea)
    v1 = np.pi * float(diameter_mm) ** 2 / 4.0 * float(height_mm) * (1.0 - ev)
    d1 = float(np.sqrt(4.0 * v1 / (np.pi * h1)))
    shear = _read_shearing(path, h1, d1, e1, shearing_stage, test_type, spec, test_metadata, checks)
    shear["e0"].attrs["comment"] = f"the final void ratio of the consolidation stage {spec}/consolidation"
    out = schema.combine([cons, shear])
    out.attrs["specimen_height_mm"] = float(height_mm)
    out.attrs["specimen_diameter_mm"] = float(diameter_mm)
    out.attrs["comment"] = (
        f"{spec}: consolidation (stage {consolidation_stage}) and shearing read from one export; the "
        f"shearing starts at H = {h1:.4g} mm, D = {d1:.4g} mm, e0 = {e1:.4g} (end of consolidation)"
    )
    return out


def _as_stage(ds: xr.Dataset, specimen: str, stage: str) -> xr.Dataset:
    # 'stage' names read_gdslab's stage number: the schema's stage coordinates are set afterwards
    return ds.assign_coords(specimen=("test", np.array([specimen])), stage=("test", np.array([stage])))


def _read_shearing(path, h1, d1, e1, stage, test_type, spec, meta, checks):
    ds = read_gdslab(
        path, height_mm=h1, diameter_mm=d1, e0=e1, stage=stage, test_type=test_type, test_id=spec, **meta, **checks
    )
    return _as_stage(ds, spec, "shearing")


__all__ = ["read_gdslab", "read_gdslab_stages"]
