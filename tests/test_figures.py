"""Image tests of the plots lab users draw (triaxds.figures.tests, .mohr, .compare): each draws every test, has
its labels with units, is not blank, takes ax=, displays inline in Jupyter, and shows the science it claims
(the CSL through the critical states, Mohr circles tangent to their envelope, readable log ticks)."""

from __future__ import annotations

import io
import itertools
import warnings

import matplotlib.image as mpimg
import numpy as np
import pytest
import xarray as xr
from matplotlib.figure import Figure

import triaxds
from triaxds.critical_state import extract_critical_state, fit_M
from triaxds.equations import critical_void_ratio, friction_from_stress_ratio, grading_law
from triaxds.figures import base, mohr
from triaxds.figures import compare as fcompare
from triaxds.figures import tests as ftests
from triaxds.models import ModelCu
from triaxds.presets import PRESETS

CUS = (1.5, 3.0, 6.0)
CONF = (100.0, 200.0, 400.0)


@pytest.fixture(scope="module")
def programme():
    """Model-Cu (Hostun sand, Table 3) drained tests at three gradings and confinements, plus undrained tests
    of two densities at 400 kPa: 13 tests."""
    cu = [c for c in CUS for _ in CONF] + [3.0, 3.0, 6.0, 6.0]
    pc = [p for _ in CUS for p in CONF] + [400.0] * 4
    e0 = [0.80] * 9 + [0.70, 0.74, 0.70, 0.74]
    dr = ["drained"] * 9 + ["undrained"] * 4
    prog = triaxds.test_programme(material="hostun", Cu=cu, confinement=pc, e0=e0, drainage=dr, eps_max=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a loose undrained specimen may liquefy: flagged
        return triaxds.simulate(ModelCu.from_preset("hostun"), prog, n_increments=400)


def _png(fig) -> np.ndarray:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    buf.seek(0)
    return mpimg.imread(buf)[..., :3]


def _not_blank(fig):
    img = _png(fig)
    ink = (img < 0.9).any(axis=-1).mean()  # share of pixels that are not (near) white
    assert img.std() > 0.05 and ink > 0.02, (img.std(), ink)
    colours = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    assert len(colours) > 30  # several curve colours, not a single-colour drawing


def _curves(ax) -> int:
    """Number of test curves on an axes (one LineCollection segment per test)."""
    return sum(len(c.get_segments()) for c in ax.collections if str(c.get_label()).startswith("_tests_style"))


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for leg in [ax.get_legend()] if leg for t in leg.get_texts()] + [
        t.get_text() for leg in fig.legends for t in leg.get_texts()
    ]


SINGLE = [  # function, tests it draws (drainage), x label unit, y label unit
    (ftests.plot_deviator_stress, None, "[%]", "[kPa]"),
    (ftests.plot_volumetric_strain, "drained", "[%]", "[%]"),
    (ftests.plot_pore_pressure, "undrained", "[%]", "[kPa]"),
    (ftests.plot_mean_stress, "undrained", "[%]", "[kPa]"),
    (ftests.plot_stress_ratio, None, "[%]", "[-]"),
    (ftests.plot_stress_path, None, "[kPa]", "[kPa]"),
    (ftests.plot_void_ratio, None, "[kPa]", "[-]"),
]


@pytest.mark.parametrize("fn, drainage, xunit, yunit", SINGLE, ids=[s[0].__name__ for s in SINGLE])
def test_each_plot_draws_every_test_with_units(programme, fn, drainage, xunit, yunit):
    fig = fn(programme)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    n = programme.sizes["test"] if drainage is None else int((programme.drainage.values == drainage).sum())
    assert _curves(ax) == n
    assert ax.get_xlabel().endswith(xunit) and ax.get_ylabel().endswith(yunit)
    texts = _legend_texts(fig)
    for cu in CUS if drainage != "undrained" else (3.0, 6.0):
        assert f"Cu = {cu:g}" in texts, texts
    if drainage is None:  # mixed drainage: the line style tells drained from undrained
        assert "drained" in texts and "undrained" in texts
    _not_blank(fig)


def test_wrong_tests_for_a_plot_are_a_clear_error(programme):
    drained = programme.isel(test=np.flatnonzero(programme.drainage.values == "drained"))
    with pytest.raises(triaxds.SchemaError, match="no undrained tests"):
        ftests.plot_pore_pressure(drained)
    with pytest.raises(triaxds.SchemaError, match="'u'"):
        ftests.plot_pore_pressure(programme.drop_vars("u"))
    with pytest.raises(triaxds.SchemaError, match="tests dataset"):
        ftests.plot_deviator_stress(xr.Dataset())


def test_stress_path_csl_is_q_equals_M_p(programme):
    cs = extract_critical_state(programme)
    m = fit_M(cs, include_all=True)
    fig = ftests.plot_stress_path(programme, fit_m=m)
    ax = fig.axes[0]
    (line,) = [ln for ln in ax.lines if ln.get_color() == "black"]
    x, y = line.get_data()
    M = float(m.dataset["M"].values[0])
    assert y[-1] / x[-1] == pytest.approx(M)
    # drained paths at constant radial stress rise with slope 3 from p'0
    seg = next(s for c in ax.collections for s in c.get_segments())
    dq, dp = seg[-1, 1] - seg[0, 1], seg[-1, 0] - seg[0, 0]
    assert dq / dp == pytest.approx(3.0, rel=1e-6)
    assert any(t.startswith("CSL q = M p', M = ") for t in _legend_texts(fig))


def test_void_ratio_csl_passes_through_the_critical_states(programme):
    # Model-Cu's CSL is Eq. 3 with the Eq. 4 parameters of Table 3: drained tests sheared to 50 % end on it
    pars = PRESETS["hostun"]["parameters"]
    law = xr.Dataset(
        {k: ("material", [pars[k]]) for k in ("a_e", "b_e", "c_e", "a_lambda", "b_lambda", "c_lambda")},
        coords={"material": ["hostun"]},
    )
    fig = ftests.plot_void_ratio(programme, law=law)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    drained = programme.isel(test=np.flatnonzero(programme.drainage.values == "drained"))
    for i in range(drained.sizes["test"]):
        last = np.flatnonzero(np.isfinite(drained.p.values[i]))[-1]
        cu, p, e = float(drained.Cu[i]), float(drained.p[i, last]), float(drained.e[i, last])
        ec = critical_void_ratio(
            p,
            grading_law(cu, pars["a_e"], pars["b_e"], pars["c_e"]),
            grading_law(cu, pars["a_lambda"], pars["b_lambda"], pars["c_lambda"]),
        )
        assert abs(e - ec) < 0.02, (cu, p, e, ec)
    # one CSL per grading, in the grading's colour, only positive void ratios
    csl_lines = [ln for ln in ax.lines if ln.get_linestyle() == "-"]
    assert len(csl_lines) == len(CUS)
    assert all(np.nanmin(ln.get_ydata()) > 0 for ln in csl_lines)
    # an NCL (callable) is drawn and named
    fig = ftests.plot_void_ratio(programme, law=law, ncl=lambda p: 0.9 - 0.05 * np.log10(p))
    assert "NCL" in _legend_texts(fig)


def test_overview_draws_every_plot_once_per_test(programme):
    fig = ftests.plot_tests(programme)
    n, nd = programme.sizes["test"], int((programme.drainage.values == "drained").sum())
    kinds = ftests.overview_panels(programme)
    assert kinds == ["q-eps_a", "eps_v-eps_a", "u-eps_a", "p-eps_a", "eta-eps_a", "q-p", "e-p"]
    want = {"q-eps_a": n, "eps_v-eps_a": nd, "u-eps_a": n - nd, "p-eps_a": n - nd, "eta-eps_a": n, "q-p": n, "e-p": n}
    for kind, ax in zip(kinds, fig.axes):
        assert _curves(ax) == want[kind], kind
        assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel()
    _not_blank(fig)


def test_ax_and_fig_arguments_draw_where_asked(programme):
    fig = Figure()
    ax = fig.subplots()
    assert ftests.plot_deviator_stress(programme, ax=ax) is fig and _curves(ax) == programme.sizes["test"]
    sub = Figure(figsize=(14, 6)).subfigures(1, 2)[1]
    out = ftests.plot_tests(programme, fig=sub)
    assert out is sub.figure and len(sub.axes) >= 7


def test_many_tests_get_a_colour_bar_and_stay_fast_to_lay_out(programme):
    # 40 gradings: a colour bar labelled with the unit instead of 40 legend entries
    many = xr.concat(
        [
            programme.isel(test=[0]).assign_coords(Cu=("test", [c]), test_id=("test", [f"t{k}"]))
            for k, c in enumerate(np.geomspace(1.1, 20, 40))
        ],
        dim="test",
    )
    fig = ftests.plot_deviator_stress(many)
    cbar = [ax for ax in fig.axes if ax.get_ylabel().startswith("coefficient of uniformity")]
    assert cbar and cbar[0].get_ylabel().endswith("[-]")
    assert _curves(fig.axes[0]) == 40
    assert not any(t.startswith("Cu = ") for t in _legend_texts(fig))


def test_lazy_dataset_is_read_block_by_block_with_the_same_drawing(programme, tmp_path, monkeypatch):
    path = triaxds.to_archive(programme, tmp_path / "p.nc", mode="w")
    eager = ftests.plot_tests(programme)
    monkeypatch.setattr(triaxds.blocks, "BLOCK_BYTES", 8 * programme.sizes["step"] * 6 * 2)  # two tests a block
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # chunks of 2 cross the file's storage chunks
        lazy_ds = triaxds.open_archive(path, chunks={"test": 2})["tests"].to_dataset()
    assert lazy_ds["q"].chunks[0] == (2,) * 6 + (1,)  # dask chunks of whole tests, one block each
    blocks = list(triaxds.blocks.iter_test_blocks(lazy_ds, ("eps_a", "q", "p", "e", "eps_v", "u")))
    assert [b.sizes["test"] for b in blocks] == [2] * 6 + [1] and all(b["q"].chunks is None for b in blocks)
    # a block never splits a dask chunk (it would be read twice)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # chunks of 3 cross the file's storage chunks
        other = triaxds.open_archive(path, chunks={"test": 3})["tests"].to_dataset()
    # chunks 3, 3, 3, 3, 1 into blocks of at most four tests: whole chunks, the last one joins its neighbour
    assert triaxds.blocks.block_bounds(other, ["q"], 8 * programme.sizes["step"] * 4) == [
        (0, 3),
        (3, 6),
        (6, 9),
        (9, 13),
    ]
    lazy = ftests.plot_tests(lazy_ds)
    for a, b in zip(eager.axes, lazy.axes):
        sa = [s for c in a.collections for s in getattr(c, "get_segments", lambda: [])()]
        sb = [s for c in b.collections for s in getattr(c, "get_segments", lambda: [])()]
        assert len(sa) == len(sb)
        for x, y in zip(sa, sb):
            np.testing.assert_allclose(x, y)


def test_thinning_keeps_the_ends_and_the_peak():
    x = np.linspace(0, 1, 5001)
    y = np.exp(-(((x - 0.3137) / 0.001) ** 2))  # a sharp peak between the evenly spaced samples
    tx, ty = base.thin(x, y, 50)
    assert tx.size <= 50 and tx[0] == 0 and tx[-1] == 1 and ty.max() == y.max()


def test_thinning_many_curves_at_once_is_thinning_each():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.uniform(0, 1, (6, 700)), axis=1)
    y = np.sin(x / 40) + rng.normal(0, 0.01, x.shape)
    x[1, 500:] = y[1, 500:] = np.nan  # NaN padding
    x[2, 10:] = np.nan  # a short record
    y[3, 200] = np.nan  # a gap inside the record: thinned one by one
    x[4, :] = np.nan  # nothing to draw
    got = base.thin_rows(x, y, 50)
    for i in range(6):
        want = base.thin(x[i], y[i], 50)
        np.testing.assert_array_equal(
            np.unique(np.column_stack(got[i]), axis=0), np.unique(np.column_stack(want), axis=0)
        )


@pytest.mark.parametrize("lo, hi", [(90.0, 150.0), (150.0, 1300.0), (330.0, 660.0), (20.0, 2000.0), (1.0, 1e5)])
def test_log_tick_labels_never_overlap(lo, hi):
    # the glass-bead CSL spans less than a decade: matplotlib labelled every minor tick there and they collided
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(3.0, 2.4), layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([lo, hi], [0.6, 0.7])
    base.log_stress_axis(ax, lo, hi)
    canvas.draw()
    r = canvas.get_renderer()
    inside = [t for t in ax.get_xticklabels() if t.get_text() and lo <= t.get_position()[0] <= hi]
    boxes = [t.get_window_extent(r) for t in inside]
    assert len(boxes) >= 2
    boxes.sort(key=lambda b: b.x0)
    for a, b in itertools.pairwise(boxes):
        assert a.x1 < b.x0, (lo, hi, [t.get_text() for t in ax.get_xticklabels()])
    assert not any(t.get_text() for t in ax.xaxis.get_minorticklabels())


def test_mohr_circles_are_tangent_to_their_envelope(programme):
    one = programme.isel(test=[0])
    peaks = triaxds.blocks.peak_states(one)
    eta = float(peaks.eta_peak[0])
    assert eta == pytest.approx(float(np.nanmax(one.q.values / one.p.values)))
    fig = mohr.plot_mohr_coulomb(one)
    ax = fig.axes[0]
    (env,) = [ln for ln in ax.lines if ln.get_color() == "black"]
    x, y = env.get_data()
    phi = np.degrees(np.arctan(y[-1] / x[-1]))
    assert phi == pytest.approx(float(friction_from_stress_ratio(eta)), rel=1e-9)
    # the circle at the peak: centre p' + q/6, radius q/2, and its distance to the envelope equals its radius
    p, q = float(peaks.p_peak[0]), float(peaks.q_peak[0])
    centre, radius = p + q / 6, q / 2
    assert centre * np.sin(np.radians(phi)) == pytest.approx(radius, rel=1e-9)
    assert ax.get_xlabel().endswith("[kPa]") and ax.get_ylabel().endswith("[kPa]")
    assert ax.get_aspect() == 1.0


def test_mohr_envelopes_at_peak_and_critical_state(programme):
    cs = extract_critical_state(programme)
    m = fit_M(cs, include_all=True)
    fig = mohr.plot_mohr_coulomb(programme, cs, fit_m=m)
    texts = _legend_texts(fig)
    phi_cs = float(m.dataset["phi_cs"].values[0])
    assert any(t.startswith("peak: φ'p = ") for t in texts)
    assert any(t.startswith(f"critical state: φ'cs = {phi_cs:.1f}°") for t in texts)
    circles = sum(len(c.get_segments()) for c in fig.axes[0].collections)
    assert circles == 2 * programme.sizes["test"]  # every test: at peak and at critical state
    _not_blank(fig)


def test_comparison_shows_every_density(programme):
    # two e0 per (Cu, p'0) in the undrained tests: the old figure kept the first only
    und = programme.isel(test=np.flatnonzero(programme.drainage.values == "undrained"))
    model = und.assign_coords(
        source=("test", ["Model-Ig"] * und.sizes["test"]),
        test_id=("test", [f"ig{k}" for k in range(und.sizes["test"])]),
    )
    fig = fcompare.plot_comparison(fcompare.combine_sources(und, model), drainage="undrained")
    q_axes = fig.axes[0::2]
    assert len(q_axes) == 4  # (Cu 3, 6) x (e0 0.70, 0.74)
    assert sum(len(ax.lines) for ax in q_axes) == 2 * und.sizes["test"]
    assert {t.get_text() for t in fig.legends[0].get_texts()} == {"Model-Cu", "Model-Ig"}
    panels = fcompare.plot_comparison_panels([und, model], what="e")
    assert sum(len(ax.lines) for ax in panels.axes) == 2 * und.sizes["test"]


def test_comparison_titles_name_an_unknown_grading(programme):
    # a lab file without a grading (Cu NaN): the panel says "Cu unknown", never "Cu = nan"
    dr = programme.isel(test=np.flatnonzero(programme.drainage.values == "drained")[:2])
    dr = dr.assign_coords(Cu=("test", np.full(dr.sizes["test"], np.nan)))
    titles = [ax.get_title() for ax in fcompare.plot_comparison(dr, drainage="drained").axes]
    titles += [ax.get_title() for ax in fcompare.plot_comparison_panels([dr], what="q").axes]
    assert titles and all("nan" not in t for t in titles)
    assert any("Cu unknown" in t for t in titles)


def test_figures_display_inline_in_jupyter(programme, tmp_path):
    import nbformat
    from nbclient import NotebookClient

    path = triaxds.to_archive(programme, tmp_path / "p.nc", mode="w")
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(
            "import triaxds\nfrom triaxds.figures import plot_stress_path\n"
            f"ds = triaxds.open_archive({str(path)!r})['tests'].to_dataset()\nplot_stress_path(ds)"
        )
    ]
    NotebookClient(nb, timeout=120, kernel_name="python3").execute()
    outs = nb.cells[0].outputs
    pngs = [o for o in outs if "image/png" in o.get("data", {})]
    assert len(pngs) == 1, [o.get("output_type") for o in outs]  # shown once, as an image
    assert fig_repr_is_png(programme)


def fig_repr_is_png(ds) -> bool:
    return ftests.plot_deviator_stress(ds)._repr_png_()[:8] == b"\x89PNG\r\n\x1a\n"
