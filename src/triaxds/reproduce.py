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
7. real experimental curves: the GrainLearning digitised drained tests on Toyoura sand (shipped, BSD-3),
   imported from their raw files, critical states and M, the recipe calibrated on one test with a
   published CSL (none of the tests reaches critical state), the other two predicted, per-test NRMSE,
   a figure of data against prediction, and what three such tests can and cannot determine;
8. one archive ``DIR/archive.nc``, the HTML report ``DIR/report.html``, figures ``DIR/figures/*.png``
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

from .equations import GRADING_LAW_NAMES, GRADING_LAW_OF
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


#: the GrainLearning digitised drained tests shipped in src/triaxds/data/grainlearning (BSD-3; README
#: there): Toyoura sand, e0 = 0.68 as GrainLearning prepares the specimens that reproduce them, Cu unknown
GRAINLEARNING = {
    "material": "toyoura_gl",
    "e0": 0.68,
    "confinement": {"0.2": 200.0, "0.5": 500.0, "1.0": 1000.0},
    "columns": {"e_z": "eps_a", "e_v": "eps_v", "s33_over_s11": "stress_ratio"},
    "units": {"eps_a": "%", "eps_v": "%"},
}


#: Toyoura sand's CSL from the literature (none of the GrainLearning tests reaches critical state): Li & Wang
#: (1998), Linear representation of steady-state line for sand, J. Geotech. Geoenviron. Eng. 124(12), fitting
#: Eq. 3 to Verdugo & Ishihara's (1996) Toyoura sand (p_at = 101 kPa in that source)
TOYOURA_CSL = {
    "e_ref": 0.934,
    "lambda": 0.019,
    "xi": 0.7,
    "p_at": 101.0,
    "source": "Li & Wang (1998), Toyoura sand of Verdugo & Ishihara (1996)",
}
#: the one-test recipe on the GrainLearning tests starts from Hostun sand's Table 3 values (another
#: quartz sand; the material has no preset), with Toyoura's published CSL
GRAINLEARNING_START = "hostun"


def grainlearning_file(name: str) -> Path:
    """Path of a shipped GrainLearning file (``src/triaxds/data/grainlearning``; BSD-3, see its README)."""
    from importlib import resources

    path = Path(str(resources.files("triaxds") / "data" / "grainlearning" / name))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not shipped with this installation of triaxds")
    return path


def grainlearning_tests() -> xr.Dataset:
    """The three GrainLearning digitised drained tests (0.2, 0.5, 1.0 MPa) imported from their raw files.

    Columns ``e_z`` (axial strain, %), ``e_v`` (volumetric strain, %, compression positive) and
    ``s33_over_s11`` (R = sigma_1'/sigma_3', giving q = (R - 1) sigma_3' and p' = sigma_3' (R + 2)/3 on the
    drained path); e0 = 0.68 and Cu unknown (NaN) as stated in :data:`GRAINLEARNING`.
    """
    from .io.tables import read_table
    from .schema import combine

    g = GRAINLEARNING
    tests = [
        read_table(
            grainlearning_file(f"TriaxExperimental_Test_{level}.data"),
            columns=g["columns"],
            units=g["units"],
            material=g["material"],
            drainage="drained",
            confinement=p0,
            e0=g["e0"],
            test_id=f"GL-{level}MPa",
            e0_origin="GrainLearning specimen preparation (mcTriaxCL.py)",
        )
        for level, p0 in g["confinement"].items()
    ]
    return combine(tests).assign_attrs(
        title="GrainLearning digitised drained triaxial tests on Toyoura sand",
        source_repository="https://github.com/GrainLearning/grainLearning (BSD-3-Clause)",
    )


@dataclass
class Outcome:
    """What :func:`reproduce` did: the summary rows, the stages left out, the files written."""

    out_dir: Path
    rows: list = field(default_factory=list)  # (stage, quantity, ours, paper, note)
    missing: list = field(default_factory=list)  # (stage, reason)
    statements: list = field(default_factory=list)  # (stage, plain sentence): what a data set can and cannot say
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
        for stage, text in self.statements:
            lines.append("")
            lines.append(f"{stage}: {text}")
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
    from .dem.campaign import archive_groups, campaign_spec_path

    if run_dem:
        ds = dem.campaign(dem.campaign_specs(campaign_spec_path()), workers=workers or 2, scheduler=scheduler)
        groups = archive_groups(ds)
        ds, periodic = groups["tests"], groups.get("tests_periodic")
    else:
        ds = dem.load_campaign().load()
        try:
            periodic = dem.load_campaign("periodic").load()
        except TriaxdsError:
            periodic = None
    ctx["groups"]["tests"] = ds
    ctx["dem"] = ds
    if periodic is not None:
        ctx["groups"]["tests_periodic"] = periodic
        ctx["dem_periodic"] = periodic
    return f"{ds.sizes['test']} DEM tests"


def _dem_quasi_static_rows(ds, out, where: str) -> None:
    """Rows: how many tests are quasi-static, and the worst evidence (issue 14)."""
    if "quasi_static" not in ds.coords and "quasi_static" not in ds:
        out.missing.append((f"DEM quasi-static evidence ({where})", "the archive has no quasi_static flags"))
        return
    qs = np.asarray(ds["quasi_static"].values, bool)
    out.rows.append(
        (
            "DEM quasi-static",
            f"{where}: tests quasi-static",
            f"{int(qs.sum())}/{qs.size}",
            None,
            "final 5 %: walls = contacts within 2 %, unbalanced-force ratio limit",
        )
    )
    if "qs_stress_difference" in ds and where == "walls":
        out.rows.append(
            (
                "DEM quasi-static",
                f"{where}: max wall-contact difference",
                float(np.nanmax(ds["qs_stress_difference"].values)),
                0.02,
                "axial, lateral, eta",
            )
        )
    if "qs_unbalanced_force_ratio" in ds:
        out.rows.append(
            (
                "DEM quasi-static",
                f"{where}: max unbalanced-force ratio",
                float(np.nanmax(ds["qs_unbalanced_force_ratio"].values)),
                None,
                "window means",
            )
        )
    for tid, ok, why in zip(
        np.asarray(ds["test_id"].values, str), qs, np.asarray(ds["quasi_static_reason"].values, str)
    ):
        if not ok:
            out.missing.append((f"DEM quasi-static: {tid}", why))


def _paper_e_c(cu: float, p: float) -> float:
    """Critical void ratio of Table 3's DEM laws (Eqs. 3-4) at nominal ``cu`` and ``p`` [kPa]."""
    from .equations import critical_void_ratio, grading_law
    from .presets import dem as dem_preset

    pars = dem_preset["parameters"]
    e_ref = float(grading_law(cu, pars["a_e"], pars["b_e"], pars["c_e"]))
    lam = float(grading_law(cu, pars["a_lambda"], pars["b_lambda"], pars["c_lambda"]))
    return float(critical_void_ratio(p, e_ref, lam))


def _stage_dem_fits(ctx, out):
    from .critical_state import extract_critical_state

    ds = ctx["dem"]
    _dem_quasi_static_rows(ds, out, "walls")
    if "dem_periodic" in ctx:
        _dem_quasi_static_rows(ctx["dem_periodic"], out, "periodic")
    cs = extract_critical_state(ds)
    ctx["groups"]["critical_state"] = cs
    _dem_state_rows(ds, cs, out)
    fm, m = _dem_M_rows(cs, ctx, out)
    csl, law, enough = _dem_csl_fits(cs, ctx, out)
    # e_ref by grading against Table 3's Eq. 4a: how far the YADE spheres sit from PFC3D's
    from .equations import grading_law
    from .presets import dem as dem_preset

    pars = dem_preset["parameters"]
    for cu in enough if csl is not None else []:
        try:
            e_ref = _param(csl.dataset, "e_ref", Cu=cu)
        except KeyError:
            continue
        paper = float(grading_law(cu, pars["a_e"], pars["b_e"], pars["c_e"]))
        out.rows.append(("DEM CSL (Eq. 3)", f"e_ref at Cu = {cu:g}", e_ref, paper, "Table 3 via Eq. 4a"))
    ctx["fits"] = {"M": fm, "csl": csl, "law": law}
    if "dem_periodic" in ctx:
        _dem_periodic_check(ctx, out, cs, m)
    return f"M = {m:.3f}"


def _dem_state_rows(ds, cs, out) -> None:
    """e0 of the paper's mu_ini-calibrated gradings (0.687 at 500 kPa), the critical void ratio of every
    test (first seed at each Cu and confinement) against Table 3's laws at the same p' (Eqs. 3-4), and
    how many pass the stationarity test."""
    first = _first_per_key(ds)
    cs_first = cs.isel(
        test=[
            int(np.flatnonzero(np.asarray(cs["test_id"].values) == t)[0]) for t in np.asarray(first["test_id"].values)
        ]
    )
    order = np.lexsort((np.asarray(first["confinement"].values, float), np.asarray(first["Cu"].values, float)))
    for i in order:
        cu, p = float(first["Cu"].values[i]), float(first["confinement"].values[i])
        if p == 500.0:
            meas = f", measured Cu {float(first['Cu_measured'].values[i]):.3g}" if "Cu_measured" in first else ""
            e0 = float(first["e0"].values[i])
            if cu <= 1.8:
                out.rows.append(("DEM specimens", f"e0 at Cu = {cu:g}", e0, 0.687, f"500 kPa{meas}"))
            else:
                note = f"generated at e = 0.667, mu_ini = 0.5 (paper){meas}"
                out.rows.append(("DEM specimens", f"e0 at Cu = {cu:g}", e0, None, note))
        p_cs = float(cs_first["p_cs"].values[i])
        out.rows.append(
            (
                "DEM critical states",
                f"e_c at Cu = {cu:g}, {p:g} kPa",
                float(cs_first["e_cs"].values[i]),
                _paper_e_c(cu, p_cs),
                f"final 5 %, p' = {p_cs:.0f} kPa; paper: Table 3 via Eqs. 3-4",
            )
        )
    ok = int(np.asarray(cs["at_critical_state"].values, bool).sum())
    out.rows.append(
        (
            "DEM critical states",
            "pass the stationarity test",
            f"{ok}/{cs.sizes['test']}",
            None,
            "changes of e, q/p', q, p' over the final 5 % of strain",
        )
    )


def _dem_M_rows(cs, ctx, out):
    """M of the DEM critical states and the mean eta_cs of each grading; returns (fit, M).

    The paper's method for its noisy DEM curves: the final-5 % average of every test is its critical
    state (DEM_INCLUDE_ALL); the stationarity flags stay in /critical_state and in the report."""
    from .critical_state import fit_M

    fm = fit_M(cs, include_all=DEM_INCLUDE_ALL)
    ctx["groups"]["fits/M"] = fm.dataset
    m = _param(fm.dataset, "M")
    out.rows.append(("DEM fits", "M", m, PAPER_DEM_M, f"+/- {_param(fm.dataset, 'M_stderr'):.2g}"))
    eta = np.asarray(cs["eta_cs"].values, float)
    for cu in np.unique(np.asarray(cs["Cu"].values, float)):
        sel = np.isclose(np.asarray(cs["Cu"].values, float), cu)
        out.rows.append(
            (
                "DEM critical states",
                f"mean eta_cs at Cu = {cu:.3g}",
                float(np.nanmean(eta[sel])),
                PAPER_DEM_M,
                f"{int(sel.sum())} tests",
            )
        )
    return fm, m


def _dem_csl_fits(cs, ctx, out):
    """Eq. 3 per grading, Eq. 4 two-stage and the joint Eq. 3+4 fit; returns (csl fit, law fit, the
    gradings with three pressures).

    Eq. 3 per grading (two parameters, xi fixed) needs at least three pressures for a standard error:
    gradings with fewer are named; Eq. 4 then comes from the joint Eq. 3+4 fit of all critical states."""
    from .critical_state import fit_csl, fit_csl_joint, fit_grading_law

    cu_all = np.round(np.asarray(cs["Cu"].values, float), 9)
    conf = np.asarray(cs["confinement"].values, float)
    n_conf = {c: np.unique(conf[cu_all == c]).size for c in np.unique(cu_all)}
    enough = [c for c, n in n_conf.items() if n >= 3]
    for c in sorted(set(n_conf) - set(enough)):
        out.missing.append(
            (
                f"DEM CSL (Eq. 3) at Cu = {c:.3g}",
                f"{n_conf[c]} pressure(s) "
                f"({', '.join(f'{x:g}' for x in np.unique(conf[cu_all == c]))} kPa): a per-grading fit "
                "needs 3; the grading enters the joint fit of Eqs. 3-4",
            )
        )
    csl = law = None
    if enough:
        csl = fit_csl(cs.isel(test=np.flatnonzero(np.isin(cu_all, enough))), include_all=DEM_INCLUDE_ALL)
        ctx["groups"]["fits/csl"] = csl.dataset
        try:
            law = fit_grading_law(csl)
        except TriaxdsError as exc:
            out.missing.append(("DEM Eq. 4 fit (two-stage)", str(exc)))
    else:
        out.missing.append(("DEM Eq. 4 fit (two-stage)", "no grading has 3 pressures for its own Eq. 3 fit"))
    if law is not None:
        ctx["groups"]["fits/grading_law"] = law.dataset
        _dem_law_rows(law.dataset, "DEM fits (Eq. 4)", "two-stage", cu_all, out)
    try:
        joint = fit_csl_joint(cs, include_all=DEM_INCLUDE_ALL)
    except TriaxdsError as exc:
        out.missing.append(("DEM joint CSL fit (Eqs. 3-4)", str(exc)))
    else:
        ctx["groups"]["fits/csl_joint"] = joint.dataset
        _dem_law_rows(
            joint.dataset, "DEM fits (Eqs. 3-4 joint)", f"joint fit of {cs.sizes['test']} critical states", cu_all, out
        )
        ctx["dem_joint"] = joint
    return csl, law, enough


def _dem_law_rows(ds, stage: str, how: str, cu_all: np.ndarray, out) -> list[str]:
    """The grading law's parameters against Table 3; a curvature c the gradings do not fix (standard
    error not below the value, or c * Cu range below LINEAR_LIMIT) is named, with its line of Eq. 4."""
    from .presets import dem as dem_preset

    pars = dem_preset["parameters"]
    cu_range = f"nominal Cu {np.min(cu_all):g}-{np.max(cu_all):g}"
    span = float(np.ptp(cu_all))
    bad = []
    for k in ("c_e", "c_lambda"):
        v, se = _param(ds, k), _param(ds, f"{k}_stderr")
        if not (np.isfinite(v) and np.isfinite(se) and se < abs(v)) or abs(v) * span < LINEAR_LIMIT:
            bad.append(k)
            why = (
                "standard error not below the value"
                if not (np.isfinite(se) and se < abs(v))
                else f"c * Cu range < {LINEAR_LIMIT:g}: no curvature to fix c"
            )
            out.missing.append(
                (
                    stage,
                    f"{k} = {v:.3g} +/- {se:.2g} over {cu_range}: not determined by the "
                    f"shipped gradings ({why}); its line of Eq. 4 is kept in the archive, not "
                    "compared with Table 3",
                )
            )
    for k in GRADING_LAW_NAMES:
        if ("c_e" in bad and k.endswith("_e")) or ("c_lambda" in bad and k.endswith("_lambda")):
            continue
        v, se = _param(ds, k), _param(ds, f"{k}_stderr")
        if not (np.isfinite(se) and se < abs(v)):
            out.missing.append(
                (stage, f"{k} = {v:.3g} +/- {se:.2g}: not determined (standard error not below the value)")
            )
            continue
        out.rows.append((stage, k, v, pars[k], f"{how}, +/- {se:.2g}"))
    return bad


def _window_mean(ds, name: str, i: int, window: float = 0.05) -> float:
    eps = np.asarray(ds["eps_a"].values[i], float)
    v = np.asarray(ds[name].values[i], float)
    sel = np.isfinite(eps) & (eps >= np.nanmax(eps) - window - 1e-12) & np.isfinite(v)
    return float(np.mean(v[sel])) if sel.any() else float("nan")


def _dem_periodic_check(ctx, out, cs_walls, m_walls: float) -> None:
    """The periodic cell as an independent check: M, and e_c against the wall box and its interior."""
    from .critical_state import extract_critical_state, fit_csl, fit_M

    per = ctx["dem_periodic"]
    cs = extract_critical_state(per)
    ctx["groups"]["critical_state_periodic"] = cs
    fm = fit_M(cs, include_all=DEM_INCLUDE_ALL)
    ctx["groups"]["fits_periodic/M"] = fm.dataset
    out.rows.append(
        (
            "DEM periodic check",
            "M (periodic cell)",
            _param(fm.dataset, "M"),
            m_walls,
            f"+/- {_param(fm.dataset, 'M_stderr'):.2g}; 'paper' column: M of the wall box",
        )
    )
    walls = ctx["dem"]
    for i in range(per.sizes["test"]):
        cu, p = float(per["Cu"].values[i]), float(per["confinement"].values[i])
        j = [
            k
            for k in range(walls.sizes["test"])
            if float(walls["Cu"].values[k]) == cu and float(walls["confinement"].values[k]) == p
        ]
        if not j:
            continue
        e_box = float(cs_walls["e_cs"].values[j[0]])
        e_int = _window_mean(walls, "e_interior", j[0]) if "e_interior" in walls else float("nan")
        out.rows.append(
            (
                "DEM periodic check",
                f"e_c at Cu = {cu:g}, {p:g} kPa",
                float(cs["e_cs"].values[i]),
                e_box,
                f"periodic vs wall box; wall-box interior {e_int:.4f}",
            )
        )
    try:
        csl = fit_csl(cs, include_all=DEM_INCLUDE_ALL)
        ctx["groups"]["fits_periodic/csl"] = csl.dataset
    except TriaxdsError as exc:
        out.missing.append(("DEM periodic CSL fit (Eq. 3)", str(exc)))


def _stage_dem_calibration(ctx, out):
    from .calibration import CalibrationWarning, calibrate_paper_recipe
    from .exceptions import CalibrationError
    from .schema import sel_tests

    ds = ctx["dem"]
    sel = sel_tests(ds, Cu=1.0, confinement=500.0)
    if sel.sizes["test"] == 0:
        raise TriaxdsError("no DEM test at Cu = 1.0, 500 kPa to calibrate on")
    ctest = str(sel["test_id"].values[0])
    data = _first_per_key(ds)  # one test per programme (the first seed) for the prediction
    cs = ctx["groups"].get("critical_state")
    recipe = dict(
        calibration_test=ctest, n_increments=600, errors="flag", include_all=DEM_INCLUDE_ALL, bounds=DEM_BOUNDS
    )
    # errors="flag": what the calibration cannot determine is in the summary rows and the report, so its
    # CalibrationWarning is not repeated on the console (any other warning is shown)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        fell_back = False
        try:
            rec = calibrate_paper_recipe("dem", data, critical_states=cs, **recipe)
        except CalibrationError as exc:
            # no grading law from these gradings: calibrate and predict within the calibration grading
            fell_back = True
            cu0 = float(sel["Cu"].values[0])
            others = sorted({float(c) for c in np.asarray(data["Cu"].values, float)} - {cu0})
            out.missing.append(
                (
                    f"DEM prediction of the other gradings (Cu = {', '.join(f'{c:g}' for c in others)})",
                    "not run: their CSL needs Eq. 4, which the shipped critical states do not determine "
                    f"({str(exc).splitlines()[0]})",
                )
            )
            one = sel_tests(data, Cu=cu0)
            cs_one = sel_tests(cs, Cu=cu0)
            try:
                rec = calibrate_paper_recipe("dem", one, critical_states=cs_one, **recipe)
            except CalibrationError:
                two = _csl_through_two(cs_one)
                if two is None:
                    raise
                out.missing.append((f"DEM CSL of the calibration grading (Cu = {cu0:g})", two["source"]))
                rec = calibrate_paper_recipe("dem", one, csl=two, **recipe)
    ctx["groups"]["calibration/dem_paper_recipe"] = rec.calibration.to_dataset()
    # the CSL fit the recipe used (the joint fit, or its nested law with lambda independent of Cu)
    used = getattr(rec.csl_fit, "dataset", None)
    if used is not None and "constant" in str(used.attrs.get("lambda_law", "")):
        # the nested grading law the recipe fell back on: in the archive and the report beside Eq. 4b's
        ctx["groups"]["fits/csl_joint_lambda_constant"] = used
        ctx["dem_csl_used"] = rec.csl_fit
    ctx["groups"]["simulations/model_cu_dem"] = rec.prediction
    if rec.comparison is not None:
        ctx["groups"]["comparison_dem"] = rec.comparison
    from .presets import dem as dem_preset

    out.rows.append(("DEM calibration", "CSL", "fitted", None, rec.csl_source))
    _calibration_rows(out, "DEM calibration", rec.calibration, dem_preset["parameters"], ctest)
    met = rec.metrics
    role = np.asarray(met["role"].values, str)
    curve = np.asarray(met["curve"].values, str)
    for c in np.unique(curve):
        pred = (role == "prediction") & (curve == c)
        if pred.any():
            out.rows.append(
                (
                    "DEM prediction",
                    f"median NRMSE {c}",
                    float(np.nanmedian(met["nrmse"].values[pred])),
                    None,
                    f"start {float(np.nanmedian(met['nrmse_start'].values[pred])):.3g}, {int(pred.sum())} tests",
                )
            )
    # per grading: which of the predicted gradings have their CSL determined by the shipped data (the
    # joint Eq. 3+4 fit, where its parameters have standard errors below their values)
    tid = np.asarray(met["test_id"].values, str)
    cu_of = dict(zip(np.asarray(data["test_id"].values, str), np.asarray(data["Cu"].values, float)))
    undetermined = (
        str(np.ravel(used["not_determined"].values)[0]) if used is not None and "not_determined" in used else ""
    )
    for cu in sorted({cu_of[t] for t in tid[role == "prediction"] if t in cu_of}):
        sel = (role == "prediction") & np.isin(tid, [t for t, c in cu_of.items() if c == cu])
        for c in ("q", "eps_v"):
            s = sel & (curve == c)
            if s.any():
                out.rows.append(
                    (
                        "DEM prediction",
                        f"NRMSE {c} at Cu = {cu:g}",
                        float(np.nanmedian(met["nrmse"].values[s])),
                        None,
                        f"{int(s.sum())} test(s)",
                    )
                )
    if undetermined and not fell_back:
        out.missing.append(
            (
                "DEM prediction of other gradings: CSL",
                f"the predicted gradings' CSL comes from {rec.csl_source}, which the shipped data do not fully "
                f"determine ({undetermined}): the predictions above use it as fitted",
            )
        )
    ctx["recipe"] = rec
    return rec.calibration.message or "calibrated"


def _csl_through_two(cs) -> dict | None:
    """Eq. 3 (xi = 0.9) through the critical states of one grading at two pressures: exact, so with no
    standard error; None unless there are exactly two pressures a factor 2 apart and lambda > 0."""
    from .equations import P_AT, XI_PAPER

    p = np.asarray(cs["p_cs"].values, float)
    e = np.asarray(cs["e_cs"].values, float)
    ok = np.isfinite(p) & np.isfinite(e) & (p > 0)
    p, e = p[ok], e[ok]
    if np.unique(np.round(p, 6)).size != 2 or p.max() / p.min() < 2.0:
        return None
    slope, e_ref = np.polyfit((p / P_AT) ** XI_PAPER, e, 1)
    if not slope < 0:
        return None
    return {
        "e_ref": float(e_ref),
        "lambda": float(-slope),
        "source": f"Eq. 3 through its {p.size} critical states at p' = {p.min():.0f} and {p.max():.0f} kPa "
        f"(e_ref = {e_ref:.4f}, lambda = {-slope:.4g}, xi = {XI_PAPER:g}): exact, no standard error",
    }


def _calibration_rows(out, stage, cal, paper: dict | None, ctest: str) -> None:
    """Summary rows of a calibration: the cost, and each parameter -- or "not determined" with the reason
    (a standard error above the value, a bound), never the number."""
    out.rows.append(
        (
            stage,
            "cost (sum w NRMSE^2)",
            cal.cost,
            None,
            f"start {cal.cost_initial:.3g}; " + ("well posed" if cal.success else f"FLAGGED: {cal.message}"),
        )
    )
    undetermined = {k: m for k in cal.varied for m in cal.ill_posed if f"'{k}'" in m and "not determined" in m}
    for k, v in cal.values.items():
        why = undetermined.get(k) or next(
            (f"tied to {cal.tied[k]}, not determined" for u in undetermined if k in cal.tied and u in cal.tied[k]), ""
        )
        if why:
            out.rows.append((stage, k, "not determined", (paper or {}).get(k), why.replace(f"parameter '{k}' ", "")))
        else:
            err = cal.stderr.get(k, np.nan)
            out.rows.append(
                (stage, k, v, (paper or {}).get(k), f"+/- {err:.2g} on {ctest}" if np.isfinite(err) else f"on {ctest}")
            )


def recipe_nrmse(rec) -> dict:
    """Per test and curve NRMSE of a recipe, ``{(test_id, curve): (role, nrmse)}``."""
    m = rec.metrics
    return {
        (str(t), str(c)): (str(r), float(v))
        for t, c, r, v in zip(m["test_id"].values, m["curve"].values, m["role"].values, m["nrmse"].values)
    }


def _stage_grainlearning(ctx, out):
    """Real experimental curves: the GrainLearning digitised drained tests on Toyoura sand."""
    from .calibration import CalibrationWarning, calibrate_paper_recipe
    from .critical_state import extract_critical_state, fit_csl_all

    stage = "GrainLearning (lab)"
    data = grainlearning_tests()
    ctx["groups"]["grainlearning/tests"] = data
    out.rows.append(
        (
            stage,
            "tests imported from raw files",
            f"{data.sizes['test']}",
            None,
            "Toyoura sand, drained, 0.2/0.5/1.0 MPa, e0 = 0.68, Cu unknown (BSD-3)",
        )
    )
    cs = extract_critical_state(data)
    ctx["groups"]["grainlearning/critical_state"] = cs
    n_ok = int(np.asarray(cs["at_critical_state"].values, bool).sum())
    de = np.asarray(cs["delta_e"].values, float)
    out.rows.append(
        (
            stage,
            "tests at critical state",
            f"{n_ok}/{cs.sizes['test']}",
            None,
            f"e still rises by {de.min():.3f}-{de.max():.3f} over the final 5 % (limit 0.005)",
        )
    )
    eta = np.asarray(cs["eta_cs"].values, float)
    out.rows.append(
        (
            stage,
            "M upper bound",
            float(np.nanmin(eta)),
            None,
            "smallest final q/p' of tests still dilating (dilating: q/p' > M)",
        )
    )
    fits = fit_csl_all(cs, include_all=True)  # the paper's final-5 % averages, flagged as not at CS
    ctx["groups"]["grainlearning/fits/M"] = fits.M.dataset.assign_attrs(
        note="final-window averages of tests that did not reach critical state (include_all)"
    )
    ctx["groups"]["grainlearning/fits/csl"] = fits.groups()["fits/csl"]
    for k in ("e_ref", "lambda"):
        c = fits.csl.dataset
        why = str(np.ravel(c["not_determined"].values)[0]) if "not_determined" in c else ""
        own = [w for w in why.split("; ") if w.startswith(k)]
        out.rows.append(
            (
                stage,
                f"Eq. 3 {k} (final-window averages)",
                "not determined" if own else float(np.ravel(c[k].values)[0]),
                None,
                own[0] if own else "include_all",
            )
        )
    # errors="flag": the parameters these tests cannot determine are reported in the summary rows and the
    # report ("not determined"), so their CalibrationWarning is not repeated on the console
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        rec = calibrate_paper_recipe(GRAINLEARNING_START, data, csl=TOYOURA_CSL, n_increments=600, errors="flag")
    ctx["grainlearning_recipe"] = rec
    ctx["groups"]["grainlearning/calibration"] = rec.calibration.to_dataset()
    ctx["groups"]["grainlearning/simulations/model_cu"] = rec.prediction
    if rec.comparison is not None:
        ctx["groups"]["grainlearning/comparison"] = rec.comparison
    out.rows.append((stage, "CSL", "given", None, rec.csl_source))
    out.rows.append((stage, "calibration test", rec.calibration_test, None, rec.calibration_choice))
    _calibration_rows(out, stage, rec.calibration, None, rec.calibration_test)
    by = recipe_nrmse(rec)
    for (tid, curve), (role, v) in by.items():
        out.rows.append((stage, f"NRMSE {curve} {tid}", v, None, role))
    for curve in ("q", "eps_v"):
        pred = [v for (t, c), (r, v) in by.items() if c == curve and r == "prediction"]
        if pred:
            out.rows.append(
                (
                    stage,
                    f"median / worst NRMSE {curve}",
                    f"{np.median(pred):.3g} / {np.max(pred):.3g}",
                    None,
                    f"{len(pred)} predicted tests",
                )
            )
    cal = rec.calibration
    fixed = [
        k
        for k in ("G_p", "D", "phi_mu", "G0")
        if k in cal.varied and not any(f"'{k}'" in m and "not determined" in m for m in cal.ill_posed)
    ]
    loose = [k for k in cal.varied if k not in fixed]
    out.statements.append(
        (
            stage,
            (
                f"three drained tests of one density (e0 = 0.68) at three pressures, none at critical state by the end of "
                f"their records (8-14 % strain).  They do not determine the CSL (no critical state; their final-window "
                f"averages give lambda < 0), nor M (only the bound M < {np.nanmin(eta):.2f}, against M = 1.25 published for "
                f"Toyoura sand by Verdugo & Ishihara 1996), nor Eq. 4 (one grading, Cu unknown), nor how the response "
                f"depends on density (one e0).  With the CSL taken from the literature, the test {rec.calibration_test} "
                f"determines {', '.join(fixed)}"
                + (
                    f" but not {', '.join(loose)} (the digitised records hold no small-strain data: they start at 0.3 % "
                    "strain)"
                    if loose
                    else ""
                )
                + "; the other two tests check the pressure dependence."
            ),
        )
    )
    return f"{n_ok} at critical state; {rec.calibration.message}"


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
    return model, test_programme(material=material, Cu=cu, confinement=p0, e0=e0, drainage=dr, eps_max=LAB_EPS_MAX)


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
        out.rows.append(
            (
                f"{material} programme",
                "tests simulated (drained/undr.)",
                f"{int((dr == 'drained').sum())}/{int((dr == 'undrained').sum())}",
                None,
                f"Model-Cu, Table 3, to eps_a = {LAB_EPS_MAX:g}",
            )
        )
    return f"{lab.sizes['test']} tests"


def _fig16_tests(ds: xr.Dataset) -> np.ndarray:
    """Mask of the Fig. 16 glass-bead tests (one e0 at 100 kPa for every grading: a behaviour figure, not
    part of the loose CSL programme of Figs. 11-13)."""
    f = GLASS_BEADS_FIG16
    return (
        (np.asarray(ds["material"].values, str) == "glass_beads")
        & (np.asarray(ds["drainage"].values, str) == "drained")
        & np.isclose(np.asarray(ds["confinement"].values, float), f["confinement"])
        & np.isclose(np.asarray(ds["e0"].values, float), f["e0"])
    )


def _stage_lab_fitback(ctx, out):
    from .critical_state import extract_critical_state, fit_csl, fit_grading_law, fit_M
    from .presets import PRESETS

    # the paper fits its CSLs to the loose specimens of Figs. 11-13: the Fig. 16 specimens (dense of
    # critical at small Cu, still dilating at 30 % strain) are left out of the fit-back
    lab = ctx["lab"]
    cs = extract_critical_state(lab.isel(test=np.flatnonzero(~_fig16_tests(lab))))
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
        out.rows.append(
            (
                f"{material} fit-back",
                "M",
                _param(fm.dataset, "M", material=material),
                PRESETS[material]["M_measured"],
                "Model-Cu M from phi_mu",
            )
        )
        for k in GRADING_LAW_NAMES:
            ours = _param(law.dataset, k, material=material)
            out.rows.append((f"{material} fit-back", k, ours, pars[k], "Eq. 4 of simulated CS"))
        from .equations import grading_law

        cus = np.linspace(1.0, 20.0, 96)
        fitted = grading_law(cus, *(_param(law.dataset, k, material=material) for k in GRADING_LAW_OF["e_ref"]))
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
    prog = test_programme(
        material="glass_beads", Cu=cus, confinement=ps, e0=e0, drainage="drained", eps_max=LAB_EPS_MAX
    )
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
        out.rows.append(
            (
                "Model-Ig vs Model-Cu",
                f"median NRMSE {var} (glass beads)",
                float(np.nanmedian(nr)),
                None,
                f"Fig. 21 programme ({nr.size} tests), Model-Cu as reference",
            )
        )
    peak = np.asarray(cmp["peak_q_rel_error"].values, float)
    out.rows.append(
        (
            "Model-Ig vs Model-Cu",
            "median peak-q rel. difference",
            float(np.nanmedian(peak)),
            None,
            "Model-Ig minus Model-Cu",
        )
    )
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
            from .report.sections import determined_only

            # a parameter of Eq. 4 the gradings do not determine draws no line
            law = determined_only(f["law"].dataset)
            save(plot_grading_law(f["csl"], law), "dem_grading_law.png")
    if "dem_joint" in ctx:
        from .figures.csl import plot_csl_surface

        cs = groups["critical_state"]
        # the CSLs of the grading law the recipe used: Eq. 4b's where the gradings determine it, else the
        # law with lambda independent of Cu (not a lambda law the data do not fix)
        save(
            plot_csl_surface(
                ctx.get("dem_csl_used", ctx["dem_joint"]),
                material=str(cs["material"].values[0]),
                cus=tuple(float(c) for c in np.unique(cs["Cu"].values)),
            ),
            "dem_csl_joint.png",
        )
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
                    save(
                        plot_tests(part, fit_m=fit_m, csl=fit_csl, title=f"{material}: {drainage} tests (Model-Cu)"),
                        f"{material}_{drainage}_tests.png",
                    )
            save(plot_mohr_coulomb(tests, cs, fit_m=fit_m, material=material), f"{material}_mohr_coulomb.png")
    if "fig21" in ctx:
        save(plot_comparison(list(ctx["fig21"]), material="glass_beads"), "fig21_model_ig_vs_cu.png")
    if "grainlearning_recipe" in ctx:
        from .figures.lab import plot_lab_curves

        rec = ctx["grainlearning_recipe"]
        by = recipe_nrmse(rec)
        labels = {t: f"NRMSE q {by[(t, 'q')][1]:.3f}, eps_v {by[(t, 'eps_v')][1]:.3f}" for t, _ in by}
        roles = {t: r for (t, _), (r, _) in by.items()}
        save(
            plot_lab_curves(
                ctx["groups"]["grainlearning/tests"],
                rec.prediction,
                nrmse=labels,
                roles=roles,
                title="GrainLearning digitised drained tests (Toyoura sand) and Model-Cu calibrated on "
                f"{rec.calibration_test} with Li & Wang's (1998) CSL",
            ),
            "grainlearning_data_vs_model_cu.png",
        )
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
    "critical_state_periodic": "critical_state",
    "fits_periodic/M": "fit_M",
    "fits_periodic/csl": "fit_csl",
    "critical_state_lab": "critical_state",
    "fits_lab/M": "fit_M",
    "fits_lab/csl": "fit_csl",
    "fits_lab/grading_law": "fit_grading_law",
    "comparison_dem": "comparison",
    "grainlearning/tests": "tests",
    "grainlearning/critical_state": "critical_state",
    "grainlearning/fits/M": "fit_M",
    "grainlearning/fits/csl": "fit_csl",
    "grainlearning/calibration": "calibration",
    "grainlearning/simulations/model_cu": "simulation",
    "grainlearning/comparison": "comparison",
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
def reproduce(
    out_dir, *, run_dem: bool = False, workers: int | None = None, scheduler: str | None = None, progress: bool = True
) -> Outcome:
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
        ("GrainLearning lab curves", lambda: _stage_grainlearning(ctx, out), ()),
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
    write_text(
        out.out_dir / "summary.json",
        json.dumps(
            {
                "rows": [list(map(_jsonable, r)) for r in out.rows],
                "missing": out.missing,
                "statements": out.statements,
                "timings": out.timings,
            },
            indent=1,
        ),
    )
    return out


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x
