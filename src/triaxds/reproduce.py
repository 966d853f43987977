"""The main job: the paper's workflow end to end on the data that ships with triaxds.

``triaxds reproduce --out DIR`` (what ``make demo`` runs):

1. DEM archive (the shipped YADE campaign, or a fresh one with ``--run-dem``);
2. critical states of the DEM tests; M, Eq. 3 and Eq. 4 fits, compared with Table 3 (DEM column);
3. Model-Cu calibrated by the paper's recipe on one DEM test (Cu = 1.0, 500 kPa), predicting the other
   gradings, compared with the DEM curves;
4. the glass-bead and Hostun test programmes of Figs. 14-18 (gradings, 100-400 kPa, drained and
   undrained) simulated with Table 3;
5. critical states of those simulations fitted back and compared with Table 3;
6. Model-Ig against Model-Cu on glass beads (Fig. 21);
7. one archive ``DIR/archive.nc``, the HTML report ``DIR/report.html``, figures ``DIR/figures/*.png``
   and a summary table printed at the end.

A stage whose inputs are missing (e.g. no DEM archive shipped) is left out and named as such in the
output; nothing is faked.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .exceptions import TriaxdsError
from .io.atomic import write_text

PAPER_DEM_M = 0.737
#: DEM critical states as the paper took them: the final-5 % average of every test, whether or not
#: it passes triaxds' stationarity test (the DEM curves are noisy; the flags are kept and reported)
DEM_INCLUDE_ALL = True
#: smallest c * (Cu_max - Cu_min) of an Eq. 4 fit told apart from a straight line: below it the
#: exponential has no curvature left over the gradings to fix c (b -> infinity, c -> 0)
LINEAR_LIMIT = 1e-3
#: calibration bounds for the YADE spheres, whose contacts are much stiffer than the paper's PFC3D set
DEM_BOUNDS = {"G0": (10.0, 1.0e5), "G_p": (1.0e-6, 0.1), "D": (0.05, 10.0), "phi_mu": (5.0, 45.0)}
GRADING_LAW_NAMES = ("a_e", "b_e", "c_e", "a_lambda", "b_lambda", "c_lambda")

#: the laboratory programmes of the paper (Figs. 11-18, 21).  The paper does not print the initial
#: void ratios.  Drained CSL programmes (Figs. 11-13, 17): moist-tamped loose specimens, each test
#: starting LAB_PSI0_DRAINED above its CSL (psi0 = e0 - e_c(p0) > 0, contractive).  Fig. 16: glass
#: beads at 100 kPa with one e0 for every grading (small Cu slightly dilative, large Cu contractive,
#: as the paper reports).  Undrained tests at 400 kPa (Fig. 18): LAB_PSI0_UNDRAINED, slightly dense
#: of critical (looser Model-Cu specimens liquefy statically, which the paper does not report).
LAB_PROGRAMMES = {
    "hostun": {"Cu": (1.1, 1.4, 2.5, 5.0, 10.0, 20.0), "drained": (100.0, 200.0, 400.0), "undrained": (400.0,)},
    "glass_beads": {"Cu": (1.1, 1.4, 2.5, 5.0, 10.0, 20.0), "drained": (100.0, 200.0, 400.0), "undrained": (400.0,)},
}
LAB_PSI0_DRAINED = 0.02
LAB_PSI0_UNDRAINED = -0.01
GLASS_BEADS_FIG16 = {"confinement": 100.0, "e0": 0.62, "Cu": (1.1, 1.4, 2.5, 5.0, 10.0, 20.0)}
LAB_EPS_MAX = 0.3
#: Fig. 21: Model-Ig against Model-Cu on glass beads
FIG21 = {"Cu": (5.0, 20.0), "confinement": (100.0, 400.0)}


@dataclass
class Outcome:
    """What :func:`reproduce` did: the summary rows, the stages left out, the files written."""

    out_dir: Path
    rows: list = field(default_factory=list)  # (stage, quantity, ours, paper, note)
    missing: list = field(default_factory=list)  # (stage, reason)
    timings: dict = field(default_factory=dict)
    files: list = field(default_factory=list)

    def table(self) -> str:
        """The summary table as text."""
        head = f"{'stage':<22} {'quantity':<30} {'triaxds':>12} {'paper':>10}  note"
        lines = [head, "-" * len(head)]
        for stage, qty, ours, paper, note in self.rows:
            lines.append(f"{stage:<22} {qty:<30} {_fmt(ours):>12} {_fmt(paper):>10}  {note}")
        for stage, reason in self.missing:
            lines.append(f"{stage:<22} MISSING: {reason}")
        lines.append("")
        lines.append("stage times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items()))
        return "\n".join(lines)


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return f"{x:.4g}"


def _param(fit_ds: xr.Dataset, name: str, **sel) -> float:
    da = fit_ds[name]
    for k, v in sel.items():
        if k in da.dims:
            da = da.sel({k: v})
    return float(np.asarray(da.values).ravel()[0])


# ------------------------------------------------------------------------------------------------
# stages
# ------------------------------------------------------------------------------------------------
def _stage_dem_data(ctx, run_dem: bool, workers: int | None, scheduler: str | None):
    from . import dem

    from .dem.campaign import campaign_spec_path

    if run_dem:
        ds = dem.campaign(dem.campaign_specs(campaign_spec_path()), workers=workers or 2, scheduler=scheduler)
    else:
        ds = dem.load_campaign().load()
    ctx["groups"]["tests"] = ds
    ctx["dem"] = ds
    return f"{ds.sizes['test']} DEM tests"


def _stage_dem_fits(ctx, out):
    from .critical_state import extract_critical_state, fit_csl, fit_csl_joint, fit_grading_law, fit_M
    from .presets import dem as dem_preset

    ds = ctx["dem"]
    cs = extract_critical_state(ds)
    ctx["groups"]["critical_state"] = cs
    ok = int(np.asarray(cs["at_critical_state"].values, bool).sum())
    out.rows.append(("DEM critical states", "pass the stationarity test", f"{ok}/{cs.sizes['test']}", None,
                     "rates over the final 5 % of strain"))
    # the paper's method for its noisy DEM curves: the final-5 % average of every test is its critical
    # state (DEM_INCLUDE_ALL); the stationarity flags stay in /critical_state and in the report
    fm = fit_M(cs, include_all=DEM_INCLUDE_ALL)
    ctx["groups"]["fits/M"] = fm.dataset
    m = _param(fm.dataset, "M")
    out.rows.append(("DEM fits", "M", m, PAPER_DEM_M, f"+/- {_param(fm.dataset, 'M_stderr'):.2g}"))
    eta = np.asarray(cs["eta_cs"].values, float)
    for cu in np.unique(np.asarray(cs["Cu"].values, float)):
        sel = np.isclose(np.asarray(cs["Cu"].values, float), cu)
        out.rows.append(("DEM critical states", f"mean eta_cs at Cu = {cu:.3g}", float(np.nanmean(eta[sel])),
                         PAPER_DEM_M, f"{int(sel.sum())} tests"))
    # Eq. 3 needs at least three pressures per grading: gradings with fewer are named and left out
    cu_all = np.round(np.asarray(cs["Cu"].values, float), 9)
    conf = np.asarray(cs["confinement"].values, float)
    enough = [c for c in np.unique(cu_all) if np.unique(conf[cu_all == c]).size >= 3]
    for c in sorted(set(np.unique(cu_all)) - set(enough)):
        out.missing.append((f"DEM CSL at Cu = {c:.3g}", f"only {np.unique(conf[cu_all == c]).size} pressure(s)"))
    cs_fit = cs.isel(test=np.flatnonzero(np.isin(cu_all, enough)))
    csl = fit_csl(cs_fit, include_all=DEM_INCLUDE_ALL)
    ctx["groups"]["fits/csl"] = csl.dataset
    try:
        law = fit_grading_law(csl)
    except TriaxdsError as exc:
        out.missing.append(("DEM Eq. 4 fit", str(exc)))
        law = None
    flat = []
    if law is not None:
        span = float(np.ptp(np.asarray(csl.dataset["Cu"].values, float)))
        flat = [k for k in ("c_e", "c_lambda") if _param(law.dataset, k) * span < LINEAR_LIMIT]
        if flat:
            out.missing.append(("DEM Eq. 4 fit", f"{', '.join(flat)} * Cu range < {LINEAR_LIMIT:g}: no curvature over "
                                "the shipped gradings, the exponential is not determined (values kept in "
                                "/fits/grading_law, not compared with Table 3)"))
        ctx["groups"]["fits/grading_law"] = law.dataset
    if law is not None and not flat:
        for k in GRADING_LAW_NAMES:
            out.rows.append(("DEM fits (Eq. 4)", k, _param(law.dataset, k), dem_preset["parameters"][k], "two-stage"))
    try:
        joint = fit_csl_joint(cs_fit, include_all=DEM_INCLUDE_ALL)
        ctx["groups"]["fits/csl_joint"] = joint.dataset
    except TriaxdsError as exc:
        out.missing.append(("DEM joint CSL fit", str(exc)))
    # e_ref by grading against Table 3's Eq. 4a: how far the YADE spheres sit from PFC3D's
    pars = dem_preset["parameters"]
    from .equations import grading_law

    for cu in np.unique(np.asarray(csl.dataset["Cu"].values, float)):
        try:
            e_ref = _param(csl.dataset, "e_ref", Cu=cu)
        except KeyError:
            continue
        paper = float(grading_law(cu, pars["a_e"], pars["b_e"], pars["c_e"]))
        out.rows.append(("DEM CSL (Eq. 3)", f"e_ref at Cu = {cu:g}", e_ref, paper, "Table 3 via Eq. 4a"))
    ctx["fits"] = {"M": fm, "csl": csl, "law": law}
    return f"M = {m:.3f}"


def _stage_dem_calibration(ctx, out):
    from .calibration import calibrate_paper_recipe
    from .exceptions import CalibrationError
    from .schema import sel_tests

    ds = ctx["dem"]
    sel = sel_tests(ds, Cu=1.0, confinement=500.0)
    if sel.sizes["test"] == 0:
        raise TriaxdsError("no DEM test at Cu = 1.0, 500 kPa to calibrate on")
    ctest = str(sel["test_id"].values[0])
    data = _first_per_key(ds)  # one test per programme (the first seed) for the prediction
    cs = ctx["groups"].get("critical_state")
    recipe = dict(calibration_test=ctest, n_increments=600, on_ill_posed="flag", include_all=DEM_INCLUDE_ALL,
                  bounds=DEM_BOUNDS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            rec = calibrate_paper_recipe("dem", data, critical_states=cs, **recipe)
        except CalibrationError as exc:
            # no grading law from these gradings: calibrate and predict within the calibration grading
            out.missing.append(("DEM prediction of other gradings", str(exc).splitlines()[0]))
            one = sel_tests(data, Cu=float(sel["Cu"].values[0]))
            rec = calibrate_paper_recipe("dem", one, critical_states=sel_tests(cs, Cu=float(sel["Cu"].values[0])),
                                         **recipe)
    ctx["groups"]["calibration/dem_paper_recipe"] = rec.calibration.to_dataset()
    ctx["groups"]["simulations/model_cu_dem"] = rec.prediction
    if rec.comparison is not None:
        ctx["groups"]["comparison_dem"] = rec.comparison
    from .presets import dem as dem_preset

    cal = rec.calibration
    out.rows.append(("DEM calibration", "cost (sum w NRMSE^2)", cal.cost, None,
                     f"start {cal.cost_initial:.3g}; " + ("well posed" if cal.success else f"FLAGGED: {cal.message}")))
    for k, v in cal.values.items():
        out.rows.append(("DEM calibration", k, v, dem_preset["parameters"].get(k), f"on {ctest}"))
    met = rec.metrics
    role = np.asarray(met["role"].values, str)
    curve = np.asarray(met["curve"].values, str)
    for c in np.unique(curve):
        pred = (role == "prediction") & (curve == c)
        if pred.any():
            out.rows.append(("DEM prediction", f"median NRMSE {c}", float(np.nanmedian(met["nrmse"].values[pred])),
                             None, f"start {float(np.nanmedian(met['nrmse_start'].values[pred])):.3g}, "
                                   f"{int(pred.sum())} tests"))
    ctx["recipe"] = rec
    return rec.calibration.message or "calibrated"


def lab_programme(material: str):
    """The paper's laboratory programme of one material as ``(model, test programme)`` (module constants)."""
    from .drivers import test_programme
    from .models import ModelCu

    model = ModelCu.from_preset(material)
    prog = LAB_PROGRAMMES[material]
    psi0 = {"drained": LAB_PSI0_DRAINED, "undrained": LAB_PSI0_UNDRAINED}
    cu, p0, e0, dr = [], [], [], []
    for drainage in ("drained", "undrained"):
        for p in prog[drainage]:
            for c in prog["Cu"]:
                cu.append(c)
                p0.append(p)
                e0.append(round(float(model.critical_void_ratio(p, c)) + psi0[drainage], 4))
                dr.append(drainage)
    if material == "glass_beads":
        for c in GLASS_BEADS_FIG16["Cu"]:
            cu.append(c)
            p0.append(GLASS_BEADS_FIG16["confinement"])
            e0.append(GLASS_BEADS_FIG16["e0"])
            dr.append("drained")
    return model, test_programme(material=material, Cu=cu, confinement=p0, e0=e0, drainage=dr,
                                 eps_max=LAB_EPS_MAX)


def _stage_lab_simulations(ctx, out):
    from .drivers import simulate

    sims = []
    for material in LAB_PROGRAMMES:
        model, prog = lab_programme(material)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sims.append(simulate(model, like=prog, n_increments=2000))
    from .schema import combine

    lab = combine(sims)
    ctx["lab"] = lab
    ctx["groups"]["simulations/model_cu_lab"] = lab
    for material in LAB_PROGRAMMES:
        sub = lab.isel(test=np.flatnonzero(np.asarray(lab["material"].values, str) == material))
        dr = np.asarray(sub["drainage"].values, str)
        out.rows.append((f"{material} programme", "tests simulated (drained/undr.)",
                         f"{int((dr == 'drained').sum())}/{int((dr == 'undrained').sum())}", None,
                         f"Model-Cu, Table 3, to eps_a = {LAB_EPS_MAX:g}"))
    return f"{lab.sizes['test']} tests"


def _stage_lab_fitback(ctx, out):
    from .critical_state import extract_critical_state, fit_csl, fit_grading_law, fit_M
    from .presets import PRESETS

    cs = extract_critical_state(ctx["lab"])
    ctx["groups"]["critical_state_lab"] = cs
    fm = fit_M(cs)
    csl = fit_csl(cs)  # tests flagged at critical state only
    law = fit_grading_law(csl)
    ctx["groups"]["fits_lab/M"] = fm.dataset
    ctx["groups"]["fits_lab/csl"] = csl.dataset
    ctx["groups"]["fits_lab/grading_law"] = law.dataset
    worst = 0.0
    for material in LAB_PROGRAMMES:
        pars = PRESETS[material]["parameters"]
        out.rows.append((f"{material} fit-back", "M", _param(fm.dataset, "M", material=material),
                         PRESETS[material]["M_measured"], "Model-Cu M from phi_mu"))
        for k in GRADING_LAW_NAMES:
            ours = _param(law.dataset, k, material=material)
            out.rows.append((f"{material} fit-back", k, ours, pars[k], "Eq. 4 of simulated CS"))
        from .equations import grading_law

        cus = np.linspace(1.0, 20.0, 96)
        fitted = grading_law(cus, *(_param(law.dataset, k, material=material) for k in ("a_e", "b_e", "c_e")))
        truth = grading_law(cus, pars["a_e"], pars["b_e"], pars["c_e"])
        err = float(np.max(np.abs(fitted - truth)))
        worst = max(worst, err)
        out.rows.append((f"{material} fit-back", "max |e_ref error| Cu 1-20", err, None, "fitted vs Table 3"))
    return f"max e_ref error {worst:.4f}"


def _stage_model_ig(ctx, out):
    from .compare import compare, ranked_table
    from .drivers import simulate, test_programme
    from .models import ModelCu, ModelIg

    cu_model = ModelCu.from_preset("glass_beads")
    cus, ps, e0 = [], [], []
    for c in FIG21["Cu"]:
        for p in FIG21["confinement"]:
            cus.append(c)
            ps.append(p)
            e0.append(round(float(cu_model.critical_void_ratio(p, c)) + LAB_PSI0_DRAINED, 4))
    prog = test_programme(material="glass_beads", Cu=cus, confinement=ps, e0=e0, drainage="drained",
                          eps_max=LAB_EPS_MAX)
    sim_cu = simulate(cu_model, like=prog, n_increments=2000)
    sim_ig = simulate(ModelIg.from_preset("glass_beads_ig"), like=prog, n_increments=2000)
    ctx["groups"]["simulations/model_cu_fig21"] = sim_cu
    ctx["groups"]["simulations/model_ig_fig21"] = sim_ig
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cmp = compare(sim_cu, sim_ig)
    ctx["groups"]["comparison"] = cmp
    ctx["fig21"] = (sim_cu, sim_ig)
    tab = ranked_table(cmp)
    for var in ("q", "e"):
        nr = np.asarray(cmp[f"nrmse_{var}"].values, float)
        out.rows.append(("Model-Ig vs Model-Cu", f"median NRMSE {var} (glass beads)", float(np.nanmedian(nr)), None,
                         f"Fig. 21 programme ({nr.size} tests), Model-Cu as reference"))
    peak = np.asarray(cmp["peak_q_rel_error"].values, float)
    out.rows.append(("Model-Ig vs Model-Cu", "median peak-q rel. difference", float(np.nanmedian(peak)), None,
                     "Model-Ig minus Model-Cu"))
    return f"{len(tab)} candidate(s) ranked"


def _stage_figures(ctx, out):
    from .figures import plot_comparison, plot_csl, plot_grading_law, plot_mohr_coulomb, plot_tests

    figdir = out.out_dir / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name):  # triaxds figures are plain matplotlib Figures: nothing to close
        path = figdir / name
        fig.savefig(path, dpi=130)
        written.append(path)

    groups = ctx["groups"]
    if "fits" in ctx:
        f = ctx["fits"]
        save(plot_csl(groups["critical_state"], f["M"], f["csl"]), "dem_csl.png")
        if f["law"] is not None:
            save(plot_grading_law(f["csl"], f["law"]), "dem_grading_law.png")
    if "fits_lab/csl" in groups:
        cs, fit_m, fit_csl = groups["critical_state_lab"], groups["fits_lab/M"], groups["fits_lab/csl"]
        lab = ctx["lab"]
        for material in LAB_PROGRAMMES:
            save(plot_csl(cs, fit_m, fit_csl, material=material), f"{material}_csl.png")
            tests = lab.isel(test=np.flatnonzero(np.asarray(lab["material"].values, str) == material))
            # the plots lab users draw, every test of the programme, with the fitted CSL
            for drainage in ("drained", "undrained"):
                part = tests.isel(test=np.flatnonzero(np.asarray(tests["drainage"].values, str) == drainage))
                if part.sizes["test"]:
                    save(plot_tests(part, fit_m=fit_m, csl=fit_csl, title=f"{material}: {drainage} tests (Model-Cu)"),
                         f"{material}_{drainage}_tests.png")
            save(plot_mohr_coulomb(tests, cs, fit_m=fit_m, material=material), f"{material}_mohr_coulomb.png")
    if "fig21" in ctx:
        save(plot_comparison(list(ctx["fig21"]), material="glass_beads"), "fig21_model_ig_vs_cu.png")
    if "recipe" in ctx:
        rec = ctx["recipe"]
        dem_ds = ctx["dem"]
        ref = dem_ds.isel(test=np.flatnonzero(np.isclose(dem_ds["confinement"].values, 500.0)))
        sim = rec.prediction.isel(test=np.flatnonzero(np.isclose(rec.prediction["confinement"].values, 500.0)))
        try:  # every DEM test (all seeds) at the gradings predicted, 500 kPa, against the prediction
            save(plot_comparison([ref, sim], Cu=np.unique(sim["Cu"].values)), "dem_vs_model_cu_500kPa.png")
        except TriaxdsError as exc:
            out.missing.append(("figure DEM vs Model-Cu", str(exc)))
    out.files.extend(written)
    return f"{len(written)} figures"


def _first_per_key(ds: xr.Dataset) -> xr.Dataset:
    """The first test of each (Cu, confinement, drainage): one seed per programme."""
    keep, seen = [], set()
    for i in range(ds.sizes["test"]):
        k = (float(ds["Cu"].values[i]), float(ds["confinement"].values[i]), str(ds["drainage"].values[i]))
        if k not in seen:
            seen.add(k)
            keep.append(i)
    return ds.isel(test=keep)


#: report kinds of the groups that are not at their conventional path (the lab analyses, the DEM comparison)
_GROUP_KINDS = {
    "critical_state_lab": "critical_state",
    "fits_lab/M": "fit_M",
    "fits_lab/csl": "fit_csl",
    "fits_lab/grading_law": "fit_grading_law",
    "comparison_dem": "comparison",
}


def _stage_outputs(ctx, out):
    from .io.archive import to_archive
    from .report import build_report

    archive = out.out_dir / "archive.nc"
    groups = {}
    for path, ds in ctx["groups"].items():
        kind = _GROUP_KINDS.get(path)
        groups[path] = ds.assign_attrs(triaxds_kind=kind) if kind else ds
    to_archive(groups, archive, mode="w")  # atomic: an earlier archive survives a failed write
    report = build_report(archive, out.out_dir / "report.html", title="triaxds: the paper reproduced")
    out.files.extend([archive, Path(report)])
    return f"{len(groups)} groups"


# ------------------------------------------------------------------------------------------------
def reproduce(out_dir, *, run_dem: bool = False, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> Outcome:
    """Run the paper's workflow (module docstring) and write ``out_dir/archive.nc``, the report and figures.

    Parameters
    ----------
    out_dir : output folder (created)
    run_dem : rerun the DEM campaign first (hours of compute) instead of the shipped archive
    workers, scheduler : dask.distributed settings of the DEM campaign
    progress : show a progress bar per stage

    Returns
    -------
    Outcome
        summary rows (ours against the paper), stages left out with the reason, timings, files.
    """
    from tqdm.auto import tqdm

    out = Outcome(Path(out_dir))
    out.out_dir.mkdir(parents=True, exist_ok=True)
    ctx = {"groups": {}, "notes": []}
    stages = [
        ("DEM data", lambda: _stage_dem_data(ctx, run_dem, workers, scheduler), ()),
        ("DEM critical states + fits", lambda: _stage_dem_fits(ctx, out), ("dem",)),
        ("DEM calibration", lambda: _stage_dem_calibration(ctx, out), ("dem",)),
        ("lab programmes", lambda: _stage_lab_simulations(ctx, out), ()),
        ("lab fit-back", lambda: _stage_lab_fitback(ctx, out), ("lab",)),
        ("Model-Ig vs Model-Cu", lambda: _stage_model_ig(ctx, out), ()),
        ("figures", lambda: _stage_figures(ctx, out), ()),
        ("archive + report", lambda: _stage_outputs(ctx, out), ()),
    ]
    bar = tqdm(stages, desc="reproduce", unit="stage", disable=not progress)
    for name, fn, needs in bar:
        bar.set_postfix_str(name)
        absent = [n for n in needs if n not in ctx]
        if absent:
            out.missing.append((name, f"needs the output of an earlier stage ({', '.join(absent)})"))
            continue
        t0 = time.perf_counter()
        try:
            fn()
        except (TriaxdsError, NotImplementedError, FileNotFoundError) as exc:
            out.missing.append((name, f"{type(exc).__name__}: {exc}".splitlines()[0]))
        out.timings[name] = time.perf_counter() - t0
    write_text(out.out_dir / "summary.txt", out.table() + "\n")
    write_text(out.out_dir / "summary.json", json.dumps(
        {"rows": [list(map(_jsonable, r)) for r in out.rows], "missing": out.missing, "timings": out.timings},
        indent=1))
    return out


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x
