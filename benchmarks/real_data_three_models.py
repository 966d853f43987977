"""Model-Cu, Model-Ig and NorSand calibrated on ONE real test each, predicting the others (a study, not a timing).

For every data set each model is calibrated by :func:`triaxds.calibrate` (curves q and eps_v of one drained test,
every curve normalised by its range) from a generic starting set, with one shared CSL assumption where the
tests cannot fix the CSL; the calibrated set then simulates every test of the set and :func:`triaxds.compare`
gives the NRMSE (RMSE / range of the data curve) of q and eps_v (drained) or q and u (undrained) per test.
Printed: per data set and model, the median and the worst NRMSE over the *predicted* tests (the
calibration test excluded), and the calibrated values.

Data sets
    * Bío-Bío sand (Chile), 4 drained (e0 = 0.890-0.644) and 3 undrained (e0 = 0.598-0.74) tests at 100 kPa,
      ``../shared/data/biobio`` (kokerozas/AdvanceHypoplasticModel2026 @ 6d9427f; data of a thesis by
      Cuitiño; no licence to redistribute: not shipped).  Calibration test: DR3 (e0 = 0.688).  No test reaches
      critical state and all share one pressure, so the CSL slope is an assumption shared by Model-Cu and
      NorSand (Eq. 3, lambda = 0.03, xi = 0.9, p_at = 101.3 kPa, as tests/test_calibration.py) with e_ref
      calibrated; Model-Ig keeps its Eq. 13 shape (glass-bead p_ref, beta, dv) with v0 calibrated.
      Varied: Model-Cu e_ref, phi_mu, G_p, D, G0 (K0 = G0/0.75); Model-Ig v0, M, a, A, k_R, G0 (K0 = G0/0.75);
      NorSand e_ref, M_tc, chi_tc, H0, G_ref (N = 0.4, H_y = 200, m_G = 0.4, nu = 0.15 kept).
    * GrainLearning digitised drained tests on Toyoura sand (0.2, 0.5, 1.0 MPa; GrainLearning/grainLearning,
      BSD-3, shipped in ``src/triaxds/data/grainlearning``): calibration on the 0.5 MPa test, the CSL of Li &
      Wang (1998)
      for Toyoura sand shared by Model-Cu and NorSand and kept (e_ref not varied), e0 = 0.68 as GrainLearning's
      specimens.

    .venv/bin/python benchmarks/real_data_three_models.py [--shared ../shared/data] [--increments 400]

Starting sets (no preset exists for either sand): Model-Cu Hostun sand (Table 3), Model-Ig the glass-bead
preset, NorSand Nerlerk 270/1 (J&B's calibration); each with the CSL assumption above.
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

import numpy as np

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from triaxds import calibrate, combine, compare, read_table, simulate
from triaxds.exceptions import TriaxdsError
from triaxds.models import ModelCu, ModelIg, NorSand

XI, LAM, P_AT = 0.9, 0.03, 101.3


def biobio(folder: Path):
    """The seven Bío-Bío tests as one schema dataset (``source = experiment``)."""
    tests = []
    for kind, meta_file, cols, units in (
        (
            "drained",
            "TMD_tmd_biobio_cuitino.txt",
            {"eps1": "eps_a", "q": "q", "epsv": "eps_v"},
            {"eps_a": "%", "q": "kPa", "eps_v": "%"},
        ),
        (
            "undrained",
            "TMU_TMU_biobiosand.txt",
            {"eps1": "eps_a", "q": "q", "u": "u"},
            {"eps_a": "%", "q": "kPa", "u": "kPa"},
        ),
    ):
        meta = [tuple(float(x) for x in ln.split(";")) for ln in (folder / meta_file).read_text().split()]
        stem = "TMD_DR" if kind == "drained" else "TMU_TMU"
        for i, (_, p0, e0) in enumerate(meta, start=1):
            # the files' "p" column is not p' (s' drained, sigma_1' undrained): read_table derives p'
            tests.append(
                read_table(
                    folder / f"{stem}{i}.dat",
                    columns=cols,
                    units=units,
                    delimiter="\t",
                    material="biobio",
                    Cu=1.5,
                    confinement=p0,
                    drainage=kind,
                    e0=e0,
                    source="experiment",
                    test_id=f"{'DR' if kind == 'drained' else 'TMU'}{i}",
                )
            )
    return combine(tests)


def grainlearning():
    """The GrainLearning digitised drained tests shipped with triaxds (:func:`triaxds.reproduce.grainlearning_tests`,
    BSD-3; e0 = 0.68, Cu unknown), with Cu = 1.5 assumed: only Model-Ig reads Cu (for its grading index)."""
    from triaxds.reproduce import grainlearning_tests

    data = grainlearning_tests()
    return data.assign_coords(Cu=data["Cu"].copy(data=np.full(data.sizes["test"], 1.5)))


def toyoura_csl():
    """Li & Wang's (1998) Toyoura CSL (Eq. 3) as :data:`triaxds.reproduce.TOYOURA_CSL` states it."""
    from triaxds.reproduce import TOYOURA_CSL as c

    return {"e_ref": c["e_ref"], "lam": c["lambda"], "xi": c["xi"], "p_at": c["p_at"]}


def end_state_e_ref(data, test_id):
    """e_ref of Eq. 3 (lambda = 0.03, xi = 0.9) through the end state of one test: the starting CSL."""
    ds = data.isel(test=int(np.flatnonzero(data["test_id"].values.astype(str) == test_id)[0]))
    e = np.asarray(ds["e"].values, float)
    p = np.asarray(ds["p"].values, float)
    k = np.flatnonzero(np.isfinite(e) & np.isfinite(p))[-1]
    return float(e[k] + LAM * (p[k] / P_AT) ** XI)


def starting_models(material, csl, fit_csl_position):
    """(model, vary, tied) per model, with the shared Eq. 3 CSL ``csl = {e_ref, lam, xi}``; its e_ref is
    calibrated too when ``fit_csl_position`` (the tests do not fix the CSL).  Model-Ig's CSL has its own form
    (Eq. 13): its position v0 is always calibrated."""
    cu = ModelCu.from_preset("hostun")
    par = {
        k: v
        for k, v in cu.params.to_dict().items()
        if k not in ("a_e", "b_e", "c_e", "a_lambda", "b_lambda", "c_lambda")
    }
    cu = ModelCu(
        {**par, "e_ref": csl["e_ref"], "lam": csl["lam"]}, xi=csl["xi"], p_at=csl.get("p_at", P_AT), material=material
    )
    ig = ModelIg.from_preset("glass_beads_ig")
    ig.material = material
    ns = NorSand.from_preset("nerlerk_270_1", material=material)
    ns = ns.with_csl(_fit_like(csl, material))
    pos = ["e_ref"] if fit_csl_position else []
    return {
        "Model-Cu": (cu, pos + ["phi_mu", "G_p", "D", "G0"], {"K0": "G0 / 0.75"}),
        "Model-Ig": (ig, ["v0", "M", "a", "A", "k_R", "G0"], {"K0": "G0 / 0.75"}),
        "NorSand": (ns, pos + ["M_tc", "chi_tc", "H0", "G_ref"], {}),
    }


def _fit_like(csl, material):
    import xarray as xr

    return xr.Dataset(
        {"e_ref": ("material", [csl["e_ref"]]), "lambda": ("material", [csl["lam"]]), "xi": ("material", [csl["xi"]])},
        coords={"material": [material]},
        attrs={"p_at": csl.get("p_at", P_AT)},
    )


def study(name, data, calibration_test, csl, n_increments, fit_csl_position):
    print(
        f"\n=== {name}: calibration on {calibration_test}, predicting "
        f"{[t for t in data['test_id'].values.astype(str) if t != calibration_test]}"
    )
    rows = []
    for model_name, (model, vary, tied) in starting_models(
        str(data["material"].values[0]), csl, fit_csl_position
    ).items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = calibrate(
                model,
                data,
                vary=vary,
                tied=tied,
                tests=[calibration_test],
                n_increments=n_increments,
                name=model_name,
                errors="flag",
                simulate_result=False,
            )
            sims, failed = [], []
            for i in range(data.sizes["test"]):  # one by one: a model may leave the schema's range (p' > 1e5 kPa)
                try:
                    sims.append(simulate(res.model, data.isel(test=[i]), n_increments=n_increments))
                except TriaxdsError as exc:
                    failed.append(f"{data['test_id'].values[i]}: {str(exc)[:120]}")
            status_of = {
                t.split(":")[0]: st for one in sims for t, st in zip(one["test_id"].values.astype(str), _status(one))
            }
            sim = combine(sims)
            comp = compare(data, sim)
        ids = data["test_id"].values.astype(str)
        drained = data["drainage"].values.astype(str) == "drained"
        pred = ids != calibration_test
        out = {"model": model_name, "success": res.success, "cost": res.cost, "values": res.values, "failed": failed}
        for label, mask, var in (
            ("drained q", drained, "nrmse_q"),
            ("drained eps_v", drained, "nrmse_eps_v"),
            ("undrained q", ~drained, "nrmse_q"),
            ("undrained u", ~drained, "nrmse_u"),
        ):
            v = np.asarray(_metric(comp, var), float)[pred & mask]
            status = [status_of.get(t, "failed") for t, m_ in zip(ids, pred & mask) if m_]
            out[label] = (
                float(np.nanmedian(v)) if v.size and np.isfinite(v).any() else np.nan,
                float(np.nanmax(v)) if v.size and np.isfinite(v).any() else np.nan,
                sum(s != "ok" for s in status),
            )
        out["n_flagged"] = sum(status_of.get(t, "failed") != "ok" for t in ids[pred])
        cal = float(np.asarray(_metric(comp, "nrmse_q"))[ids == calibration_test][0])
        out["calibration q"] = cal
        vol = np.where(drained, _metric(comp, "nrmse_eps_v"), _metric(comp, "nrmse_u"))
        out["per_test"] = {
            t: (float(a), float(b), status_of.get(t, "failed")) for t, a, b in zip(ids, _metric(comp, "nrmse_q"), vol)
        }
        rows.append(out)
    hdr = ["drained q", "drained eps_v", "undrained q", "undrained u"]
    print(
        "NRMSE of the predicted tests, median / worst (a failed test counts over the part it reached); "
        "flagged = predicted tests the model could not finish"
    )
    print(f"{'model':9s} {'cal. q':>7s} " + " ".join(f"{h + ' med/worst':>24s}" for h in hdr) + "  flagged")
    for r in rows:
        cells = " ".join(f"{r[h][0]:10.3f} / {r[h][1]:10.3f} " if np.isfinite(r[h][0]) else f"{'-':>24s}" for h in hdr)
        print(
            f"{r['model']:9s} {r['calibration q']:7.3f} {cells}  {r['n_flagged']}"
            + ("" if r["success"] else "  (ill-posed calibration, flagged)")
        )
    print("per test, NRMSE of q / of eps_v (drained) or u (undrained), and the model's status:")
    for t in data["test_id"].values.astype(str):
        print(
            f"  {t:5s}"
            + ("  (calibration)" if t == calibration_test else "")
            + "".join(
                f"   {r['model']}: {r['per_test'][t][0]:.3f} / {r['per_test'][t][1]:.3f} {r['per_test'][t][2]}"
                for r in rows
            )
        )
    for r in rows:
        print(f"  {r['model']}: " + ", ".join(f"{k} = {v:.4g}" for k, v in r["values"].items()))
        for f in r["failed"]:
            print(f"    not simulated (counted as failed, NaN error): {f}")
    return rows


def _metric(comp, var):
    """Per-test values of a metric of the one candidate (NaN when no test holds that variable)."""
    if var not in comp:
        return np.full(comp.sizes["test"], np.nan)
    return comp[var].isel(candidate=0).values


def _status(sim):
    """Each simulated test's status (simulate's ``status`` variable)."""
    return sim["status"].values.astype(str).tolist()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--increments", type=int, default=400)
    args = ap.parse_args(argv)
    folder = Path(args.shared) / "biobio"
    if folder.is_dir():
        data = biobio(folder)
        csl = {"e_ref": end_state_e_ref(data, "DR3"), "lam": LAM, "xi": XI}
        study("Bío-Bío sand", data, "DR3", csl, args.increments, fit_csl_position=True)
    else:
        print(f"Bío-Bío data not found at {folder} (unlicensed third-party data; pass --shared)")
    study(
        "GrainLearning Toyoura sand",
        grainlearning(),
        "GL-0.5MPa",
        toyoura_csl(),
        args.increments,
        fit_csl_position=False,
    )


if __name__ == "__main__":
    main()
