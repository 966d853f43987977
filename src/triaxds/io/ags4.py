"""AGS4 files (``python-ags4``): triaxial summaries at failure and particle-size distributions.

AGS4 triaxial groups hold one row per specimen (and stage) with values *at failure* only, not
curves, so :func:`read_ags4` does not return the curve schema but an :class:`xarray.DataTree`:

``/triaxial_total``  (TRIG + TRIT, total-stress tests: UU)       dimension ``specimen``
``/triaxial_effective``  (TREG + TRET, effective-stress tests: CU, CD)  dimension ``specimen``
``/grading``  (GRAG + GRAT)   dimensions ``specimen`` and ``sieve``

One ``specimen`` entry per data row of TRIT/TRET (a stage of a multistage test is its own entry,
coordinate ``stage``).  Coordinates: the AGS key fields ``loca_id, samp_top, samp_ref, samp_type,
samp_id, spec_ref, spec_dpth``; TRIG/TREG fields (test type, condition, method, and for TREG the
cohesion and friction angle) are joined to each row by those keys.  Numeric fields keep their AGS
heading in the attribute ``ags_heading`` and are converted from the file's UNIT row: stresses to
kPa, strains to fractions (1), angles to degrees, everything else kept in its (CF-readable) unit;
a field whose UNIT is empty takes the unit of the AGS4 standard dictionary.  Derived at failure
(effective groups): ``sigma3_eff = cell_pressure - pore_pressure``, ``p = sigma3_eff + q/3``,
``eta = q/p``.  Grading: ``size`` [mm], ``passing`` [1] (sorted by size, NaN-padded), and per specimen
``d10, d30, d50, d60, Cu, Cc`` (log-linear interpolation, :mod:`triaxds.grading`; NaN where the data
do not bracket the fraction) next to the reported ``Cu_reported`` (GRAG_UC).

Malformed files (unreadable, no UNIT/TYPE row, none of the groups, an unknown unit or one of the
wrong dimension, text or a non-finite value such as ``inf`` in a numeric field, a physically
impossible value such as a negative cell pressure) raise :class:`~triaxds.exceptions.ReadError`
naming the group, data row and heading.  A group none of whose rows holds a value is left out
with a warning naming it, recorded in the root attribute ``dropped_groups`` (and by
:func:`ags4_to_archive` in the archive's ``history``).
"""

from __future__ import annotations

import functools
import re
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from .. import grading
from .._optional import require
from ..equations import volumetric_strain_from_void_ratio
from ..exceptions import ReadError, SchemaError
from .units import norm_unit, ureg

KEYS = ("LOCA_ID", "SAMP_TOP", "SAMP_REF", "SAMP_TYPE", "SAMP_ID", "SPEC_REF", "SPEC_DPTH")
_NUMERIC_TYPE = re.compile(r"^\d+(DP|SF|SCI)$")
#: heading -> (variable name, expected kind, long name)
FIELDS = {
    "TRIT_SDIA": ("diameter", "length", "specimen diameter"),
    "TRIT_SLEN": ("length", "length", "specimen length"),
    "TRIT_IMC": ("initial_water_content", "fraction%", "initial water content"),
    "TRIT_FMC": ("final_water_content", "fraction%", "final water content"),
    "TRIT_CELL": ("cell_pressure", "stress", "total cell pressure"),
    "TRIT_DEVF": ("q", "stress", "corrected deviator stress at failure"),
    "TRIT_BDEN": ("bulk_density", "density", "initial bulk density"),
    "TRIT_DDEN": ("dry_density", "density", "initial dry density"),
    "TRIT_STRN": ("eps_a", "strain", "axial strain at failure"),
    "TRIT_CU": ("cu", "stress", "undrained shear strength at failure"),
    "TRET_SDIA": ("diameter", "length", "specimen diameter"),
    "TRET_LEN": ("length", "length", "specimen length"),
    "TRET_IMC": ("initial_water_content", "fraction%", "initial water content"),
    "TRET_FMC": ("final_water_content", "fraction%", "final water content"),
    "TRET_BDEN": ("bulk_density", "density", "initial bulk density"),
    "TRET_DDEN": ("dry_density", "density", "initial dry density"),
    "TRET_CONP": ("consolidation_stress", "stress", "effective stress at end of consolidation / start of shear"),
    "TRET_CELL": ("cell_pressure", "stress", "total cell pressure during shearing"),
    "TRET_PWPI": ("pore_pressure_initial", "stress", "pore water pressure at start of shear"),
    "TRET_STRR": ("strain_rate", "rate", "rate of axial strain during shear"),
    "TRET_STRN": ("eps_a", "strain", "axial strain at failure"),
    "TRET_DEVF": ("q", "stress", "deviator stress at failure"),
    "TRET_PWPF": ("pore_pressure", "stress", "pore water pressure at failure"),
    "TRET_STV": ("eps_v", "strain", "volumetric strain at failure (drained only)"),
    "TRET_BACK": ("back_pressure", "stress", "final back pressure applied prior to shearing"),
    "TRET_VERT": ("consolidation_axial_strain", "strain", "vertical strain at end of consolidation"),
    "TRET_VOLM": ("consolidation_volumetric_strain", "strain", "volumetric strain at end of consolidation"),
    "TRET_IVR": ("initial_void_ratio", "ratio", "initial voids ratio"),
    "TRET_CVP": ("consolidation_vertical_stress", "stress", "effective vertical pressure at end of consolidation"),
    "TRET_CRP": ("consolidation_radial_stress", "stress", "effective radial pressure at end of consolidation"),
    "TREG_COH": ("cohesion", "stress", "cohesion intercept"),
    "TREG_PHI": ("phi", "angle", "effective angle of friction"),
    "GRAT_SIZE": ("size", "length", "sieve or particle size"),
    "GRAT_PERP": ("passing", "strain", "mass fraction passing"),
    "GRAG_UC": ("Cu_reported", "ratio", "uniformity coefficient d60/d10 reported in the file"),
}
#: variables that cannot be negative (a stress below 0 in a cell, a size or density of 0 or less)
_IMPOSSIBLE = {
    "cell_pressure": (0.0, True, "a total cell pressure must be positive"),
    "consolidation_stress": (0.0, False, "an effective consolidation stress cannot be negative"),
    "diameter": (0.0, True, "a specimen diameter must be positive"),
    "length": (0.0, True, "a specimen length must be positive"),
    "bulk_density": (0.0, True, "a density must be positive"),
    "dry_density": (0.0, True, "a density must be positive"),
    "size": (0.0, True, "a sieve size must be positive"),
}
_TARGET = {"stress": "kPa", "strain": "1", "angle": "degree", "length": "mm"}
_DIM = {"stress": "[pressure]", "length": "[length]", "density": "[mass] / [length] ** 3"}
_TEXT = {
    "TRIG_TYPE": "test_type",
    "TRIG_COND": "condition",
    "TRIG_METH": "method",
    "TRIT_MODE": "failure_mode",
    "TREG_TYPE": "test_type",
    "TREG_COND": "condition",
    "TREG_METH": "method",
    "TREG_FCR": "failure_criterion",
    "TRET_MODE": "failure_mode",
    "TRET_CONS": "consolidation",
    "TRET_DRN": "drainage_condition",
    "SPEC_DESC": "description",
}


def _load(path: Path):
    AGS4 = require("python_ags4.AGS4", "reading AGS4 files")

    if not path.exists():
        raise ReadError(path, "no such file")
    if path.stat().st_size == 0:
        raise ReadError(path, "empty file")
    try:
        tables, _ = AGS4.AGS4_to_dataframe(str(path))
    except Exception as exc:  # noqa: BLE001 - python-ags4 raises any type (IndexError, KeyError, UnicodeError ...) on a malformed file
        raise ReadError(path, f"not a readable AGS4 file: {exc}") from None
    if not tables:
        raise ReadError(path, "no AGS4 groups found (not an AGS4 file?)")
    return tables


def _group(path, tables, name, required=False):
    """(data rows as dict of str arrays, units, types) of an AGS4 group, or None when absent."""
    if name not in tables:
        if required:
            raise ReadError(path, f"group {name} missing (groups: {sorted(tables)})", name)
        return None
    df = tables[name]
    head = df["HEADING"].astype(str)
    if not (head == "UNIT").any() or not (head == "TYPE").any():
        raise ReadError(path, f"group {name} has no UNIT or TYPE row", name)
    units = df[head == "UNIT"].iloc[0].to_dict()
    types = df[head == "TYPE"].iloc[0].to_dict()
    data = df[head == "DATA"].drop(columns="HEADING").astype(str)
    # python-ags4 renames a repeated heading X to X_1: which column holds the values is then a guess
    copies = [c for c in data.columns if (m := re.match(r"^(.+)_\d+$", str(c))) and m.group(1) in data.columns]
    if copies:
        base = re.match(r"^(.+)_\d+$", str(copies[0])).group(1)  # type: ignore[union-attr]
        raise ReadError(path, f"group {name}: heading {base} appears more than once in its HEADING row; keep one", name)
    return {c: data[c].to_numpy() for c in data.columns}, units, types


@functools.cache
def _dictionary_units(group: str) -> dict:
    """Units of the AGS4 standard dictionary (v4.1.1) for a group, by heading."""
    AGS4 = require("python_ags4.AGS4", "reading AGS4 files")

    f = Path(str(AGS4.__file__)).with_name("Standard_dictionary_v4_1_1.ags")
    tables, _ = AGS4.AGS4_to_dataframe(str(f))
    d = tables["DICT"]
    d = d[(d["DICT_GRP"] == group) & (d["DICT_TYPE"] == "HEADING")]
    return dict(zip(d["DICT_HDNG"], d["DICT_UNIT"]))


def _numeric(path, group, heading, raw, unit, kind):
    vals = np.full(raw.size, np.nan)
    for i, s in enumerate(raw):
        s = s.strip()
        if s == "":
            continue
        try:
            vals[i] = float(s.lstrip("<>#~"))
        except ValueError:
            raise ReadError(path, f"group {group}, data row {i + 1}: text {s!r} in a numeric field", heading) from None
        if not np.isfinite(vals[i]):  # 'inf', 'nan', '1e999': an empty field is how AGS4 says "no value"
            raise ReadError(path, f"group {group}, data row {i + 1}: non-finite value {s!r}", heading)
    u = norm_unit(unit or "1").replace("deg", "degree") if unit else "1"
    if u in ("degreeree",):
        u = "degree"
    try:
        q = ureg().Quantity(vals, u)
    except Exception:  # noqa: BLE001 - pint's parser raises many types on malformed unit text (tokenize errors, AttributeError ...)
        raise ReadError(path, f"group {group}: unknown unit {unit!r}", heading) from None
    target = _TARGET.get(kind)
    if kind == "fraction%":
        target = "percent"
    if kind in _DIM and not q.check(_DIM[kind]):
        raise ReadError(path, f"group {group}: unit {unit!r} is not a {kind} unit", heading)
    if target is not None:
        import pint

        try:
            q = q.to(target)
        except (pint.DimensionalityError, pint.OffsetUnitCalculusError):
            raise ReadError(path, f"group {group}: unit {unit!r} cannot be converted to {target!r}", heading) from None
        out_unit = {"percent": "%", "degree": "degree"}.get(target, target)
    else:
        out_unit = unit or "1"
    return np.asarray(q.magnitude, dtype=float), out_unit


#: variables with an upper limit: an axial strain at failure above 100 % is a unit or entry error
_ABOVE = {"eps_a": (1.0, "an axial strain at failure cannot exceed 100 %")}


def _check_possible(path, group, heading, name, vals, unit):
    """ReadError naming the row and field of a physically impossible value (issue 13 #6)."""
    if name in _ABOVE:
        hi, why = _ABOVE[name]
        with np.errstate(invalid="ignore"):
            over = np.flatnonzero(np.abs(vals) > hi)
        if over.size:
            i = int(over[0])
            raise ReadError(path, f"group {group}, data row {i + 1}: {name} = {vals[i]:g} {unit}: {why}", heading)
    if name not in _IMPOSSIBLE:
        return
    lo, strict, why = _IMPOSSIBLE[name]
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero((vals <= lo) if strict else (vals < lo))
    if bad.size:
        i = int(bad[0])
        more = f" (and {bad.size - 1} more row(s))" if bad.size > 1 else ""
        raise ReadError(path, f"group {group}, data row {i + 1}: {name} = {vals[i]:g} {unit}: {why}{more}", heading)


def _key_tuples(rows: dict, n: int):
    empty = [""] * n
    cols = [[str(x).strip() for x in rows[k]] if k in rows else empty for k in KEYS]
    return list(zip(*cols)) if n else []


def _specimen_dataset(path, test_grp, gen_grp, tables) -> xr.Dataset | None:
    """The values at failure of a TRIT/TRET group (one entry per specimen or stage row), with the text and
    strength fields of its general group (TRIG/TREG) and sigma_3', p' and q/p' where they follow."""
    test = _group(path, tables, test_grp)
    if test is None:
        return None
    rows, units, _types = test
    n = len(next(iter(rows.values()))) if rows else 0
    data_vars, keep = _failure_fields(path, test_grp, rows, units, n)
    idx = np.flatnonzero(keep)  # rows with no value at all are placeholders
    keys = _key_tuples(rows, n)
    coords = _specimen_keys(rows, keys, idx, test_grp)
    ds = xr.Dataset({k: (d, v[idx], a) for k, (d, v, a) in data_vars.items()}, coords=coords)
    for h, name in _TEXT.items():
        if h.startswith(test_grp) and h in rows:
            ds[name] = (
                "specimen",
                np.array([rows[h][i].strip() for i in idx], dtype=str),
                {"long_name": name.replace("_", " ")},
            )
    gen = _group(path, tables, gen_grp)
    if gen is not None:
        _add_general_fields(path, ds, gen, gen_grp, [keys[i] for i in idx])
    if "cell_pressure" in ds and "pore_pressure" in ds and "q" in ds:
        _add_effective_stresses(path, ds, test_grp)
    ds.attrs = {"ags_groups": f"{gen_grp}+{test_grp}", "comment": "values at failure, one entry per specimen/stage row"}
    return ds


def _failure_fields(path, test_grp: str, rows: dict, units: dict, n: int) -> tuple[dict, np.ndarray]:
    """({name: (dim, values, attrs)} of the group's known fields in triaxds units, rows holding a value)."""
    dict_units = None
    data_vars, keep = {}, np.zeros(n, dtype=bool)
    for h, raw in rows.items():
        if h not in FIELDS:
            continue
        name, kind, long_name = FIELDS[h]
        unit = str(units.get(h, "")).strip()
        if not unit and kind not in ("ratio",):
            dict_units = dict_units or _dictionary_units(test_grp)
            unit = str(dict_units.get(h, "")).strip()
        if kind == "rate" and unit:
            vals = np.array([float(x) if x.strip() else np.nan for x in raw])
            out_unit = unit.replace("%/hr", "percent/hour")
        else:
            vals, out_unit = _numeric(path, test_grp, h, raw, unit, kind)
        _check_possible(path, test_grp, h, name, vals, out_unit)
        keep |= np.isfinite(vals)
        data_vars[name] = ("specimen", vals, {"units": out_unit, "long_name": long_name, "ags_heading": h})
    if not data_vars:
        raise ReadError(
            path,
            f"group {test_grp} holds none of the expected fields {sorted(k for k in FIELDS if k.startswith(test_grp))}",
            test_grp,
        )
    return data_vars, keep


def _specimen_keys(rows: dict, keys: list, idx: np.ndarray, test_grp: str) -> dict:
    """The AGS4 keys of the kept rows as coordinates (depths in m), and the test/stage reference."""
    coords = {
        k.lower(): ("specimen", np.array([keys[i][j] for i in idx], dtype=str), {"long_name": f"AGS4 key {k}"})
        for j, k in enumerate(KEYS)
    }
    for c in ("samp_top", "spec_dpth"):
        v = np.array([float(x) if x else np.nan for x in coords[c][1]])
        coords[c] = ("specimen", v, {"units": "m", "long_name": f"AGS4 key {c.upper()}"})
    tesn = rows.get(f"{test_grp}_TESN")
    coords["stage"] = (
        "specimen",
        np.array([str(tesn[i]).strip() if tesn is not None else "" for i in idx], dtype=str),
        {"long_name": "test/stage reference"},
    )
    return coords


def _add_general_fields(path, ds: xr.Dataset, gen, gen_grp: str, keys: list) -> None:
    """The text fields and the reported strength (TREG_COH, TREG_PHI) of the general group, by key."""
    grows, gunits, _ = gen
    m = len(next(iter(grows.values()))) if grows else 0
    lookup = {k: i for i, k in enumerate(_key_tuples(grows, m))}
    pos = [lookup.get(k) for k in keys]
    for h, name in _TEXT.items():
        if (h.startswith(gen_grp) or h == "SPEC_DESC") and h in grows:
            ds[name] = (
                "specimen",
                np.array([grows[h][p].strip() if p is not None else "" for p in pos], dtype=str),
                {"long_name": name.replace("_", " ")},
            )
    for h in ("TREG_COH", "TREG_PHI"):
        if h in grows:
            name, kind, long_name = FIELDS[h]
            vals, out_unit = _numeric(path, gen_grp, h, grows[h], str(gunits.get(h, "")).strip(), kind)
            ds[name] = (
                "specimen",
                np.array([vals[p] if p is not None else np.nan for p in pos]),
                {"units": out_unit, "long_name": long_name, "ags_heading": h},
            )


def _add_effective_stresses(path, ds: xr.Dataset, test_grp: str) -> None:
    """sigma_3' = cell - pore pressure, p' = sigma_3' + q/3 and q/p' at failure; a pore pressure above the
    cell pressure is an error naming the specimen."""
    s3 = (ds["cell_pressure"] - ds["pore_pressure"]).values
    with np.errstate(invalid="ignore"):
        above = np.flatnonzero(s3 < 0)
    if above.size:
        i = int(above[0])
        raise ReadError(
            path,
            f"group {test_grp}, specimen {i + 1} ({' '.join(str(ds[c].values[i]) for c in ('loca_id', 'spec_ref'))}): "
            f"pore pressure {float(ds['pore_pressure'].values[i]):g} kPa above the cell pressure "
            f"{float(ds['cell_pressure'].values[i]):g} kPa (an effective radial stress of {s3[i]:g} kPa)",
            f"{test_grp}_PWPF",
        )
    p = s3 + ds["q"].values / 3.0
    ds["sigma3_eff"] = (
        "specimen",
        s3,
        {"units": "kPa", "long_name": "effective radial stress at failure (cell - pore pressure)"},
    )
    ds["p"] = ("specimen", p, {"units": "kPa", "long_name": "mean effective stress at failure sigma3' + q/3"})
    ds["eta"] = ("specimen", ds["q"].values / p, {"units": "1", "long_name": "stress ratio q/p' at failure"})


def _grading_dataset(path, tables) -> xr.Dataset | None:
    """The particle-size distributions of GRAT (sieve sizes and fractions passing, per specimen), their
    characteristic sizes, Cu and Cc, and the values GRAG reports beside them."""
    grat = _group(path, tables, "GRAT")
    if grat is None:
        return None
    rows, units, _ = grat
    n = len(rows["GRAT_SIZE"])
    size, su = _numeric(
        path, "GRAT", "GRAT_SIZE", rows["GRAT_SIZE"], str(units.get("GRAT_SIZE", "")).strip() or "mm", "length"
    )
    _check_possible(path, "GRAT", "GRAT_SIZE", "size", size, su)
    perp_unit = str(units.get("GRAT_PERP", "")).strip() or "%"
    passing, _ = _numeric(path, "GRAT", "GRAT_PERP", rows["GRAT_PERP"], perp_unit, "strain")
    keys = _key_tuples(rows, n)
    order = list(dict.fromkeys(keys))
    S, P = _sieve_curves(keys, order, size, passing)
    coords = {
        k.lower(): ("specimen", np.array([o[j] for o in order], dtype=str), {"long_name": f"AGS4 key {k}"})
        for j, k in enumerate(KEYS)
    }
    for c in ("samp_top", "spec_dpth"):
        coords[c] = (
            "specimen",
            np.array([float(x) if x else np.nan for x in coords[c][1]]),
            {"units": "m", "long_name": f"AGS4 key {c.upper()}"},
        )
    ds = xr.Dataset(
        {
            "size": (
                ("specimen", "sieve"),
                S,
                {"units": "mm", "long_name": "sieve or particle size", "ags_heading": "GRAT_SIZE"},
            ),
            "passing": (
                ("specimen", "sieve"),
                P,
                {"units": "1", "long_name": "mass fraction passing", "ags_heading": "GRAT_PERP"},
            ),
        },
        coords=coords,
    )
    _add_grading_indices(ds, S, P)
    grag = _group(path, tables, "GRAG")
    if grag is not None:
        _add_reported_grading(path, ds, grag, order)
    ds.attrs = {"ags_groups": "GRAG+GRAT"}
    return ds


def _sieve_curves(keys: list, order: list, size: np.ndarray, passing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sizes, fractions passing) on (specimen, sieve), each specimen's finite points by size."""
    nmax = max(keys.count(k) for k in order)
    S = np.full((len(order), nmax), np.nan)
    P = np.full((len(order), nmax), np.nan)
    members: dict = {}
    for j, k in enumerate(keys):
        if np.isfinite(size[j]) and np.isfinite(passing[j]):
            members.setdefault(k, []).append(j)
    for i, k in enumerate(order):
        sel = members.get(k, [])
        sel.sort(key=lambda j: size[j])
        S[i, : len(sel)] = size[sel]
        P[i, : len(sel)] = passing[sel]
    return S, P


def _add_grading_indices(ds: xr.Dataset, S: np.ndarray, P: np.ndarray) -> None:
    """d10, d30, d50, d60 (log-linear between sieves), Cu = d60/d10 and Cc = d30^2/(d10 d60)."""
    stats = {name: np.full(S.shape[0], np.nan) for name in ("d10", "d30", "d50", "d60")}
    for i in range(S.shape[0]):
        ok = np.isfinite(S[i])
        if ok.sum() < 2:
            continue
        s, pp = S[i, ok], np.maximum.accumulate(np.clip(P[i, ok], 0, 1))  # rounding may break monotony
        for name, frac in (("d10", 0.1), ("d30", 0.3), ("d50", 0.5), ("d60", 0.6)):
            stats[name][i] = grading.characteristic_size(s, pp, frac)
    for name, v in stats.items():
        ds[name] = ("specimen", v, {"units": "mm", "long_name": f"size with {name[1:]} % passing (log-linear)"})
    ds["Cu"] = (
        "specimen",
        stats["d60"] / stats["d10"],
        {"units": "1", "long_name": "coefficient of uniformity d60/d10"},
    )
    ds["Cc"] = (
        "specimen",
        stats["d30"] ** 2 / (stats["d10"] * stats["d60"]),
        {"units": "1", "long_name": "coefficient of curvature d30^2/(d10 d60)"},
    )


def _add_reported_grading(path, ds: xr.Dataset, grag, order: list) -> None:
    """The uniformity coefficient, d60 and d30 that GRAG reports, by specimen key."""
    grows, gunits, _ = grag
    m = len(next(iter(grows.values())))
    lookup = {k: i for i, k in enumerate(_key_tuples(grows, m))}
    pos = [lookup.get(k) for k in order]
    for h, name, long_name in (
        ("GRAG_UC", "Cu_reported", "uniformity coefficient reported (GRAG_UC)"),
        ("GRAG_D60", "d60_reported", "d60 reported (GRAG_D60)"),
        ("GRAG_D30", "d30_reported", "d30 reported (GRAG_D30)"),
    ):
        if h not in grows:
            continue
        kind = "ratio" if h == "GRAG_UC" else "length"
        unit = str(gunits.get(h, "")).strip() or ("mm" if kind == "length" else "")
        vals, out_unit = _numeric(path, "GRAG", h, grows[h], unit, kind)
        ds[name] = (
            "specimen",
            np.array([vals[p] if p is not None else np.nan for p in pos]),
            {"units": out_unit if kind == "length" else "1", "long_name": long_name, "ags_heading": h},
        )


def _oedometer_dataset(
    path, tables, *, material=None, Cu=None, on_reversal="error", stress_tolerance=None
) -> xr.Dataset | None:
    """Oedometer tests of CONG/CONS as schema tests (``test_type = "oedometer"``), first loading only.

    One test per CONG specimen (its CONS rows by increment number): samples at the end of each
    increment, ``sigma_a`` = CONS_INCF (the vertical effective stress) [kPa], ``e`` = CONS_INCE;
    ``e0`` = CONG_IVR (the initial void ratio; else CONS_IVR of the first increment), ``eps_a = eps_v
    = (e0 - e)/(1 + e0)`` (eps_r = 0), ``confinement`` = the stress of the first increment.  No
    lateral stress in AGS4: ``sigma_r``, ``q`` and ``p`` are not given.  An unloading increment is a
    ReadError naming the specimen (cyclic loading is out of scope) unless ``on_reversal="truncate"``,
    which keeps the first loading branch and records what was dropped in ``dropped_samples``.
    """
    from .. import schema
    from .records import DEFAULT_STRESS_TOLERANCE

    cons = _cons_columns(path, tables)
    if cons is None:
        return None
    cong = _cong_columns(path, tables)
    tol = DEFAULT_STRESS_TOLERANCE if stress_tolerance is None else float(stress_tolerance)
    tests: list[dict] = []
    used_ids: set[str] = set()
    for k in dict.fromkeys(cons["keys"]):
        t = _oedometer_test(path, k, cons, cong, material, Cu, on_reversal, tol, len(tests))
        if t is None:
            continue
        while t["test_id"] in used_ids:
            t["test_id"] += "_"
        used_ids.add(t["test_id"])
        tests.append(t)
    if not tests:
        return None
    try:
        ds = schema.build_tests(tests)
    except SchemaError as exc:
        raise ReadError(path, f"oedometer tests (CONG/CONS): {'; '.join(exc.violations)}") from None
    return _oedometer_attrs(ds)


def _cons_columns(path, tables) -> dict | None:
    """The CONS group's columns: stress and void ratios at the end of each increment, the void ratio at
    its start, increment numbers and specimen keys (None without a CONS group)."""
    cons = _group(path, tables, "CONS")
    if cons is None:
        return None
    rows, units, _ = cons
    n = len(next(iter(rows.values()))) if rows else 0
    for h in ("CONS_INCF", "CONS_INCE"):
        if h not in rows:
            raise ReadError(path, f"group CONS has no {h} (stress and void ratio at the end of each increment)", h)
    stress, _ = _numeric(
        path, "CONS", "CONS_INCF", rows["CONS_INCF"], str(units.get("CONS_INCF", "")).strip() or "kPa", "stress"
    )
    e_start = (
        _numeric(path, "CONS", "CONS_IVR", rows["CONS_IVR"], "", "ratio")[0]
        if "CONS_IVR" in rows
        else np.full(n, np.nan)
    )
    return {
        "n": n,
        "stress": stress,
        "e_end": _numeric(path, "CONS", "CONS_INCE", rows["CONS_INCE"], "", "ratio")[0],
        "e_start": e_start,
        "incn": np.array([str(x).strip() for x in rows.get("CONS_INCN", [str(i + 1) for i in range(n)])]),
        "keys": _key_tuples(rows, n),
    }


def _cong_columns(path, tables) -> dict:
    """The CONG group's rows by specimen key: initial void ratio, diameter and height (empty without one)."""
    gen = _group(path, tables, "CONG")
    if gen is None:
        return {"lookup": {}, "rows": {}, "ivr": np.zeros(0), "num": {}}
    grows, gunits, _ = gen
    m = len(next(iter(grows.values()))) if grows else 0
    ivr = (
        _numeric(path, "CONG", "CONG_IVR", grows["CONG_IVR"], "", "ratio")[0]
        if "CONG_IVR" in grows
        else np.full(m, np.nan)
    )
    num = {
        h: _numeric(path, "CONG", h, grows[h], str(gunits.get(h, "")).strip() or "mm", "length")[0]
        for h in ("CONG_SDIA", "CONG_HIGT")
        if h in grows
    }
    return {"lookup": {k: i for i, k in enumerate(_key_tuples(grows, m))}, "rows": grows, "ivr": ivr, "num": num}


def _increments_of(k, cons: dict) -> list[int]:
    """The CONS rows of specimen ``k`` by CONS_INCN, in file order where it is not a number."""
    idx = [i for i in range(cons["n"]) if cons["keys"][i] == k]
    filed = {i: r for r, i in enumerate(idx)}  # list.sort empties idx meanwhile
    incn = cons["incn"]

    def incr(i):
        try:
            return float(incn[i])
        except ValueError:
            return float(filed[i])

    idx.sort(key=incr)
    return idx


def _oedometer_test(path, k, cons: dict, cong: dict, material, Cu, on_reversal, tol: float, n_before: int):
    """One specimen's first loading as a test dict of :func:`triaxds.schema.build_tests` (None when it
    has no finite increment)."""
    from .records import first_loading

    idx = _increments_of(k, cons)
    s, e = cons["stress"][idx], cons["e_end"][idx].copy()
    # the void ratio at the end of an increment is the one at the start of the next (the same state),
    # which files often give to more decimals (Portadown: CONS_IVR 3DP, CONS_INCE 2DP)
    nxt = np.array([cons["e_start"][j] for j in idx[1:]] + [np.nan])
    e = np.where(np.isfinite(nxt), nxt, e)
    ok = np.isfinite(s) & np.isfinite(e)
    if not ok.any():
        return None
    idx = [i for i, good in zip(idx, ok) if good]
    s, e = s[ok], e[ok]
    label = " ".join(x for x in k if x)
    lines = np.array([i + 1 for i in idx])
    gi = cong["lookup"].get(k)
    e0 = float(cong["ivr"][gi]) if gi is not None and np.isfinite(cong["ivr"][gi]) else float(cons["e_start"][idx[0]])
    if not np.isfinite(e0):
        raise ReadError(path, f"oedometer test {label}: no initial void ratio (CONG_IVR or CONS_IVR)", "CONG_IVR")
    try:
        keep, note = first_loading(
            s, tolerance=tol, noise="keep", on_reversal=on_reversal, path=path, lines=lines, field="CONS_INCF"
        )
    except ReadError as exc:
        raise ReadError(
            path,
            f"oedometer test {label} (CONS data rows {lines[0]}-{lines[-1]}): {exc.problem.replace('line', 'data row')}",
            "CONS_INCF",
        ) from None
    s, e = s[keep], e[keep]
    if s.size < 2:
        raise ReadError(path, f"oedometer test {label}: fewer than two increments of first loading", "CONS_INCF")
    grows = cong["rows"]
    desc = str(grows["SPEC_DESC"][gi]).strip() if gi is not None and "SPEC_DESC" in grows else ""
    eps = volumetric_strain_from_void_ratio(e, e0)
    t = dict(
        test_id="_".join(x for x in k if x) or f"CONS_{n_before + 1}",
        material=material or desc or k[0] or "unknown",
        source="experiment",
        Cu=float("nan") if Cu is None else float(Cu),
        confinement=float(s[0]),
        drainage="drained",
        e0=e0,
        test_type="oedometer",
        sigma_a=s,
        e=e,
        eps_a=eps,
        eps_v=eps,
        dropped_samples=note.replace("line", "data row"),
        description=desc,
        **{c.lower(): (float(v) if c in ("SAMP_TOP", "SPEC_DPTH") and v else v) for c, v in zip(KEYS, k)},
    )
    if gi is not None:
        for h, name in (("CONG_SDIA", "diameter"), ("CONG_HIGT", "height")):
            if h in cong["num"]:
                t[name] = float(cong["num"][h][gi])
        if "CONG_TYPE" in grows:
            t["ags_test_type"] = str(grows["CONG_TYPE"][gi]).strip()
    for c in ("samp_top", "spec_dpth"):
        if isinstance(t[c], str):
            t[c] = float("nan")
    return t


def _oedometer_attrs(ds: xr.Dataset) -> xr.Dataset:
    """The oedometer dataset's comments, AGS4 headings and key attributes."""
    ds["eps_a"].attrs["comment"] = "eps_a = eps_v = (e0 - e)/(1 + e0), e0 = CONG_IVR (eps_r = 0)"
    ds["sigma_a"].attrs["ags_heading"] = "CONS_INCF"
    ds["e"].attrs["ags_heading"] = "CONS_INCE"
    ds["e"].attrs["comment"] = (
        "void ratio at the end of each increment: CONS_IVR of the next increment where given "
        "(the same state), else CONS_INCE"
    )
    ds["e0"].attrs["comment"] = "initial void ratio CONG_IVR"
    for c in ("samp_top", "spec_dpth"):
        ds[c].attrs = {"units": "m", "long_name": f"AGS4 key {c.upper()}"}
    for c in ("loca_id", "samp_ref", "samp_type", "samp_id", "spec_ref"):
        ds[c].attrs = {"long_name": f"AGS4 key {c.upper()}"}
    for c, unit in (("diameter", "mm"), ("height", "mm")):
        if c in ds.variables:
            ds[c].attrs = {"units": unit, "long_name": f"specimen {c} (CONG_{'SDIA' if c == 'diameter' else 'HIGT'})"}
    ds["dropped_samples"].attrs = {"long_name": "increments of an unloading stage dropped, and why ('' when none)"}
    ds.attrs.update(ags_groups="CONG+CONS", comment="oedometer tests, first loading (end of each increment)")
    return ds


def read_ags4(
    path,
    *,
    oedometer: bool = False,
    on_reversal: str = "error",
    material: str | None = None,
    Cu: float | None = None,
    stress_tolerance: float | None = None,
) -> xr.DataTree:
    """Read the triaxial summary (TRIG/TRIT, TREG/TRET), grading (GRAG/GRAT) and, when asked, the
    oedometer (CONG/CONS) groups of an AGS4 file.

    Parameters
    ----------
    path : str or Path
    oedometer : bool
        Read CONG/CONS as schema oedometer tests (node ``oedometer``; :func:`_oedometer_dataset`).  When
        False (default) and the file has them, the root attribute ``groups_not_read`` says so.
    on_reversal : {"error", "truncate"}
        An unloading increment of an oedometer test: an error (default: cyclic loading is out of
        scope) or keep the first loading branch (recorded per test in ``dropped_samples``).
    material, Cu : name and grading of the oedometer tests (default: the specimen description, Cu unknown)
    stress_tolerance : step back of the stress read as noise (:func:`triaxds.io.tables.first_loading`)

    Returns an :class:`xarray.DataTree` with the groups ``triaxial_total``, ``triaxial_effective``,
    ``grading`` and ``oedometer`` that the file holds (structure in the module docstring).  Raises
    :class:`~triaxds.exceptions.ReadError` for a malformed file or when none of them is present.
    """
    path = Path(path)
    tables = _load(path)
    out = {}
    dropped = []
    not_read = ""
    if "CONG" in tables and "CONS" not in tables:
        raise ReadError(path, "group CONG present without its results group CONS", "CONS")
    if oedometer:
        o = _oedometer_dataset(
            path, tables, material=material, Cu=Cu, on_reversal=on_reversal, stress_tolerance=stress_tolerance
        )
        if o is not None:
            out["/oedometer"] = o
        elif "CONS" in tables:
            dropped.append("AGS4 group CONS left out: none of its rows holds a stress and a void ratio")
    elif "CONS" in tables:
        rows = _group(path, tables, "CONS")[0]
        nspec = len(set(_key_tuples(rows, len(next(iter(rows.values()))) if rows else 0)))
        not_read = (
            f"CONG/CONS: {nspec} oedometer test(s) not read (read_ags4(..., oedometer=True), "
            "triaxds import ags4 --oedometer)"
        )
    for name, (tg, gg) in {"triaxial_total": ("TRIT", "TRIG"), "triaxial_effective": ("TRET", "TREG")}.items():
        if gg in tables and tg not in tables:
            raise ReadError(path, f"group {gg} present without its results group {tg}", tg)
        ds = _specimen_dataset(path, tg, gg, tables)
        if ds is not None and ds.sizes.get("specimen", 0):
            out[f"/{name}"] = ds
        elif ds is not None:
            dropped.append(f"AGS4 group {tg} left out: none of its rows holds a value")
    if "GRAG" in tables and "GRAT" not in tables:
        raise ReadError(path, "group GRAG present without its results group GRAT", "GRAT")
    g = _grading_dataset(path, tables)
    if g is not None and np.isfinite(g["passing"].values).any():
        out["/grading"] = g
    elif g is not None:
        dropped.append("AGS4 group GRAT left out: none of its rows holds a size and a passing fraction")
    for msg in dropped:
        warnings.warn(f"{path.name}: {msg}", UserWarning, stacklevel=2)
    if not out:
        if not_read:
            raise ReadError(path, f"none of the groups TRIG/TRIT, TREG/TRET, GRAG/GRAT found; {not_read}", "CONS")
        raise ReadError(
            path,
            f"none of the groups TRIG/TRIT, TREG/TRET, GRAG/GRAT, CONG/CONS found (groups: {sorted(tables)})"
            if not dropped
            else "; ".join(dropped),
            "TRIT",
        )
    attrs = {
        "source_file": path.name,
        "comment": "AGS4 summary values at failure, particle-size distributions"
        + (" and oedometer tests" if "/oedometer" in out else ""),
    }
    if dropped:
        attrs["dropped_groups"] = "; ".join(dropped)
    if not_read:
        attrs["groups_not_read"] = not_read
    proj = _group(path, tables, "PROJ")
    if proj is not None and "PROJ_NAME" in proj[0] and len(proj[0]["PROJ_NAME"]):
        attrs["project"] = str(proj[0]["PROJ_NAME"][0]).strip()
    out["/"] = xr.Dataset(attrs=attrs)
    return xr.DataTree.from_dict(out)


def ags4_to_archive(path, archive, group: str = "ags4", **options) -> list[str]:
    """Read an AGS4 file and write its groups under ``/<group>/`` of an archive; return the group paths.

    ``options`` go to :func:`read_ags4` (``oedometer=True``, ``on_reversal``, ``material``, ``Cu``).
    """
    from .archive import to_archive

    tree = read_ags4(path, **options)
    groups = {f"{group}/{Path(path).stem}/{node.name}": node.to_dataset() for node in tree.children.values()}
    note = tree.attrs.get("dropped_groups")
    to_archive(groups, archive, note=f"{Path(path).name}: {note}" if note else None)
    return ["/" + g for g in groups]


__all__ = ["FIELDS", "ags4_to_archive", "read_ags4"]
