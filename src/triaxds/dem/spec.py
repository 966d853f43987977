"""TestSpec: a DEM specimen and triaxial test specification (TOML-loadable, hashable for caching).

Defaults follow the paper (Li et al. 2015, Tables 1-2; docs/science.md, "The DEM programme"): linear contacts, sphere kn = 1.5e8
N/m and ks = 1.0e8 N/m, friction 0.5, density 2,630 kg/m^3, frictionless walls kn = ks = 1.5e7 N/m,
local damping 0.628, zero gravity, isotropic 15 kPa with a reduced friction mu_ini tuned so that
e = e0 after consolidation to 500 kPa, drained shearing at 2 %/s capped by an inertial number.
Lengths in metres, stresses in kPa, strain as a fraction.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np

from ..exceptions import DEMError
from .. import grading as _grading

#: mu_ini of the paper for e0 = 0.687 at 500 kPa (section "Isotropic Compression Stage")
PAPER_MU_INI = {1.0: 0.0265, 1.2: 0.0375, 1.4: 0.085, 1.6: 0.14, 1.8: 0.291}

#: fields that do not change the result (left out of the cache key)
_NOT_HASHED = ("timeout_s", "yade", "label")
#: fields added after the first shipped campaign: hashed only when they differ from their default, so
#: that the keys (and the run caches) of existing specifications stay valid
_HASH_IF_NOT_DEFAULT = ("consolidation_extra_iter",)
#: fields that only concern the test stage (left out of the preparation key)
_TEST_ONLY = ("confinement", "drainage", "eps_max", "record_interval", "strain_rate", "inertial_number_max",
              "check_period", "consolidation_extra_iter")


@dataclasses.dataclass(frozen=True)
class TestSpec:
    """One DEM specimen + drained triaxial test.

    Grading: truncated Talbot law (:func:`triaxds.grading.talbot_diameters`) with exponent ``alpha`` (None: from the
    nominal ``Cu`` by Eq. 2), maximum size ``d_max`` [m] and truncation ``d_min`` [m] (None: cut the
    finest ``mass_cut`` of the Talbot mass, no finer than ``d_max / ratio_max``).  The dataset's ``Cu``
    coordinate is the *measured* d60/d10 of the generated spheres; the nominal Cu is kept in the attrs.
    ``mass_scaling_d`` [m] > 0 makes every sphere at least as heavy as a sphere of that diameter
    (density scaling of the fines, changes the time step only; reported in the attrs).
    """

    __test__ = False  # not a pytest class

    Cu: float = 1.0
    alpha: float | None = None
    d_max: float = 8.0e-3
    d_min: float | None = None
    mass_cut: float = 0.02
    ratio_max: float = 6.0
    n_particles: int = 1000
    e_generation: float | None = 1.0  # None: Table 1 (0.835 for Cu < 2, else 0.667); looser for small boxes
    seed: int = 1
    # contact model, Table 2 (entity stiffnesses; contact stiffness = series combination as in PFC3D)
    kn: float = 1.5e8
    ks: float = 1.0e8
    friction: float = 0.5
    density: float = 2630.0
    kn_wall: float = 1.5e7
    ks_wall: float = 1.5e7
    local_damping: float = 0.628
    mass_scaling_d: float = 0.0
    prep_stiffness_factor: float = 0.01  # contact stiffness factor during the 15 kPa mu_ini stage
    # preparation
    e0: float | None = 0.687
    e0_tol: float = 0.002
    mu_ini: float | None = None  # starting guess (None: the paper's value, interpolated in Cu)
    mu_ini_max: float = 0.5
    p_initial: float = 15.0
    calibration_pressure: float = 500.0
    max_calibration_trials: int = 6
    # test
    confinement: float = 500.0
    drainage: str = "drained"
    eps_max: float = 0.30
    record_interval: float = 0.0025
    strain_rate: float | None = 0.02  # [1/s]; None: set by inertial_number_max alone
    inertial_number_max: float = 1.0e-3
    # numerics
    unbalanced_tol: float = 1.0e-3
    calibration_unbalanced_tol: float = 1.0e-2  # 15 kPa stages and the calibration consolidation
    stress_tol: float = 0.01
    timestep_safety: float = 0.8
    max_vel: float = 1.0
    stress_damping: float = 0.25
    check_period: int = 50
    max_iter_equilibrium: int = 3_000_000
    #: after reaching calibration_unbalanced_tol at the test pressure, at most this many more iterations
    #: towards unbalanced_tol before shearing (the ratio reached is recorded)
    consolidation_extra_iter: int = 20_000
    timeout_s: float = 3600.0
    yade: str = "yade"
    label: str = ""

    def __post_init__(self):
        if self.drainage != "drained":
            raise DEMError(f"TestSpec.drainage: only 'drained' is implemented, got {self.drainage!r}")
        if self.Cu < 1.0:
            raise DEMError(f"TestSpec.Cu: must be >= 1, got {self.Cu}")
        if self.n_particles < 10:
            raise DEMError(f"TestSpec.n_particles: need at least 10 spheres, got {self.n_particles}")
        if not 0 < self.eps_max < 0.6:
            raise DEMError(f"TestSpec.eps_max: must be in (0, 0.6), got {self.eps_max}")
        if self.confinement <= 0 or self.p_initial <= 0:
            raise DEMError("TestSpec.confinement / p_initial: must be > 0 kPa")
        if self.record_interval <= 0:
            raise DEMError("TestSpec.record_interval: must be > 0")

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
        m = d ** 3
        rho = self.density * np.where((self.mass_scaling_d > 0) & (d < self.mass_scaling_d),
                                      (self.mass_scaling_d / d) ** 3, 1.0)
        return {"Cu_nominal": self.Cu, "alpha": self.alpha_used, "d_max": self.d_max, "d_min": self.d_min_used,
                "Cu_measured": _grading.sphere_cu(d), "d10": _grading.sphere_size(d, 0.1),
                "d50": d50, "d60": _grading.sphere_size(d, 0.6),
                "rho_eff": float(np.sum(rho * m) / np.sum(m))}

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TestSpec:
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise DEMError(f"TestSpec: unknown field(s) {bad}")
        # TOML has no null: the string "none" stands for None (e.g. strain_rate = "none": the rate is set
        # by the inertial-number cap alone; e0 = "none": keep the packing as prepared)
        d = {k: (None if isinstance(v, str) and v.lower() == "none" and k not in ("yade", "label", "drainage")
                 else v) for k, v in d.items()}
        return cls(**d)

    @classmethod
    def from_toml(cls, path) -> TestSpec:
        data = _read_toml(path)
        return cls.from_dict(data.get("test", data))

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps({"test": {k: ("none" if v is None else v) for k, v in self.to_dict().items()}})

    def replace(self, **kw) -> TestSpec:
        return dataclasses.replace(self, **kw)

    def _key(self, drop) -> str:
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        d = {k: v for k, v in self.to_dict().items()
             if k not in drop and not (k in _HASH_IF_NOT_DEFAULT and v == defaults[k])}
        # floats through repr so 500 and 500.0 hash alike
        canon = json.dumps({k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                            for k, v in d.items()}, sort_keys=True)
        return hashlib.sha256(canon.encode()).hexdigest()[:16]

    def cache_key(self) -> str:
        """Stable hash of everything that changes the result (not timeouts, engine path or label)."""
        return self._key(_NOT_HASHED)

    def preparation_key(self) -> str:
        """Hash of the specimen preparation alone (shared by tests at other confinements)."""
        return self._key(_NOT_HASHED + _TEST_ONLY)

    def test_id(self) -> str:
        return f"DEM_Cu{self.Cu:g}_p{self.confinement:g}_s{self.seed}"


def _read_toml(path) -> dict:
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise DEMError(f"{p}: no such specification file") from None
    except tomllib.TOMLDecodeError as exc:
        raise DEMError(f"{p}: not valid TOML ({exc})") from None


def campaign_specs(path) -> list[TestSpec]:
    """Expand a campaign TOML into TestSpecs.

    ``[defaults]`` holds shared TestSpec fields; each ``[[grading]]`` table gives ``Cu`` (and any
    per-grading field, e.g. ``n_particles``, ``d_min``), ``confinements`` [kPa] and ``seeds``; an optional
    ``[[extra]]`` table lists single tests (e.g. a second seed at one confinement).  The returned order is
    the run priority: the first listed confinement of every grading, then the second, ..., extras last.
    """
    data = _read_toml(path)
    defaults = dict(data.get("defaults", {}))
    out: list[TestSpec] = []
    if "grading" not in data:
        raise DEMError(f"{path}: a campaign needs at least one [[grading]] table")
    rows = []
    for i, g in enumerate(data["grading"]):
        g = dict(g)
        confs = g.pop("confinements", [defaults.get("confinement", 500.0)])
        seeds = g.pop("seeds", [defaults.get("seed", 1)])
        for si, s in enumerate(seeds):
            for ci, c in enumerate(confs):
                try:
                    spec = TestSpec.from_dict({**defaults, **g, "confinement": float(c), "seed": int(s)})
                except (TypeError, DEMError) as exc:
                    raise DEMError(f"{path}: [[grading]] #{i + 1}: {exc}") from None
                rows.append(((si, ci, i), spec))
    # order = priority: first seed before others, then each grading's confinements in the listed order
    # (the first confinement of every grading before the second ...), gradings in the listed order
    out.extend(spec for _, spec in sorted(rows, key=lambda r: r[0]))
    for i, x in enumerate(data.get("extra", [])):
        try:
            out.append(TestSpec.from_dict({**defaults, **x}))
        except (TypeError, DEMError) as exc:
            raise DEMError(f"{path}: [[extra]] #{i + 1}: {exc}") from None
    return out

