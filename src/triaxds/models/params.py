"""Typed, validated model parameters with units and ranges; dict / TOML / JSON round trips.

A parameter set is a frozen dataclass whose fields carry ``units``, ``long_name`` and a valid range in
their metadata (see :func:`param`).  Invalid values raise :class:`~triaxds.exceptions.ModelError`
naming the parameter.  :class:`Parameters` is the base class; :class:`CuParameters` holds Model-Cu's
Table 3 parameters.  Other models subclass :class:`Parameters` the same way.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import tomli_w

from ..equations import GRADING_LAW_NAMES, grading_law
from ..exceptions import ModelError
from ..io.atomic import write_text


def param(
    units: str,
    long_name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    default=dataclasses.MISSING,
    eq: str = "",
):
    """A dataclass field with units, description and valid range ``[lo, hi]`` (``lo_open``: ``lo`` excluded)."""
    meta = {
        "units": units,
        "long_name": long_name,
        "min": lo,
        "max": hi,
        "min_open": lo_open,
        "max_open": hi_open,
        "equation": eq,
    }
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class Parameters:
    """Base class of the model parameter sets: validation, dict, TOML and JSON round trips."""

    model: ClassVar[str] = ""
    #: former names of parameters, accepted when reading a mapping, a parameter file or a preset
    RENAMED: ClassVar[dict[str, str]] = {}
    #: the paper's names of fields that Python cannot spell (``lambda``), used in parameter files and
    #: accepted wherever parameters are read
    SPELLED: ClassVar[dict[str, str]] = {"lam": "lambda"}

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ModelError(f"{self.model} parameter '{f.name}' must be a number, got {str(v)[:40]!r}")
            try:
                v = float(v)
            except OverflowError:  # an integer of hundreds of digits
                raise ModelError(f"{self.model} parameter '{f.name}' is too large ({len(str(v))} digits)") from None
            object.__setattr__(self, f.name, v)
            m = f.metadata
            if not math.isfinite(v):
                raise ModelError(f"{self.model} parameter '{f.name}' is not finite ({v})")
            lo, hi = m.get("min"), m.get("max")
            if lo is not None and (v < lo or (m.get("min_open") and v == lo)):
                raise ModelError(
                    f"{self.model} parameter '{f.name}' = {v:g} {m['units']} is out of range: "
                    f"must be {'>' if m.get('min_open') else '>='} {lo:g}"
                )
            if hi is not None and (v > hi or (m.get("max_open") and v == hi)):
                raise ModelError(
                    f"{self.model} parameter '{f.name}' = {v:g} {m['units']} is out of range: "
                    f"must be {'<' if m.get('max_open') else '<='} {hi:g}"
                )
        self._check()

    def _check(self):
        """Cross-field checks (override)."""

    # ---------------------------------------------------------------- description
    @classmethod
    def spec(cls) -> dict[str, dict]:
        """Field name -> {units, long_name, min, max, ...}."""
        return {f.name: dict(f.metadata) for f in dataclasses.fields(cls)}

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    # ---------------------------------------------------------------- dicts
    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        """Build from a mapping; unknown or missing parameters raise :class:`ModelError`."""
        if isinstance(d, cls):
            return d
        if not isinstance(d, dict):
            raise ModelError(f"{cls.model} parameters must be a mapping, got {type(d).__name__}")
        d = cls.upgrade(d)
        known = set(cls.names())
        unknown = sorted(set(d) - known)
        if unknown:
            raise ModelError(f"unknown {cls.model} parameter(s) {unknown} (known: {sorted(known)})")
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in d and f.default is dataclasses.MISSING]
        if missing:
            raise ModelError(f"missing {cls.model} parameter(s) {missing}")
        return cls(**{k: v for k, v in d.items()})

    @classmethod
    def upgrade(cls, d: dict[str, Any]) -> dict[str, Any]:
        """``d`` with former parameter names (:data:`RENAMED`) replaced by the current ones; a mapping that
        gives both spellings of one parameter raises :class:`ModelError`."""
        out = dict(d)
        for old, new in [(v, k) for k, v in cls.SPELLED.items() if k in cls.names()] + list(cls.RENAMED.items()):
            if old in out:
                if new in out:
                    raise ModelError(f"{cls.model} parameters give both {old!r} (its former name) and {new!r}")
                out[new] = out.pop(old)
        return out

    def to_dict(self) -> dict[str, float]:
        """Parameters as a plain dict (parameters that are not set are left out)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    def replace(self, **changes):
        """A copy with some parameters changed (validated)."""
        changes = self.upgrade(changes)
        unknown = sorted(set(changes) - set(self.names()))
        if unknown:
            raise ModelError(f"unknown {self.model} parameter(s) {unknown}")
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------- files
    @classmethod
    def spelled(cls, name: str) -> str:
        """The name of parameter ``name`` in files and reports (``lam`` -> ``lambda``, the paper's)."""
        return cls.SPELLED.get(name, name)

    def _document(self) -> dict:
        """``model``, ``[parameters]`` and ``[units]`` of a parameter file, with the paper's names."""
        values = self.to_dict()
        spec = self.spec()
        return {
            "model": self.model,
            "parameters": {self.spelled(k): v for k, v in values.items()},
            "units": {self.spelled(k): spec[k]["units"] for k in values},
        }

    def _emit(self, text: str, path) -> str:
        if path is not None:
            write_text(path, text)
        return text

    def to_toml(self, path=None) -> str:
        """TOML text ``[parameters]`` (with a ``[units]`` table); written to ``path`` (atomically) when given."""
        return self._emit(tomli_w.dumps(self._document()), path)

    @classmethod
    def from_toml(cls, path_or_text):
        """Read parameters written by :meth:`to_toml` (a path or TOML text)."""
        return cls._from_file(path_or_text, ".toml")

    def to_json(self, path=None) -> str:
        """JSON text of the same document as :meth:`to_toml`; written to ``path`` (atomically) when given."""
        return self._emit(json.dumps(self._document(), indent=2), path)

    @classmethod
    def from_json(cls, path_or_text):
        """Read parameters written by :meth:`to_json` (a path or JSON text)."""
        return cls._from_file(path_or_text, ".json")

    @classmethod
    def _from_file(cls, path_or_text, suffix: str):
        """Parameters from a parameter file or its text in the format of ``suffix`` (:data:`_FORMATS`)."""
        loads, error, what = _FORMATS[suffix]
        text, where = _read_text(path_or_text, suffix)
        try:
            doc = loads(text)
        except error as exc:
            raise ModelError(f"{where}: not valid {what} ({exc})") from None
        return cls._from_doc(doc, where)

    @classmethod
    def _from_doc(cls, doc, where):
        if not isinstance(doc, dict):
            raise ModelError(f"{where}: expected a table of parameters")
        if "model" in doc and doc["model"] != cls.model:
            raise ModelError(f"{where}: parameters are for {doc['model']!r}, not {cls.model!r}")
        params = doc.get("parameters", doc)
        try:
            return cls.from_dict(dict(params))
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None


#: parameter file formats: suffix -> (parser of the text, its error, the format's name)
_FORMATS: dict[str, tuple[Callable[[str], Any], type[Exception], str]] = {
    ".toml": (tomllib.loads, tomllib.TOMLDecodeError, "TOML"),
    ".json": (json.loads, json.JSONDecodeError, "JSON"),
}


def _read_text(path_or_text, suffix):
    if isinstance(path_or_text, Path) or (
        isinstance(path_or_text, str) and "\n" not in path_or_text and str(path_or_text).endswith(suffix)
    ):
        p = Path(path_or_text)
        if not p.is_file():
            raise ModelError(f"{p}: parameter file not found")
        try:
            return p.read_text(encoding="utf-8"), str(p)
        except UnicodeDecodeError:  # a binary file given as parameters
            raise ModelError(f"{p}: not a UTF-8 text file ({suffix.lstrip('.').upper()} expected)") from None
    return str(path_or_text), "<text>"


#: the coefficients of the grading law (Eq. 4): name -> (long_name, min, max, min excluded, equation)
GRADING_LAW_PARAMS: dict[str, tuple[str, float, float, bool, str]] = {
    "a_e": ("e_ref grading law a_e,ref", 0.0, 5.0, True, "Eq. 4a"),
    "b_e": ("e_ref grading law b_e,ref", -5.0, 5.0, False, "Eq. 4a"),
    "c_e": ("e_ref grading law c_e,ref", 0.0, 100.0, False, "Eq. 4a"),
    "a_lambda": ("lambda grading law a_lambda", -1.0, 2.0, False, "Eq. 4b"),
    "b_lambda": ("lambda grading law b_lambda", -2.0, 2.0, False, "Eq. 4b"),
    "c_lambda": ("lambda grading law c_lambda", 0.0, 100.0, False, "Eq. 4b"),
}


def grading_law_param(name: str, *, source: str = ""):
    """The optional field (default None) of the grading-law coefficient ``name`` of Eq. 4 [1], with its long
    name and range from :data:`GRADING_LAW_PARAMS`; ``source`` prefixes its equation (``"paper "``: a model
    that is not the paper's cites "paper Eq. 4a")."""
    long_name, lo, hi, lo_open, eq = GRADING_LAW_PARAMS[name]
    return param("1", long_name, lo, hi, lo_open=lo_open, default=None, eq=source + eq)


@dataclasses.dataclass(frozen=True)
class CuParameters(Parameters):
    """Model-Cu parameters (Table 3 of the paper).

    Either the six grading-law coefficients (Eq. 4, for any Cu) or, for a single-grading material,
    ``e_ref`` and ``lam`` directly (Eq. 3).  ``G0`` and ``K0`` are dimensionless (docs/science.md, "Model-Cu").
    """

    model: ClassVar[str] = "Model-Cu"

    phi_mu: float = param(
        "degree", "intergranular (critical-state) friction angle", 0.0, 60.0, lo_open=True, eq="Eqs. 11-12"
    )
    G0: float = param("1", "shear modulus constant", 0.0, 1e5, lo_open=True, eq="Eq. 6")
    K0: float = param("1", "bulk modulus constant", 0.0, 1e5, lo_open=True, eq="Eq. 7")
    n: float = param("1", "elastic pressure exponent", 0.0, 1.0, eq="Eqs. 6-7")
    G_p: float = param(
        "1", "plastic hardening constant (initial slope of eta - eps_d^p)", 0.0, 10.0, lo_open=True, eq="Eq. 9"
    )
    D: float = param("1", "dilatancy constant", 0.0, 10.0, eq="Eq. 10")
    a_e: float | None = grading_law_param("a_e")
    b_e: float | None = grading_law_param("b_e")
    c_e: float | None = grading_law_param("c_e")
    a_lambda: float | None = grading_law_param("a_lambda")
    b_lambda: float | None = grading_law_param("b_lambda")
    c_lambda: float | None = grading_law_param("c_lambda")
    e_ref: float | None = param(
        "1", "CSL reference void ratio (single grading)", 0.0, 5.0, lo_open=True, default=None, eq="Eq. 3"
    )
    lam: float | None = param("1", "CSL slope lambda (single grading)", 0.0, 2.0, default=None, eq="Eq. 3")

    def _check(self):
        g = [getattr(self, k) is not None for k in GRADING_LAW_NAMES]
        direct = [self.e_ref is not None, self.lam is not None]
        if any(direct) and any(g):
            raise ModelError(
                "Model-Cu parameters: give either the grading law (a_e, b_e, c_e, a_lambda, b_lambda, "
                "c_lambda) or e_ref and lam, not both"
            )
        if any(direct) and not all(direct):
            raise ModelError(
                f"Model-Cu parameters: '{'lam' if self.e_ref is not None else 'e_ref'}' is missing "
                "(e_ref and lam go together)"
            )
        if not any(direct) and not all(g):
            missing = [k for k, ok in zip(GRADING_LAW_NAMES, g) if not ok]
            raise ModelError(f"missing Model-Cu parameter(s) {missing} (or give e_ref and lam)")

    @property
    def uses_grading_law(self) -> bool:
        return self.e_ref is None

    def csl(self, cu):
        """``(e_ref, lambda)`` for a coefficient of uniformity (Eq. 4, or the direct values)."""
        if not self.uses_grading_law:
            return self.e_ref, self.lam
        return (
            grading_law(cu, self.a_e, self.b_e, self.c_e),
            grading_law(cu, self.a_lambda, self.b_lambda, self.c_lambda),
        )


__all__ = ["GRADING_LAW_PARAMS", "CuParameters", "Parameters", "grading_law_param", "param"]
