"""Spreadsheet workbooks of laboratory tests (``.xlsx``, ``.xlsm``, ``.xls``, ``.ods``), as lab systems export them.

A workbook is read into the same :class:`~triaxds.io.tables.Table` as a text table, so that
:func:`triaxds.io.tables.read_table` maps, converts and checks its columns with the same rules
(units row, the caller's unit over the file's, decorated names).  What a workbook adds is read by
named steps:

- :func:`read_sheets`: every sheet as rows of cells (pandas, with the engine each format needs:
  openpyxl, xlrd, odfpy);
- :func:`choose_sheet`: the sheet asked for (``sheet=``, a name or a 0-based index), else the sheet whose
  names row holds the mapped names (a sheet named after an earlier stage, such as ``Consolidation``,
  gives way to the other when both hold them);
- :func:`records_block`: the records, the longest run of rows of numbers (a date-time cell counts as a
  number); :func:`names_and_units`: the names row above them (blank rows and a units row between are
  skipped: ``[dd/mm/aa hh:mm:ss]``, ``[kPa]``, ``[%]``, ``[mm3]``).  A date-time column becomes the elapsed
  time since the first record, in seconds;
- :func:`header_block`: the ``key [unit]: value`` cells above the names row (``Ho [mm]: 76.2`` in one
  cell, or the key in one cell and the value in the next), in any number of columns side by side;
- :func:`stage_table`: a small table of stage values under a row of group names (``V``, ``evol.``) and a
  row of stage labels (``Initial``, ``end sat.``, ``end cons.``), e.g. the specimen's volume at the end of
  consolidation.

Rows are numbered as the spreadsheet numbers them (1 = the first row); messages name the file and the
sheet (``file.xls[Data]``).
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np
import pandas as pd

from ..exceptions import ReadError
from .columns import Table, inline_units, is_position, match_name, unit_token
from .units import convert

#: file suffix -> pandas engine (and the package that provides it)
WORKBOOK_ENGINES = {".xlsx": "openpyxl", ".xlsm": "openpyxl", ".xls": "xlrd", ".ods": "odf"}
_ENGINE_PACKAGES = {"openpyxl": "openpyxl", "xlrd": "xlrd", "odf": "odfpy"}
#: sheets named after a stage before shearing: where several sheets hold the mapped names, these give way
_EARLIER_STAGE_SHEET = re.compile(r"consol|saturat|\bsat\b|b[- ]?check|swell", re.IGNORECASE)
#: a date-time format written as a unit (``[dd/mm/aa hh:mm:ss]``, ``(yyyy-mm-dd hh:mm)``)
_DATE_UNIT = re.compile(
    r"^[\[(]?\s*[dmyjah]{1,4}([/.\- ][dmyjah]{1,4}){1,2}(\s+h{1,2}:m{1,2}(:s{1,2})?)?\s*[\])]?$", re.I
)
_TIME_OF_DAY_UNIT = re.compile(r"^[\[(]?\s*h{1,2}:m{1,2}(:s{1,2})?\s*[\])]?$", re.I)
#: ``key [unit]: value`` in one cell (the unit and the value optional parts)
_KEY_UNIT_VALUE = re.compile(
    r"^\s*(?P<key>[^\[\]():=]+?)\s*(?:[\[(](?P<unit>[^\[\]()]*)[\])])?\s*[:=]\s*(?P<value>.*?)\s*$"
)
_KEY_UNIT = re.compile(r"^\s*(?P<key>[^\[\]():=]+?)\s*(?:[\[(](?P<unit>[^\[\]()]*)[\])])?\s*:?\s*$")
#: Excel's day zero (the 1900 date system, with its leap-year bug): serial day numbers count from it
_EXCEL_EPOCH = _dt.datetime(1899, 12, 30)


def is_workbook(path) -> bool:
    """True when ``path`` names a spreadsheet workbook (by its suffix: :data:`WORKBOOK_ENGINES`)."""
    return Path(path).suffix.lower() in WORKBOOK_ENGINES


class HeaderValue(NamedTuple):
    """One ``key [unit]: value`` of a header block: the key and unit as written, the value (a float, or the
    text), and the cell it came from (``B12``)."""

    key: str
    unit: str | None
    value: Any
    cell: str


class SheetTable(NamedTuple):
    """A sheet read for import (:func:`read_workbook`): the records as a :class:`~triaxds.io.tables.Table`, the
    header block (:func:`header_block`, by normalised key), the stage table (:func:`stage_table`), the sheet's
    name, the name messages use (``file.xls[Data]``) and why the sheet was chosen."""

    table: Any
    header: dict[str, HeaderValue]
    stages: dict[tuple[str, str], tuple[float, str | None]]
    sheet: str
    where: str
    chosen: str


def cell_ref(row: int, col: int) -> str:
    """The spreadsheet name of a cell (0-based ``row``, ``col``): ``(11, 1)`` -> ``"B12"``."""
    letters = ""
    col += 1
    while col:
        col, rem = divmod(col - 1, 26)
        letters = chr(65 + rem) + letters
    return f"{letters}{row + 1}"


# --------------------------------------------------------------------------------------------
# cells
# --------------------------------------------------------------------------------------------
def _is_blank(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str) and not v.strip())


def _is_datetime(v) -> bool:
    return isinstance(v, (_dt.datetime, _dt.date, np.datetime64)) and not isinstance(v, bool)


def _number(v) -> float | None:
    """The number of a cell (a number, or text that reads as one), else None; a date-time is not a number here."""
    if isinstance(v, bool) or _is_blank(v) or _is_datetime(v):
        return None
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    try:
        return float(str(v).strip().replace(",", "."))
    except ValueError:
        return None


def _text(v) -> str:
    """A cell as one line of text (a line break inside a cell, ``end\\nsat.``, becomes a blank)."""
    if _is_blank(v):
        return ""
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return " ".join(str(v).split())


def _seconds_since(values: Sequence, first) -> np.ndarray:
    """Elapsed seconds of date-time cells (or Excel serial day numbers) since ``first``."""

    def as_dt(v):
        if _is_datetime(v):
            return v if isinstance(v, _dt.datetime) else _dt.datetime.combine(v, _dt.time())
        x = _number(v)
        return None if x is None else _EXCEL_EPOCH + _dt.timedelta(days=x)

    t0 = as_dt(first)
    return np.array([np.nan if (t := as_dt(v)) is None else (t - t0).total_seconds() for v in values])


# --------------------------------------------------------------------------------------------
# the steps
# --------------------------------------------------------------------------------------------
def read_sheets(path) -> dict[str, list[list]]:
    """Every sheet of a workbook as rows of cells (``None`` for an empty cell), in the sheets' order.

    The engine follows the suffix (:data:`WORKBOOK_ENGINES`); a missing engine, a file that is not a
    workbook and a workbook without sheets are :class:`~triaxds.exceptions.ReadError`.
    """
    path = Path(path)
    engine = WORKBOOK_ENGINES.get(path.suffix.lower())
    if engine is None:
        raise ReadError(path, f"not a workbook (suffixes read: {sorted(WORKBOOK_ENGINES)})")
    if not path.is_file():
        raise ReadError(path, "no such file" if not path.exists() else "is not a regular file")
    try:
        book = pd.read_excel(path, sheet_name=None, header=None, dtype=object, engine=cast(Any, engine))
    except ImportError:
        raise ReadError(
            path, f"reading {path.suffix} workbooks needs the package {_ENGINE_PACKAGES[engine]!r} (pip install it)"
        ) from None
    except Exception as exc:  # noqa: BLE001 - each engine raises its own types on a damaged or foreign file
        raise ReadError(path, f"not a readable {path.suffix} workbook: {type(exc).__name__}: {exc}") from None
    if not book:
        raise ReadError(path, "the workbook has no sheets")
    return {
        str(name): [[None if _is_blank(v) else v for v in row] for row in df.itertuples(index=False, name=None)]
        for name, df in book.items()
    }


def _is_record_row(row: Sequence) -> bool:
    """A row of the records: at least two numbers (or date-times), and no more text cells than numbers."""
    numbers = sum(1 for v in row if _number(v) is not None or _is_datetime(v))
    texts = sum(1 for v in row if not _is_blank(v)) - numbers
    return numbers >= 2 and texts <= numbers // 4


def records_block(rows: Sequence[Sequence]) -> tuple[int, int] | None:
    """``(first, stop)`` (0-based rows) of the longest run of record rows (at least three), or None.

    A run may hold rows left blank inside the records (a logger's gap); it ends at a row of text."""
    best, start, last_record = None, None, None
    for i, row in enumerate([*rows, ["end", "of", "sheet"]]):
        if _is_record_row(row):
            start = i if start is None else start
            last_record = i
            continue
        if all(_is_blank(v) for v in row) and start is not None:
            continue
        if start is not None and last_record is not None:
            n = last_record + 1 - start
            if n >= 3 and (best is None or n > best[1] - best[0]):
                best = (start, last_record + 1)
        start = last_record = None
    return best


def _unit_cell(v) -> str | None:
    """The unit a units-row cell states (``[kPa]`` -> ``kPa``; a date-time format -> ``"datetime"``), else None."""
    s = _text(v)
    if not s:
        return None
    if _DATE_UNIT.match(s) or _TIME_OF_DAY_UNIT.match(s):
        return "datetime"
    tok = unit_token(s)
    if tok is not None:
        return tok[0]
    inner = s.strip("[]() ")
    if s[:1] in "[(" and s[-1:] in "])" and inner:  # a bracketed unit pint does not know ('°C', 'mm/min')
        return inner
    return None


def _is_units_row(row: Sequence) -> bool:
    cells = [v for v in row if not _is_blank(v)]
    return bool(cells) and all(_unit_cell(v) is not None for v in cells) and any(_text(v)[:1] in "[(" for v in cells)


def names_and_units(rows: Sequence[Sequence], first: int) -> tuple[int | None, int | None]:
    """The 0-based rows of the names row and of the units row above the records that start at ``first``
    (None where there is none): blank rows are skipped, a units row may sit between names and records."""
    units_row = None
    i = first - 1
    while i >= 0:
        row = rows[i]
        if all(_is_blank(v) for v in row):
            i -= 1
            continue
        if units_row is None and _is_units_row(row):
            units_row = i
            i -= 1
            continue
        texts = [v for v in row if not _is_blank(v) and _number(v) is None and not _is_datetime(v)]
        return (i if texts else None), units_row
    return None, units_row


def header_block(rows: Sequence[Sequence], stop: int) -> dict[str, HeaderValue]:
    """The ``key [unit]: value`` pairs of the rows above ``stop``, by normalised key (:func:`header_key`).

    A pair is one cell (``Ho [mm]: 76.2``), or a key cell (``Ho [mm]:``, ``Initial Height (mm)``) and the
    value in the next non-empty cell of its row; pairs may sit side by side in one row.  A value is a
    number, or text after a key that ends with ``:``; a key ending with ``:`` and no value is blank (value
    None: a blank e0).  The first of a repeated key is kept.
    """
    out: dict[str, HeaderValue] = {}
    for r in range(min(stop, len(rows))):
        row = rows[r]
        c = 0
        while c < len(row):
            pair, c = _header_pair(row, r, c)
            if pair is not None:
                out.setdefault(header_key(pair.key), pair)
    return out


def _is_key_cell(v) -> bool:
    return isinstance(v, str) and v.rstrip().endswith((":", "="))


def _header_pair(row: Sequence, r: int, c: int) -> tuple[HeaderValue | None, int]:
    """The header pair that starts at cell ``c`` of row ``r`` (or None) and the next cell to look at:
    ``key [unit]: value`` in that one cell, else a key there and its value in the next filled cell
    (:func:`_pair_over_two_cells`)."""
    v = row[c]
    if not isinstance(v, str):
        return None, c + 1
    m = _KEY_UNIT_VALUE.match(v)
    if m and m.group("value"):
        return _header_entry(m.group("key"), m.group("unit"), m.group("value"), cell_ref(r, c)), c + 1
    return _pair_over_two_cells(row, r, c)


def _pair_over_two_cells(row: Sequence, r: int, c: int) -> tuple[HeaderValue | None, int]:
    """The pair of a key cell ``c`` (``Ho [mm]:``, ``Initial Height (mm)``) and the value in the next filled
    cell of its row (:func:`_value_after_key`); a key ending with ``:`` without a value is a blank entry.
    Returns the pair (or None) and the next cell to look at (after the value where one was taken)."""
    key_cell = row[c]
    k = _KEY_UNIT.match(key_cell)
    if k is None:
        return None, c + 1
    nxt = next((j for j in range(c + 1, len(row)) if not _is_blank(row[j])), None)
    value = _value_after_key(key_cell, row[nxt]) if nxt is not None else None
    if value is not None and nxt is not None:
        return _header_entry(k.group("key"), k.group("unit"), value, cell_ref(r, nxt)), nxt + 1
    if not _is_key_cell(key_cell):  # a name that is no key, with no number after it: no pair
        return None, c + 1
    return _header_entry(k.group("key"), k.group("unit"), None, cell_ref(r, c)), c + 1


def _value_after_key(key_cell: str, value):
    """The value a key cell takes from the next filled cell, or None: that cell is another key, or text
    after a name that does not end with ``:`` (a title or a label, not a key)."""
    if _is_key_cell(value) or (_number(value) is None and not _is_key_cell(key_cell)):
        return None
    return value


def _header_entry(key: str, unit: str | None, value, ref: str) -> HeaderValue:
    """A header entry: the key with its blanks collapsed, the unit stripped (None where none is written), the
    value as a float where it reads as a number (else as written; None blank) and its cell ``ref``."""
    num = _number(value)
    return HeaderValue(" ".join(key.split()), unit.strip() if unit else None, value if num is None else num, ref)


def header_key(key: str) -> str:
    """A header key normalised for matching: lower case, without blanks, underscores and a trailing colon."""
    return re.sub(r"[\s_:]+", "", str(key)).lower()


def stage_table(rows: Sequence[Sequence], stop: int) -> dict[tuple[str, str], tuple[float, str | None]]:
    """Stage values of the rows above ``stop``: ``{(group, stage): (value, unit)}``.

    The table is a row of stage labels (two or more cells starting ``Initial`` or ``end``:
    :func:`_stage_label_columns`), the row of group names above it (a group spans the columns up to the next
    name: merged cells, :func:`_spanned_names`), an optional units row and a row of values below
    (:func:`_units_and_values_below`); group and stage labels are normalised (:func:`header_key`):
    ``("v", "endcons.")``.  The first of a repeated (group, stage) is kept.
    """
    out: dict[tuple[str, str], tuple[float, str | None]] = {}
    for r in range(1, min(stop, len(rows))):
        labels = rows[r]
        marks = _stage_label_columns(labels)
        if len(marks) < 2:
            continue
        units, values = _units_and_values_below(rows, r)
        if values is None:
            continue
        groups = _spanned_names(rows[r - 1], len(labels))
        for c in marks:
            x = _number(_cell(values, c))
            if x is None or groups[c] is None:
                continue
            key = (header_key(str(groups[c])), header_key(str(labels[c])))
            out.setdefault(key, (x, _unit_cell(_cell(units, c))))
    return out


_STAGE_LABEL = re.compile(r"\s*(initial|end\b)", re.IGNORECASE)


def _stage_label_columns(labels: Sequence) -> list[int]:
    """The columns of a row whose cell is a stage label (``Initial``, ``end sat.``, ``end cons.``)."""
    return [c for c, v in enumerate(labels) if isinstance(v, str) and _STAGE_LABEL.match(v)]


def _spanned_names(row: Sequence, width: int) -> list[str | None]:
    """The name over each of the first ``width`` columns of a row of group names: a name spans the columns up
    to the next one (a merged cell holds its text in its first column only); None before the first name."""
    out: list[str | None] = []
    name = None
    for c in range(width):
        name = _text(_cell(row, c)) or name
        out.append(name)
    return out


def _units_and_values_below(rows: Sequence[Sequence], r: int) -> tuple[Sequence | None, Sequence | None]:
    """The units row (None where none) and the row of values among the three filled rows below a row of
    stage labels ``r`` (None where none is there)."""
    below = [rows[i] for i in range(r + 1, min(r + 4, len(rows))) if not _is_blank_row(rows[i])]
    units = next((row for row in below if _is_units_row(row)), None)
    values = next((row for row in below if not _is_units_row(row)), None)
    return units, values


def _cell(row: Sequence | None, c: int):
    """Cell ``c`` of a row, None past its end (rows are as long as their last filled cell) or without a row."""
    return row[c] if row is not None and c < len(row) else None


def _is_blank_row(row: Sequence) -> bool:
    return all(_is_blank(v) for v in row)


def _column_letter(c: int) -> str:
    """The spreadsheet letters of 0-based column ``c``: ``0`` -> ``"A"``, ``27`` -> ``"AB"``."""
    return cell_ref(0, c)[:-1]


def _row_names(row: Sequence, cols: range) -> list[str]:
    return [_text(_cell(row, c)) for c in cols]


def _holds(rows: Sequence[Sequence], wanted: Sequence[str]) -> bool:
    """The sheet's names row (above its records) holds every name of ``wanted`` (as
    :func:`~triaxds.io.tables.find_column` matches them)."""
    block = records_block(rows)
    if block is None:
        return False
    names_row, _ = names_and_units(rows, block[0])
    if names_row is None:
        return False
    names = _row_names(rows[names_row], range(len(rows[names_row])))
    return all(match_name(names, w) is not None for w in wanted)


def choose_sheet(path, sheets: Mapping[str, list[list]], sheet=None, wanted: Sequence[str] = ()) -> tuple[str, str]:
    """``(name, why)`` of the sheet to read: ``sheet`` (a name, or a 0-based index: :func:`_sheet_asked`), else
    the sheet whose names row holds the names of ``wanted`` (the file's names of the mapped columns), else the
    only sheet with records.  Where several hold them, a sheet named after an earlier stage
    (:data:`_EARLIER_STAGE_SHEET`) gives way; still several is an error naming them and ``sheet=``
    (:func:`_one_sheet_of`)."""
    if sheet is not None:
        return _sheet_asked(path, sheets, sheet)
    names = list(sheets)
    positions = [str(w) for w in wanted if not is_position(w)]
    with_records = [n for n in names if records_block(sheets[n]) is not None]
    holding = [n for n in with_records if _holds(sheets[n], positions)] if positions else with_records
    if not holding:
        what = f"holds the names {positions}" if positions else "holds records (rows of numbers)"
        raise ReadError(path, f"no sheet {what} (sheets: {names}); pick one with sheet=<name>", "sheet")
    return _one_sheet_of(path, holding)


def _sheet_asked(path, sheets: Mapping[str, list[list]], sheet) -> tuple[str, str]:
    """``(name, why)`` of the sheet the caller asked for, by name or by 0-based index (a string of digits that
    names no sheet is an index); an unknown name or an index out of range is an error listing the sheets."""
    names = list(sheets)
    if is_position(sheet, sheets):
        k = int(sheet)
        if not 0 <= k < len(names):
            raise ReadError(path, f"sheet index {k} out of range (sheets: {names})", "sheet")
        return names[k], f"sheet {names[k]!r} (index {k}, as asked)"
    if sheet not in sheets:
        raise ReadError(path, f"no sheet {sheet!r} (sheets: {names})", "sheet")
    return str(sheet), f"sheet {sheet!r} (as asked)"


def _one_sheet_of(path, holding: Sequence[str]) -> tuple[str, str]:
    """``(name, why)`` of the one sheet of those that hold the mapped names: the only one, else the only one
    not named after an earlier stage; else an error naming them and ``sheet=``."""
    if len(holding) == 1:
        return holding[0], f"sheet {holding[0]!r} (it holds the mapped names)"
    later = [n for n in holding if not _EARLIER_STAGE_SHEET.search(n)]
    if len(later) == 1:
        earlier = [n for n in holding if n != later[0]]
        return later[0], f"sheet {later[0]!r} (also in {earlier}, named after an earlier stage)"
    raise ReadError(path, f"several sheets hold the mapped names ({holding}); pick one with sheet=<name>", "sheet")


def sheet_to_table(path, rows: Sequence[Sequence], where: str):
    """The records of a sheet as a :class:`~triaxds.io.tables.Table` and the row of its names (0-based; None
    without one).  Columns span the names and the records; a date-time column is the elapsed time in
    seconds since its first record (unit ``s``); a text cell inside the records is a ReadError naming it.

    Steps: the records block (:func:`records_block`) and the names and units rows above it
    (:func:`names_and_units`) -> the columns in use (:func:`_used_columns`) -> their names and units
    (:func:`_column_names`, :func:`_column_units`) -> the values of each column (:func:`_column_values`).
    """
    block = records_block(rows)
    if block is None:
        raise ReadError(where, "no records (no run of three or more rows of numbers)")
    first, stop = block
    names_row, units_row = names_and_units(rows, first)
    cols = _used_columns(rows, block, names_row)
    names = _column_names(rows, names_row, cols)
    stated = _column_units(rows, units_row, cols, names) or [None] * len(cols)
    record_rows = [i for i in range(first, stop) if not _is_blank_row(rows[i])]
    data = np.full((len(record_rows), len(cols)), np.nan)
    units: list[str | None] = []
    for j, c in enumerate(cols):
        label = names[j] if names else _column_letter(c)
        data[:, j], unit = _column_values(where, rows, record_rows, c, label, stated[j])
        units.append(unit)
    problem = "" if names_row is not None else "no names row above the records"
    table = Table(names, units if any(u is not None for u in units) else None, data, np.array(record_rows) + 1, problem)
    return table, names_row


def _used_columns(rows: Sequence[Sequence], block: tuple[int, int], names_row: int | None) -> range:
    """The columns from the first to the last that holds a cell of the records or of the names row."""
    spanned = [rows[i] for i in range(*block)] + ([rows[names_row]] if names_row is not None else [])
    used = [c for row in spanned for c, v in enumerate(row) if not _is_blank(v)]
    return range(min(used), max(used) + 1)


def _column_names(rows: Sequence[Sequence], names_row: int | None, cols: range) -> list[str] | None:
    """The names of the columns ``cols`` (a column without one is named by its letter: ``column C``), None
    without a names row."""
    if names_row is None:
        return None
    names = _row_names(rows[names_row], cols)
    return [n or f"column {_column_letter(c)}" for n, c in zip(names, cols)]


def _column_units(rows: Sequence[Sequence], units_row: int | None, cols: range, names) -> list[str | None] | None:
    """The unit each column states: the units row's (:func:`_unit_cell`), else a unit at the end of its name
    (:func:`~triaxds.io.columns.inline_units`); None where there is neither."""
    if units_row is not None:
        return [_unit_cell(_cell(rows[units_row], c)) for c in cols]
    return inline_units(names) if names is not None else None


def _column_values(
    where: str, rows: Sequence[Sequence], record_rows: Sequence[int], c: int, label: str, unit: str | None
) -> tuple[np.ndarray, str | None]:
    """The values of column ``c`` in the record rows and their unit.  A column of date-times (or whose unit is a
    date-time format) is the elapsed time since its first record, in seconds (unit ``s``); any other column
    is numbers (a blank cell is NaN), and text in it is a ReadError naming the cell and the column ``label``."""
    cells = [_cell(rows[i], c) for i in record_rows]
    if unit == "datetime" or any(_is_datetime(v) for v in cells):
        filled = [v for v in cells if not _is_blank(v)]
        return (_seconds_since(cells, filled[0]) if filled else np.full(len(cells), np.nan)), "s"
    out = np.full(len(cells), np.nan)
    for k, v in enumerate(cells):
        x = _number(v)
        if x is None and not _is_blank(v):
            raise ReadError(
                where, f"cell {cell_ref(record_rows[k], c)}: text {_text(v)!r} in numeric column {label!r}", str(label)
            )
        out[k] = np.nan if x is None else x
    return out, unit


#: test keys a header block gives, with the keys (normalised: :func:`header_key`) that name them, their
#: internal unit and long name (units attributes of the per-test coordinates)
HEADER_NAMES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "e0": (("e0", "eo", "e_0", "voidratio", "initialvoidratio"), "1", "initial void ratio of the specimen"),
    "Cu": (("cu", "coefficientofuniformity"), "1", "coefficient of uniformity"),
    "back_pressure": (("backpressure", "ub", "u_b"), "kPa", "back pressure"),
    "initial_height": (("h0", "ho", "initialheight", "height"), "mm", "initial height of the specimen"),
    "initial_diameter": (("d0", "do", "initialdiameter", "diameter"), "mm", "initial diameter of the specimen"),
    "Gs": (("gs", "specificgravity", "particledensityratio"), "1", "specific gravity of the solids"),
    "water_content": (("w0", "wo", "watercontent", "initialwatercontent"), "1", "initial water content"),
}
#: stage-table labels of the specimen's volume (:func:`stage_table`): group, initial stage, end of consolidation
_VOLUME_GROUP, _INITIAL, _END_CONSOLIDATION = "v", "initial", "endcons."


def _header_targets(where, book: SheetTable, header: Mapping | None) -> dict[str, HeaderValue]:
    """``{test key: header value}``: the caller's ``header`` mapping (file key -> test key), then the keys
    recognised by name (:data:`HEADER_NAMES`); a key the caller names that the block lacks is an error."""
    found: dict[str, HeaderValue] = {}
    for key, target in (header or {}).items():
        if target not in HEADER_NAMES:
            raise ReadError(
                where, f"header={{{key!r}: {target!r}}}: unknown test key (known: {list(HEADER_NAMES)})", "header"
            )
        k = header_key(re.sub(r"\s*[\[(][^\[\]()]*[\])]\s*$", "", str(key)))
        hit = book.header.get(k) or book.header.get(header_key(key))
        if hit is None:
            keys = [hv.key for hv in book.header.values()]
            raise ReadError(where, f"header key {key!r} not found in the header block (keys: {keys})", "header")
        found[target] = hit
    for target, (names, _, _) in HEADER_NAMES.items():
        if target not in found:
            hit = next((book.header[n] for n in names if n in book.header), None)
            if hit is not None:
                found[target] = hit
    return found


def _header_value(where, target: str, hv: HeaderValue) -> float:
    """The value of a header entry in the internal unit of ``target`` (its unit as written, else the internal)."""
    if not isinstance(hv.value, float):
        raise ReadError(where, f"header cell {hv.cell} ({hv.key!r}): {hv.value!r} is not a number", target)
    unit = hv.unit if hv.unit not in (None, "", "-", "--") else "1" if HEADER_NAMES[target][1] == "1" else None
    internal = HEADER_NAMES[target][1]
    return float(convert(hv.value, unit or internal, internal, path=where, field=target))


def _e0_at_shearing(book: SheetTable, e0: float) -> tuple[float, str] | None:
    """(e at the start of shearing, how) from the initial e0 and the stage table's volumes, when it gives them:
    e = (1 + e0) V_end_cons / V_initial - 1."""
    v0 = book.stages.get((_VOLUME_GROUP, _INITIAL))
    v1 = book.stages.get((_VOLUME_GROUP, _END_CONSOLIDATION))
    if v0 is None or v1 is None or not (v0[0] > 0 and v1[0] > 0):
        return None
    e = (1.0 + e0) * v1[0] / v0[0] - 1.0
    return e, (
        f"e0 = {e:.6g} at the start of shearing = (1 + e0) V/V0 - 1 from the header's initial e0 = {e0:.6g} and "
        f"the stage table's specimen volume V0 = {v0[0]:.6g} (initial) -> V = {v1[0]:.6g} (end of consolidation)"
    )


def workbook_metadata(where, book: SheetTable, header: Mapping | None = None, *, e0_given: bool = False) -> dict:
    """The test keys a sheet's header block states (as :func:`triaxds.io.tables.header_metadata` does for a
    text file), in internal units, with the per-test coordinates ``header_used`` (what was read from which
    cell) and ``sheet``.

    ``e0`` is the void ratio at the start of shearing: the header's (initial) e0, carried to the end of
    consolidation by the stage table's volumes where it gives them (:func:`_e0_at_shearing`).  A header e0
    left blank, with no ``e0`` from the caller, is an error saying how to give it.
    """
    out: dict[str, Any] = {"sheet": book.sheet}
    used = []
    for target, hv in _header_targets(where, book, header).items():
        if hv.value is None or (not isinstance(hv.value, float) and target not in (header or {}).values()):
            if target == "e0" and not e0_given:
                raise ReadError(
                    where,
                    f"the header's e0 (cell {hv.cell}, {hv.key!r}) is {'blank' if hv.value is None else repr(hv.value)}: give the void ratio at the start of "
                    "shearing with e0=<value> (or e0=nan to import without one)",
                    "e0",
                )
            continue
        value = _header_value(where, target, hv)
        shown = f"{hv.key}{f' [{hv.unit}]' if hv.unit else ''} = {_text(hv.value)} ({hv.cell})"
        if target == "e0" and e0_given:  # the caller's e0 is the one at the start of shearing; the header's is initial
            used.append(f"e0 given by the caller (the header's initial {shown} not used)")
            continue
        if target == "e0":
            carried = _e0_at_shearing(book, value)
            if carried is not None:
                value, how = carried
                shown += f"; {how}"
            else:  # the specimen's initial e0: the stage selection carries it to the shearing (tables._select_stage)
                out["_e0_is_initial"] = True
        out[target] = value
        used.append(f"{target} from {shown}")
    out["header_used"] = "; ".join(used)
    return out


def read_workbook(
    path, *, sheet=None, wanted: Sequence[str] = (), sheets: Mapping[str, list[list]] | None = None
) -> SheetTable:
    """One sheet of a workbook, read for import (the steps of the module docstring).

    Parameters
    ----------
    path : str or Path
    sheet : str or int, optional
        The sheet's name or 0-based index; default: :func:`choose_sheet`.
    wanted : sequence of str
        The file's names of the columns to map (they choose the sheet).
    sheets : mapping, optional
        The workbook's sheets as :func:`read_sheets` gives them, when the caller has read them already
        (a workbook is parsed once); default: read from ``path``.
    """
    path = Path(path)
    if sheets is None:
        sheets = read_sheets(path)
    name, why = choose_sheet(path, sheets, sheet, wanted)
    rows = sheets[name]
    where = f"{path}[{name}]"
    table, names_row = sheet_to_table(path, rows, where)
    top = names_row if names_row is not None else int(table.lines[0]) - 1
    return SheetTable(table, header_block(rows, top), stage_table(rows, top), name, where, why)


__all__ = [
    "HEADER_NAMES",
    "WORKBOOK_ENGINES",
    "HeaderValue",
    "SheetTable",
    "cell_ref",
    "choose_sheet",
    "header_block",
    "header_key",
    "is_workbook",
    "names_and_units",
    "read_sheets",
    "read_workbook",
    "records_block",
    "sheet_to_table",
    "stage_table",
    "workbook_metadata",
]
