"""Import delimited or whitespace text tables of triaxial tests into the triaxds schema.

:func:`read_table` reads one file (one test), maps its columns to schema names, converts units
with pint to the internal units (strain as a fraction, kPa, compression positive), derives what
follows from what is given and validates the result; :func:`triaxds.schema.combine` joins datasets.

File shapes (:func:`parse_table`), as laboratories publish them
    Header lines come before the first line whose fields are all numbers; blank lines anywhere are
    skipped.  The *names row* is the last header line that splits into as many fields as the data;
    a *units row* may sit between it and the data (``[%]  [kPa]  [-]``, ``(%) (kPa)``, ``%  kPa  -``:
    every field a unit, at least one bracketed, a stress or ``%``/``-``).  A header line is split by
    the data's delimiter (``,`` or ``;``), else by tabs, else by runs of two or more spaces (so names
    may contain single spaces: ``Void ratio``, ``eta = q/p``; space-aligned names over tab-separated
    data), else by single blanks, else at the column positions of the units row (tabs expanded to 8):
    names separated by single blanks, aligned over their units.  A trailing unit in a name (``q (kPa)``, ``eps_a [%]``) is read as that
    column's unit, and the name without it (``q``) also selects the column.

Units
    The unit of each mapped column is the one given in ``units`` (by target name) or else the one the
    file states (units row, or a unit in the name).  Where both are given and differ (``kN/m2`` and
    ``kPa`` do not differ), the caller's unit wins: labs publish units rows that are wrong for one
    column (a void ratio labelled ``[%]`` whose values are ratios).  The override is recorded in the
    per-test coordinate ``units_overridden`` with both units.  A void ratio that a unit makes
    implausible (outside 0.05-20 after the conversion, while its values as written are inside) is a
    :class:`~triaxds.exceptions.ReadError` naming the column, the unit and the remedy.

Input names accepted in ``columns`` (besides the schema's per-sample variables ``eps_a, eps_v, q,
p, e, u`` and the DEM diagnostics):

========================  ============================================================
``eps_r``                 radial strain (eps_v = eps_a + 2 eps_r)
``sigma_a``, ``sigma_r``  axial and radial *effective* stresses (sigma_1', sigma_3')
``cell_pressure``         total radial (cell) stress sigma_3
``pore_pressure``         *total* pore water pressure (back pressure included)
``stress_ratio``          sigma_a' / sigma_r' (e.g. YADE's ``s33/s11``), drained only
``s``                     (sigma_a' + sigma_r') / 2 (the "MIT" mean effective stress)
``ignore``                a column that is read but not used
========================  ============================================================

``sigma1'`` and ``sigma_1'`` are other spellings of ``sigma_a``, ``sigma3'`` and ``sigma_3'`` of
``sigma_r``.

``u`` is the *excess* pore pressure, zero at the start of shearing; a ``u`` column that starts far
from zero is refused with the advice to map it to ``pore_pressure``.  The excess pore pressure of
a total pore pressure is ``u = pore_pressure - back_pressure`` when ``back_pressure`` is given
(kPa or a string with units), else ``u = pore_pressure - pore_pressure[0]`` (its value at the start
of shearing).

Derivations (each one recorded in the per-test coordinate ``derived`` and in the ``comment``
attribute of the variable), with sigma_3' the effective radial stress (``confinement`` = its value
at the start of shearing), u the excess pore pressure:

- sigma_3' = cell_pressure - pore_pressure (or - back_pressure) sample by sample;
- q = (R - 1) sigma_3', p = sigma_3' (R + 2) / 3 from the stress ratio R on a drained path;
- q = sigma_a - sigma_r, p = (sigma_a + 2 sigma_r) / 3 from the effective principal stresses (one of
  them and q give the other);
- p = s - q / 6 from the MIT mean stress s;
- eps_v = eps_a + 2 eps_r;  eps_v = (e0 - e) / (1 + e0) from the void ratio;  eps_v = 0 undrained;
- e = e0 - (1 + e0) eps_v;  e0 = e at the first sample when only e is given;
- p = sigma_3' + q / 3 (drained),  p = sigma_3' + q / 3 - u (undrained, constant cell pressure);
- u = sigma_3' + q / 3 - p (undrained, p given);
- confinement = p - q / 3 (+ u) at the first sample when not given.

Axial-strain noise
    A measured axial strain may step back by transducer noise (1e-6 to 5e-4 in absolute strain, once
    or twice in a long record).  Samples whose strain lies below the largest strain reached so far by
    no more than ``strain_tolerance`` (default :data:`DEFAULT_STRAIN_TOLERANCE` = 1e-3, i.e. 0.1 %
    strain, twice the largest such noise) are dropped (``strain_noise="drop"``, default) or kept with
    the strain held at that largest value (``"keep"``); the per-test coordinate ``dropped_samples``
    records which file lines and why.  A step back by more than the tolerance is a reversal of the
    loading (unloading, a cyclic stage): a ReadError, unless ``on_reversal="truncate"`` keeps the
    first loading branch, or ``on_reversal="envelope"`` leaves the unload-reload loops out and keeps the
    loading after them (recorded the same way).  A compression test's leading samples loaded below
    ``seating_stress`` (1 kPa: the seating reading before the first increment) are dropped and recorded.

Checks (each a :class:`~triaxds.exceptions.ReadError` naming file and field): empty file, missing
or misspelt column (the message lists the available columns), text in a numeric column (with the
line number), unknown units or units of the wrong dimension, missing units of a strain or stress
column, units that contradict the file's, missing values inside the record (NaN runs), a reversal of
the axial strain, a strain record that looks like fractions labelled ``%`` (largest axial strain
below :data:`MIN_PERCENT_STRAIN` %: a triaxial shear record reaches several percent) or percent
labelled as a fraction (above 1), no void ratio at all (``e0`` not given and no ``e`` column: pass
``e0``, or ``e0=nan`` to import without one), an excess pore pressure that does not start at zero,
principal stresses that contradict ``q``, and a ``p`` column that is recognisably another stress
(sigma_1', sigma_1, s', s, the total mean stress) instead of the mean effective stress, or departs
from sigma_3' + q/3 (- u) by more than 10 % of its maximum.  A departure between 2 % and 10 % gives
a warning (kept as given: e.g. a drifting cell pressure) and the largest departure is stored in the
per-test coordinate ``p_check``.
"""

from __future__ import annotations

import itertools
import math
import re
import stat
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import xarray as xr

from .. import schema
from ..equations import void_ratio_from_strain, volumetric_strain_from_void_ratio
from ..exceptions import ReadError, SchemaError
from ..schema import combine  # noqa: F401  (kept importable from here)
from .columns import Table, find_column, inline_units, name_stem, undecorated, unit_token
from .export import is_export_workbook, read_xlsx
from .records import (  # noqa: F401  (the cleaning step; kept importable from here)
    DEFAULT_SEATING_STRESS,
    DEFAULT_STRAIN_TOLERANCE,
    DEFAULT_STRESS_TOLERANCE,
    ON_REVERSAL,
    STRAIN_NOISE,
    _runs,
    first_loading,
    monotonic_strain,
)
from .units import as_kpa, convert
from .workbooks import HEADER_NAMES, is_workbook, read_sheets, read_workbook, workbook_metadata

#: names ``columns`` may map to that are not stored but converted (see the module docstring)
INPUT_ONLY = (
    "eps_r",
    "sigma_a",
    "sigma_r",
    "axial_stress",
    "cell_pressure",
    "pore_pressure",
    "stress_ratio",
    "s",
    "stage_number",
    "ignore",
)
#: the names a column may map to, with their meaning (the command line's help lists them)
INPUT_NAMES = {
    "eps_a": "axial strain",
    "eps_v": "volumetric strain",
    "eps_r": "radial strain (eps_v = eps_a + 2 eps_r)",
    "q": "deviator stress sigma_1 - sigma_3",
    "p": "mean effective stress p'",
    "e": "void ratio",
    "u": "excess pore pressure (zero at the start of shearing)",
    "pore_pressure": "total pore pressure, back pressure included",
    "cell_pressure": "total radial (cell) stress sigma_3 (also sigma3, sigma_3)",
    "axial_stress": "total axial stress sigma_1 (also sigma1, sigma_1): q = sigma_1 - cell_pressure",
    "time": "time (a date-time column of a workbook: the elapsed time since its first record)",
    "sigma_a": "axial effective stress sigma_1' (also sigma1', sigma_1')",
    "sigma_r": "radial effective stress sigma_3' (also sigma3', sigma_3')",
    "stress_ratio": "sigma_1'/sigma_3' (drained)",
    "s": "MIT mean effective stress (sigma_1' + sigma_3')/2",
    "stage_number": "the stage each record belongs to (GDS 'Stage Number'): one stage is read, by default the last",
    "ignore": "a column read but not used",
}
#: other spellings of input names (``columns={"s1": "sigma1'"}``)
NAME_ALIASES = {
    "sigma1'": "sigma_a",
    "sigma_1'": "sigma_a",
    "sigma3'": "sigma_r",
    "sigma_3'": "sigma_r",
    "sigma1": "axial_stress",
    "sigma_1": "axial_stress",
    "sigma3": "cell_pressure",
    "sigma_3": "cell_pressure",
}
#: a void ratio outside this range is no void ratio of a soil (a conversion by a wrong unit, e.g. '%')
PLAUSIBLE_VOID_RATIO = (0.05, 20.0)
STRAINS = ("eps_a", "eps_v", "eps_r")
STRESSES = ("q", "p", "u", "sigma_a", "sigma_r", "axial_stress", "cell_pressure", "pore_pressure", "s")
#: a record claimed in % whose largest |axial strain| is below this many % is taken as fractions
MIN_PERCENT_STRAIN = 0.5
#: an excess pore pressure whose first sample exceeds this fraction of the confinement is not excess
_U0_TOL = 0.02
_P_TOL = 0.02
_P_REFUSE = 0.10
_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eEdD][+-]?\d+)?$|^[+-]?(nan|NaN|NAN|inf|Inf)$")


def _internal_unit(name: str) -> str:
    if name in STRAINS or name in ("stress_ratio",):
        return "1"
    if name in STRESSES:
        return "kPa"
    spec = schema.variables().get(name)
    return (spec or {}).get("units") or "1"


# --------------------------------------------------------------------------------------------
# parsing
# --------------------------------------------------------------------------------------------
def _split(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return [t.strip().strip('"').strip() for t in line.split(delimiter)]


def _guess_delimiter(line: str) -> str | None:
    for d in (",", ";"):
        if d in line:
            return d
    return None


def _is_num(tok: str) -> bool:
    return tok == "" or bool(_NUM.match(tok))


def _units_row(toks: list[str]) -> list[str | None] | None:
    got = [unit_token(t) for t in toks]
    found = [g for g in got if g is not None]
    if len(found) == len(got) and any(g[1] for g in found):
        return [g[0] for g in found]
    return None


def _split_aligned(s: str, ref: str, ncol: int) -> list[str] | None:
    """Cut a header line at the column gaps of a reference line (tabs expanded to 8 columns)."""
    s, ref = s.expandtabs(8), ref.expandtabs(8)
    spans = [m.span() for m in re.finditer(r"\S+", ref)]
    if len(spans) != ncol:
        return None
    cuts = [0]
    for (_, end), (start, _) in itertools.pairwise(spans):
        gap = [i for i in range(end, min(start + 1, len(s))) if i < len(s) and s[i].isspace()]
        if not gap:
            return None
        cuts.append(gap[-1])
    cuts.append(len(s))
    out = [s[a:b].strip() for a, b in itertools.pairwise(cuts)]
    return out if all(out) else None


def _split_header(s: str, delim: str | None, ncol: int, ref: str | None = None) -> list[str] | None:
    """Fields of a header line, as many as the data have columns, or None (module docstring)."""
    if delim is not None:
        toks = _split(s, delim)
        while len(toks) > ncol and toks[-1] == "":
            toks.pop()
        return toks if len(toks) == ncol else None
    cands = []
    if "\t" in s:
        cands.append([t.strip() for t in s.split("\t") if t.strip()])
    cands.append([t for t in re.split(r"\t+|\s{2,}", s.strip()) if t])
    cands.append(s.split())
    for c in cands:
        if len(c) == ncol:
            return c
    if ref is not None:
        return _split_aligned(s, ref, ncol)
    return None


def _strip_comment(s: str, comment: str | None) -> str:
    s = s.strip()
    if comment and s.startswith(comment):
        s = s.lstrip(comment).strip()
    return s


#: largest text table read [bytes]: a lab export is kilobytes to megabytes; anything near this is not one
MAX_TABLE_BYTES = 2**30


def read_input_text(path: Path) -> str:
    """The text of an input table (UTF-8, BOM removed, undecodable bytes replaced), after checking that it
    is a regular file of at most :data:`MAX_TABLE_BYTES` (a device such as /dev/zero never ends)."""
    try:
        st = path.stat()
    except OSError as exc:
        raise ReadError(path, f"cannot be read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ReadError(path, "is not a regular file (a folder, device or pipe); give a text table")
    if st.st_size > MAX_TABLE_BYTES:
        raise ReadError(
            path, f"is {st.st_size / 2**30:.1f} GiB; a text table of at most {MAX_TABLE_BYTES / 2**30:g} GiB is read"
        )
    try:
        return path.read_text(encoding="utf-8-sig", errors="replace")
    except OSError as exc:
        raise ReadError(path, f"cannot be read: {exc.strerror or exc}") from None


def parse_table(path, *, delimiter=None, skiprows=None, comment="#") -> Table:
    """Parse a text table into a :class:`Table` (names, file units, data, line numbers).

    Header lines are the lines before the first line whose fields are all numbers (blank lines are
    skipped everywhere); the names row, an optional units row and the splitting of header lines are
    described in the module docstring.  Empty fields are missing values (NaN).  The steps:
    :func:`_body_lines` -> :func:`_first_data_line` -> :func:`_header_rows` -> :func:`_data_rows`.
    """
    path = Path(path)
    if is_workbook(path):  # a spreadsheet: its records sheet (triaxds.io.workbooks)
        return read_workbook(path).table
    if delimiter is not None and (not isinstance(delimiter, str) or delimiter == ""):
        # str.split("") would raise a bare ValueError deep inside the parser
        raise ReadError(path, f"delimiter must be a non-empty string or None (guess), got {delimiter!r}")
    body = _body_lines(path, skiprows)
    first, delim = _first_data_line(path, body, delimiter, comment)
    ncol = len(_split(body[first][1].strip(), delim))
    names, units, problem = _header_rows(path, body[:first], delim, ncol, comment)
    rows, linenos = _data_rows(path, body[first:], delim, ncol, comment, names)
    return Table(names, units, np.array(rows, dtype=float), np.array(linenos), problem)


def _body_lines(path: Path, skiprows) -> list[tuple[int, str]]:
    """The non-blank lines after ``skiprows``, with their 1-based line numbers."""
    lines = read_input_text(path).splitlines()
    start = int(skiprows or 0)
    body = [(i + 1, ln) for i, ln in enumerate(lines) if i >= start and ln.strip()]
    if not body:
        raise ReadError(path, "empty file (no data lines)")
    return body


def _first_data_line(path: Path, body, delimiter, comment) -> tuple[int, str | None]:
    """Index in ``body`` of the first line whose fields are all numbers, and its delimiter."""
    for k, (_, ln) in enumerate(body):
        s = ln.strip()
        if comment and s.startswith(comment):
            continue
        d = delimiter if delimiter is not None else _guess_delimiter(s)
        toks = _split(s, d)
        if toks and all(_is_num(t) for t in toks) and any(t for t in toks):
            return k, d
    raise ReadError(path, "no numeric data lines found (only header or text)")


def _header_rows(path: Path, header, delim, ncol: int, comment):
    """(names, units, problem) from the header lines, read upwards from the data.

    The first line above the data that splits into ``ncol`` fields of units is the units row; the
    next one of text is the names row (:func:`_names_row`).  ``problem`` says why no names row was found
    ('' when found).
    """
    names: list[str] | None = None
    units: list[str | None] | None = None
    problem = ""
    ref = None  # a units row, once found, shows the column positions of names with single blanks
    for lineno, ln in reversed(header):
        s = _strip_comment(ln, comment)
        if not s:
            continue
        head = _split_header(s, delim, ncol, ref)
        if head is None:
            problem = problem or f"header line {lineno} ({s[:60]!r}) does not split into {ncol} names"
            continue
        row = _units_row(head) if units is None else None
        if row is not None:
            units, ref = row, s
            continue
        names = _names_row(path, lineno, head, ncol)
        problem = "" if names is not None else problem
        break
    if names is not None and units is None:
        units = inline_units(names)
    if units is not None and names is None and not problem:
        problem = "a units row but no names row above it"
    return names, units, problem


def _names_row(path: Path, lineno: int, head: list[str], ncol: int) -> list[str] | None:
    """The fields of the header line next above the data (and its units row) as names, or None when they are
    all numbers (a data line the comment character hid); a line of names and numbers mixed is a ReadError
    naming the line and the first text field."""
    numeric = [t for t in head if t and _is_num(t)]
    if numeric and len(numeric) < ncol:
        j = head.index(next(t for t in head if not _is_num(t)))
        raise ReadError(path, f"line {lineno}: text {head[j]!r} in numeric column {j}", f"column {j}")
    return None if numeric else head


def _data_rows(path: Path, data, delim, ncol: int, comment, names) -> tuple[list[list[float]], list[int]]:
    """The numbers of the data lines (an empty field is NaN) and their line numbers."""
    rows, linenos = [], []
    for lineno, ln in data:
        s = ln.strip()
        if comment and s.startswith(comment):
            continue
        toks = _split(s, delim)
        if delim is not None and len(toks) > ncol and all(t == "" for t in toks[ncol:]):
            toks = toks[:ncol]
        if len(toks) != ncol:
            raise ReadError(path, f"line {lineno}: {len(toks)} fields, expected {ncol}")
        rows.append([_number(path, lineno, j, t, names) for j, t in enumerate(toks)])
        linenos.append(lineno)
    return rows, linenos


def _number(path: Path, lineno: int, j: int, token: str, names) -> float:
    """One field of a data line as a float ('' is NaN; Fortran's 1.0d3 is read)."""
    if token == "":
        return np.nan
    if not _NUM.match(token):
        col = names[j] if names else j
        raise ReadError(path, f"line {lineno}: text {token!r} in numeric column {col!r}", str(col))
    return float(token.replace("d", "e").replace("D", "e"))


# --------------------------------------------------------------------------------------------
# derivations (pure, internal units)
# --------------------------------------------------------------------------------------------
def mean_stress(sigma3, q, u=0.0):
    """p' = sigma_3' + q/3 - u  [kPa] on a constant-sigma_3 path (u = 0 drained)."""
    return sigma3 + q / 3.0 - u


def pore_pressure(sigma3, q, p):
    """u = sigma_3' + q/3 - p'  [kPa] on a constant total sigma_3 undrained path."""
    return sigma3 + q / 3.0 - p


def excess_pore_pressure(pore, back_pressure=None):
    """Excess pore pressure u = u_w - u_b  [kPa] of a total pore pressure u_w, with u_b the back
    pressure when given, else the pore pressure at the start of shearing (``pore[0]``)."""
    pore = np.asarray(pore, float)
    ub = float(pore[0]) if back_pressure is None or not np.isfinite(back_pressure) else float(back_pressure)
    return pore - ub


#: drained triaxial tests: the largest change of the pore pressure during shearing, fraction of sigma_3'
DEFAULT_DRAINED_U_TOLERANCE = 0.05


# --------------------------------------------------------------------------------------------
# read_table
# --------------------------------------------------------------------------------------------
_TEST_KEYS = ("material", "source", "Cu", "confinement", "drainage", "e0", "test_id", "test_type", "specimen", "stage")
#: keys a file's header may state besides the test keys (a reading option of that file)
_HEADER_ONLY_KEYS = ("back_pressure",)
#: header lines ``# name = value`` a file may carry its test keys in (the CSV files of triaxds.io.export)
_META_LINE = re.compile(r"^\s*#\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(.*?)\s*$")


def header_metadata(path, *, comment: str = "#") -> dict:
    """Test keys stated in a file's header as ``# name = value`` lines (``# material = hostun``).

    Only the per-test keys of the schema are read (``test_id, material, source, Cu, confinement,
    drainage, e0, test_type, specimen, stage``) and ``back_pressure`` (the file's back pressure, e.g.
    ``# back_pressure = 800 kPa``), and only above the first data line; numbers are returned as floats,
    ``confinement`` and ``back_pressure`` as written (a number in kPa or with units, ``"0.5 MPa"``).
    """
    out: dict = {}
    try:
        text = read_input_text(Path(path))
    except ReadError:  # parse_table names the problem
        return out
    for ln in text.splitlines():
        s = ln.strip()
        if not s:
            continue
        if not s.startswith(comment or "#"):
            toks = _split(s, _guess_delimiter(s))
            if toks and all(_is_num(t) for t in toks) and any(toks):
                break  # the data begin
            continue
        m = _META_LINE.match(s.replace(comment, "#", 1) if comment else s)
        if not m or m.group(1) not in _TEST_KEYS + _HEADER_ONLY_KEYS:
            continue
        key, value = m.group(1), m.group(2).strip().strip('"')
        if key in ("Cu", "e0"):
            try:
                value = float(value)
            except ValueError:
                raise ReadError(path, f"header line '{s}': {key} is not a number", key) from None
        out[key] = value
    return out


def _same_value(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        try:
            return math.isclose(as_kpa(a), as_kpa(b), rel_tol=1e-9)
        except (ReadError, TypeError, ValueError):
            return str(a).strip() == str(b).strip()
    a, b = float(a), float(b)
    return (np.isnan(a) and np.isnan(b)) or math.isclose(a, b, rel_tol=1e-9)


def _merge_metadata(path, given: Mapping, stated: Mapping) -> dict:
    """The caller's test keys, completed by the file's header; a contradiction is an error naming both
    (``test_id`` excepted: the caller may rename a test)."""
    meta = dict(stated)
    for k, v in given.items():
        if v is None:
            continue
        if k in stated and k != "test_id" and not _same_value(v, stated[k]):
            raise ReadError(path, f"{k} conflict: the file's header states {stated[k]!r}, the call gives {v!r}", k)
        meta[k] = v
    return meta


def _default_columns(path, tab) -> dict:
    """``columns`` when none are given: every column named after a schema or input name maps to it."""
    known = set(schema.sample_variables()) | set(INPUT_ONLY) - {"ignore"}
    if tab.names is None:
        raise ReadError(
            path, "columns= not given and the file has no names row to take the schema names from", "columns"
        )
    out: dict[str, str] = {}
    for n in tab.names:
        stem = undecorated(name_stem(n))
        if stem in known and stem not in out.values():
            out[n] = stem
    if not out:
        raise ReadError(
            path,
            f"columns= not given and no column is named after a schema variable (columns: "
            f"{tab.names}); pass columns={{file name: schema name}}",
            "columns",
        )
    return out


def _same_units(a: str, b: str) -> bool:
    try:
        return math.isclose(float(convert(1.0, a, b)), 1.0, rel_tol=1e-9)
    except ReadError:
        return False


def read_table(
    path,
    *,
    columns: Mapping | None = None,
    units: Mapping | None = None,
    delimiter: str | None = None,
    skiprows: int | None = None,
    comment: str = "#",
    extension_positive: bool | Sequence[str] = False,
    check_strain_units: bool = True,
    strain_tolerance: float = DEFAULT_STRAIN_TOLERANCE,
    strain_noise: str = "drop",
    on_reversal: str = "error",
    back_pressure=None,
    stress_tolerance: float = DEFAULT_STRESS_TOLERANCE,
    seating_stress: float = DEFAULT_SEATING_STRESS,
    drained_u_tolerance: float = DEFAULT_DRAINED_U_TOLERANCE,
    stage_number: float | None = None,
    sheet: str | int | None = None,
    header: Mapping | None = None,
    **test_metadata,
) -> xr.Dataset:
    """Read one test from a delimited or whitespace text file, or from a sheet of a workbook (file shapes:
    module docstring; workbooks: :mod:`triaxds.io.workbooks`).  A workbook that ``triaxds export --format
    xlsx`` wrote is read back whole, every test of it (:func:`triaxds.io.export.read_xlsx`).

    Parameters
    ----------
    path : str or Path
    columns : mapping, optional
        File column name (as in the names row, or without its trailing unit; or a 0-based position)
        -> schema or input name (module docstring), e.g. ``{"eps1": "eps_a", "q": "q", "epsv": "eps_v"}``.
        Default: every column whose name (without its unit) is a schema or input name maps to it (the
        CSV files written by :func:`triaxds.io.export.to_csv`).
    units : mapping, optional
        Schema/input name -> units of the file (``"%"``, ``"1"``, ``"kPa"``, ``"MPa"`` ...).  Needed for
        every strain and stress column whose unit the file does not state (units row or a unit in the
        name).  A unit given here that differs from the file's overrides it (a units row wrong for one
        column) and is recorded in the per-test coordinate ``units_overridden``.  Dimensionless columns
        default to 1.
    delimiter : str, optional
        Field separator; default: ``,`` or ``;`` if the first data line has one, else whitespace.
    skiprows : int, optional
        Lines to skip before looking for the header.
    comment : str
        Leading character of comment lines (default ``#``; a commented last header line still names
        the columns).  Header lines ``# name = value`` give test keys (:func:`header_metadata`).
    extension_positive : bool or sequence of names
        The file's strains are extension positive: their sign is flipped to compression positive
        (True: every strain column; or the names to flip).
    check_strain_units : bool
        Refuse axial strains that look like fractions labelled % or percent labelled 1 (default True).
    strain_tolerance : float
        Largest step back of the axial strain [1] read as noise (default 1e-3; module docstring).
    strain_noise : {"drop", "keep"}
        What to do with the noisy samples (recorded in the coordinate ``dropped_samples``).
    on_reversal : {"error", "truncate"}
        A larger step back (unloading; in a compression test, of the loading stress): an error, or keep
        the first loading branch only (recorded).
    back_pressure : float or str, optional
        Back pressure [kPa, or a string with units] subtracted from a ``pore_pressure`` (total) column;
        default: the file's header line ``# back_pressure = ...``, else the pore pressure at the first
        sample.
    stress_tolerance : float
        Compression tests: largest step back of the loading stress read as noise, as a fraction of the
        largest stress so far (default 0.02; :func:`first_loading`).
    seating_stress : float
        Compression tests: leading samples loaded below this effective stress [kPa] are seating
        readings, dropped and recorded (default :data:`DEFAULT_SEATING_STRESS` = 1 kPa).
    drained_u_tolerance : float
        Drained triaxial tests with a pore pressure column: the largest change of the pore pressure during
        shearing, as a fraction of the confinement (default 0.05); the change is recorded in the per-test
        coordinate ``u_drift`` [kPa], and a larger one is a ReadError (the test was not drained).
    stage_number : float, optional
        With a column mapped to ``stage_number`` (records of several stages: saturation, consolidation,
        shearing): the stage to read (default: the last).  Strains are referred to the stage's start
        (eps' = (eps - eps0) / (1 - eps0)), and an initial e0 from a workbook's header is carried to it,
        e = (1 + e0)(1 - eps_v0) - 1 (:func:`_select_stage`).
    sheet : str or int, optional
        Workbooks: the sheet to read, by name or 0-based index (default: the sheet whose names row holds the
        mapped names; :func:`triaxds.io.workbooks.choose_sheet`).
    header : mapping, optional
        Workbooks: header-block key (as written, ``"Ho [mm]"`` or ``"Ho"``) -> test key it gives (``e0``,
        ``initial_height``, ``initial_diameter``, ``Gs``, ``water_content``, ``back_pressure``, ``Cu``), over
        the keys recognised by name (:data:`triaxds.io.workbooks.HEADER_NAMES`).
    **test_metadata
        ``material`` (required), ``test_type`` (default ``"triaxial_compression"``; also
        ``"triaxial_extension"``, ``"isotropic_compression"``, ``"oedometer"``), ``drainage`` (required
        for triaxial tests; compression tests are drained), ``Cu`` (default NaN: unknown grading),
        ``confinement`` (kPa, or a string with units; derived when absent), ``e0`` (derived from e when
        absent; required otherwise, ``e0=nan`` to import a triaxial test without a void ratio),
        ``source`` (default ``"experiment"``), ``test_id`` (default: the file stem), ``specimen`` and
        ``stage`` (a stage of a specimen) and any further scalar, stored as a per-test coordinate.  Keys
        the call does not give are taken from the file's header lines ``# name = value``; a key both give
        must agree (module docstring).

    Returns
    -------
    xarray.Dataset
        A validated one-test schema dataset, with per-test coordinates ``derived`` (comma-separated
        names of the derived quantities), ``source_file`` (the file name) and ``dropped_samples``
        (what the axial-strain and first-loading checks dropped or held, and why; '' when nothing).
    """
    path = Path(path)
    sheets = read_sheets(path) if is_workbook(path) else None  # parsed once: the export check and the import
    if sheets is not None and is_export_workbook(sheets):
        return _read_export_workbook(path, columns, units, sheet, test_metadata)
    if sheets is not None:
        if delimiter is not None or skiprows is not None:
            raise ReadError(path, "delimiter= and skiprows= are for text tables; a workbook is read by its cells")
        book = read_workbook(path, sheet=sheet, wanted=list(columns or ()), sheets=sheets)
        tab, where = book.table, Path(book.where)  # messages name the sheet: file.xls[Data]
        stated = workbook_metadata(where, book, header, e0_given=test_metadata.get("e0") is not None)
        if sheet is not None:  # one specimen a sheet: the sheet names the test
            stated["test_id"] = f"{path.stem}-{book.sheet}"
    else:
        if sheet is not None or header is not None:
            raise ReadError(path, "sheet= and header= are for workbooks (.xlsx, .xlsm, .xls, .ods)")
        tab, where = parse_table(path, delimiter=delimiter, skiprows=skiprows, comment=comment), path
        stated = header_metadata(path, comment=comment)
    meta = _merge_metadata(where, {**test_metadata, "back_pressure": back_pressure}, stated)
    back_pressure = meta.pop("back_pressure", None)
    if columns is None:
        columns = _default_columns(where, tab)
    return table_to_test(
        where,
        tab,
        columns=columns,
        units=units,
        extension_positive=extension_positive,
        check_strain_units=check_strain_units,
        strain_tolerance=strain_tolerance,
        strain_noise=strain_noise,
        on_reversal=on_reversal,
        back_pressure=back_pressure,
        stress_tolerance=stress_tolerance,
        seating_stress=seating_stress,
        drained_u_tolerance=drained_u_tolerance,
        stage_number=stage_number,
        **meta,
    )


def _read_export_workbook(path: Path, columns, units, sheet, test_metadata: Mapping) -> xr.Dataset:
    """The tests of a workbook that ``triaxds export --format xlsx`` wrote, read back whole
    (:func:`triaxds.io.export.read_xlsx`): its names, units and test keys are its own, so a mapping, units or
    test keys given with it are refused; ``sheet`` picks a group (default ``tests``, else the only one)."""
    given = [k for k, v in test_metadata.items() if v is not None]
    if columns or units or given:
        raise ReadError(
            path,
            "a workbook written by triaxds export states its columns, units and test keys; read it without "
            f"columns=, units= or test keys (given: {sorted(given + ['columns'] * bool(columns) + ['units'] * bool(units))})",
        )
    groups = read_xlsx(path)
    if sheet is not None:
        key = str(sheet).strip("/")
        if key not in groups:
            raise ReadError(path, f"no group {key!r} in the workbook (groups: {sorted(groups)})", "sheet")
        return groups[key]
    if "tests" in groups:
        return groups["tests"]
    if len(groups) != 1:
        raise ReadError(path, f"the workbook holds the groups {sorted(groups)}: pick one with sheet=<name>", "sheet")
    return next(iter(groups.values()))


def table_to_test(
    path,
    tab: Table,
    *,
    columns: Mapping,
    units: Mapping | None = None,
    extension_positive: bool | Sequence[str] = False,
    check_strain_units: bool = True,
    strain_tolerance: float = DEFAULT_STRAIN_TOLERANCE,
    strain_noise: str = "drop",
    on_reversal: str = "error",
    back_pressure=None,
    stress_tolerance: float = DEFAULT_STRESS_TOLERANCE,
    seating_stress: float = DEFAULT_SEATING_STRESS,
    drained_u_tolerance: float = DEFAULT_DRAINED_U_TOLERANCE,
    stage_number: float | None = None,
    **test_metadata,
) -> xr.Dataset:
    """One test from a parsed :class:`Table` (the work of :func:`read_table` after parsing; its parameters).

    The import is a chain of named steps, each a function of its own: check the test keys
    (:func:`_import_test_type`) and the column mapping (:func:`_check_mapping`) -> read the mapped columns
    (:func:`_mapped_columns`) -> convert their units (:func:`_to_internal_units`) -> orient the strains
    (:func:`_orient_strains`) -> then, for a compression test, :func:`_compression_test`; for a triaxial
    test, clean the axial strain (:func:`_clean_axial_strain`, :func:`_check_strain_magnitude`) ->
    derive the stresses (:func:`_derive_stresses`) -> derive the volume (:func:`_derive_volume`) ->
    assemble the validated dataset (:func:`_assemble_test`).
    """
    path = Path(path)
    meta = dict(test_metadata)
    test_type = _import_test_type(path, meta)
    columns = {src: NAME_ALIASES.get(name, name) for src, name in columns.items()}
    units = {NAME_ALIASES.get(name, name): unit for name, unit in (units or {}).items()}
    targets = _check_mapping(path, columns, units)
    cols = _mapped_columns(path, tab, columns)
    vals, units_used, overrides = _to_internal_units(path, cols, units)
    if overrides:
        meta["units_overridden"] = "; ".join(overrides)
    _orient_strains(vals, extension_positive)
    vals, lines_kept = _select_stage(path, vals, cols.lines, stage_number, meta)
    meta.pop("_e0_is_initial", None)
    cols = cols._replace(lines=lines_kept)
    if test_type in schema.COMPRESSION_TYPES:
        return _compression_test(
            path,
            vals,
            units_used,
            cols.lines,
            meta,
            test_type,
            targets,
            strain_tolerance=strain_tolerance,
            strain_noise=strain_noise,
            on_reversal=on_reversal,
            back_pressure=back_pressure,
            stress_tolerance=stress_tolerance,
            seating_stress=seating_stress,
        )
    vals, lines, dropped = _clean_axial_strain(
        path,
        vals,
        cols.lines,
        targets,
        extension=test_type == "triaxial_extension",
        extension_positive=bool(extension_positive),
        tolerance=strain_tolerance,
        noise=strain_noise,
        on_reversal=on_reversal,
    )
    if check_strain_units:
        _check_strain_magnitude(path, vals["eps_a"], units_used.get("eps_a", "1"))
    d = _Derivation(path, vals, lines)
    drained = meta["drainage"] == "drained"
    sigma3 = _derive_stresses(d, meta.get("confinement"), back_pressure, targets, drained, check_strain_units)
    if drained:
        _check_drained_pore_pressure(d, sigma3, drained_u_tolerance, meta)
    e0 = _derive_volume(d, meta.get("e0"), drained)
    return _assemble_test(path, d, meta, test_type, sigma3, e0, dropped)


# --------------------------------------------------------------------------------------------
# the importer's steps (table_to_test)
# --------------------------------------------------------------------------------------------
class MappedColumns(NamedTuple):
    """The mapped columns of a table as read (:func:`_mapped_columns`): ``raw`` values by target name,
    the unit the file states for each (``file_units``, None where none), the file's name of each column
    (``src_of``) and the file line of each row (``lines``)."""

    raw: dict[str, np.ndarray]
    file_units: dict[str, str | None]
    src_of: dict[str, str]
    lines: np.ndarray


def _import_test_type(path, meta: dict) -> str:
    """Check and complete, in place, the test keys that decide the import (``test_type``, ``drainage``,
    ``material``, ``Cu``); returns the test type (``test_type`` is taken out of ``meta``)."""
    test_type = str(meta.pop("test_type", None) or schema.DEFAULT_TEST_TYPE)
    if test_type not in schema.TEST_TYPES:
        raise ReadError(path, f"test_type must be one of {list(schema.TEST_TYPES)}, got {test_type!r}", "test_type")
    if test_type in schema.COMPRESSION_TYPES:
        if meta.get("drainage") not in (None, "drained"):
            raise ReadError(path, f"a {test_type} test is drained, not {meta['drainage']!r}", "drainage")
        meta["drainage"] = "drained"
    for key in ("material", "drainage"):
        if meta.get(key) is None:
            raise ReadError(path, f"test metadata '{key}' is required", key)
    if meta.get("Cu") is None:
        meta["Cu"] = float("nan")
    if meta["drainage"] not in schema.DRAINAGE_VALUES:
        raise ReadError(
            path, f"drainage must be one of {list(schema.DRAINAGE_VALUES)}, got {meta['drainage']!r}", "drainage"
        )
    return test_type


def _check_mapping(path, columns: Mapping, units: Mapping) -> list[str]:
    """The target names of ``columns`` (``ignore`` left out), after checking that each is known, none is
    mapped twice, every unit given belongs to a mapped column, and u and pore_pressure are not both mapped."""
    known = set(schema.sample_variables()) | set(INPUT_ONLY)
    for src, name in columns.items():
        if name not in known:
            raise ReadError(
                path,
                f"unknown target name {name!r} for column {src!r} (known: {sorted(known | set(NAME_ALIASES))})",
                str(src),
            )
    targets = [n for n in columns.values() if n != "ignore"]
    dup = sorted({n for n in targets if targets.count(n) > 1})
    if dup:
        raise ReadError(path, f"several columns map to {dup}", dup[0])
    for name in units:
        if name not in targets:
            raise ReadError(path, f"units given for {name!r}, which no column maps to (mapped: {targets})", name)
    if "u" in targets and "pore_pressure" in targets:
        raise ReadError(path, "map either 'u' (excess pore pressure) or 'pore_pressure' (total), not both", "u")
    return targets


def _refuse_differing_twins(path, tab: Table, j: int, name: str) -> None:
    """A ReadError when the file has several columns of the name of column ``j`` with different values:
    which one is meant is a guess (identical copies are harmless)."""
    if not tab.names or isinstance(tab.names[j], int):
        return
    twins = [k for k, n in enumerate(tab.names) if n == tab.names[j]]
    if len(twins) > 1 and not all(np.array_equal(tab.data[:, k], tab.data[:, j], equal_nan=True) for k in twins):
        raise ReadError(
            path,
            f"{len(twins)} columns are named {tab.names[j]!r} (positions {twins}) and their values differ; name the "
            f"one to use by its position (Python: columns={{{twins[0]}: {name!r}}}; command line: --columns "
            f"{twins[0]}={name})",
            name,
        )


def _mapped_columns(path, tab: Table, columns: Mapping) -> MappedColumns:
    """The mapped columns of ``tab``, trailing rows without any mapped value left out (padding); a missing
    value inside the record is a ReadError naming its lines."""
    raw: dict[str, np.ndarray] = {}
    file_units: dict[str, str | None] = {}
    src_of: dict[str, str] = {}
    for src, name in columns.items():
        if name == "ignore":
            continue
        j = find_column(path, tab.names, src, tab.data.shape[1], name, tab.header)
        if not (isinstance(src, (int, np.integer)) or str(src).isdigit()):  # a position is the user's choice
            _refuse_differing_twins(path, tab, j, name)
        raw[name] = tab.data[:, j]
        file_units[name] = tab.units[j] if tab.units else None
        src_of[name] = tab.names[j] if tab.names else str(j)
    block = np.column_stack(list(raw.values())) if raw else np.empty((0, 0))
    keep = np.isfinite(block).any(axis=1)
    if not keep.any():
        raise ReadError(path, "empty file: no values in the mapped columns")
    last = int(np.flatnonzero(keep)[-1]) + 1
    raw = {k: v[:last] for k, v in raw.items()}
    lines = tab.lines[:last]
    for name, v in raw.items():
        bad = ~np.isfinite(v)
        if bad.any():
            raise ReadError(path, f"{int(bad.sum())} missing value(s) at line(s) {_runs(lines[bad])}", name)
    return MappedColumns(raw, file_units, src_of, lines)


def _to_internal_units(
    path, cols: MappedColumns, units: Mapping
) -> tuple[dict[str, np.ndarray], dict[str, str], list[str]]:
    """Values in internal units (kPa, strain as a fraction), the unit each column was read in and the
    overrides.  The unit is the caller's, else the file's: a caller's unit that differs from the file's
    overrides it (a units row wrong for one column) and is recorded (``"e: the file states '%', units=
    gives '1'"``); a strain or stress needs one of them.  A void ratio that a unit makes implausible is
    an error naming the column, the unit and the remedy (:func:`_check_plausible`)."""
    vals: dict[str, np.ndarray] = {}
    used: dict[str, str] = {}
    overrides: list[str] = []
    for name, v in cols.raw.items():
        given, stated = units.get(name), cols.file_units.get(name)
        if given is not None and stated is not None and not _same_units(given, stated):
            convert(1.0, given, _internal_unit(name), path=path, field=name)  # an unknown unit is named first
            overrides.append(
                f"{name} (column {cols.src_of[name]!r}): the file states {stated!r}, units= gives {given!r}"
            )
        unit = given if given is not None else stated
        if unit is None:
            if name in STRAINS or name in STRESSES:
                raise ReadError(
                    path,
                    f"no units given for {name!r} and none stated in the file (e.g. units={{'{name}': "
                    f"'{'%' if name in STRAINS else 'kPa'}'}})",
                    name,
                )
            unit = _internal_unit(name)
        used[name] = unit
        vals[name] = convert(v, unit, _internal_unit(name), path=path, field=name)
        _check_plausible(path, name, cols.src_of[name], v, vals[name], unit, given is not None)
    return vals, used, overrides


def _check_plausible(path, name: str, src: str, raw, converted, unit: str, given: bool) -> None:
    """A void ratio outside :data:`PLAUSIBLE_VOID_RATIO` after a unit conversion that changed it, whose
    values as written are plausible, is a unit wrong for that column: name the column, the unit and the
    remedy."""
    if name != "e" or converted.size == 0:
        return
    lo, hi = PLAUSIBLE_VOID_RATIO
    if lo <= float(np.min(converted)) and float(np.max(converted)) <= hi:
        return
    if np.allclose(raw, converted) or not (lo <= float(np.min(raw)) and float(np.max(raw)) <= hi):
        return  # not the unit's doing: the schema's range check says what is wrong
    whose = "units= gives" if given else "the file states"
    raise ReadError(
        path,
        f"column {src!r} (void ratio e): {whose} {unit!r}, which makes e {float(np.min(converted)):.3g}-"
        f"{float(np.max(converted)):.3g}, not a void ratio ({lo:g}-{hi:g}); its values as written "
        f"({float(np.min(raw)):.3g}-{float(np.max(raw)):.3g}) are ratios: " + "override the unit with units={'e': '1'}",
        "e",
    )


def _orient_strains(vals: dict, extension_positive: bool | Sequence[str]) -> None:
    """Compression positive: flip, in place, the strains of an extension-positive record (True: every
    strain column; or the names to flip)."""
    flip = STRAINS if extension_positive is True else tuple(extension_positive or ())
    for name in flip:
        if name in vals:
            vals[name] = -vals[name]


def _select_stage(path, vals: dict, lines, want: float | None, meta: dict) -> tuple[dict, np.ndarray]:
    """The records of one stage (a ``stage_number`` column; ``want``, default the last), with the strains
    referred to the stage's start and an initial e0 of the header carried to it (``meta`` updated: the
    stage read, and how e0 was carried); the records unchanged without a stage column."""
    st = vals.pop("stage_number", None)
    if st is None:
        if want is not None:
            raise ReadError(
                path, f"stage_number={want:g} asked for, but no column is mapped to 'stage_number'", "stage_number"
            )
        return vals, lines
    stages = sorted(set(st[np.isfinite(st)].tolist()))
    pick = float(max(stages)) if want is None else float(want)
    rows = st == pick
    if not rows.any():
        raise ReadError(path, f"no records of stage {pick:g} (stages: {[f'{x:g}' for x in stages]})", "stage_number")
    first = int(np.flatnonzero(rows)[0])
    out = {k: v[rows] for k, v in vals.items()}
    meta["stage_number"] = pick
    if first == 0:
        return out, lines[rows]
    for name in ("eps_a", "eps_v", "eps_r"):
        if name in out:
            x0 = float(vals[name][first])
            out[name] = (out[name] - x0) / (1.0 - x0)  # referred to the dimensions at the stage's start
    if meta.pop("_e0_is_initial", False) and "eps_v" in vals and np.isfinite(meta.get("e0", np.nan)):
        e_initial, ev0 = float(meta["e0"]), float(vals["eps_v"][first])
        meta["e0"] = (1.0 + e_initial) * (1.0 - ev0) - 1.0
        meta["header_used"] = (
            f"{meta.get('header_used', '')}; e0 = {meta['e0']:.6g} at the start of stage {pick:g} = "
            f"(1 + e0)(1 - eps_v0) - 1 from the initial e0 = {e_initial:.6g} and eps_v0 = {ev0:.6g} of the earlier stages"
        )
    return out, lines[rows]


def _clean_axial_strain(
    path, vals: dict, lines, targets, *, extension: bool, extension_positive: bool, tolerance, noise, on_reversal
) -> tuple[dict, np.ndarray, str]:
    """The samples of a triaxial record whose axial strain advances in the direction of loading
    (:func:`monotonic_strain`: noise dropped or held, a reversal refused or truncated); returns the kept
    values, their file lines and what was dropped ('' when nothing)."""
    if "eps_a" not in vals:
        raise ReadError(path, f"no column maps to the axial strain 'eps_a' (mapped: {targets})", "eps_a")
    eps_a = vals["eps_a"]
    if len(eps_a) < 2:
        raise ReadError(path, "fewer than two samples", "eps_a")
    if (
        not extension
        and (np.diff(eps_a) < 0).any()
        and eps_a[-1] < 0
        and eps_a[-1] < eps_a[0]
        and not extension_positive
    ):
        raise ReadError(
            path,
            "axial strain is negative and decreasing: a triaxial extension test (pass "
            "test_type='triaxial_extension') or an extension-positive record (pass "
            "extension_positive=True to flip the strain signs)?",
            "eps_a",
        )
    if extension and eps_a[-1] > eps_a[0]:
        raise ReadError(
            path,
            "a triaxial extension test whose axial strain increases: compression positive, the "
            "axial strain of extension decreases (an extension-positive record? pass "
            "extension_positive=True)",
            "eps_a",
        )
    sign = -1.0 if extension else 1.0  # the noise check runs on the strain in the direction of loading
    kept, eps_a, dropped, _ = monotonic_strain(
        sign * eps_a, tolerance=float(tolerance), noise=noise, on_reversal=on_reversal, path=path, lines=lines
    )
    vals = {k: v[kept] for k, v in vals.items()}
    vals["eps_a"] = sign * eps_a
    if len(eps_a) < 2:
        raise ReadError(path, "fewer than two samples after the axial-strain check", "eps_a")
    return vals, lines[kept], dropped


def _check_strain_magnitude(path, eps_a, unit: str) -> None:
    """Refuse an axial strain that looks like fractions labelled % or percent labelled as a fraction."""
    top = float(np.max(np.abs(eps_a)))
    as_fraction = float(convert(1.0, unit, "1"))
    if as_fraction == 0.01 and top < MIN_PERCENT_STRAIN / 100:
        raise ReadError(
            path,
            f"axial strain given in % reaches only {top * 100:.3g} %: the values look like "
            f"fractions (use units={{'eps_a': '1'}}, or check_strain_units=False)",
            "eps_a",
        )
    if top > 1.0:
        raise ReadError(
            path,
            f"axial strain reaches {top:.3g} (> 100 %) in units {unit!r}: "
            f"the values look like percent (use units={{'eps_a': '%'}})",
            "eps_a",
        )


class _Derivation:
    """The values of one test (internal units) while quantities are derived from each other; every
    derivation is recorded (``derived``: the names, ``comments``: how, for the variables' attributes)."""

    def __init__(self, path, vals: dict, lines):
        self.path, self.vals, self.lines = path, vals, lines
        self.derived: list[str] = []
        self.comments: dict[str, str] = {}
        self.principal: tuple[str, ...] = ()  # the effective principal stresses the file gives

    def derive(self, name: str, value, how: str) -> None:
        n = len(next(iter(self.vals.values()))) if self.vals else 1
        self.vals[name] = np.asarray(value, dtype=float) * np.ones(n)
        self.derived.append(name)
        self.comments[name] = f"derived: {how}"

    def agree(self, a, b, what: str, field: str) -> None:
        """Two series of one stress must agree within 2 % of the larger's largest value."""
        tol = _P_TOL * max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), 1e-9)
        k = int(np.argmax(np.abs(a - b)))
        if abs(a[k] - b[k]) > tol:
            raise ReadError(
                self.path,
                f"{what} disagree by {abs(a[k] - b[k]):.4g} kPa at line {self.lines[k]} "
                f"(> {100 * _P_TOL:g} % of the largest): check the column mapping",
                field,
            )


def _derive_stresses(d: _Derivation, confinement, back_pressure, targets, drained: bool, check_units: bool) -> float:
    """q, p' and u of a triaxial test from the stresses the file gives (module docstring, Derivations), in
    place in ``d``; returns the confinement sigma_3' [kPa] (given, or derived at the first sample)."""
    path, vals = d.path, d.vals
    sigma3 = as_kpa(confinement, path=path)
    ub = as_kpa(back_pressure, path=path, field="back_pressure")
    cell = _pore_and_cell_pressure(d, ub)
    _from_stress_ratio(d, sigma3, drained)
    s3_series, sigma3 = _from_principal_stresses(d, sigma3)
    _from_mit_mean_stress(d)
    if "q" not in vals:
        raise ReadError(path, f"no column gives the deviator stress 'q' (mapped: {targets})", "q")
    _check_excess_pore_pressure(d, sigma3, drained)
    sigma3 = _confinement(d, sigma3, drained)
    _mean_stress_and_pore_pressure(d, sigma3, s3_series, cell, drained)
    q = vals["q"]
    if check_units and "q" not in d.derived and np.max(np.abs(q)) < 0.01 * sigma3 and len(q) > 5:
        raise ReadError(
            path,
            f"q never exceeds {np.max(np.abs(q)):.3g} kPa at a confinement of {sigma3:g} kPa: wrong units for q?",
            "q",
        )
    return sigma3


def _pore_and_cell_pressure(d: _Derivation, ub: float):
    """u (the schema's excess pore pressure) from a total pore pressure; sigma_r' from a cell pressure.
    Returns the cell pressure series (None when not given)."""
    vals = d.vals
    pore = vals.pop("pore_pressure", None)
    if pore is not None:
        how = (
            f"u = pore_pressure - back_pressure ({ub:g} kPa)"
            if np.isfinite(ub)
            else f"u = pore_pressure - its value at the start of shearing ({pore[0]:g} kPa)"
        )
        d.derive("u", excess_pore_pressure(pore, ub), how)
    cell = vals.pop("cell_pressure", None)
    if cell is not None:
        s3_series, how = _effective_radial(d.path, cell, pore, ub, "sigma_3'")
        if "sigma_r" in vals:
            d.agree(vals["sigma_r"], s3_series, "sigma_r (sigma_3') and cell_pressure - pore pressure", "sigma_r")
        else:
            vals["sigma_r"] = s3_series
            d.comments["sigma_r"] = how
    _from_total_axial_stress(d, cell)
    return cell


def _from_total_axial_stress(d: _Derivation, cell) -> None:
    """q = sigma_1 - sigma_3 from the total axial stress and the cell pressure (the back pressure cancels)."""
    total = d.vals.pop("axial_stress", None)
    if total is None:
        return
    if cell is None:
        raise ReadError(
            d.path, "a total axial stress gives q with the cell pressure: map it to 'cell_pressure'", "axial_stress"
        )
    if "q" in d.vals:
        d.agree(total - cell, d.vals["q"], "axial_stress - cell_pressure and q", "q")
    else:
        d.derive("q", total - cell, "q = axial_stress - cell_pressure (total stresses)")


def _from_stress_ratio(d: _Derivation, sigma3: float, drained: bool) -> None:
    """q = (R - 1) sigma_3' and p' = sigma_3' (R + 2)/3 from a stress ratio R (drained only)."""
    if "stress_ratio" not in d.vals:
        return
    if not drained:
        raise ReadError(d.path, "a stress ratio gives q and p on a drained path only", "stress_ratio")
    if not np.isfinite(sigma3):
        raise ReadError(d.path, "a stress ratio needs the confinement (sigma_3')", "confinement")
    r = d.vals.pop("stress_ratio")
    if "q" not in d.vals:
        d.derive("q", (r - 1.0) * sigma3, "q = (R - 1) sigma_3' from the stress ratio R = sigma_a'/sigma_r'")
    if "p" not in d.vals:
        d.derive("p", sigma3 * (r + 2.0) / 3.0, "p = sigma_3' (R + 2) / 3 from the stress ratio R")


def _from_principal_stresses(d: _Derivation, sigma3: float):
    """q and p' from the effective principal stresses (one of them and q give the other); returns the
    effective radial stress series (None when the file gives none) and the confinement (its first
    value when not given)."""
    vals = d.vals
    if "sigma_a" not in vals and "sigma_r" not in vals:
        return None, sigma3
    d.principal = tuple(n for n in ("sigma_a", "sigma_r") if n in vals)
    sa, sr = vals.pop("sigma_a", None), vals.pop("sigma_r", None)
    if sa is not None and sr is not None:
        if "q" in vals:
            d.agree(sa - sr, vals["q"], "sigma_a - sigma_r and q", "q")
        else:
            d.derive("q", sa - sr, "q = sigma_a' - sigma_r'")
    elif "q" not in vals:
        raise ReadError(
            d.path,
            f"give both sigma_a and sigma_r, or q with {'sigma_a' if sa is not None else 'sigma_r'}",
            "sigma_r" if sr is None else "sigma_a",
        )
    elif sr is None:
        sr = sa - vals["q"]
    if "p" not in vals:
        d.derive("p", sr + vals["q"] / 3.0, "p = sigma_r' + q/3 = (sigma_a' + 2 sigma_r') / 3")
    if not np.isfinite(sigma3):
        sigma3 = float(sr[0])
        d.derived.append("confinement")
    return sr, sigma3


def _from_mit_mean_stress(d: _Derivation) -> None:
    """p' = s - q/6 from the MIT mean stress s = (sigma_a' + sigma_r')/2."""
    if "s" not in d.vals:
        return
    s_mit = d.vals.pop("s")
    if "q" not in d.vals:
        raise ReadError(d.path, "the MIT mean stress s needs q to give p", "q")
    if "p" not in d.vals:
        d.derive("p", s_mit - d.vals["q"] / 6.0, "p = s - q/6 from s = (sigma_a' + sigma_r')/2")


def _check_excess_pore_pressure(d: _Derivation, sigma3: float, drained: bool) -> None:
    """An undrained test's mapped u is the excess pore pressure: it starts at zero."""
    vals = d.vals
    if "u" not in vals or "u" in d.derived or drained:
        return
    top = max(float(np.max(np.abs(vals["u"]))), 1e-9)
    ref = sigma3 if np.isfinite(sigma3) and sigma3 > 0 else top
    if abs(vals["u"][0]) > _U0_TOL * ref and abs(vals["u"][0]) > 1.0:
        raise ReadError(
            d.path,
            f"the excess pore pressure u starts at {vals['u'][0]:g} kPa, not 0: if the column is "
            "the total pore pressure, map it to 'pore_pressure' (u = pore_pressure minus its "
            "start, or pass back_pressure=)",
            "u",
        )


def _check_drained_pore_pressure(d: _Derivation, sigma3: float, tolerance: float, meta: dict) -> None:
    """A drained test's pore pressure stays at the back pressure: its largest change during shearing is
    recorded in ``meta["u_drift"]`` [kPa]; above ``tolerance`` x sigma_3' the test was not drained."""
    if not (np.isfinite(tolerance) and tolerance >= 0):  # NaN would switch the check off without a word
        raise ReadError(
            d.path, f"drained_u_tolerance must be a fraction of the confinement >= 0, got {tolerance!r}", "u"
        )
    if "u" not in d.vals:
        return
    u = d.vals["u"]
    k = int(np.argmax(np.abs(u - u[0])))
    drift = float(u[k] - u[0])
    meta["u_drift"] = drift
    if abs(drift) > tolerance * sigma3:
        raise ReadError(
            d.path,
            f"a drained test whose pore pressure changes by {drift:+.4g} kPa at line {d.lines[k]} "
            f"({100 * abs(drift) / sigma3:.1f} % of the confinement {sigma3:g} kPa, more than "
            f"drained_u_tolerance = {tolerance:g}): the drainage was not free; import it as undrained or "
            "raise the tolerance",
            "u",
        )


def _confinement(d: _Derivation, sigma3: float, drained: bool) -> float:
    """The confinement sigma_3' [kPa]: given, or p' - q/3 (+ u) at the first sample; it must be positive."""
    vals = d.vals
    if not np.isfinite(sigma3):
        if "p" not in vals:
            raise ReadError(d.path, "confinement not given and no p column to derive it from", "confinement")
        u0 = vals["u"][0] if ("u" in vals and not drained) else 0.0
        sigma3 = float(vals["p"][0] - vals["q"][0] / 3.0 + u0)
        d.derived.append("confinement")
    if not sigma3 > 0:
        raise ReadError(d.path, f"confinement must be positive, got {sigma3:g} kPa", "confinement")
    return sigma3


def _mean_stress_and_pore_pressure(d: _Derivation, sigma3: float, s3_series, cell, drained: bool) -> None:
    """Check a given p' against sigma_3' + q/3 (- u); derive p' (drained) or whichever of p' and u is
    missing (undrained, constant cell pressure)."""
    vals = d.vals
    q = vals["q"]
    u_now = vals.get("u", np.zeros_like(q)) if not drained else np.zeros_like(q)
    if "p" in vals and "p" not in d.derived:
        expected = s3_series + q / 3.0 if s3_series is not None else mean_stress(sigma3, q, u_now)
        _check_p(d.path, vals, expected, drained, u_now, cell)
    if not drained and cell is None and s3_series is not None and "u" in vals:
        _check_radial_against_u(d, sigma3, s3_series)
    if drained:
        if "p" not in vals:
            d.derive("p", mean_stress(sigma3, q), "p = sigma_3' + q/3 (drained, constant sigma_3)")
        return
    if "p" not in vals and "u" not in vals:
        raise ReadError(
            d.path,
            "undrained test: give p, u, pore_pressure or the effective radial stress (with q and the confinement)",
            "u",
        )
    if "p" not in vals:
        d.derive("p", mean_stress(sigma3, q, vals["u"]), "p = sigma_3' + q/3 - u (undrained)")
    elif "u" not in vals:
        d.derive("u", pore_pressure(sigma3, q, vals["p"]), "u = sigma_3' + q/3 - p (undrained)")


def _mostly_equal(a, b, scale: float) -> bool:
    """a equals b (within 0.1 % of ``scale``) at 80 % of the samples or more: a column that is recognisably
    another quantity, though a few digitised or rounded samples stray from it."""
    return float(np.mean(np.abs(np.asarray(a) - b) <= 1e-3 * scale)) >= 0.8


def _check_radial_against_u(d: _Derivation, sigma3: float, s3_series) -> None:
    """Undrained at a constant cell pressure, the effective radial stress that the principal stresses
    give is sigma_3' = sigma_3'0 - u: a file whose stress column and pore pressure disagree is refused,
    since either could be the wrong one (a total stress mapped as effective is named as such)."""
    u = d.vals["u"]
    expected = sigma3 - u
    scale = max(float(np.max(np.abs(s3_series))), float(np.max(np.abs(expected))), 1e-9)
    k = int(np.argmax(np.abs(s3_series - expected)))
    if abs(s3_series[k] - expected[k]) <= _P_TOL * scale:
        return
    if _mostly_equal(s3_series, sigma3, scale):
        raise ReadError(
            d.path,
            f"the principal stress columns give sigma_3' = {sigma3:g} kPa at almost every sample, but u reaches "
            f"{float(u[np.argmax(np.abs(u))]):.4g} kPa: they are total stresses (net of the back pressure), "
            "not effective ones; map the stress column to 'ignore' and let triaxds derive p' = sigma_3' + q/3 - u",
            d.principal[0],
        )
    raise ReadError(
        d.path,
        f"the principal stresses and u disagree: sigma_3' from them is {s3_series[k]:.4g} kPa at line "
        f"{d.lines[k]}, sigma_3'0 - u is {expected[k]:.4g} kPa (> {100 * _P_TOL:g} % of the largest); "
        "map the wrong column to 'ignore'",
        "u",
    )


def _derive_volume(d: _Derivation, e0_given, drained: bool) -> float:
    """eps_v and e of a triaxial test from what the file gives (module docstring), in place in ``d``;
    returns e0 (given, or the first e; NaN with ``e0=nan``)."""
    vals = d.vals
    e0 = float(e0_given) if e0_given is not None else float("nan")
    if "eps_v" not in vals and "eps_r" in vals:
        d.derive("eps_v", vals["eps_a"] + 2.0 * vals["eps_r"], "eps_v = eps_a + 2 eps_r")
    vals.pop("eps_r", None)
    if "e" in vals and not np.isfinite(e0):
        e0 = float(vals["e"][0])
        d.derived.append("e0")
    if e0_given is None and "e" not in vals:
        raise ReadError(
            d.path,
            "no void ratio: e0 (the void ratio at the start of shearing) is not given and no "
            "column gives e; pass e0=<value> (or e0=nan to import the test without a void ratio)",
            "e0",
        )
    if "eps_v" not in vals:
        if "e" in vals:
            d.derive("eps_v", volumetric_strain_from_void_ratio(vals["e"], e0), "eps_v = (e0 - e) / (1 + e0)")
        elif not drained:
            d.derive("eps_v", 0.0, "eps_v = 0 (undrained: constant volume)")
    if "e" not in vals and "eps_v" in vals and np.isfinite(e0):
        d.derive("e", void_ratio_from_strain(e0, vals["eps_v"]), "e = e0 - (1 + e0) eps_v")
    return e0


def _assemble_test(path, d: _Derivation, meta: dict, test_type: str, confinement: float, e0: float, dropped: str):
    """The validated one-test dataset: the test keys of ``meta`` (further scalar keys as per-test
    coordinates), the bookkeeping coordinates (derived, source_file, dropped_samples) and the values."""
    path = Path(path)
    meta = dict(meta)
    test = {k: meta.pop(k) for k in list(meta) if k in _TEST_KEYS}
    test["test_type"] = test_type
    test.setdefault("source", "experiment")
    test.setdefault("test_id", path.stem)
    test["confinement"] = confinement
    test["Cu"] = float(test["Cu"])
    test["e0"] = e0
    for k, v in meta.items():  # further per-test keys
        if np.ndim(v) != 0:
            raise ReadError(path, f"test metadata {k!r} must be a scalar", k)
        test[k] = v
    test["derived"] = ",".join(d.derived)
    test["source_file"] = path.name
    test["dropped_samples"] = dropped
    if "p_check" in d.vals:
        test["p_check"] = float(d.vals.pop("p_check"))
    test.update(d.vals)
    return _build_one(path, test, d.comments)


def _effective_radial(path, cell, pore, ub: float, name: str):
    """(sigma_r' = cell_pressure - pore_pressure, or - back_pressure; how) [kPa]; ReadError when neither is given."""
    if pore is not None:
        return cell - pore, f"{name} = cell_pressure - pore_pressure"
    if np.isfinite(ub):
        return cell - ub, f"{name} = cell_pressure - back_pressure ({ub:g} kPa)"
    raise ReadError(
        path,
        "a cell_pressure (total radial stress) needs the pore_pressure column or "
        "back_pressure= to give the effective radial stress",
        "cell_pressure",
    )


def _bookkeeping_attrs() -> dict[str, dict[str, str]]:
    """CF attributes of the per-test coordinates an import may add (a workbook's header keys, the stage read,
    the drift of a drained test's pore pressure)."""
    out = {
        name: {"units": unit, "long_name": long}
        for name, (_, unit, long) in HEADER_NAMES.items()
        if name not in _TEST_KEYS
    }
    out["u_drift"] = {"units": "kPa", "long_name": "largest change of the pore pressure during drained shearing"}
    out["stage_number"] = {"long_name": "stage of the file's records that was read"}
    out["sheet"] = {"long_name": "sheet of the workbook the test was read from"}
    out["header_used"] = {"long_name": "header-block entries read (key, unit, value, cell) and how e0 was derived"}
    return out


def _build_one(path, test: dict, comments: Mapping) -> xr.Dataset:
    """The validated one-test dataset of an importer, with the attributes of its bookkeeping coordinates."""
    try:
        ds = schema.build_tests([test])
    except SchemaError as exc:
        raise ReadError(path, "; ".join(exc.violations)) from None
    for name, text in comments.items():
        if name in ds.variables:
            ds[name].attrs["comment"] = text
    ds["derived"].attrs = {"long_name": "quantities derived on import (comma-separated)"}
    ds["source_file"].attrs = {"long_name": "file the test was imported from"}
    ds["dropped_samples"].attrs = {
        "long_name": "samples the axial-strain and first-loading checks dropped or held, and why ('' when none)"
    }
    if "units_overridden" in ds.variables:
        ds["units_overridden"].attrs = {
            "long_name": "columns whose unit the caller gave over the file's, and both units"
        }
    for name, attrs in _bookkeeping_attrs().items():
        if name in ds.variables:
            ds[name].attrs = attrs
    if "p_check" in ds.variables:
        ds["p_check"].attrs = {
            "units": "1",
            "long_name": "largest relative departure of the imported p from sigma_3' + q/3 (- u)",
        }
    return ds


def _compression_test(
    path,
    vals: dict,
    units: dict,
    linenos,
    meta: dict,
    test_type: str,
    targets,
    *,
    strain_tolerance,
    strain_noise,
    on_reversal,
    back_pressure,
    stress_tolerance,
    seating_stress=DEFAULT_SEATING_STRESS,
) -> xr.Dataset:
    """The compression branch of :func:`table_to_test`: isotropic or one-dimensional (oedometer) first loading.

    Stresses: isotropic compression is loaded by p' (a ``p`` column, or sigma_a'/sigma_r', or the cell
    pressure less the pore or back pressure) with q = 0 unless measured; an oedometer by sigma_a' (the
    vertical effective stress), with sigma_r' (the lateral stress: a column, or the cell pressure less
    the pore or back pressure in a triaxial cell) where measured, which gives q = sigma_a' - sigma_r' and
    p' = (sigma_a' + 2 sigma_r')/3.  Strains: eps_v = (e0 - e)/(1 + e0) from the void ratio; an oedometer
    has eps_r = 0, so eps_a = eps_v; isotropic compression of an isotropic material has eps_a = eps_v/3
    where the axial strain is not measured.  The void ratio e = e0 - (1 + e0) eps_v where not given.

    Steps: effective radial stress (:func:`_compression_radial_stress`) -> the loading stress
    (:func:`_isotropic_stresses` or :func:`_oedometer_stresses`) -> first loading (:func:`first_loading`)
    -> strains and void ratio (:func:`_compression_strains`) -> axial-strain noise -> assemble.
    """
    if len(next(iter(vals.values()))) < 2:
        raise ReadError(path, "fewer than two samples", targets[0] if targets else None)
    d = _Derivation(path, vals, linenos)
    _compression_radial_stress(d, test_type, as_kpa(back_pressure, path=path, field="back_pressure"))
    if test_type == "isotropic_compression":
        stress_name = _isotropic_stresses(d)
    else:
        stress_name = _oedometer_stresses(d, targets)
    keep, dropped = first_loading(
        d.vals[stress_name],
        tolerance=float(stress_tolerance),
        noise=strain_noise,
        on_reversal=on_reversal,
        path=path,
        lines=d.lines,
        field=stress_name,
        seating_stress=float(seating_stress),
    )
    d.vals = {k: v[keep] for k, v in d.vals.items()}
    d.lines = d.lines[keep]
    if int(keep.sum()) < 2:
        raise ReadError(path, "fewer than two samples of first loading", stress_name)
    e0 = _compression_strains(d, meta.get("e0"), test_type)
    kept, eps_a, note, _ = monotonic_strain(
        d.vals["eps_a"],
        tolerance=float(strain_tolerance),
        noise=strain_noise,
        on_reversal=on_reversal,
        path=path,
        lines=d.lines,
    )
    d.vals = {k: v[kept] for k, v in d.vals.items()}
    d.vals["eps_a"] = eps_a
    dropped = "; ".join(x for x in (dropped, note) if x)
    conf = as_kpa(meta.get("confinement"), path=path)
    if not np.isfinite(conf):
        conf = float(d.vals[stress_name][0])
        d.derived.append("confinement")
    return _assemble_test(path, d, meta, test_type, conf, e0, dropped)


def _compression_radial_stress(d: _Derivation, test_type: str, ub: float) -> None:
    """A compression test is drained first loading (no u, stress ratio or MIT s); sigma_r' from the cell
    pressure less the pore or back pressure."""
    vals = d.vals
    for name in ("u", "stress_ratio", "s"):
        if name in vals:
            raise ReadError(
                d.path, f"a {test_type} test has no {name!r} (drained first loading): map the column to 'ignore'", name
            )
    pore = vals.pop("pore_pressure", None)
    cell = vals.pop("cell_pressure", None)
    if cell is not None:
        s3, how = _effective_radial(d.path, cell, pore, ub, "sigma_r'")
        if "sigma_r" in vals:
            raise ReadError(d.path, "map either sigma_r or cell_pressure, not both", "sigma_r")
        vals["sigma_r"] = s3
        d.derived.append("sigma_r")
        d.comments["sigma_r"] = f"derived: {how}"
    elif pore is not None:
        raise ReadError(
            d.path, "a pore_pressure column needs the cell_pressure to give the effective stress", "pore_pressure"
        )


def _isotropic_stresses(d: _Derivation) -> str:
    """p' (and q, 0 unless measured) of isotropic compression; returns the loading stress's name, 'p'."""
    vals = d.vals
    sa, sr = vals.get("sigma_a"), vals.get("sigma_r")
    if "p" not in vals:
        if sa is not None and sr is not None:
            d.derive("p", (sa + 2.0 * sr) / 3.0, "p = (sigma_a' + 2 sigma_r')/3")
        elif sr is not None or sa is not None:
            d.derive("p", sr if sr is not None else sa, "p = sigma' (isotropic: sigma_a' = sigma_r')")
        else:
            raise ReadError(
                d.path,
                "an isotropic compression test needs p': map a column to 'p', to 'sigma_r' or "
                "'sigma_a', or give cell_pressure with pore_pressure or back_pressure=",
                "p",
            )
    if "q" not in vals:
        if sa is not None and sr is not None:
            d.derive("q", sa - sr, "q = sigma_a' - sigma_r'")
        else:
            d.derive("q", 0.0, "q = 0 (isotropic compression)")
    if sa is None or sr is None:  # one principal stress alone is p' itself: not stored twice
        vals.pop("sigma_a", None)
        vals.pop("sigma_r", None)
    return "p"


def _oedometer_stresses(d: _Derivation, targets) -> str:
    """sigma_a' of an oedometer, with q and p' where the lateral stress is measured; returns 'sigma_a'."""
    vals = d.vals
    sa, sr = vals.get("sigma_a"), vals.get("sigma_r")
    if sa is None:
        raise ReadError(
            d.path,
            f"an oedometer test needs the vertical effective stress: map a column to 'sigma_a' (mapped: {targets})",
            "sigma_a",
        )
    if sr is None:
        for name in ("q", "p"):
            if name in vals:
                raise ReadError(
                    d.path,
                    f"an oedometer test with {name!r} but no lateral stress: map the lateral "
                    "stress to 'sigma_r' (q and p' follow from sigma_a' and sigma_r')",
                    name,
                )
        return "sigma_a"
    for name, value, how in (
        ("q", sa - sr, "q = sigma_a' - sigma_r'"),
        ("p", (sa + 2.0 * sr) / 3.0, "p = (sigma_a' + 2 sigma_r')/3"),
    ):
        if name not in vals:
            d.derive(name, value, how)
            continue
        tol = _P_TOL * max(float(np.max(np.abs(sa))), 1e-9)
        k = int(np.argmax(np.abs(vals[name] - value)))
        if abs(vals[name][k] - value[k]) > tol:
            raise ReadError(
                d.path,
                f"{name} disagrees with {how.split(' = ')[1]} by "
                f"{abs(vals[name][k] - value[k]):.4g} kPa at line {d.lines[k]}",
                name,
            )
        vals[name] = value  # consistent to the schema's tolerance by construction
    return "sigma_a"


def _compression_strains(d: _Derivation, e0_given, test_type: str) -> float:
    """e0, eps_v, eps_a and e of a compression test (eps_r = 0 in an oedometer, isotropic strain in
    isotropic compression), in place in ``d``; returns e0."""
    vals = d.vals
    e0 = float(e0_given) if e0_given is not None else float("nan")
    if "e" in vals and not np.isfinite(e0):
        e0 = float(vals["e"][0])
        d.derived.append("e0")
    if not np.isfinite(e0):
        raise ReadError(
            d.path,
            f"a {test_type} test needs the void ratio: map a column to 'e' or give e0 (the void "
            "ratio at the start of loading)",
            "e0",
        )
    oedo = test_type == "oedometer"
    if "eps_v" not in vals:
        if "e" in vals:
            d.derive("eps_v", volumetric_strain_from_void_ratio(vals["e"], e0), "eps_v = (e0 - e) / (1 + e0)")
        elif "eps_a" in vals:
            d.derive(
                "eps_v",
                vals["eps_a"] * (1.0 if oedo else 3.0),
                "eps_v = eps_a (oedometer: eps_r = 0)" if oedo else "eps_v = 3 eps_a (isotropic strain)",
            )
        else:
            raise ReadError(
                d.path,
                f"a {test_type} test needs a strain or the void ratio: map a column to 'e', 'eps_v' or 'eps_a'",
                "e",
            )
    if "eps_a" not in vals:
        d.derive(
            "eps_a",
            vals["eps_v"] * (1.0 if oedo else 1.0 / 3.0),
            "eps_a = eps_v (oedometer: eps_r = 0)" if oedo else "eps_a = eps_v / 3 (isotropic strain)",
        )
    elif oedo and "eps_v" in vals and "eps_v" not in d.derived:
        dev = float(np.max(np.abs(vals["eps_v"] - vals["eps_a"])))
        if dev > max(1e-4, 0.05 * float(np.max(np.abs(vals["eps_a"])))):
            raise ReadError(
                d.path,
                f"eps_v and eps_a of an oedometer test differ by up to {dev:.3g}: eps_r = 0 makes "
                "them equal (a triaxial test? check the column mapping)",
                "eps_v",
            )
    if "e" not in vals:
        d.derive("e", void_ratio_from_strain(e0, vals["eps_v"]), "e = e0 - (1 + e0) eps_v")
    return e0


def _check_p(path, vals, expected, drained, u, cell=None):
    """Compare an imported p column with the mean effective stress ``expected`` = sigma_3' + q/3
    (sigma_3' the effective radial stress, sample by sample; ``cell`` the total radial stress if known)."""
    p, q = vals["p"], vals["q"]
    scale = max(float(np.max(np.abs(p))), 1e-9)
    dev = np.abs(p - expected) / scale
    if dev.max() <= _P_TOL:
        return
    s3 = expected - q / 3.0
    # recognisably another stress: refuse rather than store a wrong p, with the mapping that is right
    others = [
        (
            "sigma_1' = sigma_3' + q (axial effective stress)",
            s3 + q,
            "map it to 'sigma_a' (sigma_1') or to 'ignore' and let triaxds derive p'",
        ),
        (
            "s' = sigma_3' + q/2 (MIT mean stress, effective)",
            s3 + q / 2,
            "map it to 's' or to 'ignore' and let triaxds derive p'",
        ),
    ]
    if not drained:  # total stresses exceed the effective ones by the excess pore pressure
        others += [
            (
                "sigma_1 = sigma_3' + q + u (axial total stress)",
                s3 + q + u,
                "map it to 'ignore': triaxds derives p' = sigma_3' + q/3 - u",
            ),
            (
                "s = sigma_3' + q/2 + u (MIT mean stress, total)",
                s3 + q / 2 + u,
                "map it to 'ignore' (not to 's', which is effective and would leave u out of p')",
            ),
            (
                "p = sigma_3' + q/3 + u (total mean stress)",
                s3 + q / 3 + u,
                "map it to 'ignore': triaxds derives p' = p - u",
            ),
        ]
    if cell is not None:  # absolute total stresses (back pressure included)
        others += [
            (
                "p = sigma_3 + q/3 (total mean stress, cell pressure included)",
                cell + q / 3,
                "map it to 'ignore': triaxds derives p' from the cell and pore pressures",
            ),
            (
                "sigma_1 = sigma_3 + q (axial total stress, cell pressure included)",
                cell + q,
                "map it to 'ignore': triaxds derives p' from the cell and pore pressures",
            ),
            (
                "s = sigma_3 + q/2 (MIT mean stress, total, cell pressure included)",
                cell + q / 2,
                "map it to 'ignore' (not to 's', which is effective)",
            ),
        ]
    for label, cand, advice in others:
        if _mostly_equal(p, cand, scale):
            raise ReadError(
                path,
                f"the p column equals {label}, not the mean effective stress p' = (sigma_1' + 2 sigma_3')/3: {advice}",
                "p",
            )
    j = int(np.argmax(dev))
    if dev.max() > _P_REFUSE:
        raise ReadError(
            path,
            f"the p column departs from sigma_3' + q/3{' - u' if not drained else ''} by "
            f"{100 * dev.max():.0f} % of max p (sample {j}): not the mean effective stress of a "
            f"constant-sigma_3 test; map it to 'ignore' and let triaxds derive p",
            "p",
        )
    vals["p_check"] = float(dev.max())
    warnings.warn(
        f"{path}: field 'p': departs from sigma_3' + q/3{' - u' if not drained else ''} by up to "
        f"{100 * dev.max():.1f} % of max p (sample {j}); kept as given",
        UserWarning,
        stacklevel=3,
    )


__all__ = [
    "DEFAULT_STRAIN_TOLERANCE",
    "DEFAULT_STRESS_TOLERANCE",
    "Table",
    "as_kpa",
    "convert",
    "excess_pore_pressure",
    "find_column",
    "first_loading",
    "header_metadata",
    "mean_stress",
    "monotonic_strain",
    "parse_table",
    "pore_pressure",
    "read_table",
    "table_to_test",
    "unit_token",
]
