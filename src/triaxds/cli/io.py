"""Verbs on archives and files: ``validate``, ``info``, ``import {table, ags4, gdslab}`` and ``export``."""

from __future__ import annotations

from pathlib import Path

from .. import schema
from ..exceptions import ReadError, TriaxdsError
from ..io.ags4 import ags4_to_archive
from ..io.archive import check_group_name, file_groups, info_lines, printable, to_archive, validate_archive
from ..io.gdslab import read_gdslab
from ..io.tables import (
    DEFAULT_DRAINED_U_TOLERANCE,
    DEFAULT_SEATING_STRESS,
    DEFAULT_STRAIN_TOLERANCE,
    INPUT_NAMES,
    ON_REVERSAL,
    STRAIN_NOISE,
    read_table,
)
from ._args import _add_output, _nonempty, _pairs, _per_file, _write_tests, add_verb, open_readable, warnings_printed


# --------------------------------------------------------------------------------------------
# validate, info
# --------------------------------------------------------------------------------------------
def _cmd_validate(args) -> int:
    report = validate_archive(args.file)  # also removes temporaries of killed writers of the file
    name = printable(args.file)
    for f in report.removed:
        print(f"{name}: removed {printable(f.name)} (left by a killed writer)")
    if not report.n_tests:
        print(f"{name}: no tests group (no group holds eps_a on (test, step))")
        return 2
    for p, violations in report.groups.items():
        if violations:
            print(f"{name}:{printable(p)}: {len(violations)} violation(s)")
            for v in violations:
                print(f"  - {printable(v)}")
        else:
            print(
                f"{name}:{printable(p)}: OK ({report.n_tests[p]} tests)"
                if p in report.n_tests
                else f"{name}:{printable(p)}: OK"
            )
    for p, why in report.stale.items():
        print(f"{name}:{printable(p)}: STALE: {printable(why)}")
    return 0 if report.ok else 2


def _cmd_remove_group(args) -> int:
    groups = [check_group_name(g, what="group") for g in args.groups]
    present = set(file_groups(args.file))  # read without decoding: a group that cannot be read is named too
    missing = [g for g in groups if g not in present]
    if missing:
        raise TriaxdsError(
            f"{printable(args.file)}: no group {', '.join(missing)} (groups: {', '.join(sorted(present - {'/'}))})"
        )
    to_archive({}, args.file, drop=groups)
    print(f"{printable(args.file)}: removed {', '.join(groups)}")
    return 0


def _cmd_info(args) -> int:
    # a netCDF file that is not a triaxds archive is an error (exit 2), not an empty summary
    tree = open_readable(args.file, validate=False)
    print("\n".join(info_lines(tree, str(args.file))))
    return 0


# --------------------------------------------------------------------------------------------
# import {table, ags4, gdslab}
# --------------------------------------------------------------------------------------------
def _cmd_table(args) -> int:
    columns = None  # default: the columns named after schema names (the CSV files of triaxds export)
    if args.columns is not None:
        columns = {int(k) if k.isdigit() else k: v for k, v in _pairs(args.columns, "columns", last=True).items()}
        if not columns:
            raise ReadError(None, "--columns: no FILECOLUMN=name pair given (e.g. eps1=eps_a,q=q)", "columns")
    units = _pairs(args.units, "units")
    n = len(args.files)
    e0s = _per_file(args.e0, n, "e0")
    confs = _per_file(args.confinement, n, "confinement", conv=str)
    cus = _per_file(args.cu, n, "cu")
    ids = _per_file(args.test_id, n, "test-id", conv=str)
    bps = _per_file(args.back_pressure, n, "back-pressure", conv=str)
    sheets = _per_file(args.sheet, n, "sheet", conv=str, split=False)
    header = _pairs(args.header, "header", last=True) or None
    tests = []
    for f, e0, conf, cu, tid, bp, sheet in zip(args.files, e0s, confs, cus, ids, bps, sheets):
        meta = dict(material=args.material, Cu=cu, drainage=args.drainage, source=args.source, test_type=args.test_type)
        if e0 is not None:
            meta["e0"] = e0
        if conf is not None:
            meta["confinement"] = conf
        if tid is not None:
            meta["test_id"] = tid
        if bp is not None:
            meta["back_pressure"] = bp
        tests.append(
            read_table(
                f,
                columns=columns,
                units=units,
                delimiter=args.delimiter,
                skiprows=args.skiprows,
                extension_positive=args.extension_positive,
                check_strain_units=args.check_strain_units,
                seating_stress=args.seating_stress,
                strain_tolerance=args.strain_tolerance,
                strain_noise=args.strain_noise,
                on_reversal=args.on_reversal,
                drained_u_tolerance=args.drained_u_tolerance,
                stage_number=args.stage_number,
                sheet=sheet,
                header=header,
                **meta,
            )
        )
    ds = schema.combine(tests) if len(tests) > 1 else tests[0]
    _write_tests(ds, args.output, args.group)
    print(f"{args.output}: wrote {ds.sizes['test']} test(s) to /{args.group.strip('/')}")
    for i in range(ds.sizes[schema.TEST_DIM]):
        for var, what in (("units_overridden", "units given over the file's: "), ("dropped_samples", "")):
            note = str(ds[var].values[i]) if var in ds else ""
            if note:
                print(f"  {ds['test_id'].values[i]}: {what}{note}")
    return 0


def _cmd_ags4(args) -> int:
    options = {"oedometer": True, "on_reversal": args.on_reversal} if args.oedometer else {}
    if args.material is not None:
        options["material"] = args.material
    if args.cu is not None:
        options["Cu"] = args.cu
    groups = ags4_to_archive(args.file, args.output, **options)
    print(f"{args.output}: wrote {', '.join(groups)}")
    return 0


def _cmd_gdslab(args) -> int:
    n = len(args.files)
    tests = []
    for f, e0, cu, conf in zip(
        args.files,
        _per_file(args.e0, n, "e0"),
        _per_file(args.cu, n, "cu"),
        _per_file(args.confinement, n, "confinement", conv=str),
    ):
        meta = dict(material=args.material, Cu=cu, source=args.source or "experiment")
        if args.drainage is not None:
            meta["drainage"] = args.drainage
        if args.test_type is not None:
            meta["test_type"] = args.test_type
        if conf is not None:
            meta["confinement"] = conf
        tests.append(read_gdslab(f, height_mm=args.height_mm, diameter_mm=args.diameter_mm, e0=e0, **meta))
    ds = schema.combine(tests) if len(tests) > 1 else tests[0]
    _write_tests(ds, args.output, args.group)
    print(f"{args.output}: wrote {ds.sizes['test']} test(s) to /{args.group.strip('/')}")
    return 0


# --------------------------------------------------------------------------------------------
# export
# --------------------------------------------------------------------------------------------
def _cmd_export(args) -> int:
    from ..io.export import export_archive  # dask and openpyxl: loaded for this verb only

    units = _pairs(args.units, "units")
    with warnings_printed(UserWarning):
        files = export_archive(
            args.archive, args.output, args.format, groups=args.group, layout=args.layout.replace("-", "_"), units=units
        )
    where = files[0] if len(files) == 1 else f"{args.output} ({len(files)} files)"
    print(f"{where}: wrote {args.format}" + (f" (units {args.units})" if args.units else ""))
    return 0


def _metadata_args(p, files_help: str, *, cu_required: bool = False) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help=files_help)
    p.add_argument(
        "--material",
        type=_nonempty,
        help="material name (required unless the file's header states it: '# material = ...')",
    )
    p.add_argument(
        "--cu",
        action="append",
        metavar="CU",
        help="coefficient of uniformity (one value, or one per file: repeat or comma list; "
        + ("required: nan says unknown)" if cu_required else "default: unknown, NaN)"),
    )
    p.add_argument(
        "--drainage",
        choices=list(schema.DRAINAGE_VALUES),
        help="drainage of the shearing (required for triaxial tests; compression tests are drained)",
    )
    p.add_argument(
        "--test-type",
        choices=list(schema.TEST_TYPES),
        default=None,
        help="triaxial_compression (default), triaxial_extension, isotropic_compression or oedometer",
    )
    p.add_argument(
        "--confinement",
        action="append",
        metavar="KPA",
        help="effective confinement in kPa or with units ('0.5MPa'); one or one per file",
    )
    p.add_argument(
        "--e0",
        action="append",
        metavar="E0",
        help="void ratio at the start of shearing; per file ('nan' to import without one)",
    )
    p.add_argument("--source", default=None, help="origin of the tests (default experiment)")
    p.add_argument("--group", default="tests", help="archive group (default tests)")
    _add_output(p, "archive to write (appended to if it exists)")


def register(subparsers) -> None:
    """Add ``validate FILE``, ``info FILE``, ``remove-group FILE GROUP...``, ``import`` (sub-verbs ``table``,
    ``ags4``, ``gdslab``) and ``export``."""
    p = add_verb(
        subparsers,
        "validate",
        _cmd_validate,
        "validate every tests group of an archive or netCDF file",
        "Validate every tests group of a triaxds archive (or plain netCDF "
        "file); print OK or the violations; exit 2 on violations.",
    )
    p.add_argument("file", type=Path)
    p = add_verb(subparsers, "info", _cmd_info, "summarise an archive (groups, tests, materials, Cu, confinements)")
    p.add_argument("file", type=Path)
    p = add_verb(
        subparsers,
        "remove-group",
        _cmd_remove_group,
        "remove groups from an archive (e.g. one that cannot be read)",
        "Remove the named groups (with the groups under them) from an archive, in one atomic "
        "write; the other groups are kept as they are.  A group that cannot be read is removed without "
        "being read.",
    )
    p.add_argument("file", type=Path)
    p.add_argument("groups", nargs="+", metavar="GROUP", help="group paths, e.g. critical_state fits/csl")
    _register_import(subparsers)
    _register_export(subparsers)


def _register_import(subparsers) -> None:
    """``import table``, ``import ags4`` and ``import gdslab``."""
    imp = add_verb(subparsers, "import", None, "import lab, DEM, AGS4 or GDSLAB files into an archive")
    sub = imp.add_subparsers(dest="import_kind", metavar="KIND", parser_class=type(imp))
    _register_import_table(sub)
    a = add_verb(
        sub, "ags4", _cmd_ags4, "AGS4 file: triaxial summaries (TRIG/TRIT, TREG/TRET) and gradings (GRAG/GRAT)"
    )
    a.add_argument("file", type=Path)
    a.add_argument("--oedometer", action="store_true", help="also read the oedometer tests of CONG/CONS")
    a.add_argument(
        "--on-reversal",
        choices=ON_REVERSAL,
        default="error",
        help="an unloading increment of an oedometer test: error (default) or keep the first loading",
    )
    a.add_argument("--material", type=_nonempty, help="material of the oedometer tests (default: SPEC_DESC)")
    a.add_argument("--cu", type=float, help="coefficient of uniformity of the oedometer tests (default: unknown)")
    _add_output(a)
    g = add_verb(sub, "gdslab", _cmd_gdslab, "GDSLAB-style test exports")
    _metadata_args(g, "GDSLAB export files", cu_required=True)
    g.add_argument("--height-mm", type=float, required=True)
    g.add_argument("--diameter-mm", type=float, required=True)


def _register_import_table(sub) -> None:
    """``import table``: the mapping, units and reading options of text tables, then the cleaning and
    workbook options."""
    t = add_verb(
        sub,
        "table",
        _cmd_table,
        "text tables (delimited or whitespace) and workbooks (.xls, .xlsx, .ods), one test per file",
    )
    _metadata_args(t, "text tables or workbooks (.xls, .xlsx, .ods), one test each")
    t.add_argument(
        "--columns",
        help="FILECOLUMN=name pairs, e.g. eps1=eps_a,q=q,epsv=eps_v (default: the "
        "columns named after schema variables, as triaxds export writes them); names: "
        + "; ".join(f"{k}: {v}" for k, v in INPUT_NAMES.items()).replace("%", "%%"),
    )
    t.add_argument("--units", help="name=unit pairs, e.g. eps_a=%%,q=kPa,eps_v=%%")
    t.add_argument("--test-id", action="append", help="test identifiers (default: file stems)")
    t.add_argument(
        "--delimiter",
        default=None,
        type=_nonempty,
        help="field separator (default: comma, semicolon or whitespace, from the first data line)",
    )
    t.add_argument("--skiprows", type=int, default=None)
    t.add_argument(
        "--extension-positive",
        action="store_true",
        help="the files' strains are extension positive: flip them to compression positive",
    )
    t.add_argument(
        "--back-pressure",
        action="append",
        metavar="KPA",
        help="back pressure subtracted from a pore_pressure column (kPa or with units); one, or one per "
        "file (repeat or comma list: 800,500); default: the pore pressure at the start of shearing",
    )
    _cleaning_args(t)
    _workbook_args(t)


def _cleaning_args(t) -> None:
    """The options of the cleaning step: seating rows, strain units, strain noise and reversals."""
    t.add_argument(
        "--seating-stress",
        type=float,
        default=DEFAULT_SEATING_STRESS,
        metavar="KPA",
        help="compression tests: leading samples loaded below this stress are seating readings, dropped "
        f"and recorded (default {DEFAULT_SEATING_STRESS:g} kPa)",
    )
    t.add_argument(
        "--no-check-strain-units",
        dest="check_strain_units",
        action="store_false",
        help="accept axial strains that look like fractions labelled %% or percent labelled as fractions",
    )
    t.add_argument(
        "--strain-tolerance",
        type=float,
        default=DEFAULT_STRAIN_TOLERANCE,
        metavar="STRAIN",
        help="largest step back of the axial strain read as noise, absolute strain (default 0.001)",
    )
    t.add_argument(
        "--strain-noise",
        choices=STRAIN_NOISE,
        default="drop",
        help="drop the noisy samples (default) or keep them with the strain held",
    )
    t.add_argument(
        "--on-reversal",
        choices=ON_REVERSAL,
        default="error",
        help="a larger step back (unloading): error (default) or keep the first loading branch",
    )


def _workbook_args(t) -> None:
    """The options of workbooks (sheet, header block) and of staged records and drained pore pressures."""
    w = t.add_argument_group("workbooks (.xlsx, .xlsm, .xls, .ods)")
    w.add_argument(
        "--sheet",
        action="append",
        help="sheet to read, by name or 0-based index; one, or one per file (repeat; the same file may be "
        "given once per sheet); default: the sheet whose names row holds the mapped names",
    )
    w.add_argument(
        "--header",
        help="KEY=name pairs: header-block keys and the test keys they give (e0, initial_height, "
        "initial_diameter, Gs, water_content, back_pressure, Cu), e.g. 'void ratio=e0'; default: the keys "
        "recognised by name (e0, Ho, Do, Gs, w0, ...)",
    )
    t.add_argument(
        "--stage-number",
        type=float,
        help="with a column mapped to stage_number: the stage to read (default: the last)",
    )
    t.add_argument(
        "--drained-u-tolerance",
        type=float,
        default=DEFAULT_DRAINED_U_TOLERANCE,
        help="drained tests with a pore pressure column: the largest change of the pore pressure, as a "
        "fraction of the confinement (default %(default)g)",
    )


def _register_export(subparsers) -> None:
    """``export``: CSV, xlsx or AGS4."""
    e = add_verb(
        subparsers,
        "export",
        _cmd_export,
        "export the tests of an archive to CSV, Excel or AGS4",
        "Export the tests groups of an archive: CSV (one file per test in a "
        "folder, or a long table), xlsx (one sheet per group) or AGS4 (TREG/TRET "
        "at failure, CONG/CONS, and the AGS4 summaries 'import ags4' stored); "
        "names and units are written in the file.",
    )
    e.add_argument("archive", type=Path, metavar="ARCHIVE")
    e.add_argument("--format", required=True, choices=["csv", "xlsx", "ags4"])
    e.add_argument(
        "--layout",
        choices=["per-test", "long"],
        default="per-test",
        help="csv: one file per test in the folder -o (default) or one long table -o",
    )
    e.add_argument("--group", action="append", help="tests group to export (repeat; default: every tests group)")
    e.add_argument("--units", help="output units, name=unit pairs converted with pint, e.g. q=MPa,eps_a=%%")
    _add_output(e, "file to write (a folder for csv one file per test)")


__all__ = ["register"]
