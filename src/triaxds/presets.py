"""Parameter presets as plain dicts.

Model-Cu: Table 3 of Li, Liu, Dano & Hicher, "Grading-Dependent Behavior of Granular Materials:
From Discrete to Continuous Modeling", J. Eng. Mech. (ASCE) -- one set per material, calibrated on
one drained test after isotropic consolidation (DEM at 500 kPa, glass beads and Hostun sand at
400 kPa) and used for every grading.  ``G0`` and ``K0`` are dimensionless (docs/science.md, "Model-Cu"; the
paper's table prints "kPa").  ``M_measured`` is the critical stress ratio the paper measured
(Figs. 7, 11, 12); Model-Cu does not use it: it derives M = 6 sin(phi_mu) / (3 - sin(phi_mu)).

Each preset is ``{"model": ..., "material": ..., "parameters": {...}, ...}``; :data:`PRESETS` maps
preset names to them.  The ``"model"`` entry names a model of the registry
(:data:`triaxds.models.MODELS`): ``triaxds.models.from_preset(name)`` builds that model, as does
``triaxds.ModelCu.from_preset(name)`` for a Model-Cu preset.
"""

from __future__ import annotations

import re
from typing import Any

from .exceptions import ModelError

#: the source paper of Model-Cu and of Table 3
PAPER = (
    "Li, G., Liu, Y.-J., Dano, C. & Hicher, P.-Y. (2015). Grading-Dependent Behavior of Granular Materials: "
    "From Discrete to Continuous Modeling. J. Eng. Mech. 141(6), 04014172, doi:10.1061/(ASCE)EM.1943-7889.0000866"
)

# ---------------------------------------------------------------------------------------------
# Model-Cu, Table 3
# ---------------------------------------------------------------------------------------------
dem = {
    "model": "Model-Cu",
    "material": "dem",
    "description": "DEM spheres (YADE-type linear contacts, friction 0.5)",
    "reference": PAPER + ", Table 3 (DEM column)",
    "calibration": "one drained triaxial test, Cu = 1.0, 500 kPa, after isotropic consolidation",
    "calibration_pressure": 500.0,
    "M_measured": 0.737,  # paper, Fig. 7 (phi = 19.2 deg)
    "xi": 0.9,
    "parameters": {
        "phi_mu": 19.2,
        "G0": 263.0,
        "K0": 350.0,
        "n": 0.5,
        "G_p": 0.004,
        "D": 1.0,
        "a_e": 0.354,
        "b_e": 0.624,
        "c_e": 0.356,
        "a_lambda": 5.61e-4,
        "b_lambda": 4.39e-3,
        "c_lambda": 1.85,
    },
}

glass_beads = {
    "model": "Model-Cu",
    "material": "glass_beads",
    "description": "glass beads (Talbot gradings, Cu up to 20)",
    "reference": PAPER + ", Table 3 (glass beads column)",
    "calibration": "one drained triaxial test at 400 kPa after isotropic consolidation",
    "calibration_pressure": 400.0,
    "M_measured": 0.81,  # paper, Fig. 11 and the Model-Ig discussion
    "xi": 0.9,
    "parameters": {
        "phi_mu": 21.0,
        "G0": 60.0,
        "K0": 80.0,
        "n": 0.5,
        "G_p": 0.004,
        "D": 1.0,
        "a_e": 0.338,
        "b_e": 0.42,
        "c_e": 0.201,
        "a_lambda": 4.82e-4,
        "b_lambda": 2.04e-3,
        "c_lambda": 0.265,
    },
}

hostun = {
    "model": "Model-Cu",
    "material": "hostun",
    "description": "Hostun sand (Talbot gradings, Cu up to 20)",
    "reference": PAPER + ", Table 3 (Hostun sand column)",
    "calibration": "one drained triaxial test at 400 kPa after isotropic consolidation",
    "calibration_pressure": 400.0,
    "M_measured": 1.13,  # paper, Fig. 12
    "xi": 0.9,
    "parameters": {
        "phi_mu": 28.4,
        "G0": 34.0,
        "K0": 45.0,
        "n": 0.5,
        "G_p": 0.004,
        "D": 0.8,
        "a_e": 0.590,
        "b_e": 0.181,
        "c_e": 0.123,
        "a_lambda": 4.62e-3,
        "b_lambda": 5.79e-3,
        "c_lambda": 0.139,
    },
}

#: preset name -> preset dict
PRESETS: dict[str, dict[str, Any]] = {"dem": dem, "glass_beads": glass_beads, "hostun": hostun}
#: the paper's calibration pressure [kPa] for a material without a preset: 400 kPa for laboratory
#: tests (glass beads, Hostun sand), 500 kPa for DEM ("Calibration of Model Constants")
CALIBRATION_PRESSURE = {"DEM": 500.0, "experiment": 400.0}

# ---------------------------------------------------------------------------------------------
# Model-Ig presets (Muir Wood et al. 2010; the paper's "Discussion" section)
# >>> section reserved for the Model-Ig helper: define ``glass_beads_ig`` here and add it with
# >>> ``PRESETS["glass_beads_ig"] = glass_beads_ig``.
# ---------------------------------------------------------------------------------------------
glass_beads_ig = {
    "model": "Model-Ig",
    "material": "glass_beads",
    "description": "glass beads, Model-Ig of Muir Wood et al. (2010) with the grading index I_g",
    "reference": PAPER + ', "Discussion": Eq. 13 fit (Fig. 19a), Eq. 14 fit (Fig. 19b), '
    "a, M, A, k_R, k_D from Fig. 20; Muir Wood et al. (2010)",
    "calibration": "CSL of Eqs. 13-14 fitted to the glass-bead critical states; a, M, A, k_R, k_D from one "
    "drained triaxial test, Cu = 1.1, 400 kPa",
    "elasticity": "not given for Model-Ig in the paper: G0 = 60, K0 = 80, n = 0.5 are Model-Cu's glass-bead "
    "values (Table 3, dimensionless)",
    "parameters": {
        "p_ref": 506.5,
        "beta": 0.145,
        "dv": 0.3,
        "v0": 1.57,
        "v_g": 0.57,
        "a": 0.0016,
        "M": 0.81,
        "A": 0.9,
        "k_R": 2.0,
        "k_D": 0.1,
        "G0": 60.0,
        "K0": 80.0,
        "n": 0.5,
    },
}
PRESETS["glass_beads_ig"] = glass_beads_ig

# ---------------------------------------------------------------------------------------------
# NorSand presets (triaxds.models.norsand).  J&B = Jefferies & Been (2016), Soil Liquefaction: A Critical
# State Approach, 2nd ed.; NorTxl2 = the triaxial NorSand program (Excel/VBA, GPL-2, Jefferies, Shuttle &
# Been 2015, release 4 of 2016) that accompanies J&B.  lambda is the natural-log slope of the semi-log CSL
# (J&B tabulate lambda_10 = lambda ln 10); Gamma is e_c at p' = 1 kPa.  A preset that gives only the CSL,
# M_tc and chi_tc (J&B Table 2.1) needs the other parameters as keyword arguments of
# NorSand.from_preset, which says which.
# ---------------------------------------------------------------------------------------------
_JB = "Jefferies & Been (2016), Soil Liquefaction: A Critical State Approach, 2nd ed., CRC Press"
_LN10 = 2.302585092994046

nerlerk_270_1 = {
    "model": "NorSand",
    "material": "nerlerk_270_1",
    "description": "Nerlerk 270/1 sand (Beaufort Sea hydraulic fill; D50 = 270 um, 1.9 % fines; Golder 1989 tests)",
    "reference": _JB + "; calibration file NorTxl2_r4_Nerlerk270 of NorTxl2 ('Summary & Properties' sheet: "
    "the parameter sets J&B fitted to ten drained and undrained Golder (1989) tests)",
    "calibration": "J&B's per-test NorSand fits of 5 drained (CID) and 5 undrained (CIU) tests at 50-700 kPa; "
    "M_tc, N, chi_tc, nu, m_G common to all ten; H0, H_y, G_ref the medians of the ten sets",
    "sources": {
        "Gamma": "NorTxl2 file: Gamma = 0.875 (p' in kPa)",
        "lam": "NorTxl2 file: lambda_10 = 0.048, entered as lambda = 0.048 / 2.3 = 0.02087",
        "M_tc": "NorTxl2 file, all ten sets: 1.27",
        "N": "NorTxl2 file, all ten sets: 0.4",
        "chi_tc": "NorTxl2 file, all ten sets: 4.2",
        "H0": "median of the ten sets (65-125): 75",
        "H_y": "median of the ten sets (180-200): 200",
        "G_ref": "median of the ten 'Gmax @ p0' values (40-90 MPa at p0 = 50-700 kPa) scaled to p_at = 101.3 kPa "
        "with G_exp = 0.4: 39.4 MPa",
        "m_G": "NorTxl2 file, 'G_exp' of all ten sets: 0.4",
        "nu": "NorTxl2 file, all ten sets: 0.15",
    },
    "parameters": {
        "Gamma": 0.875,
        "lam": 0.048 / 2.3,
        "M_tc": 1.27,
        "N": 0.4,
        "chi_tc": 4.2,
        "H0": 75.0,
        "H_y": 200.0,
        "G_ref": 39400.0,
        "m_G": 0.4,
        "nu": 0.15,
    },
}

cheng_jefferies_2020 = {
    "model": "NorSand",
    "material": "cj2020_sand",
    "description": "the verification soil of Cheng & Jefferies (2020) (FLAC3D against NorSand's VBA code)",
    "reference": "Cheng & Jefferies (2020), Implementation and verification of NorSand model in general 3D "
    "framework, Geo-Congress 2020, ASCE GSP 318, pp. 10-19, Table 1",
    "sources": {
        "Gamma": "Table 1, C_a = 0.9 (semi-log CSL)",
        "lam": "Table 1, C_b = 0.02",
        "M_tc": "Table 1: 1.2",
        "chi_tc": "Table 1: 3.5",
        "N": "Table 1: 0.3",
        "H0": "Table 1: 300",
        "H_y": "0: Table 1 has none (the paper uses H_y != 0 only for its Table 2)",
        "G_ref": "Table 1: 3e4 kPa at p_ref = 100 kPa",
        "m_G": "Table 1: m = 1 (constant rigidity 300)",
        "nu": "Table 1: 0.15",
        "p_at": "Table 1: p_ref = 100 kPa",
    },
    "p_at": 100.0,
    "parameters": {
        "Gamma": 0.9,
        "lam": 0.02,
        "M_tc": 1.2,
        "N": 0.3,
        "chi_tc": 3.5,
        "H0": 300.0,
        "H_y": 0.0,
        "G_ref": 3.0e4,
        "m_G": 1.0,
        "nu": 0.15,
    },
}


def _table_2_1(name, description, gamma, lambda_10, m_tc=None, chi_tc=None, source="Golder project files"):
    par = {"Gamma": gamma, "lam": lambda_10 / _LN10}
    sources = {"Gamma": f"J&B Table 2.1: Gamma = {gamma}", "lam": f"J&B Table 2.1: lambda_10 = {lambda_10} / ln 10"}
    if m_tc is not None:
        par["M_tc"] = m_tc
        sources["M_tc"] = f"J&B Table 2.1: {m_tc}"
    if chi_tc is not None:
        par["chi_tc"] = chi_tc
        sources["chi_tc"] = f"J&B Table 2.1: {chi_tc}"
    return {
        "model": "NorSand",
        "material": name,
        "description": description,
        "reference": _JB + f", Table 2.1 (data source given there: {source})",
        "sources": sources,
        "parameters": par,
    }


erksak_330_07 = _table_2_1("erksak_330_0.7", "Erksak 330/0.7 sand (D50 = 330 um, 0.7 % fines)", 0.816, 0.031, 1.27, 3.5)
ticino_4 = _table_2_1("ticino_4", "Ticino 4 sand (D50 = 530 um)", 0.986, 0.056, 1.24, 2.9)
toyoura = _table_2_1("toyoura", "Toyoura sand (D50 = 210 um; J&B's first Toyoura row)", 1.0, 0.039, 1.24, 2.9)
fraser_river = _table_2_1(
    "fraser_river",
    "Fraser River sand (Massey; D50 = 200 um, 2.5 % fines)",
    1.071,
    0.038,
    source="Robertson et al. (2000)",
)

PRESETS.update(
    {
        "nerlerk_270_1": nerlerk_270_1,
        "cheng_jefferies_2020": cheng_jefferies_2020,
        "erksak_330_0.7": erksak_330_07,
        "ticino_4": ticino_4,
        "toyoura": toyoura,
        "fraser_river": fraser_river,
    }
)


# ---------------------------------------------------------------------------------------------
# material names
# ---------------------------------------------------------------------------------------------
#: spellings found in data files -> canonical material name used by the presets
MATERIAL_ALIASES = {
    "dem": "dem",
    "dem_spheres": "dem",
    "spheres": "dem",
    "glass_beads": "glass_beads",
    "glass_bead": "glass_beads",
    "glassbeads": "glass_beads",
    "hostun": "hostun",
    "hostun_sand": "hostun",
}


def canonical_material(name) -> str:
    """Canonical material name (lower case, ``_`` for blanks and hyphens, known aliases resolved)."""
    key = re.sub(r"[\s\-]+", "_", str(name).strip().lower())
    return MATERIAL_ALIASES.get(key, key)


def get_preset(name: str) -> dict:
    """Return the preset called ``name`` (aliases accepted); :class:`~triaxds.exceptions.ModelError` if unknown."""
    if name in PRESETS:
        return PRESETS[name]
    key = canonical_material(name)
    if key in PRESETS:
        return PRESETS[key]
    raise ModelError(f"unknown preset {name!r} (known: {sorted(PRESETS)})")


__all__ = [
    "CALIBRATION_PRESSURE",
    "MATERIAL_ALIASES",
    "PAPER",
    "PRESETS",
    "canonical_material",
    "cheng_jefferies_2020",
    "dem",
    "erksak_330_07",
    "fraser_river",
    "get_preset",
    "glass_beads",
    "glass_beads_ig",
    "hostun",
    "nerlerk_270_1",
    "ticino_4",
    "toyoura",
]
