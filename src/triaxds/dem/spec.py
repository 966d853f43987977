"""TestSpec: a DEM specimen and triaxial test specification (TOML-loadable, hashable for caching).

Defaults follow the paper (Li et al. 2015, Tables 1-2; docs/dem.md): spheres of up to 8 cm, linear
contacts, sphere kn = 1.5e8 N/m and ks = 1.0e8 N/m, friction 0.5, density 2,630 kg/m^3, frictionless
walls kn = ks = 1.5e7 N/m, local damping 0.628 (on the fluctuation about the affine field during
shearing), zero gravity, isotropic 15 kPa with a reduced friction mu_ini tuned so that e = e0 after
consolidation to 500 kPa, drained shearing at 2 %/s capped by an inertial number.  Lengths in metres,
stresses in kPa, strain as a fraction.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import tomli_w
from scipy.optimize import brentq

from .. import grading as _grading
from ..exceptions import DEMError

#: mu_ini of the paper for e0 = 0.687 at 500 kPa (section "Isotropic Compression Stage")
PAPER_MU_INI = {1.0: 0.0265, 1.2: 0.0375, 1.4: 0.085, 1.6: 0.14, 1.8: 0.291}

#: Table 1 of the paper: nominal Cu -> (void ratio at generation, box [cm], number of spheres).  The table
#: gives the specimen size in cm^3: boxes of 96 x 192 x 96 cm hold 3,588 spheres of 8 cm at e = 0.835
#: (docs/dem.md gives the other evidence for centimetre spheres: the paper's relative overlaps and the
#: slope of its CSL need contacts as soft, relative to p d, as Table 2's stiffness on 8 cm spheres)
TABLE1 = {
    1.0: (0.835, (96, 192, 96), 3588),
    1.2: (0.835, (96, 192, 96), 4633),
    1.4: (0.835, (88, 176, 88), 5433),
    1.6: (0.835, (80, 160, 80), 5274),
    1.8: (0.835, (80, 160, 80), 8170),
    3.6: (0.667, (48, 96, 48), 28676),
    6.0: (0.667, (36, 72, 36), 28196),
}
#: maximum sphere size of the paper's specimens [m] (the Cu = 1.0 specimen: 3,588 spheres of 8 cm fill
#: Table 1's box at e = 0.835)
PAPER_D_MAX = 0.08

#: the engine never comes from a specification file (issue 13): $TRIAXDS_YADE or ``--yade`` instead
ENGINE_ENV = "TRIAXDS_YADE"
#: version of the engine records (part of every cache key: runs of another version are not reused)
RECORDS_VERSION = 3
#: fields that do not change the result (left out of the cache key)
_NOT_HASHED = ("timeout_s", "label", "max_iterations")
#: fields that only concern the test stage (left out of the preparation key)
_TEST_ONLY = (
    "confinement",
    "drainage",
    "eps_max",
    "record_interval",
    "strain_rate",
    "inertial_number_max",
    "check_period",
    "consolidation_extra_iter",
    "shear_damping",
    "damping_mode",
    "lateral_rate_factor",
    "rate_ramp_iter",
    "interior_interval",
)
BOUNDARIES = ("walls", "periodic")
DAMPING_MODES = ("absolute", "fluctuation")
#: fields that a specification must set: a spec names what it runs (no silent default specimen)
REQUIRED = ("Cu", "n_particles")
#: spheres a specimen may have: fewer give no packing; more than 10^7 would not fit this machine's memory
#: (YADE holds about 1 kB a sphere) and would run for months on one core
MIN_PARTICLES, MAX_PARTICLES = 10, 10_000_000


@dataclasses.dataclass(frozen=True)
class TestSpec:
    """One DEM specimen + drained triaxial test.

    Grading: truncated Talbot law (:func:`triaxds.grading.talbot_diameters`) with exponent ``alpha`` (None: from the
    nominal ``Cu`` by Eq. 2), maximum size ``d_max`` [m] and truncation ``d_min`` [m] (None: cut the
    finest ``mass_cut`` of the Talbot mass, no finer than ``d_max / ratio_max``; :func:`table1_specimen`
    gives the paper's).  The dataset's ``Cu`` coordinate is the *nominal* Cu (as the paper keys its
    specimens); the measured d60/d10 of the generated spheres is the per-test ``Cu_measured``.
    ``mass_scaling_d`` [m] > 0 makes every sphere at least as heavy as a sphere of that diameter
    (density scaling of the fines, changes the time step only; reported in the attrs).

    Boundary: ``"walls"`` (the paper's six frictionless walls) or ``"periodic"`` (a periodic cell,
    YADE's PeriTriaxController; no wall layers).  Damping: ``local_damping`` (Cundall's local damping,
    0.628 in the paper) during the preparation and consolidation, ``shear_damping`` (None: the same)
    during shearing, applied to the absolute velocity (``damping_mode = "absolute"``, YADE's behaviour in
    a wall box) or to the fluctuation about the affine field of the deformation (``"fluctuation"``;
    always so in the periodic cell).  See docs/dem.md for the study that chose the campaign settings.
    ``max_iterations`` bounds the engine iterations of one engine call (a deterministic limit);
    ``timeout_s`` is the wall-clock backstop of the parent.
    """

    __test__ = False  # not a pytest class

    Cu: float = 1.0
    alpha: float | None = None
    d_max: float = PAPER_D_MAX
    d_min: float | None = None
    mass_cut: float = 0.02
    ratio_max: float = 6.0
    n_particles: int = 1000
    e_generation: float | None = 1.0  # None: Table 1 (0.835 for Cu < 2, else 0.667); looser for small boxes
    seed: int = 1
    boundary: str = "walls"
    # contact model, Table 2 (entity stiffnesses; contact stiffness = series combination as in PFC3D)
    kn: float = 1.5e8
    ks: float = 1.0e8
    friction: float = 0.5
    density: float = 2630.0
    kn_wall: float = 1.5e7
    ks_wall: float = 1.5e7
    local_damping: float = 0.628
    shear_damping: float | None = None
    damping_mode: str = "fluctuation"
    mass_scaling_d: float = 0.0
    prep_stiffness_factor: float = 0.01  # contact stiffness factor during the 15 kPa mu_ini stage
    # preparation
    e0: float | None = 0.687
    e0_tol: float = 0.002
    mu_ini: float | None = None  # starting guess (None: the paper's value, interpolated in Cu)
    mu_ini_max: float = 0.5
    mu_ini_min: float = 1.0e-4
    p_initial: float = 15.0
    calibration_pressure: float = 500.0
    max_calibration_trials: int = 6
    # test
    confinement: float = 500.0
    drainage: str = "drained"
    eps_max: float = 0.30
    record_interval: float = 0.0025
    strain_rate: float | None = 0.02  # [1/s]; None: set by inertial_number_max alone
    inertial_number_max: float = 8.0e-4
    # numerics
    unbalanced_tol: float = 1.0e-3
    calibration_unbalanced_tol: float = 1.0e-2  # 15 kPa stages and the calibration consolidation
    stress_tol: float = 0.01
    timestep_safety: float = 0.8
    max_vel: float = 1.0
    stress_damping: float = 0.25
    consolidation_strain_rate: float = 2.0  # [1/s] periodic cell: cap of the isotropic servo
    lateral_rate_factor: float = 10.0  # periodic cell: cap of the lateral servo rate / axial rate
    #: periodic cell: iterations over which the axial strain rate rises linearly from 0 to its value at the
    #: start of shearing (0: at once), so that the lateral servo meets no step.  Measured on 250-sphere
    #: cells (seeds 3 and 4, 200 kPa): the lateral stress stays within 2.3-3.0 % of the confinement at every
    #: record with or without the ramp; the 12 % once reported was a first record taken 50 iterations late
    rate_ramp_iter: int = 500
    check_period: int = 50
    interior_interval: float = 0.025  # axial strain between two interior void-ratio measurements (0: none)
    max_iter_equilibrium: int = 3_000_000
    #: after reaching calibration_unbalanced_tol at the test pressure, at most this many more iterations
    #: towards unbalanced_tol before shearing (the ratio reached is recorded)
    consolidation_extra_iter: int = 20_000
    max_iterations: int = 100_000_000
    timeout_s: float = 3600.0
    label: str = ""

    def __post_init__(self):
        _check_types(self)
        # the checks in the order a reader meets the fields: choices, grading, loading, numerics
        _check_choices(self)
        _check_specimen(self)
        _check_loading(self)
        _check_numerics(self)

    # ------------------------------------------------------------------ derived grading
    @property
    def alpha_used(self) -> float:
        return self.alpha if self.alpha is not None else _grading.alpha_from_cu(self.Cu)

    @property
    def d_min_used(self) -> float:
        if self.d_min is not None:
            return float(self.d_min)
        return _grading.truncation_size(self.alpha_used, self.d_max, self.mass_cut, self.ratio_max)

    @property
    def e_generation_used(self) -> float:
        if self.e_generation is not None:
            return self.e_generation
        return 0.835 if self.Cu < 2.0 else 0.667

    @property
    def mu_ini_guess(self) -> float:
        if self.mu_ini is not None:
            return self.mu_ini
        cus = sorted(PAPER_MU_INI)
        if self.Cu > cus[-1]:
            return self.mu_ini_max
        return float(np.interp(self.Cu, cus, [PAPER_MU_INI[c] for c in cus]))

    def diameters(self) -> np.ndarray:
        """The sphere diameters [m] of the specimen, largest first."""
        return _grading.talbot_diameters(self.n_particles, self.alpha_used, self.d_max, self.d_min_used)

    def grading_summary(self) -> dict:
        d = self.diameters()
        d50 = _grading.sphere_size(d, 0.5)
        m = d**3
        rho = self.density * np.where(
            (self.mass_scaling_d > 0) & (d < self.mass_scaling_d), (self.mass_scaling_d / d) ** 3, 1.0
        )
        vs = float(np.sum(np.pi / 6 * m))
        lx = (vs * (1.0 + self.e_generation_used) / (1.0 if self.boundary == "periodic" else 2.0)) ** (1.0 / 3.0)
        box = [lx, lx, lx] if self.boundary == "periodic" else [lx, 2 * lx, lx]
        return {
            "Cu_nominal": self.Cu,
            "alpha": self.alpha_used,
            "d_max": self.d_max,
            "d_min": self.d_min_used,
            "Cu_measured": _grading.sphere_cu(d),
            "d10": _grading.sphere_size(d, 0.1),
            "d50": d50,
            "d60": _grading.sphere_size(d, 0.6),
            "rho_eff": float(np.sum(rho * m) / np.sum(m)),
            "solid_volume": vs,
            "box_generation": box,
        }

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, *, where: str = "TestSpec") -> TestSpec:
        """A TestSpec from a mapping of its fields (TOML: the string "none" stands for None)."""
        if "yade" in d:
            raise DEMError(
                f"{where}: field 'yade' is not allowed in a specification: the DEM engine comes "
                f"from ${ENGINE_ENV} or the command line (--yade), never from a data file"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise DEMError(f"{where}: unknown field(s) {bad}")
        # TOML has no null: the string "none" stands for None (e.g. strain_rate = "none": the rate is set
        # by the inertial-number cap alone; e0 = "none": keep the packing as prepared)
        d = {k: (None if isinstance(v, str) and v.lower() == "none" and k in _OPTIONAL else v) for k, v in d.items()}
        try:
            return cls(**d)
        except DEMError as exc:
            raise DEMError(f"{where}: {exc}" if where != "TestSpec" else str(exc)) from None

    @classmethod
    def from_toml(cls, path) -> TestSpec:
        """The TestSpec of a TOML file's ``[test]`` table; ``Cu`` and ``n_particles`` must be given."""
        data = _read_toml(path)
        if not isinstance(data.get("test"), dict):
            raise DEMError(
                f"{path}: a DEM specification needs a [test] table naming at least "
                f"{', '.join(REQUIRED)} (nothing is run from defaults alone)"
            )
        table = data["test"]
        missing = [k for k in REQUIRED if k not in table]
        if missing:
            raise DEMError(f"{path}: [test] must set {', '.join(missing)} (a specification names what it runs)")
        return cls.from_dict(table, where=f"{path}: [test]")

    def to_toml(self) -> str:
        return tomli_w.dumps({"test": {k: ("none" if v is None else v) for k, v in self.to_dict().items()}})

    def replace(self, **kw) -> TestSpec:
        return dataclasses.replace(self, **kw)

    def _key(self, drop) -> str:
        d = {k: v for k, v in self.to_dict().items() if k not in drop}
        d["_records_version"] = RECORDS_VERSION
        # floats through repr so 500 and 500.0 hash alike
        canon = json.dumps(
            {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v) for k, v in d.items()},
            sort_keys=True,
        )
        return hashlib.sha256(canon.encode()).hexdigest()[:16]

    def cache_key(self) -> str:
        """Stable hash of everything that changes the result (not timeouts, iteration limits or label)."""
        return self._key(_NOT_HASHED)

    def preparation_key(self) -> str:
        """Hash of the specimen preparation alone (shared by tests at other confinements)."""
        return self._key(_NOT_HASHED + _TEST_ONLY)

    def test_id(self) -> str:
        b = "" if self.boundary == "walls" else "_peri"
        return f"DEM_Cu{self.Cu:g}_p{self.confinement:g}_s{self.seed}{b}"


def _field_types() -> dict:
    """Field name -> (accepted python types, optional?) from the dataclass annotations."""
    out = {}
    for f in dataclasses.fields(TestSpec):
        ann = str(f.type)
        opt = "None" in ann
        base = ann.replace("| None", "").strip()
        out[f.name] = ({"float": (int, float), "int": (int,), "str": (str,)}[base], opt, base)
    return out


def _check_choices(spec: TestSpec) -> None:
    """Refuse a drainage, boundary or damping mode the engine script does not implement."""
    if spec.drainage != "drained":
        raise DEMError(f"TestSpec.drainage: only 'drained' is implemented, got {spec.drainage!r}")
    if spec.boundary not in BOUNDARIES:
        raise DEMError(f"TestSpec.boundary: one of {BOUNDARIES}, got {spec.boundary!r}")
    if spec.damping_mode not in DAMPING_MODES:
        raise DEMError(f"TestSpec.damping_mode: one of {DAMPING_MODES}, got {spec.damping_mode!r}")


def _check_specimen(spec: TestSpec) -> None:
    """Refuse a grading (Cu, sphere sizes [m], mass scaling [m]) or a sphere count no specimen can have."""
    if not spec.Cu >= 1.0 or not math.isfinite(spec.Cu):
        raise DEMError(f"TestSpec.Cu: must be a finite number >= 1, got {spec.Cu}")
    if not MIN_PARTICLES <= spec.n_particles <= MAX_PARTICLES:
        raise DEMError(
            f"TestSpec.n_particles: need {MIN_PARTICLES} to {MAX_PARTICLES:,} spheres, got {spec.n_particles:,}"
        )
    for name in ("d_max", "d_min"):
        v = getattr(spec, name, None)
        if v is not None and not 0.0 < float(v) < math.inf:
            raise DEMError(f"TestSpec.{name}: a sphere diameter must be finite and > 0 m, got {v}")
    if not 0.0 <= spec.mass_scaling_d < math.inf:
        raise DEMError(f"TestSpec.mass_scaling_d: must be finite and >= 0 m (0: off), got {spec.mass_scaling_d}")


def _check_loading(spec: TestSpec) -> None:
    """Refuse a strain range (fraction), pressures [kPa] or a record interval that make no test."""
    if not 0 < spec.eps_max < 0.6:
        raise DEMError(f"TestSpec.eps_max: must be in (0, 0.6), got {spec.eps_max}")
    if not (0 < spec.confinement < math.inf and 0 < spec.p_initial < math.inf):
        raise DEMError("TestSpec.confinement / p_initial: must be finite and > 0 kPa")
    if not 0 < spec.record_interval <= spec.eps_max:
        raise DEMError("TestSpec.record_interval: must be > 0 and at most eps_max")


def _check_numerics(spec: TestSpec) -> None:
    """Refuse damping, mu_ini bounds and iteration limits outside their ranges."""
    for name in ("local_damping", "shear_damping"):
        v = getattr(spec, name)
        if v is not None and not 0.0 <= v < 1.0:
            raise DEMError(f"TestSpec.{name}: local damping must be in [0, 1), got {v}")
    if not 0.0 <= spec.mu_ini_min <= spec.mu_ini_max:
        raise DEMError("TestSpec.mu_ini_min / mu_ini_max: need 0 <= mu_ini_min <= mu_ini_max")
    if spec.max_iterations < 1:
        raise DEMError("TestSpec.max_iterations: must be >= 1")
    if spec.rate_ramp_iter < 0:
        raise DEMError(f"TestSpec.rate_ramp_iter: must be >= 0 iterations, got {spec.rate_ramp_iter}")


def _check_types(spec) -> None:
    for name, (types, opt, base) in _FIELD_TYPES.items():
        v = getattr(spec, name)
        if v is None and opt:
            continue
        if isinstance(v, bool) or not isinstance(v, types):
            what = base + (' or "none"' if opt else "")
            raise DEMError(f"TestSpec.{name}: expected {what}, got {v!r}")
        if base == "float" and not math.isfinite(v) and name not in ("timeout_s",):
            raise DEMError(f"TestSpec.{name}: must be finite, got {v!r}")


_FIELD_TYPES = _field_types()
_OPTIONAL = {k for k, (_, opt, _) in _FIELD_TYPES.items() if opt}


def table1_specimen(cu: float, scale: float = 1.0, d_max: float = PAPER_D_MAX) -> dict:
    """The paper's specimen of nominal ``cu`` (Table 1) as TestSpec fields.

    Table 1 gives, per grading, the number of spheres N, the box and the void ratio at generation;
    with d_max = 8 cm (the Cu = 1.0 specimen) the truncation d_min is the size at which N spheres of
    the truncated Talbot grading fill the box at that void ratio:
    sum(pi d_i^3 / 6) = V_box / (1 + e_generation).  This gives d_max/d_min = 13.6 and 15.9 (measured
    Cu 3.1 and 4.0) for nominal Cu 3.6 and 6.0.  ``scale`` < 1 keeps the grading (d_max, d_min) and takes
    ``scale`` times the spheres (a box smaller by scale^(1/3)).

    Returns
    -------
    dict
        ``Cu, n_particles, d_max, d_min, e_generation`` [m, 1].
    """
    if cu not in TABLE1:
        raise DEMError(f"table1_specimen: Table 1 has Cu = {sorted(TABLE1)}, not {cu}")
    e_gen, box, n = TABLE1[cu]
    vs = float(np.prod(box)) * 1e-6 / (1.0 + e_gen)  # cm^3 -> m^3
    out = {"Cu": float(cu), "n_particles": round(n * scale), "d_max": float(d_max), "e_generation": e_gen}
    alpha = _grading.alpha_from_cu(cu)
    if not np.isfinite(alpha):
        out["d_min"] = float(d_max)
        return out

    def excess(ratio):
        d = _grading.talbot_diameters(n, alpha, d_max, d_max / ratio)
        return float(np.sum(np.pi / 6 * d**3)) - vs

    if excess(1.0 + 1e-9) < 0:
        raise DEMError(f"table1_specimen: {n} spheres of {d_max} m cannot fill Table 1's box for Cu = {cu}")
    out["d_min"] = float(d_max / brentq(excess, 1.0 + 1e-9, 1000.0, xtol=1e-10))
    return out


def _read_toml(path) -> dict:
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise DEMError(f"{p}: no such specification file") from None
    except IsADirectoryError:
        raise DEMError(f"{p}: is a directory, not a specification file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DEMError(f"{p}: not valid TOML ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise DEMError(f"{p}: cannot read the specification ({exc.strerror or exc})") from None


def _numbers(path, where, name, value) -> list:
    """A TOML list of numbers (one number is taken as a list of one)."""
    vals = value if isinstance(value, list) else [value]
    if not vals or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in vals):
        raise DEMError(f"{path}: {where}: '{name}' must be a list of numbers, got {value!r}")
    return vals


def _campaign_tables(path) -> tuple[dict, list[dict], list[dict]]:
    """The ``[defaults]``, ``[[grading]]`` and ``[[extra]]`` tables of a campaign TOML, checked for shape."""
    data = _read_toml(path)
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise DEMError(f"{path}: [defaults] must be a table")
    if "yade" in defaults:
        TestSpec.from_dict(defaults, where=f"{path}: [defaults]")  # raises the one-line refusal
    gradings = data.get("grading")
    if not isinstance(gradings, list) or not gradings or not all(isinstance(g, dict) for g in gradings):
        raise DEMError(f"{path}: a campaign needs at least one [[grading]] table")
    extras = data.get("extra", [])
    if not isinstance(extras, list) or not all(isinstance(x, dict) for x in extras):
        raise DEMError(f"{path}: [[extra]] must be tables of TestSpec fields")
    return defaults, gradings, extras


def _campaign_spec(path, fields: dict, where: str) -> TestSpec:
    """One TestSpec of a campaign table; a missing required field is named with the table it lacks in."""
    missing = [k for k in REQUIRED if k not in fields]
    if missing:
        raise DEMError(f"{path}: {where}: {', '.join(missing)} not set (in the table or [defaults])")
    try:
        return TestSpec.from_dict(fields, where=f"{path}: {where}")
    except TypeError as exc:  # pragma: no cover - from_dict checks names and types first
        raise DEMError(f"{path}: {where}: {exc}") from None


def _grading_specs(path, defaults: dict, grading: dict, i: int) -> list[tuple[tuple[int, int, int], TestSpec]]:
    """The tests of the ``i``-th ``[[grading]]`` table (every seed at every confinement [kPa]), each with its
    priority key (seed index, confinement index, grading index)."""
    g = dict(grading)
    where = f"[[grading]] #{i + 1}"
    confs = _numbers(path, where, "confinements", g.pop("confinements", defaults.get("confinement", 500.0)))
    seeds = _numbers(path, where, "seeds", g.pop("seeds", defaults.get("seed", 1)))
    if any(not math.isfinite(s) or int(s) != s for s in seeds):
        raise DEMError(f"{path}: {where}: 'seeds' must be integers, got {seeds!r}")
    return [
        ((si, ci, i), _campaign_spec(path, {**defaults, **g, "confinement": float(c), "seed": int(s)}, where))
        for si, s in enumerate(seeds)
        for ci, c in enumerate(confs)
    ]


def campaign_specs(path) -> list[TestSpec]:
    """Expand a campaign TOML into TestSpecs.

    ``[defaults]`` holds shared TestSpec fields; each ``[[grading]]`` table gives ``Cu`` (and any
    per-grading field, e.g. ``n_particles``, ``d_min``), ``confinements`` [kPa] and ``seeds``; an optional
    ``[[extra]]`` table lists single tests (e.g. a second seed at one confinement).  Every test must get
    ``Cu`` and ``n_particles`` from its table or the defaults.  The returned order is the run priority:
    the first listed confinement of every grading, then the second, ..., extras last.
    """
    defaults, gradings, extras = _campaign_tables(path)
    rows = [row for i, g in enumerate(gradings) for row in _grading_specs(path, defaults, g, i)]
    # order = priority: first seed before others, then each grading's confinements in the listed order
    # (the first confinement of every grading before the second ...), gradings in the listed order
    out = [spec for _, spec in sorted(rows, key=lambda r: r[0])]
    out.extend(_campaign_spec(path, {**defaults, **x}, f"[[extra]] #{i + 1}") for i, x in enumerate(extras))
    ids = [s.test_id() for s in out]
    dup = sorted({t for t in ids if ids.count(t) > 1})
    if dup:
        raise DEMError(f"{path}: two tests share a test_id (Cu, confinement, seed, boundary): {dup}")
    return out


__all__ = [
    "BOUNDARIES",
    "DAMPING_MODES",
    "ENGINE_ENV",
    "MAX_PARTICLES",
    "MIN_PARTICLES",
    "PAPER_D_MAX",
    "PAPER_MU_INI",
    "RECORDS_VERSION",
    "REQUIRED",
    "TABLE1",
    "TestSpec",
    "campaign_specs",
    "table1_specimen",
]
