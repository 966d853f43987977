"""Units at the boundary: one pint registry and the conversions every reader uses.

Inside triaxds stresses are in kPa and strains are fractions; readers convert what a file states
(``%``, ``MPa``, ``kN/m2``, ...) with :func:`convert` and read stresses given with units (``"0.5 MPa"``)
with :func:`as_kpa`.  Unknown units and units of the wrong dimension are a
:class:`~triaxds.exceptions.ReadError` naming the file and field.
"""

from __future__ import annotations

import functools
import re

import numpy as np
import pint

from ..exceptions import ReadError


@functools.cache
def ureg():
    """The shared pint unit registry."""
    return pint.UnitRegistry()


def norm_unit(u: str) -> str:
    """A unit as a file writes it, in pint's spelling (``kN/m2`` -> ``kN/m**2``; ``-``, ``fraction`` -> ``1``)."""
    u = str(u).strip().replace("³", "3").replace("²", "2")
    u = re.sub(r"(?<=[A-Za-z])([23])\b", r"**\1", u)  # mm3 -> mm**3, kN/m2 -> kN/m**2
    return {"": "1", "-": "1", "fraction": "1"}.get(u, u)


def convert(values, unit: str, target: str, *, path=None, field=None) -> np.ndarray:
    """Convert ``values`` from ``unit`` to ``target`` with pint (ReadError on unknown/wrong units)."""
    reg = ureg()
    try:
        q = reg.Quantity(np.asarray(values, dtype=float), norm_unit(unit))
    except Exception:  # noqa: BLE001 - pint's parser raises many types on malformed unit text (tokenize errors, AttributeError ...)
        raise ReadError(path, f"unknown units {unit!r}", field) from None
    try:
        return np.asarray(q.to(norm_unit(target)).magnitude, dtype=float)
    except (pint.DimensionalityError, pint.OffsetUnitCalculusError, pint.UndefinedUnitError):
        raise ReadError(path, f"units {unit!r} cannot be converted to {target!r}", field) from None


def as_kpa(value, *, path=None, field="confinement") -> float:
    """A stress given as a number (kPa) or as a string with units (``"0.5 MPa"``) in kPa."""
    if value is None:
        return float("nan")
    if isinstance(value, str):
        m = re.match(r"^\s*([-+0-9.eE]+)\s*(.*)$", value)
        if not m:
            raise ReadError(path, f"cannot read a stress from {value!r}", field)
        try:
            num = float(m.group(1))
        except ValueError:
            raise ReadError(path, f"cannot read a stress from {value!r}", field) from None
        return float(convert(num, m.group(2) or "kPa", "kPa", path=path, field=field))
    return float(value)


__all__ = ["as_kpa", "convert", "norm_unit", "ureg"]
