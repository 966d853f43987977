"""Write the compression, extension and two-stage fixtures (``tests/data/fixtures/compression/``).

Synthetic records, generated from stated normal compression lines with stated measurement noise, in the
file shapes laboratories publish (names row, units row, total pressures with a back pressure, MPa,
incremental oedometer loading with a recompression branch, an unloading stage, a GDSLAB export with a
consolidation and a shearing stage).  Run ``python tests/compression_shapes.py`` to rewrite them; the
generating values are in :data:`TRUTH` (and the folder's README), so that the tests compare the fitted
NCLs with the values the data were made from.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "data" / "fixtures" / "compression"
P_AT = 101.3
LN10 = np.log(10.0)

#: the values every fixture was generated from (NCL parameters [1], stresses [kPa], noise sd of e [1])
TRUTH = {
    "iso_loose_total_pressures": dict(
        form="power", e_ref=0.95, lam=0.020, xi=0.7, sigma_e=0.0008, back=200.0, p_from=20.0, p_to=1000.0
    ),
    "iso_dense_MPa": dict(form="power", e_ref=0.72, lam=0.015, xi=0.8, sigma_e=0.0005, p_from=50.0, p_to=4000.0),
    "oedometer_clay_increments": dict(
        form="log", e_N=1.05 + 0.13 * np.log(100.0), lam=0.13, kappa=0.02, sigma_p=80.0, sigma_e=0.002
    ),
    "oedometer_sand_K0_cell": dict(form="log", e_N=0.80 + 0.02 * np.log(50.0), lam=0.02, K0=0.45, sigma_e=0.0008),
    "oedometer_unload_reload": dict(form="log", e_N=1.05 + 0.13 * np.log(100.0), lam=0.13, kappa=0.02),
}


def _g(x, d=7):
    return f"{x:.{d}g}"


def iso_loose_total_pressures(rng):
    """GDS-style isotropic consolidation ramp in a triaxial cell: cell and pore pressure (back pressure
    200 kPa, transducer noise 0.3 kPa), volumetric and axial strain in %, 240 readings, tab-separated."""
    t = TRUTH["iso_loose_total_pressures"]
    n = 240
    p = np.geomspace(t["p_from"], t["p_to"], n)
    e = t["e_ref"] - t["lam"] * (p / P_AT) ** t["xi"]
    e = e + rng.normal(0, t["sigma_e"], n)
    e0 = float(t["e_ref"] - t["lam"] * (p[0] / P_AT) ** t["xi"])
    eps_v = (e0 - e) / (1 + e0)
    eps_a = np.maximum.accumulate(eps_v / 3 + rng.normal(0, 2e-5, n))
    pore = t["back"] + rng.normal(0, 0.3, n)
    cell = p + pore
    lines = [
        "Isotropic consolidation, stage 1 of test ISO-L1 (sand, loose, moist tamped)",
        "Time\tCell pressure\tPore pressure\tVolumetric strain\tAxial strain",
        "[min]\t[kPa]\t[kPa]\t[%]\t[%]",
        "",
    ]
    for i in range(n):
        lines.append("\t".join(_g(x) for x in (i * 0.5, cell[i], pore[i], 100 * eps_v[i], 100 * eps_a[i])))
    return "\n".join(lines) + "\n", {"e0": e0}


def iso_dense_MPa(rng):
    """Isotropic compression of a dense sand to 4 MPa, p' in MPa and the void ratio, comma-separated."""
    t = TRUTH["iso_dense_MPa"]
    p = np.geomspace(t["p_from"], t["p_to"], 30)
    e = t["e_ref"] - t["lam"] * (p / P_AT) ** t["xi"] + rng.normal(0, t["sigma_e"], p.size)
    lines = ["p' (MPa),Void ratio (-)"] + [f"{_g(a / 1000)},{_g(b, 6)}" for a, b in zip(p, e)]
    return "\n".join(lines) + "\n", {}


def _clay(sig, t):
    """Void ratio of a lightly overconsolidated clay: recompression (kappa) to sigma_p, then the NCL (lambda)."""
    e_p = t["e_N"] - t["lam"] * np.log(t["sigma_p"])
    return np.where(
        sig <= t["sigma_p"], e_p + t["kappa"] * np.log(t["sigma_p"] / sig), t["e_N"] - t["lam"] * np.log(sig)
    )


def oedometer_clay_increments(rng):
    """Incremental oedometer loading (BS 1377-5 style: each load doubled, 12.5 to 3200 kPa), one row per
    increment: vertical stress, void ratio at the end of the increment, settlement; recompression to the
    preconsolidation stress 80 kPa, then the NCL."""
    t = TRUTH["oedometer_clay_increments"]
    sig = 12.5 * 2.0 ** np.arange(9)
    e = _clay(sig, t) + rng.normal(0, t["sigma_e"], sig.size)
    e_seat = float(_clay(np.array([5.0]), t)[0])
    h0 = 19.0
    settle = h0 * (e_seat - e) / (1 + e_seat)
    lines = [
        "Oedometer test OED-C1: grey silty CLAY, 75 mm ring, initial height 19.00 mm",
        f"Initial void ratio (seating load 5 kPa): {e_seat:.4f}",
        "",
        "Increment  Vertical stress  Void ratio  Settlement",
        "-          kPa              -           mm",
    ]
    for i, (a, b, c) in enumerate(zip(sig, e, settle), 1):
        lines.append(f"{i:<10d} {a:<16.1f} {b:<11.4f} {c:.3f}")
    return "\n".join(lines) + "\n", {"e0": e_seat, "seating_stress": 5.0}


def oedometer_sand_K0_cell(rng):
    """K0 (one-dimensional) compression of a sand in an instrumented cell: sigma_a' and the measured
    lateral stress sigma_r' = K0 sigma_a' (noise 0.5 %), the void ratio, 60 readings, semicolons."""
    t = TRUTH["oedometer_sand_K0_cell"]
    sa = np.geomspace(50, 2000, 60)
    sr = t["K0"] * sa * (1 + rng.normal(0, 0.005, sa.size))
    e = t["e_N"] - t["lam"] * np.log(sa) + rng.normal(0, t["sigma_e"], sa.size)
    e0 = float(t["e_N"] - t["lam"] * np.log(sa[0]))
    lines = ["sigma_a' [kPa];sigma_r' [kPa];e [-]"] + [f"{_g(a)};{_g(b)};{_g(c, 6)}" for a, b, c in zip(sa, sr, e)]
    return "\n".join(lines) + "\n", {"e0": e0}


def oedometer_unload_reload(rng):
    """An oedometer test with an unloading stage (800 -> 200 -> 50 kPa) and reloading to 1600 kPa."""
    t = TRUTH["oedometer_unload_reload"]
    load = 12.5 * 2.0 ** np.arange(7)  # 12.5 ... 800
    e_load = t["e_N"] - t["lam"] * np.log(load)
    unload = np.array([200.0, 50.0])
    e_un = e_load[-1] + t["kappa"] * np.log(800.0 / unload)
    reload = np.array([200.0, 800.0, 1600.0])
    e_re = np.concatenate([e_un[-1] - t["kappa"] * np.log(reload[:2] / 50.0), [t["e_N"] - t["lam"] * np.log(1600.0)]])
    sig = np.concatenate([load, unload, reload])
    e = np.concatenate([e_load, e_un, e_re])
    lines = ["Vertical stress\tVoid ratio", "kPa\t-"] + [f"{a:g}\t{b:.4f}" for a, b in zip(sig, e)]
    return "\n".join(lines) + "\n", {}


def extension_drained(rng):
    """Drained triaxial extension at constant cell pressure (sigma_r' = 100 kPa): the axial strain and q
    negative (compression positive), q/p' to -M_e = -0.92 (phi = 33 deg), volumetric strain, in %."""
    eps = -np.linspace(0, 0.12, 121)
    q = -70.5 * (-eps) / (0.002 - eps) + rng.normal(0, 0.3, eps.size)
    q[0] = 0.0
    eps_v = 0.004 * (1 - np.exp(eps / 0.01)) - 0.02 * (-eps)  # contracts a little, then dilates
    lines = ["Axial strain,Deviator stress,Volumetric strain", "%,kPa,%"]
    lines += [f"{_g(100 * a)},{_g(b)},{_g(100 * c)}" for a, b, c in zip(eps, q, eps_v)]
    return "\n".join(lines) + "\n", {"e0": 0.74}


def gdslab_two_stages(rng):
    """A GDSLAB-style export of one specimen: stage 1 isotropic consolidation from 20 to 300 kPa (cell
    ramped, back pressure 200 kPa), stage 2 drained shearing at 300 kPa.  Specimen 100 mm high, 50 mm in
    diameter before consolidation; e = 0.80 at 20 kPa on the loose-sand NCL of ``iso_loose_total_pressures``."""
    t = TRUTH["iso_loose_total_pressures"]
    h0, d0 = 100.0, 50.0
    v0 = np.pi * d0**2 / 4 * h0
    p = np.geomspace(20, 300, 60)
    e_c = t["e_ref"] - t["lam"] * (p / P_AT) ** t["xi"]
    shift = 0.80 - e_c[0]  # this specimen: e = 0.80 at 20 kPa, same slope
    e_c = e_c + shift
    ev_c = (e_c[0] - e_c) / (1 + e_c[0])
    ea_c = ev_c / 3
    rows = []
    for i in range(p.size):
        rows.append((1, i * 2.0, 200.0 + p[i], 200.0, 200.0, h0 * ea_c[i], v0 * ev_c[i], 0.0))
    # shearing from the end of consolidation: drained, constant cell pressure
    h1 = h0 * (1 - ea_c[-1])
    v1 = v0 * (1 - ev_c[-1])
    a1 = v1 / h1
    eps = np.linspace(0, 0.2, 101)
    q = 330 * eps / (0.01 + eps) + rng.normal(0, 0.5, eps.size)
    q[0] = 0.0
    ev = 0.012 * (1 - np.exp(-eps / 0.02))  # contractive
    for j in range(eps.size):
        area = a1 * (1 - ev[j]) / (1 - eps[j])
        force_kn = q[j] * area * 1e-6  # kPa * mm2 -> kN
        rows.append(
            (2, 120.0 + j, 500.0, 200.0, 200.0, h0 * ea_c[-1] + h1 * eps[j], v0 * ev_c[-1] + v1 * ev[j], force_kn)
        )
    lines = [
        "GDSLAB export, specimen GDS-S1 (loose sand)",
        "",
        "Stage Number,Time since start of test (s),Radial Pressure (kPa),Back Pressure (kPa),"
        "Pore Pressure (kPa),Axial Displacement (mm),Volume Change (mm³),Axial Force (kN)",
    ]
    lines += [",".join(_g(x, 9) for x in r) for r in rows]
    return "\n".join(lines) + "\n", {
        "height_mm": h0,
        "diameter_mm": d0,
        "e0": 0.80,
        "e_end_consolidation": float(e_c[-1]),
    }


WRITERS = {
    "iso_loose_total_pressures.txt": iso_loose_total_pressures,
    "iso_dense_MPa.csv": iso_dense_MPa,
    "oedometer_clay_increments.txt": oedometer_clay_increments,
    "oedometer_sand_K0_cell.csv": oedometer_sand_K0_cell,
    "oedometer_unload_reload.txt": oedometer_unload_reload,
    "extension_drained.csv": extension_drained,
    "gdslab_two_stages.csv": gdslab_two_stages,
}


def fixture(name: str) -> tuple[str, dict]:
    """The text of a fixture and the facts about it that a test needs (e0, specimen size ...)."""
    rng = np.random.default_rng(sum(map(ord, name)))  # one fixed seed per file
    return WRITERS[name](rng)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name in WRITERS:
        text, _ = fixture(name)
        (OUT / name).write_text(text, encoding="utf-8")
        print(OUT / name)


if __name__ == "__main__":
    main()
