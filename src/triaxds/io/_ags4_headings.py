"""The AGS4 headings triaxds reads and writes: one declarative table for :mod:`triaxds.io.ags4` (the reader)
and :mod:`triaxds.io.export` (:func:`~triaxds.io.export.to_ags4`, the writer).

Each :class:`Heading` says which variable a heading is read into, what kind of quantity it holds (which
fixes the unit it is converted to, the dimension its UNIT must have, the unit and decimals written
back), the ``--units`` variable of the export that sets its unit, and for a TRET field the state of a
triaxial test at failure that the export writes there.  The ``long_name`` (and fixed ``units``) of every
variable the reader writes is the registry's (``data_schema/triaxds-1.1-groups.json``, section ``ags4``):
:func:`ags4_attrs`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from pathlib import Path

from .. import schema
from .._optional import require

#: the AGS4 key fields of a specimen, in their order
KEYS = ("LOCA_ID", "SAMP_TOP", "SAMP_REF", "SAMP_TYPE", "SAMP_ID", "SPEC_REF", "SPEC_DPTH")
#: key fields that are depths [m]
DEPTH_KEYS = ("SAMP_TOP", "SPEC_DPTH")
#: node of :func:`~triaxds.io.ags4.read_ags4` of each AGS4 group
NODE_OF_GROUP = {
    "TRIG": "triaxial_total",
    "TRIT": "triaxial_total",
    "TREG": "triaxial_effective",
    "TRET": "triaxial_effective",
    "GRAG": "grading",
    "GRAT": "grading",
    "CONG": "oedometer",
    "CONS": "oedometer",
}


@dataclasses.dataclass(frozen=True)
class Kind:
    """What a kind of quantity means for its unit.

    Attributes
    ----------
    target : str or None
        The unit (pint spelling) the reader converts to; None: the value is kept in the file's unit.
    written : str or None
        The ``units`` attribute of the converted values (``%`` for pint's ``percent``).
    dimension : str or None
        The pint dimensionality the file's unit must have (None: not checked).
    ags_unit : str
        The unit the export writes by default, as AGS4 spells it (``%`` for a strain).
    resolution : float or None
        The resolution the export keeps, in ``target`` units (sets the decimals of its TYPE).
    """

    target: str | None
    written: str | None
    dimension: str | None = None
    ags_unit: str = ""
    resolution: float | None = None


KINDS: dict[str, Kind] = {
    "stress": Kind("kPa", "kPa", "[pressure]", "kPa", 0.01),
    "strain": Kind("1", "1", None, "%", 1e-6),
    "length": Kind("mm", "mm", "[length]", "mm"),
    "angle": Kind("degree", "degree", None, "deg"),
    "fraction%": Kind("percent", "%", None, "%"),
    "density": Kind(None, None, "[mass] / [length] ** 3"),
    "ratio": Kind(None, None, None, "", 1e-4),
    "rate": Kind(None, None),
    "text": Kind(None, None),
}


@dataclasses.dataclass(frozen=True)
class Heading:
    """One AGS4 heading.

    Attributes
    ----------
    heading : str
        The AGS4 heading (``TRET_DEVF``).
    variable : str
        The variable :func:`~triaxds.io.ags4.read_ags4` writes it into.
    kind : str
        A key of :data:`KINDS` (``text`` for a text field).
    option : str or None
        The variable of the export's ``units`` option that sets its unit (``q`` for the deviator stresses).
    failure : str or None
        The state of a triaxial test at failure the export writes there (TRET fields).
    """

    heading: str
    variable: str
    kind: str
    option: str | None = None
    failure: str | None = None

    @property
    def group(self) -> str:
        """The AGS4 group of the heading (``TRET``)."""
        return self.heading.split("_")[0]


_H = Heading


def _test_description(general: str) -> tuple[Heading, ...]:
    """The type, condition and method of a triaxial test, which TRIG and TREG both give."""
    return (
        _H(f"{general}_TYPE", "test_type", "text"),
        _H(f"{general}_COND", "condition", "text"),
        _H(f"{general}_METH", "method", "text"),
    )


def _specimen(results: str, length: str) -> tuple[Heading, ...]:
    """The specimen's size, water contents and densities, which TRIT and TRET both give (its length as
    ``TRIT_SLEN``, ``TRET_LEN``)."""
    return (
        _H(f"{results}_SDIA", "diameter", "length"),
        _H(f"{results}_{length}", "length", "length"),
        _H(f"{results}_IMC", "initial_water_content", "fraction%"),
        _H(f"{results}_FMC", "final_water_content", "fraction%"),
        _H(f"{results}_BDEN", "bulk_density", "density"),
        _H(f"{results}_DDEN", "dry_density", "density"),
    )


#: every heading triaxds reads or writes
HEADINGS: tuple[Heading, ...] = (
    # total-stress triaxial tests (UU): TRIG, TRIT
    *_test_description("TRIG"),
    *_specimen("TRIT", "SLEN"),
    _H("TRIT_CELL", "cell_pressure", "stress", option="u"),
    _H("TRIT_DEVF", "q", "stress", option="q"),
    _H("TRIT_STRN", "eps_a", "strain", option="eps_a"),
    _H("TRIT_CU", "cu", "stress"),
    _H("TRIT_MODE", "failure_mode", "text"),
    # effective-stress triaxial tests (CU, CD): TREG, TRET
    *_test_description("TREG"),
    _H("TREG_FCR", "failure_criterion", "text"),
    _H("TREG_COH", "cohesion", "stress"),
    _H("TREG_PHI", "phi", "angle"),
    *_specimen("TRET", "LEN"),
    _H("TRET_CONP", "consolidation_stress", "stress", option="p", failure="confinement"),
    _H("TRET_CELL", "cell_pressure", "stress", option="u", failure="cell_pressure"),
    _H("TRET_PWPI", "pore_pressure_initial", "stress", option="u", failure="back_pressure"),
    _H("TRET_BACK", "back_pressure", "stress", option="u", failure="back_pressure"),
    _H("TRET_STRR", "strain_rate", "rate"),
    _H("TRET_STRN", "eps_a", "strain", option="eps_a", failure="eps_a"),
    _H("TRET_DEVF", "q", "stress", option="q", failure="q"),
    _H("TRET_PWPF", "pore_pressure", "stress", option="u", failure="pore_pressure"),
    _H("TRET_STV", "eps_v", "strain", option="eps_v", failure="eps_v"),
    _H("TRET_VERT", "consolidation_axial_strain", "strain"),
    _H("TRET_VOLM", "consolidation_volumetric_strain", "strain"),
    _H("TRET_IVR", "initial_void_ratio", "ratio", failure="e0"),
    _H("TRET_CVP", "consolidation_vertical_stress", "stress"),
    _H("TRET_CRP", "consolidation_radial_stress", "stress"),
    _H("TRET_MODE", "failure_mode", "text"),
    _H("TRET_CONS", "consolidation", "text"),
    _H("TRET_DRN", "drainage_condition", "text"),
    # particle-size distributions: GRAG, GRAT
    _H("GRAG_UC", "Cu_reported", "ratio"),
    _H("GRAG_D60", "d60_reported", "length"),
    _H("GRAG_D30", "d30_reported", "length"),
    _H("GRAT_SIZE", "size", "length"),
    _H("GRAT_PERP", "passing", "strain"),
    # oedometer tests: CONG, CONS
    _H("CONG_IVR", "e0", "ratio"),
    _H("CONG_SDIA", "diameter", "length"),
    _H("CONG_HIGT", "height", "length"),
    _H("CONG_TYPE", "ags_test_type", "text"),
    _H("CONS_INCF", "sigma_a", "stress", option="sigma_a"),
    _H("CONS_INCE", "e", "ratio"),
    _H("CONS_IVR", "e", "ratio"),
    # the specimen's description, in the general group of a test (TRIG, TREG, CONG)
    _H("SPEC_DESC", "description", "text"),
)
#: the table by heading
BY_HEADING: dict[str, Heading] = {h.heading: h for h in HEADINGS}
#: numeric headings -> their entry
NUMERIC: dict[str, Heading] = {h.heading: h for h in HEADINGS if h.kind != "text"}
#: text headings -> the variable they are read into
TEXT: dict[str, str] = {h.heading: h.variable for h in HEADINGS if h.kind == "text"}
#: TRET headings the export writes from a triaxial test at failure
FAILURE: dict[str, Heading] = {h.heading: h for h in HEADINGS if h.failure is not None}


def unit_options() -> dict[str, tuple[str, ...]]:
    """``{variable of the export's units option: the headings whose unit it sets}``."""
    out: dict[str, tuple[str, ...]] = {}
    for h in HEADINGS:
        if h.option is not None:
            out[h.option] = (*out.get(h.option, ()), h.heading)
    return out


#: AGS4's spelling of the units triaxds writes (``-`` for a dimensionless value)
AGS_SPELLING = {"percent": "%", "1": "-", "degree": "deg", "percent/hour": "%/hr"}


def ags_unit(unit: str) -> str:
    """A unit as AGS4 spells it (``%``, ``kPa``, ``deg``, ``%/hr``; ``-`` for a dimensionless one)."""
    return AGS_SPELLING.get(unit, unit)


def ags4_attrs(node: str, name: str) -> dict[str, str]:
    """``long_name`` (and ``units`` where the registry fixes it) of a variable the AGS4 reader writes.

    Parameters
    ----------
    node : str
        ``triaxial_total``, ``triaxial_effective``, ``grading`` or ``oedometer``.
    name : str
        The variable.

    Returns
    -------
    dict
        From the registry section ``ags4`` of ``data_schema/triaxds-1.1-groups.json``.
    """
    return _cf(schema.load_group_registry()["ags4"]["nodes"][node]["variables"][name])


def node_variables(node: str) -> list[str]:
    """The variables the registry lists for a node of the AGS4 reader (beyond the AGS4 keys)."""
    return list(schema.load_group_registry()["ags4"]["nodes"][node]["variables"])


def key_attrs(key: str) -> dict[str, str]:
    """``long_name`` (and ``units`` [m] of a depth) of the coordinate of an AGS4 key (``LOCA_ID`` ...)."""
    return _cf(schema.load_group_registry()["ags4"]["keys"][key.lower()])


def _cf(spec: dict) -> dict[str, str]:
    attrs = {"long_name": spec["long_name"]}
    if spec.get("units") is not None:
        attrs["units"] = spec["units"]
    return attrs


@functools.cache
def dictionary(group: str) -> dict[str, tuple[str, str]]:
    """``{heading: (unit, type)}`` of a group in the AGS4 standard dictionary v4.1.1, in its order."""
    AGS4 = require("python_ags4.AGS4", "reading AGS4 files")
    f = Path(str(AGS4.__file__)).with_name("Standard_dictionary_v4_1_1.ags")
    with contextlib.redirect_stdout(io.StringIO()):  # python-ags4 prints notes
        tables, _ = AGS4.AGS4_to_dataframe(str(f))
    d = tables["DICT"]
    d = d[(d["DICT_GRP"] == group) & (d["DICT_TYPE"] == "HEADING")]
    return {h: (str(u), str(t)) for h, u, t in zip(d["DICT_HDNG"], d["DICT_UNIT"], d["DICT_DTYP"])}
