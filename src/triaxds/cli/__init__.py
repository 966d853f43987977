"""The ``triaxds`` command line: the only code of triaxds that parses arguments or prints.

One module per verb family (``cli.io``: validate, info, import, export; ``cli.analysis``: critical-state, fit-csl;
``cli.models``: simulate, calibrate; ``cli.compare``; ``cli.report``; ``cli.dem``; ``cli.reproduce``), each
with a ``register(subparsers)`` function that adds sub-parsers and sets ``func`` (called with the parsed
arguments, returning an exit status); they share the argument helpers of :mod:`._args`.  Errors raised as
:class:`~triaxds.exceptions.TriaxdsError` (and argument errors) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .._version import __version__
from ..exceptions import TriaxdsError
from ..io.atomic import os_problem
from . import analysis, compare, dem, io, models, report, reproduce

#: functions that add verbs, in the order of ``triaxds --help``
REGISTER = (
    io.register,
    analysis.register,
    models.register_simulate,
    compare.register,
    models.register_calibrate,
    report.register,
    dem.register,
    reproduce.register,
)


#: one worked example per verb, shown by ``triaxds VERB --help`` (a test checks every verb has one)
EXAMPLES = {
    "validate": "triaxds validate campaign.nc",
    "info": "triaxds info campaign.nc",
    "import": "triaxds import table TMD_DR1.dat --columns eps1=eps_a,q=q,epsv=eps_v "
    "--units eps_a=%,q=kPa,eps_v=% --material biobio --drainage drained "
    "--confinement 100 --e0 0.89 -o biobio.nc",
    "import table": "triaxds import table TMD_DR1.dat TMD_DR2.dat --columns eps1=eps_a,q=q,epsv=eps_v "
    "--units eps_a=%,q=kPa,eps_v=% --material biobio --drainage drained "
    "--confinement 100 --e0 0.89,0.738 -o biobio.nc\n"
    '  triaxds import table und.txt --columns "eps_a=eps_a,u=pore_pressure,q=q" --material sand '
    "--drainage undrained --confinement 300 --back-pressure 400 --e0 0.70 -o und.nc",
    "import ags4": "triaxds import ags4 site.ags -o site.nc",
    "export": "triaxds export lab.nc --format csv -o lab_csv/\n"
    "  triaxds export lab.nc --format xlsx --units q=MPa,eps_a=% -o lab.xlsx\n"
    "  triaxds export lab.nc --format ags4 -o lab.ags",
    "import gdslab": "triaxds import gdslab test1.csv --height-mm 200 --diameter-mm 100 --material sand "
    "--cu 2.1 --drainage drained --e0 0.71 -o lab.nc",
    "critical-state": "triaxds critical-state campaign.nc --window 0.05 --max-delta-e 0.005",
    "fit-csl": "triaxds fit-csl campaign.nc --xi 0.9",
    "simulate": "triaxds simulate --model model-cu --preset hostun --cu 2.5 --confinement 100 --e0 0.9 "
    "--drained -o out.nc\n  triaxds simulate --params params.toml --like study.nc -o study.nc",
    "compare": "triaxds compare study.nc --reference tests --candidates simulations/model_cu",
    "calibrate": "triaxds calibrate study.nc --model model-cu --preset hostun --tests T1 --vary G_p,D,phi_mu "
    "--bounds D=0.1:5 -o params.toml\n"
    "  triaxds calibrate study.nc --recipe --preset hostun --csl e_ref=0.934,lambda=0.019,xi=0.7 "
    "-o params.toml",
    "report": "triaxds report study.nc -o report.html",
    "remove-group": "triaxds remove-group study.nc critical_state",
    "dem": "triaxds dem campaign src/triaxds/data/dem_campaign.toml -o campaign.nc --workers 2",
    "dem run": "triaxds dem run spec.toml -o one.nc",
    "dem campaign": "triaxds dem campaign src/triaxds/data/dem_campaign.toml -o campaign.nc --workers 2",
    "reproduce": "triaxds reproduce --out demo_output",
}


def _add_examples(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """Put the example of every (sub-)verb into its ``--help`` epilog."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                verb = f"{prefix} {name}".strip()
                if verb in EXAMPLES:
                    sub.epilog = "example:\n  " + EXAMPLES[verb]
                    sub.formatter_class = argparse.RawDescriptionHelpFormatter
                _add_examples(sub, verb)


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``triaxds`` argument parser with every verb and its ``--help`` example."""
    parser = OneLineParser(
        prog="triaxds",
        description="Triaxial tests of granular materials: archives, critical states, models, DEM.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"triaxds {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for register in REGISTER:
        register(sub)
    _add_examples(parser)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """How the command line shows a warning: ``warning: <message>``, one line (no source line)."""
    text = str(message).splitlines()[0] if str(message) else category.__name__
    return f"warning: {text}\n"


def main(argv=None) -> int:
    """Run ``triaxds`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    A :class:`~triaxds.exceptions.TriaxdsError`, or an :class:`OSError` of the file system (a
    read-only folder, a full disk), prints one line on stderr and returns 2.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    shown = warnings.formatwarning
    warnings.formatwarning = _one_line_warning  # a warning is one line naming file and field, no source line
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers, not at interpreter exit
        return status
    except BrokenPipeError:  # the reader went away (``triaxds info X | head``): nothing more to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the final flush at exit does not raise again
        return 0
    except TriaxdsError as exc:
        print(f"triaxds: error: {exc.for_interface('cli')}".splitlines()[0], file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no (read-only folder, full disk ...): one line, no traceback
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"triaxds: error: {where}{os_problem(exc)}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("triaxds: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = shown


__all__ = ["EXAMPLES", "REGISTER", "OneLineParser", "build_parser", "main"]
