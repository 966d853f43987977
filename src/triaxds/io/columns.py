"""Columns of lab tables: the parsed table, the units a names or units row states, and finding a column by name.

Shared by the text tables (:mod:`triaxds.io.tables`) and the workbooks (:mod:`triaxds.io.workbooks`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from ..exceptions import ReadError
from .units import norm_unit, ureg

_BRACKETED = re.compile(r"^\s*[\[(](.*)[\])]\s*$")
_TRAILING_UNIT = re.compile(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$")


class Table(NamedTuple):
    """A parsed table of a text file or a workbook sheet (:func:`triaxds.io.tables.parse_table`, :func:`triaxds.io.workbooks.sheet_to_table`).

    ``names``: column names (None without a names row); ``units``: per-column units stated by the
    file (units row, else a trailing unit in the name; None where the file states none; the list is
    None when no column has one); ``data``: float array (rows x columns, NaN for empty fields);
    ``lines``: the file line number of each row; ``header``: why no names row was found ('' when one was).
    """

    names: list | None
    units: list | None
    data: np.ndarray
    lines: np.ndarray
    header: str = ""


#: pint dimensionalities a units-row field may have: stress, strain (1), length, volume, force, time
_UNIT_DIMS = (
    "[mass] / [length] / [time] ** 2",
    "dimensionless",
    "[length]",
    "[length] ** 3",
    "[mass] * [length] / [time] ** 2",
    "[time]",
)


def unit_token(tok: str) -> tuple[str, bool] | None:
    """``(unit, strong)`` if ``tok`` reads as a unit of a units row (``[kPa]``, ``(%)``, ``kPa``, ``-``), else None.

    ``strong``: bracketed, a stress, ``%`` or ``-``, i.e. unlikely to be a column name.
    """
    t = tok.strip().strip('"')
    m = _BRACKETED.match(t)
    inner = (m.group(1) if m else t).strip()
    if inner in ("", "-", "--", "1"):
        return "1", bool(m) or inner in ("-", "--")
    if inner == "%":
        return "%", True
    try:
        q = ureg().Quantity(1.0, norm_unit(inner))
    except Exception:  # noqa: BLE001 - pint's parser raises many types on text that is no unit (a header cell)
        return None
    dim = str(q.dimensionality)
    if dim not in _UNIT_DIMS:
        return None
    return inner, bool(m) or dim == _UNIT_DIMS[0]


def inline_units(names: Sequence[str]) -> list[str | None] | None:
    """The unit each name states at its end (``q (kPa)``, ``eps_a [%]``; None where a name states none, or a
    note in brackets that is no unit: ``u [inf]``); None when no name states one."""
    inline: list[str | None] = []
    for n in names:
        m = _TRAILING_UNIT.match(n)
        tok = unit_token(m.group(2)) if m and m.group(1).strip() else None
        inline.append(tok[0] if tok else None)
    return inline if any(u is not None for u in inline) else None


#: characters that decorate a column name without belonging to it (``** eps1``, ``"q"``, ``# time``)
_DECORATION = ' \t*#"`~|:;,.'


def undecorated(name: str) -> str:
    """A column name without the decoration labs put around it: ``"** eps1"`` -> ``"eps1"``,
    ``'"q [kPa]"'`` -> ``"q [kPa]"`` (primes, brackets and inner characters are kept)."""
    return str(name).strip(_DECORATION)


def name_stem(name: str) -> str:
    """A column name without its trailing unit: ``"q (kPa)"`` -> ``"q"`` (a name that is only a unit, ``"[kPa]"``,
    is kept whole)."""
    m = _TRAILING_UNIT.match(name)
    return m.group(1).strip() if m and m.group(1).strip() else name


def is_position(src, names=None) -> bool:
    """``src`` selects by position: an integer, or a string of digits that is not itself one of ``names``
    (a column or sheet named ``"2"`` is selected by its name)."""
    return isinstance(src, (int, np.integer)) or (isinstance(src, str) and src.isdigit() and src not in (names or ()))


#: the spellings a name is matched in after the exact one, in turn: (the file's name -> its form, the caller's
#: name -> its form); the first spelling in which exactly one column matches selects it (a name that matches
#: several columns in one spelling is left to a stricter or looser one)
_NAME_SPELLINGS: tuple[tuple[Callable[[str], str], Callable[[str], str]], ...] = (
    (name_stem, str),  # without the trailing unit
    (str.lower, str.lower),  # in any case
    (lambda n: name_stem(n).lower(), str.lower),
    (lambda n: undecorated(n).lower(), lambda s: undecorated(s).lower()),  # without the decoration
    (lambda n: undecorated(name_stem(n)).lower(), lambda s: undecorated(s).lower()),
)


def match_name(names: Sequence[str], src) -> int | None:
    """Index of the one name of ``names`` that ``src`` spells (exactly, else in the first of
    :data:`_NAME_SPELLINGS` that gives a single match), or None."""
    if src in names:
        return list(names).index(src)
    for of_name, of_src in _NAME_SPELLINGS:
        key = of_src(str(src))
        hits = [i for i, n in enumerate(names) if of_name(n) == key]
        if len(hits) == 1:
            return hits[0]
    return None


def find_column(path, names: list | None, src, ncols: int, target: str, header_problem: str = "") -> int:
    """Index of the file column ``src`` (a position, a name, a name without its trailing unit, in any case,
    or without the decoration around it: :func:`undecorated`).  A name not found is an error listing the
    file's names as they are written.

    Parameters
    ----------
    path : str or Path
        The file, named by an error.
    names : list of str or None
        The file's column names (None without a names row).
    src : str or int
        The column asked for: a name (:func:`match_name`) or a 0-based position (:func:`is_position`).
    ncols : int
        The number of columns of the file.
    target : str
        The field the column is read for, named by an error.
    header_problem : str
        Why the file has no names row, said by the error of a name asked for without one.
    """
    available = list(names) if names else list(range(ncols))
    if is_position(src, names):
        j = int(src)
        if not 0 <= j < ncols:
            raise ReadError(path, f"column position {j} out of range (file has {ncols} columns: {available})", target)
        return j
    if names is None:
        why = f" ({header_problem})" if header_problem else ""
        raise ReadError(
            path, f"column {src!r} not found: the file has no names row{why}; use positions 0..{ncols - 1}", target
        )
    found = match_name(names, src)
    if found is None:
        raise ReadError(path, f"column {src!r} not found; available columns: {available}", target)
    return found


__all__ = [
    "Table",
    "find_column",
    "inline_units",
    "is_position",
    "match_name",
    "name_stem",
    "undecorated",
    "unit_token",
]
