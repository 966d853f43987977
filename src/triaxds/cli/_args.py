"""Argument helpers shared by every verb of the command line.

Errors are triaxds exceptions (the CLI prints them as one line and exits 2).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import xarray as xr

from ..exceptions import ModelError, ReadError


def _pairs(text: str | None, what: str, *, conv=str, error=None, last: bool = False) -> dict:
    """``NAME=VALUE,NAME=VALUE`` -> ``{NAME: conv(VALUE)}`` (empty items are ignored).

    ``error(message)`` builds the exception raised on a malformed item (default: a ReadError naming the
    option as its field).  ``last``: split each item at its last ``=`` (``--columns``: a file's column
    may be named ``eta = q/p``; the names it maps to never hold one).
    """
    error = error or (lambda msg: ReadError(None, msg, what))
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise error(f"--{what}: expected NAME=VALUE pairs separated by commas, got {item!r}")
        k, v = item.rsplit("=", 1) if last else item.split("=", 1)
        k, v = k.strip(), v.strip()
        try:
            out[k] = conv(v)
        except ValueError:
            raise error(f"--{what}: value of {k!r} is not a number ({v!r})") from None
    return out


def number(lo: float, hi: float, *, lo_open: bool = False, integer: bool = False):
    """An argparse ``type`` for a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``; an integer
    with ``integer``): ``inf``, ``nan`` and absurd values (1e308 mm, -1, 0 workers) are one-line errors."""

    def parse(text: str):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if integer:
            if not (math.isfinite(value) and value == int(value)):
                raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
            value = int(value)
        low_ok = value > lo if lo_open else value >= lo
        if not (math.isfinite(value) and low_ok and value <= hi):
            raise argparse.ArgumentTypeError(f"{text!r} is not in {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        return value

    parse.__name__ = "integer" if integer else "number"  # argparse names the type in its message
    return parse


def _per_file(values, n: int, name: str, conv=float, split: bool = True) -> list:
    """Values of a per-file option: repeated and/or comma lists (``split=False``: repeated only, a value may
    hold commas); one value applies to every file."""
    if not values:
        return [None] * n
    flat = [x.strip() for v in values for x in (str(v).split(",") if split else [str(v)]) if x.strip()]
    if len(flat) == 1:
        flat = flat * n
    if len(flat) != n:
        raise ReadError(None, f"--{name}: {len(flat)} values for {n} files", name)
    try:
        return [conv(x) for x in flat]
    except ValueError as exc:
        raise ReadError(None, f"--{name}: {exc}", name) from None


def _floats(text: str, name: str):
    """A number or a comma-separated list of numbers (one number is returned as a float)."""
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ModelError(f"--{name}: expected numbers separated by commas, got {text!r}") from None
    if not vals:
        raise ModelError(f"--{name}: no value given")
    return vals[0] if len(vals) == 1 else vals


def _nonempty(text: str) -> str:
    """argparse type: a string that is not empty nor only spaces (a material name, a delimiter)."""
    if not str(text).strip() and str(text) != "\t":
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def _names(text: str | None) -> list[str] | None:
    """A comma-separated list of names (None when not given)."""
    return [t.strip() for t in text.split(",") if t.strip()] if text else None


def _model_names() -> list[str]:
    """The ``--model`` choices: every model of the registry (:data:`triaxds.models.MODELS`)."""
    from ..models.registry import cli_names

    return cli_names()


def _model_class(name: str):
    """The model class of a command-line model name (``model-cu``, ``model-ig``), from the registry."""
    from ..models.registry import get_model

    return get_model(name)


def _default_preset(name: str) -> str:
    """The first preset of the model ``name`` (the starting parameters when ``--preset`` is not given)."""
    from ..models.registry import presets_for

    names = presets_for(name)
    if not names:
        raise ModelError(f"{name}: no parameter preset; give --preset or --params")
    return names[0]


def _add_output(p: argparse.ArgumentParser, help: str | None = None, *, required: bool = True, default=None) -> None:
    """The ``-o/--output`` option every verb that writes a file shares."""
    kw = {"required": True} if required else {"default": default}
    p.add_argument("-o", "--output", type=Path, help=help, **kw)


def _write_tests(ds: xr.Dataset, out: Path, group: str) -> None:
    """Write ``ds`` to ``out:/group``, combined with the tests already there, under the archive's lock
    (:func:`triaxds.io.archive.append_tests`: concurrent imports keep each other's tests)."""
    from ..io.archive import append_tests

    append_tests(ds, out, group=group)


def open_readable(path, **kwargs):
    """:func:`triaxds.io.archive.open_archive` that reads what it can: a group that cannot be decoded is
    left out, with a warning line naming it and the repair (``triaxds remove-group``)."""
    from ..io.archive import open_archive, printable, unreadable_groups

    tree = open_archive(path, unreadable="leave_out", **kwargs)
    for group, why in unreadable_groups(tree).items():
        print(
            f"warning: {printable(path)}:{printable(group)} left out, it cannot be read ({printable(why)}); "
            f"'triaxds remove-group {printable(path)} {printable(group)}' removes it"
        )
    return tree
