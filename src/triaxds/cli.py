"""The ``triaxds`` command line.

Each concept module contributes its verbs through a ``register_cli(subparsers)`` function that adds
sub-parsers and sets ``func`` (called with the parsed arguments, returning an exit status).  Errors
raised as :class:`~triaxds.exceptions.TriaxdsError` (and argument errors) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .exceptions import TriaxdsError

#: modules that contribute verbs, in the order of ``triaxds --help``
CLI_MODULES = (
    "triaxds.io",
    "triaxds.critical_state",
    "triaxds.drivers",
    "triaxds.compare",
    "triaxds.calibration",
    "triaxds.report",
    "triaxds.dem",
    "triaxds.reproduce",
)


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="triaxds",
        description="Triaxial tests of granular materials: archives, critical states, models, DEM.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"triaxds {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in CLI_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a capability not built yet
            if exc.name == name:
                continue
            raise
        mod.register_cli(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except TriaxdsError as exc:
        print(f"triaxds: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("triaxds: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
