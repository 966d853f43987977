"""Exports of tests datasets to the files lab users exchange: CSV, Excel (xlsx) and AGS4.

Every writer takes a tests dataset (or a mapping ``{group path: dataset}``, or an archive's
:class:`xarray.DataTree`, whose tests groups are written), writes through the project's atomic
writer (:func:`triaxds.io.atomic.atomic_path`: a temporary file renamed onto the target, so an
existing file survives a failed write) and states names and units in the file.  Each format is read
back by its importer, to the precision stated here:

=========  ==========================================  =============================================
format     written by                                  read back by (precision)
=========  ==========================================  =============================================
CSV        :func:`to_csv`, ``layout="per_test"``: one  :func:`triaxds.io.tables.read_table` with no
           file per test, ``# name = value`` header    ``columns`` (the header gives the test keys, the
           lines (test keys), a names row, a units     names row the columns, the units row the units);
           row ``[kPa] [1] ...``                       values written as the shortest decimal that reads
                                                       back to the same double: exact, or to 1e-15
                                                       relative after a unit conversion
CSV        :func:`to_csv`, ``layout="long"``: one      :func:`read_csv_long` (same precision)
           table, a row per sample, the test keys as
           columns, a names row and a units row
Excel      :func:`to_xlsx`: one sheet per group (a     :func:`read_xlsx` (doubles: the same precision)
           long table, names row, units row) and a
           sheet ``about`` (group of each sheet, units)
AGS4       :func:`to_ags4` (python-ags4): triaxial     :func:`triaxds.io.ags4.read_ags4` (``oedometer=True``
           tests as TREG/TRET summaries at failure     for CONG/CONS); half a unit of the last decimal of
           (maximum of ``|q|``), oedometer tests as    each field's TYPE (0.005 kPa for stresses in kPa,
           CONG/CONS increments                        5e-7 for strains, 5e-5 for void ratios)
=========  ==========================================  =============================================

Output units other than the internal ones (kPa, strain as a fraction) are asked per variable,
``units={"q": "MPa", "eps_a": "%"}`` (command line ``--units q=MPa,eps_a=%``); values are converted
with pint and the unit is written in the file (units row; AGS4 UNIT row).  An unknown unit or one
of another dimension is a :class:`~triaxds.exceptions.ReadError` naming the variable.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import math
import re
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from .. import __version__, schema
from ..exceptions import ArchiveError, ReadError, SchemaError
from .atomic import atomic_path
from .units import norm_unit, ureg

FORMATS = ("csv", "xlsx", "ags4")
LAYOUTS = ("per_test", "long")
#: unit written in a units row for a text column
TEXT_UNIT = "-"
_SHEET_BAD = re.compile(r"[\[\]:*?/\\]")
_FILE_BAD = re.compile(r"[^A-Za-z0-9._+-]+")


# --------------------------------------------------------------------------------------------
# helpers shared by the formats
# --------------------------------------------------------------------------------------------
def _as_groups(obj) -> dict[str, xr.Dataset]:
    """``{group path without leading '/': tests dataset}`` of a Dataset, mapping or DataTree."""
    if isinstance(obj, xr.Dataset):
        return {"tests": obj}
    if isinstance(obj, xr.DataTree):
        from .archive import tests_groups

        groups = {p.strip("/") or "tests": ds for p, ds in tests_groups(obj).items()}
    elif isinstance(obj, Mapping):
        groups = {str(k).strip("/"): v for k, v in obj.items()}
    else:
        raise ArchiveError(f"cannot export an object of type {type(obj).__name__}")
    if not groups:
        raise ArchiveError("nothing to export: no tests group (no group holds eps_a on (test, step))")
    for g, ds in groups.items():
        if not isinstance(ds, xr.Dataset) or "eps_a" not in ds or ds["eps_a"].dims != (schema.TEST_DIM, schema.STEP_DIM):
            raise SchemaError(f"group '{g}': not a tests dataset (no eps_a on (test, step))")
    return groups


def _internal_unit(ds: xr.Dataset, name: str) -> str:
    u = ds[name].attrs.get("units") or schema.variables().get(name, {}).get("units") or "1"
    return norm_unit(u)


def _check_units(units: Mapping | None, names) -> dict[str, str]:
    """Validate ``{variable: unit}`` (pint must know the unit); variables not exported are an error."""
    out = {}
    for k, u in (units or {}).items():
        if k not in names:
            raise ReadError(None, f"--units: {k!r} is not a variable of the export (variables: {sorted(names)})", "units")
        try:
            ureg().Quantity(1.0, norm_unit(u))
        except Exception:
            raise ReadError(None, f"--units: unknown unit {u!r} for {k}", "units") from None
        out[k] = str(u).strip()
    return out


def _convert(values, src: str, dst: str, name: str) -> np.ndarray:
    """``values`` from ``src`` to ``dst`` with pint; ReadError naming the variable otherwise."""
    if norm_unit(src) == norm_unit(dst):
        return np.asarray(values, dtype=float)
    try:
        q = ureg().Quantity(np.asarray(values, dtype=float), norm_unit(src))
        return np.asarray(q.to(norm_unit(dst)).magnitude, dtype=float)
    except Exception:
        raise ReadError(None, f"--units: {name} is in {src!r}, which cannot be converted to {dst!r}", "units") from None


def _sample_names(ds: xr.Dataset) -> list[str]:
    """Per-sample variables (on test, step) in the order eps_a first, then registry order, then the rest."""
    names = [k for k in ds.data_vars if ds[k].dims == (schema.TEST_DIM, schema.STEP_DIM)
             and np.issubdtype(ds[k].dtype, np.number)]
    reg = list(schema.variables())
    return sorted(names, key=lambda k: (k != "eps_a", reg.index(k) if k in reg else len(reg), names.index(k)))


def _test_keys(ds: xr.Dataset) -> list[str]:
    """Per-test coordinates (on ``test`` only), the schema's first."""
    keys = [k for k in ds.coords if ds[k].dims == (schema.TEST_DIM,) and k != schema.TEST_DIM]  # not the index
    first = [k for k in schema.TEST_COORDS + ("test_type", "specimen", "stage") if k in keys]
    return first + [k for k in keys if k not in first]


def _key_unit(ds: xr.Dataset, k: str) -> str:
    if not np.issubdtype(ds[k].dtype, np.number):
        return TEXT_UNIT
    return str(ds[k].attrs.get("units") or schema.variables().get(k, {}).get("units") or "1")


def _scalar(v):
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    return str(v)


def _long_frame(ds: xr.Dataset, units: Mapping) -> tuple[pd.DataFrame, list[str]]:
    """One row per sample of every test (padding left out): test keys, ``step``, samples; and the units."""
    keys, names = _test_keys(ds), _sample_names(ds)
    ds = ds.load()
    eps = ds["eps_a"].values
    rows_t, rows_s = np.nonzero(np.isfinite(eps))
    cols: dict[str, np.ndarray] = {}
    unit_row: list[str] = []
    for k in keys:
        cols[k] = ds[k].values[rows_t]
        unit_row.append(_key_unit(ds, k))
    cols["step"] = rows_s.astype(int)
    unit_row.append(TEXT_UNIT)
    for k in names:
        src = _internal_unit(ds, k)
        dst = units.get(k, ds[k].attrs.get("units") or src)
        cols[k] = _convert(ds[k].values[rows_t, rows_s], src, dst, k)
        unit_row.append(str(dst))
    return pd.DataFrame(cols), unit_row


def _with_units_row(df: pd.DataFrame, unit_row: list[str], bracket: bool) -> pd.DataFrame:
    """``df`` as objects with the units as its first row (``[kPa]`` when ``bracket``)."""
    u = [f"[{x}]" if bracket else x for x in unit_row]
    top = pd.DataFrame([u], columns=df.columns)
    return pd.concat([top, df.astype(object)], ignore_index=True)


def _header_lines(origin: str, units: Mapping) -> list[str]:
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = [f"# triaxds {__version__} export ({schema.SCHEMA_VERSION}) {now}" + (f" of {origin}" if origin else "")]
    lines.append("# compression positive; units in the units row under the names"
                 + ("; converted with pint: " + ", ".join(f"{k} to {u}" for k, u in units.items()) if units else ""))
    return lines


def _fmt(v) -> str:
    """A header value: the shortest decimal that reads back to the same double, or the text."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _safe_name(text: str, used: set[str]) -> str:
    stem = _FILE_BAD.sub("_", str(text)).strip("._") or "test"
    name, i = stem, 1
    while name.lower() in used:
        i += 1
        name = f"{stem}_{i}"
    used.add(name.lower())
    return name


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------
def to_csv(data, path, *, layout: str = "per_test", units: Mapping | None = None, origin: str = "") -> list[Path]:
    """Write tests as CSV: one file per test, or one long table.

    Parameters
    ----------
    data : xarray.Dataset, mapping of group -> Dataset, or xarray.DataTree
        Tests datasets (the schema's ``(test, step)`` layout).
    path : str or Path
        ``layout="per_test"``: a folder, filled with ``<test_id>.csv`` (in one sub-folder per group
        when there are several groups).  ``layout="long"``: the CSV file (one group only).
    layout : {"per_test", "long"}
        Per test: header lines ``# name = value`` with the test keys (``test_id, material, source,
        Cu, confinement`` [kPa], ``drainage, e0, test_type, specimen, stage`` and any further per-test
        coordinate), a names row and a units row (``[1],[kPa]``), one row per sample; read back by
        :func:`triaxds.io.tables.read_table` with no other argument.  Long: one row per sample of
        every test, the test keys and ``step`` as columns; read back by :func:`read_csv_long`.
    units : mapping, optional
        Output units per variable, ``{"q": "MPa", "eps_a": "%"}`` (converted with pint; default the
        internal kPa and fractions).
    origin : str
        Where the data come from (an archive and group), written in the first header line.

    Returns
    -------
    list of Path
        The files written (each atomically).
    """
    if layout not in LAYOUTS:
        raise ReadError(None, f"layout must be one of {list(LAYOUTS)}, got {layout!r}", "layout")
    groups = _as_groups(data)
    path = Path(path)
    written = []
    if layout == "long":
        if len(groups) > 1:
            raise ArchiveError(f"{path}: a long CSV table holds one group; the data have {len(groups)} "
                               f"({', '.join(groups)}): choose one (--group), or write one file per test")
        (g, ds), = groups.items()
        u = _check_units(units, _sample_names(ds))
        df, unit_row = _long_frame(ds, u)
        text = "\n".join(_header_lines(origin or f"/{g}", u)) + "\n"
        text += _with_units_row(df, unit_row, bracket=True).to_csv(index=False, lineterminator="\n")
        with atomic_path(path) as tmp:
            Path(tmp).write_text(text, encoding="utf-8")
        return [path]
    if path.exists() and not path.is_dir():
        raise ArchiveError(f"{path}: is a file; one CSV file per test needs a folder (or layout='long')")
    for g, ds in groups.items():
        folder = path / g if len(groups) > 1 else path
        names = _sample_names(ds)
        u = _check_units(units, names)
        keys = _test_keys(ds)
        ds = ds.load()
        used: set[str] = set()
        for i in range(ds.sizes[schema.TEST_DIM]):
            one = ds.isel({schema.TEST_DIM: i})
            ok = np.isfinite(one["eps_a"].values)
            lines = _header_lines(origin or f"/{g}", u)
            for k in keys:
                unit = _key_unit(ds, k)
                v = _scalar(one[k].values[()])
                text = _fmt(v).replace("\r", " ").replace("\n", " ")  # one header line per key
                lines.append(f"# {k} = {text}" + (f" {unit}" if k == "confinement" else ""))
            cols, unit_row = {}, []
            for k in names:
                vals = one[k].values[ok]
                if not np.isfinite(vals).any():
                    continue  # a variable this test does not have (u of a drained test)
                src = _internal_unit(ds, k)
                dst = u.get(k, ds[k].attrs.get("units") or src)
                cols[k] = _convert(vals, src, dst, k)
                unit_row.append(str(dst))
            df = _with_units_row(pd.DataFrame(cols), unit_row, bracket=True)
            text = "\n".join(lines) + "\n" + df.to_csv(index=False, lineterminator="\n", na_rep="nan")
            target = folder / f"{_safe_name(one['test_id'].values[()], used)}.csv"
            with atomic_path(target) as tmp:
                Path(tmp).write_text(text, encoding="utf-8")
            written.append(target)
    return written


def _frame_to_tests(df: pd.DataFrame, unit_row: list[str], where: str) -> xr.Dataset:
    """A schema dataset from a long table (strings) and its units: the inverse of :func:`_long_frame`."""
    reg = schema.variables()
    if "test_id" not in df.columns or "eps_a" not in df.columns or "step" not in df.columns:
        raise ReadError(where, f"not a triaxds long table: columns test_id, step and eps_a needed (columns: "
                               f"{list(df.columns)})", "test_id")
    units = dict(zip(df.columns, unit_row))
    sample = [c for c in df.columns[list(df.columns).index("step") + 1:]]
    keys = [c for c in df.columns[: list(df.columns).index("step")]]
    tests = []
    for tid, rows in df.groupby("test_id", sort=False):
        t: dict = {}
        for k in keys:
            v = rows[k].iloc[0]
            numeric = reg.get(k, {}).get("dtype") == "float" or (k not in reg and units[k] != TEXT_UNIT)
            if numeric:
                try:
                    v = np.nan if v is None or str(v).strip() in ("", "nan") else float(v)
                except (TypeError, ValueError):
                    raise ReadError(where, f"test {tid}: {k} = {v!r} is not a number", k) from None
                if k in reg and reg[k].get("units") and units[k] != TEXT_UNIT:
                    v = float(_convert(v, units[k], reg[k]["units"], k))
            else:
                v = "" if (v is None or (isinstance(v, float) and math.isnan(v))) else str(v)
            t[k] = v
        order = np.argsort(rows["step"].astype(int).to_numpy(), kind="stable")
        for k in sample:
            raw = rows[k].to_numpy()[order]
            try:  # an empty cell is a value the test does not have (u of a drained test)
                vals = np.array([np.nan if (x is None or str(x).strip() in ("", "nan")) else float(x) for x in raw])
            except (TypeError, ValueError):
                bad = next(x for x in raw if not _is_float(x))
                raise ReadError(where, f"test {tid}: text {bad!r} in the numeric column", k) from None
            target = reg.get(k, {}).get("units") or units[k]
            try:
                t[k] = _convert(vals, units[k], target, k)
            except ReadError as exc:
                raise ReadError(where, exc.problem, k) from None
        tests.append(t)
    try:
        return schema.build_tests(tests)
    except SchemaError as exc:
        raise ReadError(where, f"the table is not a valid tests dataset: {exc}") from None


def _is_float(x) -> bool:
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return str(x).strip() == ""


def read_csv_long(path) -> xr.Dataset:
    """Read a long CSV table written by :func:`to_csv` (``layout="long"``) back into a tests dataset.

    Parameters
    ----------
    path : str or Path
        Header lines ``#``, a names row, a units row (``[kPa]``), one row per sample.

    Returns
    -------
    xarray.Dataset
        The validated tests dataset, in the internal units (kPa, fractions).
    """
    path = Path(path)
    if not path.exists():
        raise ReadError(path, "no such file")
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    skip = 0
    while skip < len(lines) and lines[skip].startswith("#"):
        skip += 1
    try:
        df = pd.read_csv(path, skiprows=skip, dtype=str, keep_default_na=False, encoding="utf-8-sig")
    except Exception as exc:
        raise ReadError(path, f"not a readable CSV table: {exc}") from None
    if len(df) < 1:
        raise ReadError(path, "no units row and no data under the names row")
    unit_row = [str(x).strip().strip("[]") for x in df.iloc[0]]
    return _frame_to_tests(df.iloc[1:].reset_index(drop=True), unit_row, str(path))


# --------------------------------------------------------------------------------------------
# Excel
# --------------------------------------------------------------------------------------------
def to_xlsx(data, path, *, units: Mapping | None = None, origin: str = "") -> Path:
    """Write tests to an Excel workbook (openpyxl): one sheet per group, and a sheet ``about``.

    Parameters
    ----------
    data : xarray.Dataset, mapping of group -> Dataset, or xarray.DataTree
    path : str or Path
        The ``.xlsx`` file (written atomically).
    units : mapping, optional
        Output units per variable (pint), as :func:`to_csv`.
    origin : str
        Where the data come from, written in the sheet ``about``.

    Returns
    -------
    Path
        ``path``.  Each group sheet is a long table (row 1 names, row 2 units, a row per sample);
        ``about`` lists, per sheet, its group path, and the units asked.  Read back by :func:`read_xlsx`.
    """
    groups = _as_groups(data)
    path = Path(path)
    used: set[str] = {"about"}
    sheets, about = {}, []
    for g, ds in groups.items():
        u = _check_units(units, _sample_names(ds))
        df, unit_row = _long_frame(ds, u)
        base = _SHEET_BAD.sub("_", g.replace("/", "."))[:28] or "tests"
        name, i = base, 1
        while name.lower() in used:
            i += 1
            name = f"{base[:26]}_{i}"
        used.add(name.lower())
        sheets[name] = _with_units_row(df, unit_row, bracket=False)
        about.append({"sheet": name, "group": "/" + g, "tests": ds.sizes[schema.TEST_DIM],
                      "units asked": ", ".join(f"{k}={v}" for k, v in u.items())})
    info = pd.DataFrame(about)
    head = pd.DataFrame({"sheet": [line.lstrip("# ") for line in _header_lines(origin, {})]})
    import openpyxl

    book = openpyxl.Workbook()
    book.remove(book.active)
    for name, df in sheets.items():
        _append(book.create_sheet(name), df)
    _append(book.create_sheet("about"), pd.concat([info, pd.DataFrame({"sheet": [""]}), head], ignore_index=True))
    with atomic_path(path) as tmp:
        book.save(tmp)
    return path


def _append(sheet, df: pd.DataFrame) -> None:
    """Names row, then the rows of ``df`` (numbers as numbers, NaN as an empty cell)."""
    sheet.append([str(c) for c in df.columns])
    for row in df.itertuples(index=False):
        sheet.append([None if isinstance(v, float) and math.isnan(v) else
                      (float(v) if isinstance(v, np.floating) else int(v) if isinstance(v, np.integer) else
                       v if isinstance(v, (int, float)) else str(v)) for v in row])


def read_xlsx(path) -> dict[str, xr.Dataset]:
    """Read a workbook written by :func:`to_xlsx` back into ``{group path: tests dataset}``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        One validated tests dataset per group sheet (group paths from the sheet ``about``), in the
        internal units.
    """
    path = Path(path)
    if not path.exists():
        raise ReadError(path, "no such file")
    try:
        book = pd.read_excel(path, sheet_name=None, dtype=object, engine="openpyxl")
    except Exception as exc:
        raise ReadError(path, f"not a readable xlsx workbook: {exc}") from None
    about = book.pop("about", None)
    group_of = {}
    if about is not None and {"sheet", "group"} <= set(about.columns):
        group_of = {str(s): str(g) for s, g in zip(about["sheet"], about["group"]) if isinstance(g, str)}
    out = {}
    for name, df in book.items():
        if len(df) < 1:
            raise ReadError(path, f"sheet {name!r}: no units row", name)
        unit_row = [str(x).strip() for x in df.iloc[0]]
        body = df.iloc[1:].reset_index(drop=True)
        body = body.where(body.notna(), "").astype(str)  # an empty cell: '' text, NaN number
        out[group_of.get(name, "/" + name).strip("/")] = _frame_to_tests(body, unit_row, f"{path}:{name}")
    return out


# --------------------------------------------------------------------------------------------
# AGS4
# --------------------------------------------------------------------------------------------
#: AGS4 heading -> (variable of a test at failure, internal unit, default unit, resolution in internal units)
_TRET = {
    "TRET_CONP": ("confinement", "kPa", "kPa", 0.01),
    "TRET_CELL": ("cell_pressure", "kPa", "kPa", 0.01),
    "TRET_PWPI": ("back_pressure", "kPa", "kPa", 0.01),
    "TRET_BACK": ("back_pressure", "kPa", "kPa", 0.01),
    "TRET_STRN": ("eps_a", "1", "%", 1e-6),
    "TRET_DEVF": ("q", "kPa", "kPa", 0.01),
    "TRET_PWPF": ("pore_pressure", "kPa", "kPa", 0.01),
    "TRET_STV": ("eps_v", "1", "%", 1e-6),
    "TRET_IVR": ("e0", "1", "", 1e-4),
}
#: variables of the --units option that set the unit of AGS4 fields
_AGS_UNIT_OF = {"q": ("TRET_DEVF",), "eps_a": ("TRET_STRN",), "eps_v": ("TRET_STV",),
                "u": ("TRET_PWPF", "TRET_PWPI", "TRET_BACK", "TRET_CELL"), "p": ("TRET_CONP",),
                "sigma_a": ("CONS_INCF",)}
KEYS = ("LOCA_ID", "SAMP_TOP", "SAMP_REF", "SAMP_TYPE", "SAMP_ID", "SPEC_REF", "SPEC_DPTH")


def _decimals(resolution: float, internal: str, unit: str) -> int:
    """Decimals of a field in ``unit`` that resolve ``resolution`` (given in ``internal`` units)."""
    if not unit or norm_unit(unit) == "1":
        return max(0, math.ceil(-math.log10(resolution) - 1e-9))
    r = float(_convert(resolution, internal, unit, unit))
    return max(0, math.ceil(-math.log10(r) - 1e-9))


def _ags_unit(unit: str) -> str:
    """A pint unit as AGS4 spells it (``%``, ``kPa``, ``MPa``, ``Mg/m3``)."""
    return {"percent": "%", "1": ""}.get(unit, unit)


def _failure(one: xr.Dataset) -> int | None:
    """Index of failure of a triaxial test: the sample of largest |q| (None when q is all NaN)."""
    q = np.abs(one["q"].values)
    if not np.isfinite(q).any():
        return None
    return int(np.nanargmax(q))


def _group_frame(heading: list[str], unit: list[str], dtype: list[str], rows: list[list[str]]) -> pd.DataFrame:
    return pd.DataFrame([["UNIT"] + unit, ["TYPE"] + dtype] + [["DATA"] + r for r in rows],
                        columns=["HEADING"] + heading)


def _ags_value(v, decimals: int | None) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    if decimals is None:
        return str(v)
    return f"{float(v):.{decimals}f}"


def to_ags4(data, path, *, units: Mapping | None = None, project: str | None = None, origin: str = "") -> Path:
    """Write tests as an AGS4 file (python-ags4) that passes python-ags4's checker.

    Triaxial tests (compression and extension, drained and undrained) become effective-stress
    summaries at failure, TREG (one row per test: ``TREG_TYPE`` CD or CU, ``TREG_FCR`` the failure
    criterion, ``SPEC_DESC`` the material) and TRET (``TRET_TESN`` 1): at the sample of largest |q|
    (q < 0 for extension), ``TRET_DEVF`` = q [kPa], ``TRET_STRN`` = eps_a [%], ``TRET_STV`` = eps_v
    [%] (drained), ``TRET_CONP`` = the confinement sigma_3' at the start of shearing [kPa],
    ``TRET_BACK = TRET_PWPI`` = the back pressure u_b (the per-test coordinate ``back_pressure``,
    else 0), ``TRET_CELL`` = sigma_3' + u_b, ``TRET_PWPF`` = u_b + u [kPa] (undrained), ``TRET_IVR``
    = e0 and ``TRET_DRN``.  So :func:`~triaxds.io.ags4.read_ags4` gives back p' = TRET_CELL -
    TRET_PWPF + q/3 = sigma_3' - u + q/3, the mean effective stress at failure of a test at constant
    cell pressure.  Oedometer tests become CONG (``CONG_IVR`` = e0) and CONS (one increment per
    sample: ``CONS_INCF`` = sigma_a [kPa], ``CONS_INCE`` = e, ``CONS_IVR`` = e at its start).
    Isotropic compression tests have no AGS4 group: they are left out with a warning, and named in
    ``TRAN_RMKS``.  Locations are the groups (``LOCA_ID`` = the group path), samples the tests
    (``SAMP_ID`` = the test id).

    Parameters
    ----------
    data : xarray.Dataset, mapping of group -> Dataset, or xarray.DataTree
    path : str or Path
        The ``.ags`` file (written atomically).
    units : mapping, optional
        Output units: ``q`` (TRET_DEVF), ``eps_a`` (TRET_STRN), ``eps_v`` (TRET_STV), ``u`` (pore and
        cell pressures), ``p`` (TRET_CONP), ``sigma_a`` (CONS_INCF); the UNIT row says them, and the
        decimals of each field follow (0.01 kPa, 1e-6 strain).
    project : str, optional
        ``PROJ_NAME`` (default: the origin, or ``triaxds export``).
    origin : str
        Where the data come from, written in ``TRAN_RMKS``.

    Returns
    -------
    Path
        ``path``.  Raises :class:`~triaxds.exceptions.ArchiveError` when no test can be written.
    """
    from python_ags4 import AGS4

    groups = _as_groups(data)
    path = Path(path)
    known = set(_AGS_UNIT_OF)
    for k in units or {}:
        if k not in known:
            raise ReadError(None, f"--units: {k!r} has no AGS4 field (AGS4 units are set for {sorted(known)})", "units")
    u = _check_units(units, known)
    unit_of = {h: _ags_unit(d) for h, (_, _, d, _) in _TRET.items()}
    unit_of["CONS_INCF"] = "kPa"
    for k, heads in _AGS_UNIT_OF.items():
        if k in u:
            for h in heads:  # a dimensionless unit is '-': an empty UNIT means the dictionary's (%)
                unit_of[h] = "-" if norm_unit(u[k]) == "1" else u[k]
    for h, unit in unit_of.items():  # dimension checks (MPa for a strain is an error here, not in the file)
        internal = _TRET[h][1] if h in _TRET else "kPa"
        if unit:
            _convert(1.0, internal, unit, h)
    dec = {h: _decimals(r, i, unit_of[h]) for h, (_, i, _, r) in _TRET.items()}
    dec["CONS_INCF"] = _decimals(0.01, "kPa", unit_of["CONS_INCF"])

    loca, samp, treg, tret, cong, cons, left = [], [], [], [], [], [], []
    abbr = set()
    for g, ds in groups.items():
        ds = ds.load()
        loc = g[:80]
        loca.append([loc, f"triaxds group /{g}"])
        types = schema.test_types(ds)
        for i in range(ds.sizes[schema.TEST_DIM]):
            one = ds.isel({schema.TEST_DIM: i})
            tid = str(one["test_id"].values[()])
            tt = str(types[i])
            key = [loc, "", "", "", tid, "1", ""]
            material = str(one["material"].values[()])
            e0 = float(one["e0"].values[()])
            if tt in schema.SHEAR_TYPES:
                j = _failure(one)
                if j is None:
                    left.append(f"/{g} {tid} (no deviator stress)")
                    continue
                drained = str(one["drainage"].values[()]) == "drained"
                back = float(one["back_pressure"].values[()]) if "back_pressure" in one.coords else 0.0
                back = back if np.isfinite(back) else 0.0
                s3 = float(one["confinement"].values[()])
                uf = 0.0 if drained or "u" not in one else float(one["u"].values[j])
                at = {"confinement": s3, "cell_pressure": s3 + back, "back_pressure": back, "q": float(one["q"].values[j]),
                      "eps_a": float(one["eps_a"].values[j]), "pore_pressure": back + uf,
                      "eps_v": float(one["eps_v"].values[j]) if drained and "eps_v" in one else np.nan, "e0": e0}
                row = []
                for h, (name, internal, _, _) in _TRET.items():
                    v = at[name]
                    if np.isfinite(v) and unit_of[h] and norm_unit(unit_of[h]) != norm_unit(internal):
                        v = float(_convert(v, internal, unit_of[h], h))
                    row.append(_ags_value(v, dec[h]))
                ttype = "CD" if drained else "CU"
                abbr.add(("TREG_TYPE", ttype, "consolidated drained" if drained else "consolidated undrained"))
                mode = "triaxial extension" if tt == "triaxial_extension" else "triaxial compression"
                treg.append(key + [material, ttype, "maximum |deviator stress|",
                                   f"{mode}; triaxds test {tid}, Cu = {float(one['Cu'].values[()]):g}, "
                                   f"source {one['source'].values[()]}"])
                tret.append(key + ["1"] + row + [str(one["drainage"].values[()]),
                                                 f"failure at sample {j} of {int(np.isfinite(one['eps_a'].values).sum())}"])
            elif tt == "oedometer":
                ok = np.isfinite(one["sigma_a"].values) & np.isfinite(one["e"].values)
                s = one["sigma_a"].values[ok]
                e = one["e"].values[ok]
                if s.size < 2:
                    left.append(f"/{g} {tid} (fewer than two increments)")
                    continue
                if unit_of["CONS_INCF"] != "kPa":
                    s = _convert(s, "kPa", unit_of["CONS_INCF"], "CONS_INCF")
                cong.append(key + [material, _ags_value(e0 if np.isfinite(e0) else e[0], 4),
                                   f"triaxds test {tid}, Cu = {float(one['Cu'].values[()]):g}"])
                e_start = np.concatenate([[e0 if np.isfinite(e0) else e[0]], e[:-1]])
                for n in range(s.size):
                    cons.append(key + [str(n + 1), _ags_value(float(s[n]), dec["CONS_INCF"]),
                                       _ags_value(float(e_start[n]), 4), _ags_value(float(e[n]), 4)])
            else:
                left.append(f"/{g} {tid} ({tt}: no AGS4 group)")
    if not tret and not cons:
        raise ArchiveError(f"{path}: no test can be written to AGS4 (triaxial tests go to TREG/TRET, oedometer "
                           f"tests to CONG/CONS); left out: {'; '.join(left) or 'none'}")
    if left:
        warnings.warn(f"{path.name}: left out of the AGS4 file: {'; '.join(left)}", UserWarning, stacklevel=2)
    today = _dt.date.today().isoformat()
    remark = (f"triaxds {__version__} export{(' of ' + origin) if origin else ''}; values at failure = largest |q|"
              + (f"; left out: {'; '.join(left)}" if left else ""))
    key_h, key_u, key_t = list(KEYS), ["", "m", "", "", "", "", "m"], ["ID", "2DP", "X", "PA", "ID", "X", "2DP"]
    tables = {
        "PROJ": _group_frame(["PROJ_ID", "PROJ_NAME"], ["", ""], ["ID", "X"],
                             [["TRIAXDS", project or origin or "triaxds export"]]),
        "TRAN": _group_frame(["TRAN_ISNO", "TRAN_DATE", "TRAN_PROD", "TRAN_STAT", "TRAN_AGS", "TRAN_RECV",
                              "TRAN_DLIM", "TRAN_RCON", "TRAN_REM"],
                             ["", "yyyy-mm-dd", "", "", "", "", "", "", ""], ["X", "DT", "X", "X", "X", "X", "X", "X", "X"],
                             [["1", today, f"triaxds {__version__}", "export", "4.1.1", "not stated", "|", "+", remark]]),
    }
    used_units, used_types = {"m", "yyyy-mm-dd"}, {"ID", "X", "PA", "DT", "2DP"}
    tables["LOCA"] = _group_frame(["LOCA_ID", "LOCA_REM"], ["", ""], ["ID", "X"], loca)
    samples = list(dict.fromkeys(tuple(r[:5]) for r in treg + cong))
    tables["SAMP"] = _group_frame(key_h[:5], key_u[:5], key_t[:5], [list(s) for s in samples])
    if treg:
        heads = list(_TRET)
        tables["TREG"] = _group_frame(key_h + ["SPEC_DESC", "TREG_TYPE", "TREG_FCR", "TREG_REM"],
                                      key_u + ["", "", "", ""], key_t + ["X", "PA", "X", "X"], treg)
        t_units = [unit_of[h] for h in heads]
        t_types = [f"{dec[h]}DP" for h in heads]
        tables["TRET"] = _group_frame(key_h + ["TRET_TESN"] + heads + ["TRET_DRN", "TRET_REM"],
                                      key_u + [""] + t_units + ["", ""], key_t + ["X"] + t_types + ["X", "X"], tret)
        used_units |= set(t_units)
        used_types |= set(t_types)
    if cong:
        tables["CONG"] = _group_frame(key_h + ["SPEC_DESC", "CONG_IVR", "CONG_REM"], key_u + ["", "", ""],
                                      key_t + ["X", "4DP", "X"], cong)
        ctype = f"{dec['CONS_INCF']}DP"
        tables["CONS"] = _group_frame(key_h + ["CONS_INCN", "CONS_INCF", "CONS_IVR", "CONS_INCE"],
                                      key_u + ["", unit_of["CONS_INCF"], "", ""], key_t + ["X", ctype, "4DP", "4DP"], cons)
        used_units.add(unit_of["CONS_INCF"])
        used_types |= {ctype, "4DP"}
    _TYPE_DESC = {"ID": "Unique identifier", "X": "Text", "PA": "Text listed in ABBR group", "DT": "Date time",
                  "PT": "Text listed in TYPE group", "PU": "Text listed in UNIT group"}
    used_types |= {"PT", "PU"}
    tables["ABBR"] = _group_frame(["ABBR_HDNG", "ABBR_CODE", "ABBR_DESC"], ["", "", ""], ["X", "X", "X"],
                                  [list(a) for a in sorted(abbr)])
    tables["TYPE"] = _group_frame(["TYPE_TYPE", "TYPE_DESC"], ["", ""], ["X", "X"],
                                  [[t, _TYPE_DESC.get(t, f"Value with {t[:-2]} decimal places")]
                                   for t in sorted(used_types)])
    tables["UNIT"] = _group_frame(["UNIT_UNIT", "UNIT_DESC"], ["", ""], ["X", "X"],
                                  [[x, x] for x in sorted(x for x in used_units if x)])
    order = ["PROJ", "TRAN", "ABBR", "TYPE", "UNIT", "LOCA", "SAMP", "TREG", "TRET", "CONG", "CONS"]
    tables = {k: tables[k] for k in order if k in tables}
    headings = {k: _dictionary_order(k, list(df.columns[1:])) for k, df in tables.items()}
    with atomic_path(path) as tmp, contextlib.redirect_stdout(io.StringIO()):  # python-ags4 prints notes
        AGS4.dataframe_to_AGS4(tables, headings, str(tmp), warnings=False)
    return path


def _dictionary_order(group: str, headings: list[str]) -> list[str]:
    """``HEADING`` and ``headings`` in the order of the AGS4 standard dictionary (AGS4 rule 7)."""
    from .ags4 import _dictionary_units

    order = list(_dictionary_units(group))
    return ["HEADING"] + sorted(headings, key=lambda h: (order.index(h) if h in order else len(order), headings.index(h)))


def ags4_errors(path) -> dict:
    """python-ags4's own check of an AGS4 file against the AGS4 rules (standard dictionary 4.1.1).

    Parameters
    ----------
    path : str or Path
        An AGS4 file.

    Returns
    -------
    dict
        ``{rule: [messages]}``, empty when the file breaks no rule.  The checker's summary entries
        (``Metadata``, ``Summary of data``, informative ``FYI`` lines) are left out.
    """
    from python_ags4 import AGS4

    with contextlib.redirect_stdout(io.StringIO()):
        errors = AGS4.check_file(str(path))
    return {k: v for k, v in errors.items() if k not in ("Metadata", "Summary of data") and not k.startswith("FYI")}


# --------------------------------------------------------------------------------------------
# one entry point for the command line
# --------------------------------------------------------------------------------------------
def export_archive(archive, output, fmt: str, *, groups=None, layout: str = "per_test",
                   units: Mapping | None = None) -> list[Path]:
    """Export the tests groups of an archive (:func:`to_csv`, :func:`to_xlsx`, :func:`to_ags4`).

    Parameters
    ----------
    archive : str or Path
        A triaxds archive (validated when opened).
    output : str or Path
        File (xlsx, ags4, long CSV) or folder (CSV per test).
    fmt : {"csv", "xlsx", "ags4"}
    groups : list of str, optional
        Group paths to export (default: every tests group).
    layout, units : see :func:`to_csv`.

    Returns
    -------
    list of Path
        The files written.
    """
    from .archive import open_archive, tests_groups

    if fmt not in FORMATS:
        raise ReadError(None, f"--format must be one of {list(FORMATS)}, got {fmt!r}", "format")
    tree = open_archive(archive)
    found = {p.strip("/") or "tests": ds for p, ds in tests_groups(tree).items()}
    if not found:
        raise ArchiveError(f"{archive}: no tests group (no group holds eps_a on (test, step))")
    if groups:
        missing = [g for g in groups if g.strip("/") not in found]
        if missing:
            raise ArchiveError(f"{archive}: no tests group {', '.join(missing)} (tests groups: "
                               f"{', '.join('/' + g for g in found)})")
        found = {g.strip("/"): found[g.strip("/")] for g in groups}
    origin = Path(archive).name
    if fmt == "csv":
        return to_csv(found, output, layout=layout, units=units, origin=origin)
    if fmt == "xlsx":
        return [to_xlsx(found, output, units=units, origin=origin)]
    return [to_ags4(found, output, units=units, origin=origin)]


__all__ = ["to_csv", "read_csv_long", "to_xlsx", "read_xlsx", "to_ags4", "ags4_errors", "export_archive",
           "FORMATS", "LAYOUTS"]
