"""Argument helpers shared by every verb of the command line.

Errors are triaxds exceptions (the CLI prints them as one line and exits 2).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import xarray as xr

from ..exceptions import ModelError, ReadError
from ..io.archive import append_tests, open_archive, printable, unreadable_groups
from ..models.registry import cli_names, get_model, presets_for

#: what a verb runs: the parsed arguments -> the exit status
Command = Callable[[argparse.Namespace], int]


def add_verb(
    subparsers, name: str, func: Command | None, help: str, description: str | None = None
) -> argparse.ArgumentParser:
    """The sub-parser of the verb ``name``, which runs ``func(args)`` and exits with what it returns.

    Parameters
    ----------
    subparsers : what ``add_subparsers`` returned (the verbs, or the sub-verbs of a family)
    name : the verb as typed (``compare``, ``import``, ``table``)
    func : the command; None for a family of sub-verbs (``import``, ``dem``): typed alone, it prints its
        help and exits 2
    help, description : the line of ``triaxds --help`` and the paragraph of ``triaxds NAME --help``

    Returns
    -------
    argparse.ArgumentParser
        the verb's parser, to add its arguments to
    """
    p = subparsers.add_parser(name, help=help, description=description)
    p.set_defaults(func=func or (lambda args: (p.print_help(), 2)[1]))
    return p


@contextlib.contextmanager
def warnings_printed(category: type[Warning] = UserWarning) -> Iterator[None]:
    """Every warning of ``category`` raised inside, printed after it as one ``warning: <message>`` line on
    stdout (each, even when repeated)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", category)
        yield
    for w in caught:
        print(f"warning: {w.message}")


def add_group_args(p: argparse.ArgumentParser, default: str) -> None:
    """``--group`` (the archive group to write, ``default`` said in its help) and ``--force`` (replace a
    group of another kind there), shared by the verbs that store a result."""
    p.add_argument("--group", help=f"archive group (default {default})")
    p.add_argument("--force", action="store_true", help="replace a group of another kind at --group")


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
    return cli_names()


def _model_class(name: str):
    """The model class of a command-line model name (``model-cu``, ``model-ig``), from the registry."""
    return get_model(name)


def _default_preset(name: str) -> str:
    """The first preset of the model ``name`` (the starting parameters when ``--preset`` is not given)."""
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
    append_tests(ds, out, group=group)


def open_readable(path, **kwargs):
    """:func:`triaxds.io.archive.open_archive` that reads what it can: a group that cannot be decoded is
    left out, with a warning line naming it and the repair (``triaxds remove-group``)."""
    tree = open_archive(path, unreadable="leave_out", **kwargs)
    for group, why in unreadable_groups(tree).items():
        print(
            f"warning: {printable(path)}:{printable(group)} left out, it cannot be read ({printable(why)}); "
            f"'triaxds remove-group {printable(path)} {printable(group)}' removes it"
        )
    return tree
