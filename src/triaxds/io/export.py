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
           sheet ``about`` (group of each sheet,
           units)
AGS4       :func:`to_ags4` (python-ags4): triaxial     :func:`triaxds.io.ags4.read_ags4` (``oedometer=True``
           tests as TREG/TRET summaries at failure     for CONG/CONS); half a unit of the last decimal of
           (maximum of ``|q|``), oedometer tests as    each field's TYPE (0.005 kPa for stresses in kPa,
           CONG/CONS increments; the TRIG/TRIT and     5e-7 for strains, 5e-5 for void ratios); the AGS4
           TREG/TRET summaries of an AGS4 import       summaries: the same values (each field written
           written back                                with the decimals that keep it unchanged)
=========  ==========================================  =============================================

Output units other than the internal ones (kPa, strain as a fraction) are asked per variable,
``units={"q": "MPa", "eps_a": "%"}`` (command line ``--units q=MPa,eps_a=%``); values are converted
with pint and the unit is written in the file (units row; AGS4 UNIT row).  An unknown unit or one
of another dimension is a :class:`~triaxds.exceptions.ReadError` naming the variable.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import io
import math
import re
import sys
import tempfile
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import openpyxl
import pandas as pd
import xarray as xr
from openpyxl.utils.exceptions import InvalidFileException

from .. import schema
from .._optional import require
from .._version import __version__
from ..exceptions import ArchiveError, ReadError, SchemaError
from ._ags4_headings import FAILURE, KEYS, KINDS, NUMERIC, TEXT, ags_unit, dictionary, unit_options
from .archive import open_archive, printable, tests_groups, unreadable_groups
from .atomic import atomic_path, refuse_input_as_output
from .units import convert, norm_unit

FORMATS = ("csv", "xlsx", "ags4")
LAYOUTS = ("per_test", "long")
#: rows of an Excel sheet (names and units rows included)
XLSX_MAX_ROWS = 1_048_576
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
        groups = {p.strip("/") or "tests": ds for p, ds in tests_groups(obj).items()}
    elif isinstance(obj, Mapping):
        groups = {str(k).strip("/"): v for k, v in obj.items()}
    else:
        raise ArchiveError(f"cannot export an object of type {type(obj).__name__}")
    if not groups:
        raise ArchiveError("nothing to export: no tests group (no group holds eps_a on (test, step))")
    for g, ds in groups.items():
        if (
            not isinstance(ds, xr.Dataset)
            or "eps_a" not in ds
            or ds["eps_a"].dims != (schema.TEST_DIM, schema.STEP_DIM)
        ):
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
            raise ReadError(
                None, f"--units: {k!r} is not a variable of the export (variables: {sorted(names)})", "units"
            )
        try:
            convert(np.ones(1), u, u, field="units")  # pint's parser, as the readers use it
        except ReadError:
            raise ReadError(None, f"--units: unknown unit {u!r} for {k}", "units") from None
        out[k] = str(u).strip()
    return out


def _convert(values, src: str, dst: str, name: str) -> np.ndarray:
    """``values`` from ``src`` to ``dst`` with pint; ReadError naming the variable otherwise."""
    if norm_unit(src) == norm_unit(dst):
        return np.asarray(values, dtype=float)
    try:
        return convert(values, src, dst, field="units")
    except ReadError:
        raise ReadError(None, f"{name} is in {src!r}, which cannot be converted to {dst!r}", "units") from None


def _sample_names(ds: xr.Dataset) -> list[str]:
    """Per-sample variables (on test, step) in the order eps_a first, then registry order, then the rest."""
    names = [
        str(k)
        for k in ds.data_vars
        if ds[k].dims == (schema.TEST_DIM, schema.STEP_DIM) and np.issubdtype(ds[k].dtype, np.number)
    ]
    reg = list(schema.variables())
    return sorted(names, key=lambda k: (k != "eps_a", reg.index(k) if k in reg else len(reg), names.index(k)))


def _test_keys(ds: xr.Dataset) -> list[str]:
    """Per-test coordinates (on ``test`` only), the schema's first."""
    keys = [str(k) for k in ds.coords if ds[k].dims == (schema.TEST_DIM,) and k != schema.TEST_DIM]  # not the index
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
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = [f"# triaxds {__version__} export ({schema.SCHEMA_VERSION}) {now}" + (f" of {origin}" if origin else "")]
    lines.append(
        "# compression positive; units in the units row under the names"
        + ("; converted with pint: " + ", ".join(f"{k} to {u}" for k, u in units.items()) if units else "")
    )
    return lines


def _fmt(v) -> str:
    """A header value: the shortest decimal that reads back to the same double, or the text."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _safe_name(text: str, used: set[str]) -> str:
    """A file name of ``text`` (characters a file system may refuse replaced), not yet in ``used``."""
    return _unused(_FILE_BAD.sub("_", str(text)).strip("._") or "test", used)


def _unused(stem: str, used: set[str], keep: int | None = None) -> str:
    """``stem``, else ``<stem>_2``, ``<stem>_3`` ... (the stem cut to ``keep`` characters), the first whose
    lower case is not in ``used`` (and added to it): file systems and Excel ignore case."""
    name, i = stem, 1
    while name.lower() in used:
        i += 1
        name = f"{stem[:keep]}_{i}"
    used.add(name.lower())
    return name


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------
#: leading characters that make a spreadsheet read a text cell as a formula (OWASP, "CSV Injection")
FORMULA_LEADS = ("=", "+", "-", "@", "\t", "\r")
#: characters a workbook's XML cannot hold (the C0 controls but tab, newline and carriage return)
_XML_ILLEGAL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f]")


def neutral_text(text: str) -> str:
    """A text cell that no spreadsheet runs: a leading ``= + - @`` (or tab, carriage return) is escaped with
    a single quote, as OWASP advises for CSV and Excel files, and control characters a workbook cannot
    hold are written as ``\\xNN``.  :func:`restored_text` is its inverse on reading back."""
    text = _XML_ILLEGAL.sub(lambda m: f"\\x{ord(m.group()):02x}", str(text))
    return "'" + text if text.startswith(FORMULA_LEADS) or text.startswith("'") else text


def restored_text(text: str) -> str:
    """The text :func:`neutral_text` escaped: its leading quote removed (control characters stay spelled)."""
    text = str(text)
    return (
        text[1:] if text.startswith("'") and (text[1:].startswith(FORMULA_LEADS) or text[1:].startswith("'")) else text
    )


def _neutral_frame(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with every text cell passed through :func:`neutral_text` (numbers as they are)."""
    out = df.copy()
    for c in out.columns:
        if out[c].dtype == object:
            out[c] = [neutral_text(v) if isinstance(v, str) else v for v in out[c]]
    return out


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
            raise ArchiveError(
                f"{path}: a long CSV table holds one group; the data have {len(groups)} "
                f"({', '.join(groups)}): choose one (--group), or write one file per test"
            )
        ((g, ds),) = groups.items()
        u = _check_units(units, _sample_names(ds))
        df, unit_row = _long_frame(ds, u)
        text = "\n".join(_header_lines(origin or f"/{g}", u)) + "\n"
        text += _neutral_frame(_with_units_row(df, unit_row, bracket=True)).to_csv(index=False, lineterminator="\n")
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
        used: set[str] = set()
        for i in range(ds.sizes[schema.TEST_DIM]):
            one = ds.isel({schema.TEST_DIM: i}).load()  # one test in memory at a time (lazy archives)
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
            target = folder / f"{_safe_name(str(one['test_id'].values[()]), used)}.csv"
            with atomic_path(target) as tmp:
                Path(tmp).write_text(text, encoding="utf-8")
            written.append(target)
    return written


def _frame_to_tests(df: pd.DataFrame, unit_row: list[str], where: str) -> xr.Dataset:
    """A schema dataset from a long table (strings) and its units: the inverse of :func:`_long_frame`.

    Parameters
    ----------
    df : pandas.DataFrame
        The table under its units row: test keys, ``step``, then the samples (text cells).
    unit_row : list of str
        The unit of each column (:data:`TEXT_UNIT` for a text column).
    where : str
        The file (and sheet), named in the errors.

    Returns
    -------
    xarray.Dataset
        The validated tests dataset, in the internal units (kPa, fractions).
    """
    cols = list(df.columns)
    if "test_id" not in cols or "eps_a" not in cols or "step" not in cols:
        raise ReadError(
            where, f"not a triaxds long table: columns test_id, step and eps_a needed (columns: {cols})", "test_id"
        )
    units = dict(zip(cols, unit_row))
    keys, sample = cols[: cols.index("step")], cols[cols.index("step") + 1 :]
    tests = []
    for tid, rows in df.groupby("test_id", sort=False):
        t = {k: _key_value(tid, k, rows[k].iloc[0], units[k], where) for k in keys}
        order = np.argsort(rows["step"].astype(int).to_numpy(), kind="stable")
        for k in sample:
            t[k] = _sample_values(tid, k, rows[k].to_numpy()[order], units[k], where)
        tests.append(t)
    try:
        return schema.build_tests(tests)
    except SchemaError as exc:
        raise ReadError(where, f"the table is not a valid tests dataset: {exc}") from None


def _is_empty(x) -> bool:
    """True for a cell that holds no number (empty, ``nan``): a value the test does not have."""
    return x is None or str(x).strip() in ("", "nan")


def _key_value(tid, k: str, v, unit: str, where: str):
    """A test key of a long table: a number in the registry's unit (a registered float, or an unregistered
    column with a unit), else the text as written (its spreadsheet escape removed)."""
    spec = schema.variables().get(k)
    numeric = spec.get("dtype") == "float" if spec is not None else unit != TEXT_UNIT
    if not numeric:
        return "" if (v is None or (isinstance(v, float) and math.isnan(v))) else restored_text(v)
    try:
        v = np.nan if _is_empty(v) else float(v)
    except (TypeError, ValueError):
        raise ReadError(where, f"test {tid}: {k} = {v!r} is not a number", k) from None
    if spec is not None and spec.get("units") and unit != TEXT_UNIT:
        v = float(_convert(v, unit, spec["units"], k))
    return v


def _sample_values(tid, k: str, raw: np.ndarray, unit: str, where: str) -> np.ndarray:
    """A sample column of one test, in the registry's unit (NaN for an empty cell)."""
    try:  # an empty cell is a value the test does not have (u of a drained test)
        vals = np.array([np.nan if _is_empty(x) else float(x) for x in raw])
    except (TypeError, ValueError):
        bad = next(x for x in raw if not _is_float(x))
        raise ReadError(where, f"test {tid}: text {bad!r} in the numeric column", k) from None
    target = schema.variables().get(k, {}).get("units") or unit
    try:
        return _convert(vals, unit, target, k)
    except ReadError as exc:
        raise ReadError(where, exc.problem, k) from None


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
    except (ValueError, OSError) as exc:  # pandas' ParserError and EmptyDataError, a UnicodeDecodeError
        raise ReadError(path, f"not a readable CSV table: {exc}") from None
    if len(df) < 1:
        raise ReadError(path, "no units row and no data under the names row")
    unit_row = [restored_text(str(x).strip()).strip("[]") for x in df.iloc[0]]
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
        if len(df) + 2 > XLSX_MAX_ROWS:
            raise ArchiveError(
                f"{path}: group /{g} has {len(df)} samples, more than the {XLSX_MAX_ROWS - 2} rows "
                "an Excel sheet holds; export it as CSV (one file per test)"
            )
        name = _unused(_SHEET_BAD.sub("_", g.replace("/", "."))[:28] or "tests", used, keep=26)  # 31 at most
        sheets[name] = _with_units_row(df, unit_row, bracket=False)
        about.append(
            {
                "sheet": name,
                "group": "/" + g,
                "tests": ds.sizes[schema.TEST_DIM],
                "units asked": ", ".join(f"{k}={v}" for k, v in u.items()),
            }
        )
    info = pd.DataFrame(about)
    head = pd.DataFrame({"sheet": [line.lstrip("# ") for line in _header_lines(origin, {})]})
    book = openpyxl.Workbook()
    book.remove(book.active)
    for name, df in sheets.items():
        _append(book.create_sheet(name), df)
    _append(book.create_sheet("about"), pd.concat([info, pd.DataFrame({"sheet": [""]}), head], ignore_index=True))
    # saved to memory first: openpyxl's zip file, left open by a full disk, would complain at exit
    buffer = io.BytesIO()
    failure = _save_book(book, buffer)
    with atomic_path(path) as tmp:  # a failure raised in here is named as the file system's own errors are
        if isinstance(failure, OSError):
            raise failure
        if failure is not None:
            raise ArchiveError(
                f"{path}: the workbook could not be written ({failure}); openpyxl "
                f"stages its sheets in the temporary folder {tempfile.gettempdir()}: is that disk full?"
            )
        Path(tmp).write_bytes(buffer.getvalue())
    return path


def _save_book(book, buffer) -> Exception | None:
    """Save an openpyxl workbook to ``buffer``; return None or the exception that stopped it.

    openpyxl stages each sheet in a temporary file through a generator; when a write fails (a full
    temporary disk), the abandoned generator reports "Exception ignored ... Traceback" when it is
    collected.  It is collected here, with that report silenced, so that the caller's one-line error
    is all the user sees.
    """
    try:
        book.save(buffer)
        return None
    except Exception as exc:  # noqa: BLE001 - lxml's SerialisationError (IO_ENOSPC, ...) is not an OSError
        # a copy without the traceback, whose frames hold openpyxl's open zip file and sheet generators
        failure: Exception = (
            OSError(exc.errno, exc.strerror, exc.filename)
            if isinstance(exc, OSError)
            else RuntimeError(f"{type(exc).__name__}: {exc}")
        )
    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        gc.collect()
    finally:
        sys.unraisablehook = hook
    return failure


def _append(sheet, df: pd.DataFrame) -> None:
    """Names row, then the rows of ``df`` (numbers as numbers, NaN as an empty cell, text through
    :func:`neutral_text`: never a formula)."""
    df = _neutral_frame(df)
    sheet.append([neutral_text(str(c)) for c in df.columns])
    for row in df.itertuples(index=False):
        sheet.append(
            [
                None
                if isinstance(v, float) and math.isnan(v)
                else (
                    float(v)
                    if isinstance(v, np.floating)
                    else int(v)
                    if isinstance(v, np.integer)
                    else v
                    if isinstance(v, (int, float))
                    else str(v)
                )
                for v in row
            ]
        )


def is_export_workbook(sheets: Mapping[str, list]) -> bool:
    """True for the sheets of a workbook that :func:`to_xlsx` wrote: a sheet ``about`` whose names row starts
    ``sheet, group`` (:func:`triaxds.io.workbooks.read_sheets` gives the sheets)."""
    about = sheets.get("about") or []
    return bool(about) and [str(v).strip() for v in about[0][:2]] == ["sheet", "group"]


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
    except (zipfile.BadZipFile, InvalidFileException, ValueError, KeyError, OSError) as exc:
        raise ReadError(path, f"not a readable xlsx workbook: {exc}") from None
    about = book.pop("about", None)
    group_of = {}
    if about is not None and {"sheet", "group"} <= set(about.columns):
        group_of = {str(s): str(g) for s, g in zip(about["sheet"], about["group"]) if isinstance(g, str)}
    out = {}
    for name, df in book.items():
        if len(df) < 1:
            raise ReadError(path, f"sheet {name!r}: no units row", name)
        unit_row = [restored_text(str(x).strip()) for x in df.iloc[0]]
        body = df.iloc[1:].reset_index(drop=True)
        body = body.where(body.notna(), "").astype(str)  # an empty cell: '' text, NaN number
        out[group_of.get(name, "/" + name).strip("/")] = _frame_to_tests(body, unit_row, f"{path}:{name}")
    return out


# --------------------------------------------------------------------------------------------
# AGS4
# --------------------------------------------------------------------------------------------
#: AGS4 summary groups of :func:`triaxds.io.ags4.read_ags4` (attribute ``ags_groups``) -> (general, test group)
SUMMARY_GROUPS = {"TRIG+TRIT": ("TRIG", "TRIT"), "TREG+TRET": ("TREG", "TRET")}
_MAX_DECIMALS = 8
#: headings whose unit and decimals :func:`to_ags4` sets (a triaxial test at failure, an oedometer's stress)
_SET_UNITS = (*FAILURE, "CONS_INCF")


def _internal(heading: str) -> str:
    """The unit triaxds holds a heading's quantity in (``1`` for a ratio)."""
    return KINDS[NUMERIC[heading].kind].target or "1"


def _decimals(resolution: float, internal: str, unit: str) -> int:
    """Decimals of a field in ``unit`` that resolve ``resolution`` (given in ``internal`` units)."""
    if not unit or norm_unit(unit) == "1":
        return max(0, math.ceil(-math.log10(resolution) - 1e-9))
    r = float(_convert(resolution, internal, unit, unit))
    return max(0, math.ceil(-math.log10(r) - 1e-9))


def _exact_decimals(values, least: int = 0) -> int:
    """The fewest decimals (at least ``least``, at most 8) that write ``values`` without changing them (1e-9)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    for d in range(least, _MAX_DECIMALS + 1):
        if np.allclose(np.round(v, d), v, rtol=1e-9, atol=0):
            return d
    return _MAX_DECIMALS


def _failure(one: xr.Dataset) -> int | None:
    """Index of failure of a triaxial test: the sample of largest |q| (None when q is all NaN)."""
    q = np.abs(one["q"].values)
    if not np.isfinite(q).any():
        return None
    return int(np.nanargmax(q))


class _AgsGroup:
    """The DATA rows of one AGS4 group: numbers (with a unit and decimals per heading) and text."""

    def __init__(self, name: str):
        self.name = name
        self.rows: list[dict[str, Any]] = []
        self.units: dict[str, str] = {}
        self.decimals: dict[str, int] = {}

    def number(self, heading: str, unit: str, decimals: int) -> None:
        if self.units.get(heading, unit) != unit:  # one UNIT per heading: the caller converted
            raise ArchiveError(f"AGS4 group {self.name}: {heading} in {self.units[heading]!r} and {unit!r}")
        self.units[heading] = unit
        self.decimals[heading] = max(self.decimals.get(heading, 0), decimals)

    def frame(self, key_decimals: int) -> pd.DataFrame:
        seen = list(dict.fromkeys(h for r in self.rows for h in r))
        order = list(dictionary(self.name))  # AGS4 rule 7: the dictionary's order
        heads = sorted(seen, key=lambda h: (order.index(h) if h in order else len(order), seen.index(h)))
        unit, dtype = [], []
        for h in heads:
            dict_unit, dict_type = dictionary(self.name).get(h, ("", "X"))
            if h in ("SAMP_TOP", "SPEC_DPTH"):
                u, t = "m", f"{key_decimals}DP"
            elif h in self.units:
                u, t = self.units[h], f"{self.decimals[h]}DP"
            else:
                u, t = (dict_unit if dict_type in ("DT", "T") else ""), (dict_type or "X")
            unit.append(u)
            dtype.append(t)
        data = []
        for r in self.rows:
            row = []
            for h in heads:
                v = r.get(h, "")
                if h in self.units:
                    v = "" if v is None or not np.isfinite(v) else f"{float(v):.{self.decimals[h]}f}"
                row.append(str(v))
            data.append(row)
        return pd.DataFrame(
            [["UNIT"] + unit, ["TYPE"] + dtype] + [["DATA"] + r for r in data], columns=["HEADING"] + heads
        )


def _key_text(v, decimals: int) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{float(v):.{decimals}f}"
    return str(v).strip()


def _is_summary(ds: xr.Dataset) -> bool:
    return "specimen" in ds.dims and ds.attrs.get("ags_groups") in SUMMARY_GROUPS


def _summary_rows(g: str, ds: xr.Dataset, groups: dict, abbr: set, key_dec: int, unit_of: Mapping) -> None:
    """TRIG/TRIT or TREG/TRET rows of an AGS4 summary dataset of :func:`~triaxds.io.ags4.read_ags4`.

    Parameters
    ----------
    g : str
        The dataset's group (not written: the rows keep their own AGS4 keys).
    ds : xarray.Dataset
        The summary, on ``specimen``.
    groups : dict
        ``{AGS4 group: _AgsGroup}``, filled.
    abbr : set
        ``(heading, code, description)`` of the ABBR group, filled.
    key_dec : int
        Decimals of the depth keys.
    unit_of : mapping
        ``{heading: unit}`` the caller asked (else the dictionary's).
    """
    gen, test = SUMMARY_GROUPS[ds.attrs["ags_groups"]]
    if not ds.sizes["specimen"]:
        groups.setdefault(gen, _AgsGroup(gen))
        return
    keys = [[_key_text(v, key_dec) for v in ds[k.lower()].values] for k in KEYS]
    numeric = _summary_numbers(ds, gen, test, unit_of)
    text = {
        h: ds[name].values
        for h, name in TEXT.items()
        if h.startswith((gen + "_", test + "_", "SPEC_")) and name in ds.data_vars
    }
    for h, (_, unit, d) in numeric.items():
        grp = gen if h.startswith(gen + "_") else test
        groups.setdefault(grp, _AgsGroup(grp)).number(h, unit, d)
    general: dict[tuple, dict] = {}
    tests = groups.setdefault(test, _AgsGroup(test))
    for i in range(ds.sizes["specimen"]):
        key: dict[str, Any] = {k: keys[j][i] for j, k in enumerate(KEYS)}
        grow = general.setdefault(tuple(key.values()), dict(key))
        trow = dict(key, **{f"{test}_TESN": str(ds["stage"].values[i]) if "stage" in ds.coords else ""})
        for h, (vals, _, _) in numeric.items():
            (grow if h.startswith(gen + "_") else trow)[h] = float(vals[i])
        for h, vals in text.items():
            row = trow if h.startswith(test + "_") else grow
            row[h] = str(vals[i]).strip()
            if row[h] and _is_abbreviation(h, gen):
                abbr.add((h, row[h], "as given in the source file"))
        tests.rows.append(trow)
        if key["SAMP_TYPE"]:
            abbr.add(("SAMP_TYPE", key["SAMP_TYPE"], "as given in the source file"))
    groups.setdefault(gen, _AgsGroup(gen)).rows.extend(general.values())


def _summary_numbers(ds: xr.Dataset, gen: str, test: str, unit_of: Mapping) -> dict[str, tuple[np.ndarray, str, int]]:
    """``{heading: (values, unit, decimals)}`` of every field of a summary read from an AGS4 heading, in the
    unit asked, else the dictionary's (a unit pint cannot convert to it: kept as read), with the fewest
    decimals that write each value unchanged.  Fields derived at reading (sigma3_eff, p, eta) have none."""
    numeric = {}
    for name, var in ds.data_vars.items():
        h = var.attrs.get("ags_heading", "")
        if not h.startswith((gen + "_", test + "_")):
            continue
        src = str(var.attrs.get("units") or "1")
        want = unit_of.get(h) or dictionary(h.split("_")[0]).get(h, ("", ""))[0]
        try:
            vals = _convert(var.values, src, want, str(name)) if want else np.asarray(var.values, dtype=float)
            unit = want if want else ("" if norm_unit(src) == "1" else ags_unit(src))
        except ReadError:  # a unit pint does not convert to the dictionary's: kept as read, and said so
            vals, unit = np.asarray(var.values, dtype=float), ags_unit(src)
        numeric[h] = (vals, unit, _exact_decimals(vals))
    return numeric


def _is_abbreviation(heading: str, gen: str) -> bool:
    """True for a heading whose values the dictionary lists in ABBR (type ``PA``; SPEC_ fields as the
    general group's)."""
    group = gen if heading.startswith("SPEC_") else heading.split("_")[0]
    return dictionary(group).get(heading, ("", ""))[1] == "PA"


def to_ags4(data, path, *, units: Mapping | None = None, project: str | None = None, origin: str = "") -> Path:
    """Write tests, and AGS4 summaries read by :func:`~triaxds.io.ags4.read_ags4`, as an AGS4 file.

    Written with python-ags4; the file passes python-ags4's checker (:func:`ags4_errors`).

    Triaxial tests (compression and extension, drained and undrained) become effective-stress
    summaries at failure, TREG (one row per test: ``TREG_TYPE`` CD or CU, ``TREG_FCR`` the failure
    criterion, ``SPEC_DESC`` the material) and TRET (``TRET_TESN`` 1): at the sample of largest ``|q|``
    (q < 0 for extension), ``TRET_DEVF`` = q [kPa], ``TRET_STRN`` = eps_a [%], ``TRET_STV`` = eps_v
    [%] (drained), ``TRET_CONP`` = the confinement sigma_3' at the start of shearing [kPa],
    ``TRET_BACK = TRET_PWPI`` = the back pressure u_b (the per-test coordinate ``back_pressure``,
    else 0), ``TRET_CELL`` = sigma_3' + u_b, ``TRET_PWPF`` = u_b + u [kPa] (undrained), ``TRET_IVR``
    = e0 and ``TRET_DRN``.  So :func:`~triaxds.io.ags4.read_ags4` gives back p' = TRET_CELL -
    TRET_PWPF + q/3 = sigma_3' - u + q/3, the mean effective stress at failure of a test at constant
    cell pressure.  Oedometer tests become CONG (``CONG_IVR`` = e0) and CONS (one increment per
    sample: ``CONS_INCF`` = sigma_a [kPa], ``CONS_INCE`` = e, ``CONS_IVR`` = e at its start).
    Isotropic compression tests have no AGS4 group: they are left out with a warning, and named in
    ``TRAN_REM``.  Locations are the groups (``LOCA_ID`` = the group path), samples the tests
    (``SAMP_ID`` = the test id).

    AGS4 summaries (datasets on ``specimen`` with the attribute ``ags_groups`` ``TRIG+TRIT`` or
    ``TREG+TRET``, as :func:`~triaxds.io.ags4.read_ags4` and ``triaxds import ags4`` store them) are
    written back to their groups with their own keys, every field that has an ``ags_heading``, in the
    dictionary's unit, with the fewest decimals that write each value unchanged: read back, they are
    the same values.

    Parameters
    ----------
    data : xarray.Dataset, mapping of group -> Dataset, or xarray.DataTree
        Tests datasets and/or AGS4 summary datasets.
    path : str or Path
        The ``.ags`` file (written atomically).
    units : mapping, optional
        Output units: ``q`` (TRET_DEVF, TRIT_DEVF), ``eps_a`` (TRET_STRN, TRIT_STRN), ``eps_v``
        (TRET_STV), ``u`` (pore and cell pressures), ``p`` (TRET_CONP), ``sigma_a`` (CONS_INCF); the
        UNIT row says them, and the decimals of each field follow (0.01 kPa, 1e-6 strain).
    project : str, optional
        ``PROJ_NAME`` (default: the origin, or ``triaxds export``).
    origin : str
        Where the data come from, written in ``TRAN_REM``.

    Returns
    -------
    Path
        ``path``.  Raises :class:`~triaxds.exceptions.ArchiveError` when nothing can be written.
    """
    AGS4 = require("python_ags4.AGS4", "writing AGS4 files")
    summaries, tests = _ags4_inputs(data)
    path = Path(path)
    unit_of, asked, dec = _ags4_units(units)
    groups: dict[str, _AgsGroup] = {}
    loca: dict[str, str] = {}
    abbr: set = set()
    left: list[str] = []
    key_dec = _exact_decimals(
        np.concatenate(
            [
                np.asarray(ds[c].values, dtype=float)
                for ds in summaries.values()
                for c in ("samp_top", "spec_dpth")
                if c in ds.coords
            ]
            or [np.zeros(0)]
        ),
        least=2,
    )
    for g, ds in summaries.items():
        for loc in dict.fromkeys(str(x).strip() for x in ds["loca_id"].values):
            loca.setdefault(loc, f"from triaxds group /{g}")
        _summary_rows(g, ds, groups, abbr, key_dec, asked)
    for g, ds in tests.items():
        loca.setdefault(g[:80], f"triaxds group /{g}")
        _test_rows(g, ds.load(), groups, abbr, left, unit_of, dec)
    if not any(groups.get(k) and groups[k].rows for k in ("TRIT", "TRET", "CONS")):
        raise ArchiveError(
            f"{path}: nothing can be written to AGS4 (triaxial tests go to TREG/TRET, oedometer "
            f"tests to CONG/CONS, AGS4 summaries to their groups); left out: {'; '.join(left) or 'none'}"
        )
    if left:
        warnings.warn(f"{path.name}: left out of the AGS4 file: {'; '.join(left)}", UserWarning, stacklevel=2)
    for name, rows in _ags4_head(groups, loca, left, project, origin).items():
        groups.setdefault(name, _AgsGroup(name)).rows.extend(rows)
    tables = _ags4_tables(groups, abbr, key_dec)
    headings = {k: list(df.columns) for k, df in tables.items()}
    with atomic_path(path) as tmp, contextlib.redirect_stdout(io.StringIO()):  # python-ags4 prints notes
        AGS4.dataframe_to_AGS4(tables, headings, str(tmp), warnings=False)
    return path


def _ags4_inputs(data) -> tuple[dict[str, xr.Dataset], dict[str, xr.Dataset]]:
    """({group: AGS4 summary dataset}, {group: tests dataset}) of what :func:`to_ags4` was given."""
    if isinstance(data, xr.Dataset):
        data = {"tests": data}
    elif isinstance(data, xr.DataTree):
        data = {
            p.strip("/"): n.to_dataset(inherit=False)
            for p, n in ((n.path, n) for n in data.subtree)
            if p != "/" or n.to_dataset().variables
        }
        data = {
            g: ds
            for g, ds in data.items()
            if _is_summary(ds) or ("eps_a" in ds and ds["eps_a"].dims == (schema.TEST_DIM, schema.STEP_DIM))
        }
    summaries = {g: ds for g, ds in dict(data).items() if isinstance(ds, xr.Dataset) and _is_summary(ds)}
    tests = (
        _as_groups({g: ds for g, ds in dict(data).items() if g not in summaries}) if len(summaries) < len(data) else {}
    )
    return summaries, tests


def _ags4_units(units) -> tuple[dict[str, str], dict[str, str], dict[str, int]]:
    """(unit of each AGS4 heading, the headings whose unit the caller asked, decimals of each heading)."""
    options = unit_options()
    for k in units or {}:
        if k not in options:
            raise ReadError(
                None, f"--units: {k!r} has no AGS4 field (AGS4 units are set for {sorted(options)})", "units"
            )
    u = _check_units(units, set(options))
    unit_of = {h: ags_unit(KINDS[NUMERIC[h].kind].ags_unit) for h in _SET_UNITS}
    asked = {}
    for k, heads in options.items():
        if k in u:
            for h in heads:  # a dimensionless unit is '-': an empty UNIT means the dictionary's (%)
                asked[h] = unit_of[h] = "-" if norm_unit(u[k]) == "1" else u[k]
    for k, unit in u.items():  # dimension checks (MPa for a strain is an error here, not in the file)
        _convert(1.0, "1" if k.startswith("eps") else "kPa", unit, k)
    dec = {h: _decimals(float(KINDS[NUMERIC[h].kind].resolution or 1.0), _internal(h), unit_of[h]) for h in _SET_UNITS}
    return unit_of, asked, dec


def _test_rows(g: str, ds: xr.Dataset, groups: dict, abbr: set, left: list, unit_of: dict, dec: dict) -> None:
    """The AGS4 rows of one tests group: triaxial tests to TREG/TRET, oedometers to CONG/CONS; what
    has no AGS4 group is added to ``left``."""
    types = schema.test_types(ds)
    for i in range(ds.sizes[schema.TEST_DIM]):
        one = ds.isel({schema.TEST_DIM: i})
        tid = str(one["test_id"].values[()])
        tt = str(types[i])
        key = dict(zip(KEYS, [g[:80], "", "", "", tid, "1", ""]))
        if tt in schema.SHEAR_TYPES:
            _triaxial_rows(g, one, tid, tt, key, groups, abbr, left, unit_of, dec)
        elif tt == "oedometer":
            _oedometer_rows(g, one, tid, key, groups, left, unit_of, dec)
        else:
            left.append(f"/{g} {tid} ({tt}: no AGS4 group)")


def _triaxial_rows(g, one, tid: str, tt: str, key: dict, groups, abbr, left, unit_of, dec) -> None:
    """TREG and TRET rows of a triaxial test: its state at failure (the largest |q|)."""
    j = _failure(one)
    if j is None:
        left.append(f"/{g} {tid} (no deviator stress)")
        return
    drained = str(one["drainage"].values[()]) == "drained"
    back = float(one["back_pressure"].values[()]) if "back_pressure" in one.coords else 0.0
    back = back if np.isfinite(back) else 0.0
    s3 = float(one["confinement"].values[()])
    uf = 0.0 if drained or "u" not in one else float(one["u"].values[j])
    at = {
        "confinement": s3,
        "cell_pressure": s3 + back,
        "back_pressure": back,
        "q": float(one["q"].values[j]),
        "eps_a": float(one["eps_a"].values[j]),
        "pore_pressure": back + uf,
        "eps_v": float(one["eps_v"].values[j]) if drained and "eps_v" in one else np.nan,
        "e0": float(one["e0"].values[()]),
    }
    trow: dict[str, Any] = dict(
        key,
        TRET_TESN="1",
        TRET_DRN=str(one["drainage"].values[()]),
        TRET_REM=f"failure at sample {j} of {int(np.isfinite(one['eps_a'].values).sum())}",
    )
    tret = groups.setdefault("TRET", _AgsGroup("TRET"))
    for h, entry in FAILURE.items():
        v, internal = at[str(entry.failure)], _internal(h)
        if np.isfinite(v) and unit_of[h] and norm_unit(unit_of[h]) != norm_unit(internal):
            v = float(_convert(v, internal, unit_of[h], h))
        tret.number(h, unit_of[h], dec[h])
        trow[h] = v
    tret.rows.append(trow)
    ttype = "CD" if drained else "CU"
    abbr.add(("TREG_TYPE", ttype, "consolidated drained" if drained else "consolidated undrained"))
    mode = "triaxial extension" if tt == "triaxial_extension" else "triaxial compression"
    cu = float(one["Cu"].values[()])
    groups.setdefault("TREG", _AgsGroup("TREG")).rows.append(
        dict(
            key,
            SPEC_DESC=str(one["material"].values[()]),
            TREG_TYPE=ttype,
            TREG_FCR="maximum |deviator stress|",
            TREG_REM=f"{mode}; triaxds test {tid}, Cu = {cu:g}, source {one['source'].values[()]}",
        )
    )


def _oedometer_rows(g, one, tid: str, key: dict, groups, left, unit_of, dec) -> None:
    """CONG and CONS rows of an oedometer test: one CONS row per load increment."""
    ok = np.isfinite(one["sigma_a"].values) & np.isfinite(one["e"].values)
    s, e = one["sigma_a"].values[ok], one["e"].values[ok]
    if s.size < 2:
        left.append(f"/{g} {tid} (fewer than two increments)")
        return
    if unit_of["CONS_INCF"] != "kPa":
        s = _convert(s, "kPa", unit_of["CONS_INCF"], "CONS_INCF")
    e0 = float(one["e0"].values[()])
    start = e0 if np.isfinite(e0) else float(e[0])
    cong = groups.setdefault("CONG", _AgsGroup("CONG"))
    ratio_dec = _decimals(float(KINDS["ratio"].resolution or 1.0), "1", "")  # void ratios: 4 decimals
    cong.number("CONG_IVR", "", ratio_dec)
    cu = float(one["Cu"].values[()])
    material = str(one["material"].values[()])
    cong.rows.append(dict(key, SPEC_DESC=material, CONG_IVR=start, CONG_REM=f"triaxds test {tid}, Cu = {cu:g}"))
    cons = groups.setdefault("CONS", _AgsGroup("CONS"))
    for h, unit, d in (
        ("CONS_INCF", unit_of["CONS_INCF"], dec["CONS_INCF"]),
        ("CONS_IVR", "", ratio_dec),
        ("CONS_INCE", "", ratio_dec),
    ):
        cons.number(h, unit, d)
    e_start = np.concatenate([[start], e[:-1]])
    for n in range(s.size):
        cons.rows.append(
            dict(key, CONS_INCN=str(n + 1), CONS_INCF=float(s[n]), CONS_IVR=float(e_start[n]), CONS_INCE=float(e[n]))
        )


def _ags4_head(groups: dict, loca: dict, left: list, project, origin: str) -> dict[str, list[dict]]:
    """The PROJ, TRAN, LOCA and SAMP rows of the file."""
    today = _dt.date.today().isoformat()
    remark = f"triaxds {__version__} export{(' of ' + origin) if origin else ''}; values at failure = largest |q|" + (
        f"; left out: {'; '.join(left)}" if left else ""
    )
    return {
        "PROJ": [dict(PROJ_ID="TRIAXDS", PROJ_NAME=project or origin or "triaxds export")],
        "TRAN": [
            dict(
                TRAN_ISNO="1",
                TRAN_DATE=today,
                TRAN_PROD=f"triaxds {__version__}",
                TRAN_STAT="export",
                TRAN_AGS="4.1.1",
                TRAN_RECV="not stated",
                TRAN_DLIM="|",
                TRAN_RCON="+",
                TRAN_REM=remark,
            )
        ],
        "LOCA": [dict(LOCA_ID=k, LOCA_REM=v) for k, v in loca.items()],
        "SAMP": [
            dict(zip(KEYS[:5], t))
            for t in dict.fromkeys(
                tuple(r[k] for k in KEYS[:5])
                for name in ("TRIG", "TREG", "CONG")
                if name in groups
                for r in groups[name].rows
            )
        ],
    }


def _ags4_tables(groups: dict, abbr: set, key_dec: int) -> dict[str, pd.DataFrame]:
    """Every group of the file as a DataFrame, in the file's order, with the ABBR, TYPE and UNIT groups
    of what the others use."""
    frames: dict[str, pd.DataFrame] = {
        name: groups[name].frame(key_dec)
        for name in ("PROJ", "TRAN", "LOCA", "SAMP", "TRIG", "TRIT", "TREG", "TRET", "CONG", "CONS")
        if name in groups
    }
    used_units = sorted({x for df in frames.values() for x in df.iloc[0, 1:] if x})
    used_types = sorted({x for df in frames.values() for x in df.iloc[1, 1:] if x} | {"X"})
    type_desc = {
        "ID": "Unique identifier",
        "X": "Text",
        "PA": "Text listed in ABBR group",
        "DT": "Date time",
        "PT": "Text listed in TYPE group",
        "PU": "Text listed in UNIT group",
    }
    meta = {
        "ABBR": _group_frame(["ABBR_HDNG", "ABBR_CODE", "ABBR_DESC"], ["X", "X", "X"], sorted(abbr)),
        "TYPE": _group_frame(
            ["TYPE_TYPE", "TYPE_DESC"],
            ["X", "X"],
            [(t, type_desc.get(t, f"Value with {t[:-2]} decimal places")) for t in used_types],
        ),
        "UNIT": _group_frame(["UNIT_UNIT", "UNIT_DESC"], ["X", "X"], [(x, x) for x in used_units]),
    }
    order = ["PROJ", "TRAN", "ABBR", "TYPE", "UNIT", "LOCA", "SAMP", "TRIG", "TRIT", "TREG", "TRET", "CONG", "CONS"]
    return {k: _one_line_cells(meta[k] if k in meta else frames[k]) for k in order if k in meta or k in frames}


def _one_line_cells(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with every control character of its text cells (a newline in a material name) written as
    ``\\xNN``: an AGS4 record is one line, and a raw newline would make a file no reader can parse."""
    out = df.copy()
    for c in out.columns:
        if out[c].dtype == object:
            out[c] = [printable(v) if isinstance(v, str) else v for v in out[c]]
    return out


def _group_frame(heading: list[str], dtype: list[str], rows) -> pd.DataFrame:
    """A text-only AGS4 group (ABBR, TYPE, UNIT) as python-ags4 writes it."""
    return pd.DataFrame(
        [["UNIT"] + [""] * len(heading), ["TYPE"] + dtype] + [["DATA", *r] for r in rows], columns=["HEADING"] + heading
    )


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
    AGS4 = require("python_ags4.AGS4", "checking AGS4 files")
    with contextlib.redirect_stdout(io.StringIO()):
        errors = AGS4.check_file(str(path))
    return {k: v for k, v in errors.items() if k not in ("Metadata", "Summary of data") and not k.startswith("FYI")}


# --------------------------------------------------------------------------------------------
# one entry point for the command line
# --------------------------------------------------------------------------------------------
def export_archive(
    archive, output, fmt: str, *, groups=None, layout: str = "per_test", units: Mapping | None = None
) -> list[Path]:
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
    if fmt not in FORMATS:
        raise ReadError(None, f"--format must be one of {list(FORMATS)}, got {fmt!r}", "format")
    refuse_input_as_output(output, archive, what="export")
    tree = open_archive(archive, unreadable="leave_out")
    for group, why in unreadable_groups(tree).items():  # a malformed group elsewhere does not stop the export
        warnings.warn(f"{archive}:{group} left out, it cannot be read ({why})", UserWarning, stacklevel=2)
    found = {p.strip("/") or "tests": ds for p, ds in tests_groups(tree).items()}
    if fmt == "ags4":  # and the AGS4 summaries an 'import ags4' stored
        found.update(
            {
                n.path.strip("/"): n.to_dataset(inherit=False)
                for n in tree.subtree
                if _is_summary(n.to_dataset(inherit=False))
            }
        )
    if not found:
        raise ArchiveError(
            f"{archive}: no tests group (no group holds eps_a on (test, step))"
            + (" and no AGS4 summary group" if fmt == "ags4" else "")
        )
    if groups:
        missing = [g for g in groups if g.strip("/") not in found]
        if missing:
            raise ArchiveError(
                f"{archive}: no tests group {', '.join(missing)} (groups to export: "
                f"{', '.join('/' + g for g in found)})"
            )
        found = {g.strip("/"): found[g.strip("/")] for g in groups}
    origin = Path(archive).name
    if fmt == "csv":
        return to_csv(found, output, layout=layout, units=units, origin=origin)
    if fmt == "xlsx":
        return [to_xlsx(found, output, units=units, origin=origin)]
    return [to_ags4(found, output, units=units, origin=origin)]


__all__ = [
    "FORMATS",
    "LAYOUTS",
    "ags4_errors",
    "export_archive",
    "read_csv_long",
    "read_xlsx",
    "to_ags4",
    "to_csv",
    "to_xlsx",
]
