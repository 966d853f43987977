"""Rate and damping study of the DEM triaxial test (issue 14): is the shearing quasi-static?

A small Cu = 1.0 specimen (1,000 spheres of 8 cm, the paper's contact model, mu_ini = 0.0265) is sheared
drained at 500 kPa to 30 % axial strain at three inertial numbers I = rate d50 sqrt(rho / p)
(2.5e-3, 8e-4, 2.5e-4) with

* walls, local damping 0.628 on the absolute velocity (YADE's behaviour in an aperiodic scene),
* walls, a low local damping (0.05) on the absolute velocity,
* walls, damping 0.628 on the fluctuation about the box's affine field (the box inside a periodic cell
  whose velocity gradient follows the walls: see triaxds.dem.yade_script),
* a periodic cell (PeriTriaxController), damping 0.628 on the fluctuation (YADE's periodic behaviour).

With ``--with-8mm`` the first three settings are repeated at I = 2.5e-3 on 8 mm spheres (contacts ten times
stiffer relative to p d), the size the first triaxds campaign used.

For each run, over the final 5 % of strain (the paper's critical-state window): M from the wall
stresses and from the contacts (Love-Weber), e_cs (box) and the void ratio of the interior (one d_max
from every wall), the largest wall/contact stress difference, the unbalanced-force and kinetic-energy
ratios, and the engine iterations of the shearing (the cost: iterations x spheres).  Writes a CSV and
a Markdown table and a figure of M and e_cs against I.  "scatter of M" is the standard deviation of the
contacts' M over the three 5 % windows from 15 to 30 % of strain of the same run: the noise of a single
M value of this specimen.  Runs are cached (``--cache``): a second call only redraws.

    nice -n 10 .venv/bin/python benchmarks/bench_dem_quasistatic.py [--n 1000] [--out docs/figures]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from triaxds.dem import TestSpec
from triaxds.dem.campaign import read_run, run_cached
from triaxds.dem.quasistatic import WINDOW, window_mask

RATES = (2.5e-3, 8e-4, 2.5e-4)
#: (label, boundary, damping_mode, shear damping)
MODES = (
    ("walls, damping 0.628 (absolute)", "walls", "absolute", 0.628),
    ("walls, damping 0.05 (absolute)", "walls", "absolute", 0.05),
    ("walls, damping 0.628 (fluctuation)", "walls", "fluctuation", 0.628),
    ("periodic, damping 0.628 (fluctuation)", "periodic", "fluctuation", 0.628),
)
PAPER_M = 0.737


def base_spec(n: int, eps_max: float, d_max: float = 0.08) -> TestSpec:
    return TestSpec(
        Cu=1.0,
        n_particles=n,
        d_max=d_max,
        confinement=500.0,
        e0=None,
        mu_ini=0.0265,
        strain_rate=None,
        eps_max=eps_max,
        record_interval=0.0025,
        local_damping=0.628,
        timeout_s=4 * 3600.0,
        seed=1,
    )


def summarise(ds) -> dict:
    """Critical-state window means of one run (final WINDOW of axial strain)."""
    v = {
        k: ds[k].values[0]
        for k in (
            "eps_a",
            "q",
            "p",
            "q_contact",
            "p_contact",
            "e",
            "e_interior",
            "unbalanced_force_ratio",
            "kinetic_energy_ratio",
        )
    }
    m = window_mask(v["eps_a"], WINDOW)
    mean = {k: float(np.nanmean(x[m])) for k, x in v.items()}
    ei = v["e_interior"][m]
    run = json.loads(ds["dem_run"].values[0])
    # the run's own scatter: M of the contacts over the three 5 % windows from 15 % to 30 % of strain
    wins = []
    for a in (0.15, 0.20, 0.25):
        w = (v["eps_a"] >= a - 1e-12) & (v["eps_a"] <= a + 0.05 + 1e-12)
        wins.append(np.nanmean(v["q_contact"][w]) / np.nanmean(v["p_contact"][w]))
    return {
        "M_wall": mean["q"] / mean["p"],
        "M_contact": mean["q_contact"] / mean["p_contact"],
        "M_scatter": float(np.std(wins, ddof=1)),
        "e_cs": mean["e"],
        "e_interior": float(np.nanmean(ei)) if np.isfinite(ei).any() else float("nan"),
        "stress_difference": float(ds["qs_stress_difference"].values[0]),
        "unbalanced": mean["unbalanced_force_ratio"],
        "kinetic": mean["kinetic_energy_ratio"],
        "quasi_static": bool(ds["quasi_static"].values[0]),
        "e0": float(ds["e0"].values[0]),
        "iterations": int(run["iterations_shear"]),
        "test_s": float(ds.attrs["wall_time_test_s"]),
        "I": float(ds["inertial_number_max"].values[0]),
        "rate": float(ds["strain_rate"].values[0]),
    }


def table_md(rows) -> str:
    head = (
        "| setting | I | rate [1/s] | M walls | M contacts | scatter of M | e_cs | e interior | wall-contact diff. | "
        "unbalanced ratio | KE ratio | quasi-static | shear iterations |"
    )
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['I']:.2g} | {r['rate']:.3g} | {r['M_wall']:.3f} | {r['M_contact']:.3f} | "
            f"{r['M_scatter']:.3f} | "
            f"{r['e_cs']:.4f} | {r['e_interior']:.4f} | {100 * r['stress_difference']:.1f} % | "
            f"{r['unbalanced']:.3g} | {r['kinetic']:.3g} | {'yes' if r['quasi_static'] else 'no'} | "
            f"{r['iterations']:,} |"
        )
    return "\n".join(lines)


def figure(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(15, 6.2))
    for k, (label, *_rest) in enumerate(MODES):
        rs = sorted((r for r in rows if r["label"] == label), key=lambda r: r["I"])
        if len(rs) < 2:
            continue
        c = f"C{k}"
        i = np.array([r["I"] for r in rs])
        walls = label.startswith("walls")
        if walls:
            a0.plot(i, [100 * r["stress_difference"] for r in rs], "o-", color=c, label=f"{label}: walls vs contacts")
        a0.plot(i, [r["unbalanced"] * 100 for r in rs], "^:", color=c, label=f"{label}: 100 x unbalanced-force ratio")
        a1.errorbar(
            i,
            [r["M_contact"] for r in rs],
            yerr=[r["M_scatter"] for r in rs],
            fmt="o-",
            color=c,
            capsize=3,
            label=f"{label}: contacts",
        )
        if walls:
            a1.plot(i, [r["M_wall"] for r in rs], "s--", color=c, mfc="none", label=f"{label}: walls")
        a2.plot(i, [r["e_cs"] for r in rs], "o-", color=c, label=f"{label}: box" if walls else label)
        if walls:
            a2.plot(i, [r["e_interior"] for r in rs], "^:", color=c, label=f"{label}: interior")
    a0.axhline(2.0, color="k", lw=0.8, ls=":")
    a0.text(1.05 * min(RATES), 2.2, "2 % (quasi-static flag)", fontsize=8)
    a0.set_yscale("log")
    a0.set_ylabel("[%] over the final 5 % of strain")
    a1.axhline(PAPER_M, color="k", lw=0.8, ls=":")
    a1.text(1.05 * min(RATES), PAPER_M + 0.005, "paper M = 0.737", fontsize=8)
    for a in (a0, a1, a2):
        a.set_xscale("log")
        a.set_xlabel("inertial number I")
        a.grid(alpha=0.3)
        a.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, frameon=False)
    a1.set_ylabel("M = q/p, final 5 % (bars: scatter of the run)")
    a2.set_ylabel("e over the final 5 % of strain")
    a0.set_title("quasi-static evidence", fontsize=9)
    a1.set_title("critical stress ratio", fontsize=9)
    a2.set_title("critical void ratio: box, interior, periodic", fontsize=9)
    fig.suptitle("DEM Cu = 1.0 (1,000 spheres of 8 cm), 500 kPa, drained: rate and damping (YADE)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1000, help="spheres of the specimen (default 1000)")
    ap.add_argument("--eps-max", type=float, default=0.30)
    ap.add_argument("--rates", default=",".join(f"{r:g}" for r in RATES), help="inertial numbers")
    ap.add_argument("--modes", default="0,1,2,3", help="indices of MODES to run")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "triaxds" / "dem_quasistatic"))
    ap.add_argument("--out", default="docs/figures", help="folder of the table and figure")
    ap.add_argument("--with-8mm", action="store_true", help="add 8 mm spheres at I = 2.5e-3 (settings 0-2)")
    args = ap.parse_args(argv)
    rates = [float(x) for x in args.rates.split(",")]
    modes = [MODES[int(i)] for i in args.modes.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = base_spec(args.n, args.eps_max)
    rows = []
    t0 = time.time()
    # cheapest first: every setting at the fastest rate, then the slower ones
    for rate in sorted(rates, reverse=True):
        for label, boundary, mode, damping in modes:
            spec = base.replace(inertial_number_max=rate, boundary=boundary, damping_mode=mode, shear_damping=damping)
            t = time.time()
            path = run_cached(spec, args.cache)
            r = summarise(read_run(path)) | {"label": label, "boundary": boundary}
            rows.append(r)
            print(
                f"{label:<40} I={rate:<7.2g} M walls {r['M_wall']:.3f} contacts {r['M_contact']:.3f} "
                f"e_cs {r['e_cs']:.4f} interior {r['e_interior']:.4f} diff {100 * r['stress_difference']:.1f} % "
                f"unb {r['unbalanced']:.3g} KE {r['kinetic']:.3g} ({time.time() - t:.0f} s)",
                flush=True,
            )
    if args.with_8mm:
        small = base_spec(args.n, args.eps_max, d_max=0.008)
        for label, boundary, mode, damping in MODES[:3]:
            spec = small.replace(
                inertial_number_max=2.5e-3, boundary=boundary, damping_mode=mode, shear_damping=damping
            )
            r = summarise(read_run(run_cached(spec, args.cache))) | {
                "label": "8 mm spheres: " + label,
                "boundary": boundary,
            }
            rows.append(r)
    order = [m[0] for m in MODES] + ["8 mm spheres: " + m[0] for m in MODES]
    rows.sort(key=lambda r: (order.index(r["label"]), -r["I"]))
    md = table_md(rows)
    (out / "dem_quasistatic.md").write_text(md + "\n")
    import csv

    with open(out / "dem_quasistatic.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    figure(rows, out / "dem_quasistatic.png")
    print("\n" + md)
    print(f"\nwritten: {out / 'dem_quasistatic.md'}, .csv, .png ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
