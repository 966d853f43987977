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
heading in the attribute ``ags_heading`` and are converted from the file's UNIT row (parsed by pint:
``deg``, ``degree`` and ``°`` alike): stresses to kPa, strains to fractions (1), angles to degrees,
everything else kept in its (CF-readable) unit; a field whose UNIT is empty takes the unit of the AGS4
standard dictionary.  Which heading goes to which variable, and the kind of quantity it holds, is the
table of :mod:`triaxds.io._ags4_headings` (shared with :func:`triaxds.io.export.to_ags4`); every
variable's ``long_name`` is the registry's (``data_schema/triaxds-1.1-groups.json``, section ``ags4``).  Derived at failure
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

import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pint
import xarray as xr

from .. import grading, schema
from .._optional import require
from ..equations import volumetric_strain_from_void_ratio
from ..exceptions import ReadError, SchemaError
from ._ags4_headings import (
    DEPTH_KEYS,
    KEYS,
    KINDS,
    NODE_OF_GROUP,
    NUMERIC,
    TEXT,
    ags4_attrs,
    dictionary,
    key_attrs,
    node_variables,
)
from .archive import to_archive
from .records import DEFAULT_STRESS_TOLERANCE, first_loading
from .units import norm_unit, ureg

_NUMERIC_TYPE = re.compile(r"^\d+(DP|SF|SCI)$")
_SUMMARY_NODES = ("triaxial_total", "triaxial_effective", "grading")
#: heading -> (variable name, expected kind, long name) of the numeric fields of the triaxial and grading
#: groups (the table of :mod:`triaxds.io._ags4_headings`, long names from the registry)
FIELDS = {
    h: (e.variable, e.kind, ags4_attrs(NODE_OF_GROUP[e.group], e.variable)["long_name"])
    for h, e in NUMERIC.items()
    if NODE_OF_GROUP.get(e.group) in _SUMMARY_NODES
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
#: variables with an upper limit: an axial strain at failure above 100 % is a unit or entry error
_ABOVE = {"eps_a": (1.0, "an axial strain at failure cannot exceed 100 %")}
#: general group -> results group: a general group without its results is a malformed file
_RESULTS_OF = {"CONG": "CONS", "TRIG": "TRIT", "TREG": "TRET", "GRAG": "GRAT"}

_Rows = dict[str, np.ndarray]
_Group = tuple[_Rows, dict, dict]


# --------------------------------------------------------------------------------------------
# groups and fields of the file
# --------------------------------------------------------------------------------------------
def _load(path: Path) -> dict:
    """The file's groups as python-ags4 reads them (``{group: DataFrame}``); ReadError for a missing, empty
    or unreadable file."""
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


def _group(path, tables, name, required=False) -> _Group | None:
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


def _n_rows(rows: _Rows) -> int:
    """Number of DATA rows of a group."""
    return len(next(iter(rows.values()))) if rows else 0


def _unit_of(units: dict, heading: str, default: str = "") -> str:
    """The UNIT of a heading as the file gives it, else ``default``."""
    return str(units.get(heading, "")).strip() or default


def _parse_numbers(path, group: str, heading: str, raw) -> np.ndarray:
    """The values of a numeric field (NaN where empty; a leading ``< > # ~`` qualifier dropped).

    Text, and a non-finite value (``inf``, ``nan``, ``1e999``), are a ReadError naming the data row: an
    empty field is how AGS4 says "no value".
    """
    vals = np.full(len(raw), np.nan)
    for i, s in enumerate(raw):
        s = s.strip()
        if s == "":
            continue
        try:
            vals[i] = float(s.lstrip("<>#~"))
        except ValueError:
            raise ReadError(path, f"group {group}, data row {i + 1}: text {s!r} in a numeric field", heading) from None
        if not np.isfinite(vals[i]):
            raise ReadError(path, f"group {group}, data row {i + 1}: non-finite value {s!r}", heading)
    return vals


def _quantity(path, group: str, heading: str, vals: np.ndarray, unit: str) -> pint.Quantity:
    """``vals`` in the unit the file states, parsed by pint (``deg``, ``degree`` and ``°`` alike; an empty
    unit is dimensionless); an unknown unit is a ReadError."""
    try:
        return ureg().Quantity(vals, norm_unit(unit) if unit else "1")
    except Exception:  # noqa: BLE001 - pint's parser raises many types on malformed unit text (tokenize errors, AttributeError ...)
        raise ReadError(path, f"group {group}: unknown unit {unit!r}", heading) from None


def _numeric(path, group: str, heading: str, raw, unit: str, kind: str) -> tuple[np.ndarray, str]:
    """The values of a numeric field in the unit of its kind (:data:`~triaxds.io._ags4_headings.KINDS`:
    stresses in kPa, strains as fractions, lengths in mm, angles in degrees, water contents in %), and
    that unit; a kind without a target keeps the file's unit.  A unit of the wrong dimension is a ReadError.
    """
    vals = _parse_numbers(path, group, heading, raw)
    q = _quantity(path, group, heading, vals, unit)
    k = KINDS[kind]
    if k.dimension is not None and not q.check(k.dimension):
        raise ReadError(path, f"group {group}: unit {unit!r} is not a {kind} unit", heading)
    if k.target is None:
        return np.asarray(q.magnitude, dtype=float), unit or "1"
    try:
        q = q.to(k.target)
    except (pint.DimensionalityError, pint.OffsetUnitCalculusError):
        raise ReadError(path, f"group {group}: unit {unit!r} cannot be converted to {k.target!r}", heading) from None
    return np.asarray(q.magnitude, dtype=float), str(k.written)


def _first_outside(outside: np.ndarray) -> tuple[int, int]:
    """(first row where ``outside`` holds, number of such rows); (-1, 0) when none."""
    bad = np.flatnonzero(outside)
    return (int(bad[0]), int(bad.size)) if bad.size else (-1, 0)


def _check_possible(path, group, heading, name, vals, unit) -> None:
    """ReadError naming the row and field of a physically impossible value (issue 13 #6)."""
    with np.errstate(invalid="ignore"):
        if name in _ABOVE:
            hi, why = _ABOVE[name]
            i, _ = _first_outside(np.abs(vals) > hi)
            if i >= 0:
                raise ReadError(path, f"group {group}, data row {i + 1}: {name} = {vals[i]:g} {unit}: {why}", heading)
        if name not in _IMPOSSIBLE:
            return
        lo, strict, why = _IMPOSSIBLE[name]
        i, n = _first_outside((vals <= lo) if strict else (vals < lo))
    if i >= 0:
        more = f" (and {n - 1} more row(s))" if n > 1 else ""
        raise ReadError(path, f"group {group}, data row {i + 1}: {name} = {vals[i]:g} {unit}: {why}{more}", heading)


def _key_tuples(rows: _Rows, n: int) -> list[tuple]:
    """The AGS4 keys (:data:`KEYS`) of each data row, as stripped strings ('' where a key is absent)."""
    empty = [""] * n
    cols = [[str(x).strip() for x in rows[k]] if k in rows else empty for k in KEYS]
    return list(zip(*cols)) if n else []


def _positions(rows: _Rows, keys: Sequence[tuple]) -> list[int | None]:
    """The data row of a group holding each specimen key of ``keys`` (None where it has none)."""
    lookup = {k: i for i, k in enumerate(_key_tuples(rows, _n_rows(rows)))}
    return [lookup.get(k) for k in keys]


def _at(vals: np.ndarray, pos: Sequence[int | None]) -> np.ndarray:
    """``vals`` at the rows ``pos`` (NaN where None)."""
    return np.array([vals[p] if p is not None else np.nan for p in pos])


def _key_coords(keys: Sequence[tuple]) -> dict:
    """The AGS4 keys of the specimens ``keys`` as coordinates on ``specimen`` (depths in m)."""
    coords = {}
    for j, k in enumerate(KEYS):
        col = np.array([key[j] for key in keys], dtype=str)
        if k in DEPTH_KEYS:
            coords[k.lower()] = ("specimen", np.array([float(x) if x else np.nan for x in col]), key_attrs(k))
        else:
            coords[k.lower()] = ("specimen", col, key_attrs(k))
    return coords


# --------------------------------------------------------------------------------------------
# triaxial summaries at failure (TRIG/TRIT, TREG/TRET)
# --------------------------------------------------------------------------------------------
def _specimen_dataset(path, test_grp, gen_grp, tables) -> xr.Dataset | None:
    """The values at failure of a TRIT/TRET group (one entry per specimen or stage row), with the text and
    strength fields of its general group (TRIG/TREG) and sigma_3', p' and q/p' where they follow."""
    test = _group(path, tables, test_grp)
    if test is None:
        return None
    rows, units, _types = test
    n = _n_rows(rows)
    data_vars, keep = _failure_fields(path, test_grp, rows, units, n)
    idx = np.flatnonzero(keep)  # rows with no value at all are placeholders
    keys = _key_tuples(rows, n)
    coords = _specimen_keys(rows, keys, idx, test_grp)
    ds = xr.Dataset({k: (d, v[idx], a) for k, (d, v, a) in data_vars.items()}, coords=coords)
    node = NODE_OF_GROUP[test_grp]
    pos = [int(i) for i in idx]
    _add_text_fields(ds, rows, pos, node, lambda h: h.startswith(test_grp))
    gen = _group(path, tables, gen_grp)
    if gen is not None:
        _add_general_fields(path, ds, gen, gen_grp, [keys[i] for i in idx])
    if "cell_pressure" in ds and "pore_pressure" in ds and "q" in ds:
        _add_effective_stresses(path, ds, test_grp)
    ds.attrs = {"ags_groups": f"{gen_grp}+{test_grp}", "comment": "values at failure, one entry per specimen/stage row"}
    return ds


def _field_values(path, test_grp: str, heading: str, raw, unit: str, kind: str) -> tuple[np.ndarray, str]:
    """A field of a results group in triaxds units; a rate keeps the file's unit (pint's spelling of %/hr)."""
    if kind == "rate" and unit:
        vals = np.array([float(x) if x.strip() else np.nan for x in raw])
        return vals, unit.replace("%/hr", "percent/hour")
    return _numeric(path, test_grp, heading, raw, unit, kind)


def _failure_fields(path, test_grp: str, rows: _Rows, units: dict, n: int) -> tuple[dict, np.ndarray]:
    """({name: (dim, values, attrs)} of the group's known fields in triaxds units, rows holding a value).

    A field whose UNIT is empty takes the unit of the AGS4 standard dictionary (a ratio has none).
    """
    node = NODE_OF_GROUP[test_grp]
    data_vars, keep = {}, np.zeros(n, dtype=bool)
    for h, raw in rows.items():
        if h not in FIELDS:
            continue
        name, kind, _ = FIELDS[h]
        unit = _unit_of(units, h)
        if not unit and kind != "ratio":
            unit = str(dictionary(test_grp).get(h, ("", ""))[0]).strip()  # the standard dictionary (v4.1.1)
        vals, out_unit = _field_values(path, test_grp, h, raw, unit, kind)
        _check_possible(path, test_grp, h, name, vals, out_unit)
        keep |= np.isfinite(vals)
        attrs = {"units": out_unit, "long_name": ags4_attrs(node, name)["long_name"], "ags_heading": h}
        data_vars[name] = ("specimen", vals, attrs)
    if not data_vars:
        raise ReadError(
            path,
            f"group {test_grp} holds none of the expected fields {sorted(k for k in FIELDS if k.startswith(test_grp))}",
            test_grp,
        )
    return data_vars, keep


def _specimen_keys(rows: _Rows, keys: list, idx: np.ndarray, test_grp: str) -> dict:
    """The AGS4 keys of the kept rows as coordinates (depths in m), and the test/stage reference."""
    coords = _key_coords([keys[i] for i in idx])
    tesn = rows.get(f"{test_grp}_TESN")
    coords["stage"] = (
        "specimen",
        np.array([str(tesn[i]).strip() if tesn is not None else "" for i in idx], dtype=str),
        ags4_attrs(NODE_OF_GROUP[test_grp], "stage"),
    )
    return coords


def _add_text_fields(ds: xr.Dataset, rows: _Rows, pos: Sequence[int | None], node: str, wanted) -> None:
    """The text fields of ``rows`` whose heading is ``wanted``, at the rows ``pos`` ('' where None)."""
    for h, name in TEXT.items():
        if wanted(h) and h in rows:
            ds[name] = (
                "specimen",
                np.array([rows[h][p].strip() if p is not None else "" for p in pos], dtype=str),
                ags4_attrs(node, name),
            )


def _add_general_fields(path, ds: xr.Dataset, gen: _Group, gen_grp: str, keys: list) -> None:
    """The text fields and the reported strength (TREG_COH, TREG_PHI) of the general group, by key."""
    grows, gunits, _ = gen
    pos = _positions(grows, keys)
    node = NODE_OF_GROUP[gen_grp]
    _add_text_fields(ds, grows, pos, node, lambda h: h.startswith(gen_grp) or h == "SPEC_DESC")
    for h, entry in NUMERIC.items():
        if entry.group == gen_grp and h in grows:
            vals, out_unit = _numeric(path, gen_grp, h, grows[h], _unit_of(gunits, h), entry.kind)
            attrs = {"units": out_unit, "long_name": ags4_attrs(node, entry.variable)["long_name"], "ags_heading": h}
            ds[entry.variable] = ("specimen", _at(vals, pos), attrs)


def _add_effective_stresses(path, ds: xr.Dataset, test_grp: str) -> None:
    """sigma_3' = cell - pore pressure, p' = sigma_3' + q/3 and q/p' at failure; a pore pressure above the
    cell pressure is an error naming the specimen."""
    s3 = (ds["cell_pressure"] - ds["pore_pressure"]).values
    with np.errstate(invalid="ignore"):
        i, _ = _first_outside(s3 < 0)
    if i >= 0:
        raise ReadError(
            path,
            f"group {test_grp}, specimen {i + 1} ({' '.join(str(ds[c].values[i]) for c in ('loca_id', 'spec_ref'))}): "
            f"pore pressure {float(ds['pore_pressure'].values[i]):g} kPa above the cell pressure "
            f"{float(ds['cell_pressure'].values[i]):g} kPa (an effective radial stress of {s3[i]:g} kPa)",
            f"{test_grp}_PWPF",
        )
    p = s3 + ds["q"].values / 3.0
    node = NODE_OF_GROUP[test_grp]
    for name, vals in (("sigma3_eff", s3), ("p", p), ("eta", ds["q"].values / p)):
        ds[name] = ("specimen", vals, ags4_attrs(node, name))


# --------------------------------------------------------------------------------------------
# particle-size distributions (GRAG/GRAT)
# --------------------------------------------------------------------------------------------
def _grading_dataset(path, tables) -> xr.Dataset | None:
    """The particle-size distributions of GRAT (sieve sizes and fractions passing, per specimen), their
    characteristic sizes, Cu and Cc, and the values GRAG reports beside them."""
    grat = _group(path, tables, "GRAT")
    if grat is None:
        return None
    rows, units, _ = grat
    n = len(rows["GRAT_SIZE"])
    size, su = _numeric(path, "GRAT", "GRAT_SIZE", rows["GRAT_SIZE"], _unit_of(units, "GRAT_SIZE", "mm"), "length")
    _check_possible(path, "GRAT", "GRAT_SIZE", "size", size, su)
    passing, _ = _numeric(path, "GRAT", "GRAT_PERP", rows["GRAT_PERP"], _unit_of(units, "GRAT_PERP", "%"), "strain")
    keys = _key_tuples(rows, n)
    order = list(dict.fromkeys(keys))
    S, P = _sieve_curves(keys, order, size, passing)
    curves = {
        name: (("specimen", "sieve"), v, {**ags4_attrs("grading", name), "ags_heading": h})
        for name, v, h in (("size", S, "GRAT_SIZE"), ("passing", P, "GRAT_PERP"))
    }
    ds = xr.Dataset(curves, coords=_key_coords(order))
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
    stats["Cu"] = stats["d60"] / stats["d10"]
    stats["Cc"] = stats["d30"] ** 2 / (stats["d10"] * stats["d60"])
    for name, v in stats.items():
        ds[name] = ("specimen", v, ags4_attrs("grading", name))


def _add_reported_grading(path, ds: xr.Dataset, grag: _Group, order: list) -> None:
    """The uniformity coefficient, d60 and d30 that GRAG reports, by specimen key."""
    grows, gunits, _ = grag
    pos = _positions(grows, order)
    for h, entry in NUMERIC.items():
        if entry.group != "GRAG" or h not in grows:
            continue
        unit = _unit_of(gunits, h, "mm" if entry.kind == "length" else "")
        vals, _ = _numeric(path, "GRAG", h, grows[h], unit, entry.kind)
        # a reported Cu is dimensionless whatever UNIT the file gives it
        ds[entry.variable] = ("specimen", _at(vals, pos), {**ags4_attrs("grading", entry.variable), "ags_heading": h})


# --------------------------------------------------------------------------------------------
# oedometer tests (CONG/CONS)
# --------------------------------------------------------------------------------------------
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


def _ratio_column(path, group: str, rows: _Rows, heading: str, n: int) -> np.ndarray:
    """A void ratio column of a group (NaN where the group lacks it)."""
    if heading not in rows:
        return np.full(n, np.nan)
    return _numeric(path, group, heading, rows[heading], "", "ratio")[0]


def _cons_columns(path, tables) -> dict | None:
    """The CONS group's columns: stress and void ratios at the end of each increment, the void ratio at
    its start, increment numbers and specimen keys (None without a CONS group)."""
    cons = _group(path, tables, "CONS")
    if cons is None:
        return None
    rows, units, _ = cons
    n = _n_rows(rows)
    for h in ("CONS_INCF", "CONS_INCE"):
        if h not in rows:
            raise ReadError(path, f"group CONS has no {h} (stress and void ratio at the end of each increment)", h)
    stress, _ = _numeric(path, "CONS", "CONS_INCF", rows["CONS_INCF"], _unit_of(units, "CONS_INCF", "kPa"), "stress")
    return {
        "n": n,
        "stress": stress,
        "e_end": _ratio_column(path, "CONS", rows, "CONS_INCE", n),
        "e_start": _ratio_column(path, "CONS", rows, "CONS_IVR", n),
        "incn": np.array([str(x).strip() for x in rows.get("CONS_INCN", [str(i + 1) for i in range(n)])]),
        "keys": _key_tuples(rows, n),
    }


def _cong_columns(path, tables) -> dict:
    """The CONG group's rows by specimen key: initial void ratio, diameter and height (empty without one)."""
    gen = _group(path, tables, "CONG")
    if gen is None:
        return {"lookup": {}, "rows": {}, "ivr": np.zeros(0), "num": {}}
    grows, gunits, _ = gen
    m = _n_rows(grows)
    num = {
        h: _numeric(path, "CONG", h, grows[h], _unit_of(gunits, h, "mm"), "length")[0]
        for h, entry in NUMERIC.items()
        if entry.group == "CONG" and entry.kind == "length" and h in grows  # the specimen's size
    }
    return {
        "lookup": {k: i for i, k in enumerate(_key_tuples(grows, m))},
        "rows": grows,
        "ivr": _ratio_column(path, "CONG", grows, "CONG_IVR", m),
        "num": num,
    }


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


def _increment_states(k, cons: dict) -> tuple[list[int], np.ndarray, np.ndarray]:
    """(CONS rows, stress [kPa], void ratio) at the end of each increment of specimen ``k`` that holds both.

    The void ratio at the end of an increment is the one at the start of the next (the same state),
    which files often give to more decimals (Portadown: CONS_IVR 3DP, CONS_INCE 2DP): that one is taken
    where given.
    """
    idx = _increments_of(k, cons)
    s, e = cons["stress"][idx], cons["e_end"][idx].copy()
    nxt = np.array([cons["e_start"][j] for j in idx[1:]] + [np.nan])
    e = np.where(np.isfinite(nxt), nxt, e)
    ok = np.isfinite(s) & np.isfinite(e)
    return [i for i, good in zip(idx, ok) if good], s[ok], e[ok]


def _initial_void_ratio(path, label: str, cong: dict, gi: int | None, e_first_start: float) -> float:
    """e0: CONG_IVR of the specimen, else CONS_IVR of its first increment; a ReadError without either."""
    e0 = float(cong["ivr"][gi]) if gi is not None and np.isfinite(cong["ivr"][gi]) else float(e_first_start)
    if not np.isfinite(e0):
        raise ReadError(path, f"oedometer test {label}: no initial void ratio (CONG_IVR or CONS_IVR)", "CONG_IVR")
    return e0


def _first_loading_of(path, label: str, s: np.ndarray, lines: np.ndarray, tol: float, on_reversal: str):
    """(samples kept, note of what was dropped) of the first loading branch of the stresses ``s``
    (:func:`triaxds.io.records.first_loading`), its errors naming the test and CONS data rows; fewer
    than two increments kept is a ReadError."""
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
    if s[keep].size < 2:
        raise ReadError(path, f"oedometer test {label}: fewer than two increments of first loading", "CONS_INCF")
    return keep, note.replace("line", "data row")


def _key_fields(k: tuple) -> dict:
    """The AGS4 keys of a specimen as per-test fields (depths [m] as numbers, NaN where empty)."""
    return {c.lower(): (float(v) if v else float("nan")) if c in DEPTH_KEYS else v for c, v in zip(KEYS, k)}


def _cong_fields(cong: dict, gi: int | None) -> dict:
    """Diameter and height [mm] and the AGS4 test type that CONG gives a specimen (empty without a row)."""
    if gi is None:
        return {}
    out: dict = {NUMERIC[h].variable: float(v[gi]) for h, v in cong["num"].items()}
    if "CONG_TYPE" in cong["rows"]:
        out[TEXT["CONG_TYPE"]] = str(cong["rows"]["CONG_TYPE"][gi]).strip()
    return out


def _oedometer_test(path, k, cons: dict, cong: dict, material, Cu, on_reversal, tol: float, n_before: int):
    """One specimen's first loading as a test dict of :func:`triaxds.schema.build_tests` (None when it
    has no finite increment)."""
    idx, s, e = _increment_states(k, cons)
    if not idx:
        return None
    label = " ".join(x for x in k if x)
    lines = np.array([i + 1 for i in idx])
    gi = cong["lookup"].get(k)
    e0 = _initial_void_ratio(path, label, cong, gi, cons["e_start"][idx[0]])
    keep, dropped = _first_loading_of(path, label, s, lines, tol, on_reversal)
    s, e = s[keep], e[keep]
    grows = cong["rows"]
    desc = str(grows["SPEC_DESC"][gi]).strip() if gi is not None and "SPEC_DESC" in grows else ""
    eps = volumetric_strain_from_void_ratio(e, e0)
    return dict(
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
        dropped_samples=dropped,
        description=desc,
        **_key_fields(k),
        **_cong_fields(cong, gi),
    )


def _oedometer_attrs(ds: xr.Dataset) -> xr.Dataset:
    """The oedometer dataset's comments, AGS4 headings and the registry's attributes of its AGS4 variables."""
    ds["eps_a"].attrs["comment"] = "eps_a = eps_v = (e0 - e)/(1 + e0), e0 = CONG_IVR (eps_r = 0)"
    ds["sigma_a"].attrs["ags_heading"] = "CONS_INCF"
    ds["e"].attrs["ags_heading"] = "CONS_INCE"
    ds["e"].attrs["comment"] = (
        "void ratio at the end of each increment: CONS_IVR of the next increment where given "
        "(the same state), else CONS_INCE"
    )
    ds["e0"].attrs["comment"] = "initial void ratio CONG_IVR"
    for c in KEYS:
        ds[c.lower()].attrs = key_attrs(c)
    for c in node_variables("oedometer"):
        if c in ds.variables:
            ds[c].attrs = ags4_attrs("oedometer", c)
    ds.attrs.update(ags_groups="CONG+CONS", comment="oedometer tests, first loading (end of each increment)")
    return ds


# --------------------------------------------------------------------------------------------
# the file
# --------------------------------------------------------------------------------------------
def _refuse_orphan(path, tables, general: str) -> None:
    """A ReadError for a general group (CONG, TRIG, TREG, GRAG) without its results group."""
    results = _RESULTS_OF[general]
    if general in tables and results not in tables:
        raise ReadError(path, f"group {general} present without its results group {results}", results)


def _read_oedometer(path, tables, oedometer: bool, options: dict) -> tuple[xr.Dataset | None, list[str], str]:
    """(the oedometer node or None, what was left out, the note that CONG/CONS were not read)."""
    _refuse_orphan(path, tables, "CONG")
    if "CONS" not in tables:
        return None, [], ""
    if not oedometer:
        rows = _group(path, tables, "CONS")[0]  # type: ignore[index]  # present: checked above
        nspec = len(set(_key_tuples(rows, _n_rows(rows))))
        return (
            None,
            [],
            f"CONG/CONS: {nspec} oedometer test(s) not read (read_ags4(..., oedometer=True), "
            "triaxds import ags4 --oedometer)",
        )
    o = _oedometer_dataset(path, tables, **options)
    if o is None:
        return None, ["AGS4 group CONS left out: none of its rows holds a stress and a void ratio"], ""
    return o, [], ""


def _read_triaxial(path, tables) -> tuple[dict[str, xr.Dataset], list[str]]:
    """(the triaxial nodes that hold a specimen, what was left out)."""
    out, dropped = {}, []
    for name, (tg, gg) in {"triaxial_total": ("TRIT", "TRIG"), "triaxial_effective": ("TRET", "TREG")}.items():
        _refuse_orphan(path, tables, gg)
        ds = _specimen_dataset(path, tg, gg, tables)
        if ds is not None and ds.sizes.get("specimen", 0):
            out[f"/{name}"] = ds
        elif ds is not None:
            dropped.append(f"AGS4 group {tg} left out: none of its rows holds a value")
    return out, dropped


def _read_grading(path, tables) -> tuple[xr.Dataset | None, list[str]]:
    """(the grading node or None, what was left out)."""
    _refuse_orphan(path, tables, "GRAG")
    g = _grading_dataset(path, tables)
    if g is None:
        return None, []
    if np.isfinite(g["passing"].values).any():
        return g, []
    return None, ["AGS4 group GRAT left out: none of its rows holds a size and a passing fraction"]


def _nothing_read(path, tables, dropped: list[str], not_read: str) -> ReadError:
    """The error of a file none of whose groups could be read."""
    if not_read:
        return ReadError(path, f"none of the groups TRIG/TRIT, TREG/TRET, GRAG/GRAT found; {not_read}", "CONS")
    return ReadError(
        path,
        f"none of the groups TRIG/TRIT, TREG/TRET, GRAG/GRAT, CONG/CONS found (groups: {sorted(tables)})"
        if not dropped
        else "; ".join(dropped),
        "TRIT",
    )


def _root_attrs(path: Path, tables, has_oedometer: bool, dropped: list[str], not_read: str) -> dict:
    """The root attributes: the file, what was read, left out and not read, the project name."""
    attrs = {
        "source_file": path.name,
        "comment": "AGS4 summary values at failure, particle-size distributions"
        + (" and oedometer tests" if has_oedometer else ""),
    }
    if dropped:
        attrs["dropped_groups"] = "; ".join(dropped)
    if not_read:
        attrs["groups_not_read"] = not_read
    proj = _group(path, tables, "PROJ")
    if proj is not None and "PROJ_NAME" in proj[0] and len(proj[0]["PROJ_NAME"]):
        attrs["project"] = str(proj[0]["PROJ_NAME"][0]).strip()
    return attrs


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
    options = dict(material=material, Cu=Cu, on_reversal=on_reversal, stress_tolerance=stress_tolerance)
    oed, dropped, not_read = _read_oedometer(path, tables, oedometer, options)
    out = {"/oedometer": oed} if oed is not None else {}
    triaxial, left = _read_triaxial(path, tables)
    out.update(triaxial)
    dropped += left
    g, left = _read_grading(path, tables)
    if g is not None:
        out["/grading"] = g
    dropped += left
    for msg in dropped:
        warnings.warn(f"{path.name}: {msg}", UserWarning, stacklevel=2)
    if not out:
        raise _nothing_read(path, tables, dropped, not_read)
    out["/"] = xr.Dataset(attrs=_root_attrs(path, tables, "/oedometer" in out, dropped, not_read))
    return xr.DataTree.from_dict(out)


def ags4_to_archive(path, archive, group: str = "ags4", **options) -> list[str]:
    """Read an AGS4 file and write its groups under ``/<group>/`` of an archive; return the group paths.

    ``options`` go to :func:`read_ags4` (``oedometer=True``, ``on_reversal``, ``material``, ``Cu``).
    """
    tree = read_ags4(path, **options)
    groups = {f"{group}/{Path(path).stem}/{node.name}": node.to_dataset() for node in tree.children.values()}
    note = tree.attrs.get("dropped_groups")
    to_archive(groups, archive, note=f"{Path(path).name}: {note}" if note else None)
    return ["/" + g for g in groups]


__all__ = ["FIELDS", "ags4_to_archive", "read_ags4"]
