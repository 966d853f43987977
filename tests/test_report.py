"""Reports (HTML and Markdown) of an archive: sections by group, escaping, provenance, the CLI, a browser check."""

from __future__ import annotations

import hashlib
import html as _html
import json
import os
import re
import shutil
import subprocess
import warnings

import numpy as np
import pytest
import xarray as xr

import triaxds
from triaxds import report
from triaxds.cli import main as cli_main
from triaxds.compare import ComparisonWarning, compare

EVIL = "<script>alert(1)</script>"
P_AT = 101.3
# Hostun-like grading law (Eq. 4 with the paper's Table 3 values) used to make the synthetic critical states
LAW = dict(a_e=0.590, b_e=0.181, c_e=0.123, a_lambda=4.62e-3, b_lambda=5.79e-3, c_lambda=0.139)


def _ec(p, cu):
    e_ref = LAW["a_e"] + LAW["b_e"] * np.exp(-LAW["c_e"] * cu)
    lam = LAW["a_lambda"] + LAW["b_lambda"] * np.exp(-LAW["c_lambda"] * cu)
    return e_ref - lam * (p / P_AT) ** 0.9


def _curve(material, source, cu, pc, drainage, e0, m=1.13, shift=0.0, n=120):
    """A smooth drained-like triaxial curve ending at critical state (q = M p, e on the Eq. 3 CSL)."""
    eps = np.linspace(0.0, 0.3, n)
    q_cs = 3 * m * pc / (3 - m)  # drained path p = pc + q/3 meets q = M p there
    q = q_cs * (1 + shift) * eps / (0.01 + eps) * (1 + 0.3 * np.exp(-eps / 0.04) * (eps / 0.04))
    if drainage == "undrained":
        q = 0.6 * q
        p = np.maximum(pc - 0.2 * q, 1.0)
    else:
        p = pc + q / 3
    ec = _ec(p[-1], cu)
    e = ec + (e0 - ec) * np.exp(-eps / 0.05)
    return dict(
        material=material,
        source=source,
        Cu=cu,
        confinement=pc,
        drainage=drainage,
        e0=e0,
        eps_a=eps,
        q=q,
        p=p,
        e=e,
        eps_v=(e0 - e) / (1 + e0),
    )


def _tests(source="experiment", shift=0.0, materials=("hostun", EVIL)):
    out = []
    for mat in materials:
        for cu in (1.5, 3.0, 6.0):
            for pc in (100.0, 400.0):
                out.append(_curve(mat, source, cu, pc, "drained", 0.80, shift=shift))
        out.append(_curve(mat, source, 3.0, 400.0, "undrained", 0.85, shift=shift))
    return triaxds.build_tests(out)


def _critical_states(ds):
    """The critical states the code extracts (:func:`extract_critical_state`), the first test of each material
    flagged by hand, with a reason that carries the hostile material name (escaping)."""
    from triaxds.critical_state import extract_critical_state

    cs = extract_critical_state(ds)
    mats = [str(m) for m in ds.material.values]
    first = [mats.index(m) for m in dict.fromkeys(mats)]
    ok = cs["at_critical_state"].values.copy()
    reason = cs["reason"].values.astype(object)
    ok[first] = False
    reason[first] = f"still dilating at the end of the test ({EVIL})"
    return cs.assign(
        at_critical_state=(cs["at_critical_state"].dims, ok, cs["at_critical_state"].attrs),
        reason=(cs["reason"].dims, reason.astype(str), cs["reason"].attrs),
    )


def _fits(materials):
    """M, Eq. 3 per grading, Eq. 4 by both routes, as :func:`fit_csl_all` writes them, on the critical states of a
    larger programme of the same materials (four gradings, four pressures, scatter in e and q: fits with errors)."""
    from triaxds.critical_state import extract_critical_state, fit_csl_all

    rng = np.random.default_rng(3)
    tests = []
    for mat in materials:
        for cu in (1.5, 3.0, 6.0, 10.0):
            for pc in (100.0, 200.0, 400.0, 800.0):
                t = _curve(mat, "experiment", cu, pc, "drained", 0.80)
                t["e"] = t["e"] + rng.normal(0, 0.002)
                t["q"] = t["q"] * (1 + rng.normal(0, 0.005))
                tests.append(t)
    fits = fit_csl_all(extract_critical_state(triaxds.build_tests(tests)))
    g = fits.groups()
    g["fits/M"].attrs["fit_report"] = f"[[Fit Statistics]]\n    # data points = 16\n  material {EVIL}\n"
    return g["fits/M"], g["fits/csl"], g["fits/grading_law"], g["fits/csl_joint"]


def _calibration(data):
    """Model-Cu calibrated (the code's calibration group) on one test of the hostile-named material."""
    from triaxds.calibration import calibrate
    from triaxds.models import ModelCu

    one = triaxds.schema.sel_tests(data, material=EVIL, Cu=3.0, confinement=400.0, drainage="drained")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", triaxds.calibration.CalibrationWarning)  # Model-Cu on a synthetic curve
        res = calibrate(
            ModelCu.from_preset("hostun", material=EVIL),
            one,
            vary=["phi_mu", "G_p"],
            n_increments=150,
            simulate_result=False,
            name="model_cu_hostun",
            errors="flag",
        )
    return res.dataset


def _archive_tree(groups=("tests", "simulations", "critical_state", "fits", "calibration", "comparison")):
    data = _tests()
    mats = list(dict.fromkeys(str(m) for m in data.material.values))
    tree = {}
    if "tests" in groups:
        tree["/tests"] = data
    if "simulations" in groups:
        tree["/simulations/model_cu"] = _tests("Model-Cu", shift=0.05)
        tree["/simulations/model_ig"] = _tests("Model-Ig", shift=-0.08)
    if "critical_state" in groups:
        tree["/critical_state"] = _critical_states(data)
    if "fits" in groups:
        fit_m, fit_csl, fit_law, joint = _fits(mats)
        tree["/fits/M"], tree["/fits/csl"], tree["/fits/grading_law"], tree["/fits/csl_joint"] = (
            fit_m,
            fit_csl,
            fit_law,
            joint,
        )
    if "calibration" in groups:
        tree["/calibration/model_cu_hostun"] = _calibration(data)
    if "comparison" in groups:
        # the code's comparison (triaxds.compare.compare): Model-Cu (5 % off) fits better than Model-Ig (8 % off);
        # one Model-Ig test is missing, so a reference test of the hostile-named material has no match
        ig = tree["/simulations/model_ig"] if "simulations" in groups else _tests("Model-Ig", shift=-0.08)
        ig = ig.isel(test=[i for i in range(ig.sizes["test"]) if i != ig.sizes["test"] - 1])
        cu = tree["/simulations/model_cu"] if "simulations" in groups else _tests("Model-Cu", shift=0.05)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ComparisonWarning)
            tree["/comparison"] = compare(data, cu, ig)
    root = xr.Dataset(
        attrs={
            "schema": triaxds.SCHEMA_VERSION,
            "title": f"Synthetic archive {EVIL}",
            "history": "2025-01-01 created by the test suite\n2025-01-02 fits added",
        }
    )
    for path, g in tree.items():  # every group as the registry has it (the checks of to_archive)
        kind = triaxds.schema.kind_of(path, g)
        triaxds.schema.validate_group(g, kind) if kind else triaxds.validate(g)
    tree["/"] = root
    return xr.DataTree.from_dict(tree)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("arch") / "full.nc"
    _archive_tree().to_netcdf(path)
    return path


@pytest.fixture(scope="module")
def input_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("inputs") / "biobio_tests.csv"
    path.write_text("eps_a,q,p\n0,0,100\n0.1,150,150\n")
    return path


@pytest.fixture(scope="module")
def html_report(archive, input_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "report.html"
    report.build_report(archive, out, inputs=[input_file])
    return out


@pytest.fixture(scope="module")
def md_report(archive, tmp_path_factory):
    return report.build_report(
        archive, tmp_path_factory.mktemp("md") / "lab notes.md", format="md", title="Lab [notes]"
    )


def _section_ids(text):
    return set(re.findall(r'<section class="card" id="([^"]+)"', text))


def test_html_has_every_section_and_is_self_contained(html_report, archive):
    text = html_report.read_text()
    groups = triaxds.open_archive(archive)
    fit_m, law = groups["fits/M"].to_dataset(), groups["fits/grading_law"].to_dataset()
    assert _section_ids(text) == {"inventory", "critical-states", "fits", "calibration", "comparison", "provenance"}
    # self-contained: figures embedded, no external resource at all
    assert not re.search(r'(src|href)="(https?:)?//', text)
    assert "<link" not in text and "<script" not in text
    imgs = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    # per material (two): the tests (drained, undrained), critical states, Mohr-Coulomb, grading law, and data vs
    # models (drained, undrained) -- each drawn by triaxds.figures
    assert len(imgs) == 14
    import base64

    assert all(base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n" for b in imgs)
    drawn = re.findall(r'<figure data-figure="([^"]+)">', text)
    assert sorted(set(drawn)) == [
        "triaxds.figures.compare.plot_comparison",
        "triaxds.figures.csl.plot_csl",
        "triaxds.figures.csl.plot_grading_law",
        "triaxds.figures.mohr.plot_mohr_coulomb",
        "triaxds.figures.tests.plot_tests",
    ]
    assert drawn.count("triaxds.figures.tests.plot_tests") == 4 and "Figure not drawn" not in text
    # few conditions per material: the paper's Fig. 21 layout of triaxds.figures.compare, per drainage
    assert 'alt="data vs models, drained of hostun"' in text and 'alt="data vs models, undrained of hostun"' in text
    # parameter tables carry value ± standard error from the fit groups
    for ds, k in ((fit_m, "M"), (law, "a_e"), (law, "b_lambda")):
        v, se = float(ds[k].values[0]), float(ds[f"{k}_stderr"].values[0])
        assert f"{report.fmt(v)} ± {report.fmt(se, 2)}" in text, k
    assert "0.9 ± —" in text  # a fixed parameter is not given a spurious error
    # correlation matrix (|r| > 0.9 highlighted: Eq. 4's a and b are strongly correlated) and lmfit report text
    corr = law["correlation"].values[0]
    strong = corr[~np.eye(corr.shape[0], dtype=bool) & (np.abs(corr) > 0.9)]
    assert strong.size and all(f'class="num strong">{report.fmt(r, 3)}<' in text for r in strong)
    assert "[[Fit Statistics]]" in text
    # critical-state flags: one flagged test per material, its reason shown
    assert text.count("still dilating at the end of the test") == 2
    # comparison: candidates ranked overall and per material (Model-Cu first), unmatched tests listed
    ranked = text[text.index("Ranked candidates") : text.index("Per-test metrics")]
    rows = re.findall(r"<tr><td>([^<]*)</td><td class=\"num\">(\d)</td><td>(Model-\w\w)</td>", ranked)
    assert len(rows) == 6 and all((r[1] == "1") == (r[2] == "Model-Cu") for r in rows), rows
    assert "Reference tests without a match: Model-Ig: &lt;script&gt;" in text


def test_script_material_is_inert_in_html_and_md(html_report, md_report):
    text = html_report.read_text()
    assert EVIL not in text and "<script" not in text
    assert _html.escape(EVIL, quote=False) in text
    mdt = md_report.read_text()
    assert EVIL not in mdt and "<script" not in mdt
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in mdt


def test_md_escape_neutralises_markdown():
    s = report.md_escape("a|b *x* _y_ [l](http://e) <b> `c` # h $m$\nnext")
    assert "|" not in s.replace("\\|", "")
    assert "[l](" not in s and "<b>" not in s and "\n" not in s
    assert s.startswith("a\\|b \\*x\\* \\_y\\_ \\[l\\]")


def test_markdown_figures_beside_and_links_resolve(md_report, tmp_path):
    out = md_report
    tmp_path = out.parent
    text = out.read_text()
    files = tmp_path / "lab notes_files"
    pngs = sorted(files.glob("*.png"))
    assert len(pngs) == 14 and all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    from urllib.parse import unquote

    assert sorted(tmp_path / unquote(link) for link in links) == pngs
    assert text.startswith("# Lab \\[notes\\]")
    # tables are well-formed: every row of a table has as many cells as its header
    for block in re.findall(r"((?:^\|.*\|\n)+)", text, flags=re.M):
        rows = block.strip().splitlines()
        ncell = {len(re.split(r"(?<!\\)\|", r)) for r in rows}
        assert len(ncell) == 1, rows[:3]
    # rebuilding from a smaller archive replaces the figure folder (no stale figures, no temporary files)
    report.build_report(_archive_tree(("tests",)), tmp_path / "again.md", format="md")
    assert len(list((tmp_path / "again_files").glob("*.png"))) == 4
    report.build_report(_archive_tree(("tests",)), out, format="md")
    assert len(list(files.glob("*.png"))) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.md", "again_files", "lab notes.md", "lab notes_files"]


def test_sections_follow_the_groups(tmp_path):
    tree = _archive_tree(groups=("tests",))
    out = report.build_report(tree, tmp_path / "only_tests.html")
    text = out.read_text()
    assert _section_ids(text) == {"inventory", "provenance"}
    for path in (
        "/critical_state",
        "/fits/M",
        "/fits/csl",
        "/fits/grading_law",
        "/fits/csl_joint",
        "/calibration/&lt;name&gt;",
        "/comparison",
        "/simulations/&lt;name&gt;",
    ):
        assert f"({path} absent)" in text
    assert text.count("data:image/png;base64,") == 4  # one tests figure per material and drainage
    # critical states and fits without simulations: no comparison section, but the fit figures
    tree = _archive_tree(groups=("tests", "critical_state", "fits"))
    text = report.build_report(tree, tmp_path / "fits.html").read_text()
    assert _section_ids(text) == {"inventory", "critical-states", "fits", "provenance"}
    assert "(/fits/M absent)" not in text and "(/comparison absent)" in text


def test_kind_attribute_wins_over_path():
    tree = xr.DataTree.from_dict(
        {"/misc/cs": _critical_states(_tests(materials=("m",))), "/other": _tests(materials=("m",))}
    )
    groups = report.discover_groups(tree)
    assert [p for p, _ in groups["critical_state"]] == ["/misc/cs"]
    assert [p for p, _ in groups["tests"]] == ["/other"]  # tests-shaped dataset found by content


def test_provenance_has_checksums_version_and_history(html_report, archive, input_file):
    text = html_report.read_text()
    prov = text[text.index('id="provenance"') :]
    assert hashlib.sha256(input_file.read_bytes()).hexdigest() in prov
    assert hashlib.sha256(archive.read_bytes()).hexdigest() in prov
    assert "biobio_tests.csv" in prov and triaxds.__version__ in prov
    assert "fits added" in prov and "report created (UTC)" in prov


def test_large_archive_stays_compact(tmp_path):
    tests = []
    for k in range(40):
        for cu in (1.2, 2.0, 4.0, 8.0):
            tests.append(_curve("big", "experiment", cu, 50.0 + 10 * k, "drained", 0.8, n=40))
    data = triaxds.build_tests(tests)
    sims = triaxds.build_tests([dict(t, source="Model-Cu") for t in tests])
    tree = xr.DataTree.from_dict({"/tests": data, "/simulations/cu": sims})
    text = report.build_report(tree, tmp_path / "big.html").read_text()
    # 160 tests: one tests figure, one q and one e comparison figure, not hundreds
    assert text.count("data:image/png;base64,") == 3
    assert "showing 12 of 160 conditions" in text
    # the 160-row per-test table is folded away
    assert re.search(r"<details class=\"table\"><summary>All tests of big <span class=\"count\">320 rows", text)


def test_bad_input_is_a_triaxds_error(tmp_path):
    with pytest.raises(triaxds.ArchiveError, match="not found"):
        report.build_report(tmp_path / "missing.nc", tmp_path / "r.html")
    junk = tmp_path / "junk.nc"
    junk.write_text("this is not netCDF")
    with pytest.raises(triaxds.ArchiveError, match="junk.nc"):
        report.build_report(junk, tmp_path / "r.html")
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("t", [1.0, 2.0])}).to_netcdf(foreign)
    with pytest.raises(triaxds.ArchiveError, match="not a triaxds archive"):
        report.build_report(foreign, tmp_path / "r.html")
    with pytest.raises(triaxds.ReadError, match="nope.csv"):
        report.build_report(_archive_tree(("tests",)), tmp_path / "r.html", inputs=[tmp_path / "nope.csv"])
    with pytest.raises(triaxds.TriaxdsError, match="format"):
        report.build_report(_archive_tree(("tests",)), tmp_path / "r.pdf", format="pdf")
    assert not (tmp_path / "r.html").exists()


def test_cli_report(input_file, tmp_path, capsys):
    archive = triaxds.to_archive(_tests(materials=("m",)), tmp_path / "small.nc", mode="w")
    out = tmp_path / "cli.md"
    assert cli_main(["report", str(archive), "-o", str(out), "--title", "CLI", "--input", str(input_file)]) == 0
    text = out.read_text()  # format from the suffix
    assert text.startswith("# CLI") and (tmp_path / "cli_files").is_dir()
    assert hashlib.sha256(input_file.read_bytes()).hexdigest() in text
    assert capsys.readouterr().out.strip() == str(out)
    assert cli_main(["report", str(tmp_path / "none.nc"), "-o", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("triaxds: error:") and "none.nc" in err and len(err.splitlines()) == 1


_CHECK_JS = """
<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var r = {n: imgs.length, broken: imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).length,
           text: document.body.innerText.length, height: document.body.scrollHeight};
  var d = document.createElement('pre'); d.id = 'triaxds-check'; d.textContent = JSON.stringify(r);
  document.body.appendChild(d);
});
</script>
"""


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("headless Chromium not found: install the Debian package 'chromium' (CI's .ci/run does)")
    return exe


def _chromium_run(exe, args, profile, timeout=90):
    cmd = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        f"--user-data-dir={profile}",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.browser
def test_report_renders_in_headless_chromium(html_report, tmp_path):
    exe = _chromium()
    page = tmp_path / "check.html"
    text = html_report.read_text()
    page.write_text(text.replace("</body>", _CHECK_JS + "</body>"))
    res = _chromium_run(exe, ["--virtual-time-budget=10000", "--dump-dom", page.as_uri()], tmp_path / "profile")
    m = re.search(r'<pre id="triaxds-check">([^<]+)</pre>', res.stdout)
    assert m, f"Chromium did not run the check (rc {res.returncode}): {res.stderr[-500:]}"
    r = json.loads(m.group(1))
    assert r["n"] == 14 and r["broken"] == 0, r
    assert r["text"] > 2000 and r["height"] > 2000, r
    # the rendered page is not blank: a screenshot of its top has ink of several colours
    shot = tmp_path / "shot.png"
    res = _chromium_run(
        exe,
        ["--window-size=1280,1600", "--hide-scrollbars", f"--screenshot={shot}", html_report.as_uri()],
        tmp_path / "profile2",
    )
    assert shot.is_file(), f"no screenshot (rc {res.returncode}): {res.stderr[-500:]}"
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] >= 1000 and img.shape[1] >= 1200
    colours = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    assert img.std() > 0.05 and len(colours) > 50


def test_report_of_the_real_pipeline(tmp_path):
    """Critical states, fits and comparison from triaxds' own functions, stored with to_archive, reported."""
    from triaxds.compare import compare
    from triaxds.critical_state import (
        compare_csl_routes,
        extract_critical_state,
        fit_csl,
        fit_csl_joint,
        fit_grading_law,
        fit_M,
    )

    rng = np.random.default_rng(7)

    def programme(source, shift):
        tests = []
        for cu in (1.5, 3.0, 6.0):
            for pc in (100.0, 200.0, 400.0):
                t = _curve("hostun", source, cu, pc, "drained", 0.8, shift=shift)
                t["e"] = t["e"] + rng.normal(0, 0.002)  # scatter of the critical states, so fits have errors
                t["q"] = t["q"] * (1 + rng.normal(0, 0.01))
                tests.append(t)
        return triaxds.build_tests(tests)

    data = programme("experiment", 0.0)
    sims = {"model_cu": programme("Model-Cu", 0.05), "model_ig": programme("Model-Ig", -0.08)}
    cs = extract_critical_state(data)
    m, csl = fit_M(cs), fit_csl(cs)
    with pytest.warns(UserWarning, match="zero degrees of freedom"):  # three gradings, three parameters
        law = fit_grading_law(csl)
    joint = fit_csl_joint(cs)
    cmp = compare(data, *sims.values())
    path = tmp_path / "pipeline.nc"
    triaxds.to_archive(
        {
            "tests": data,
            **{f"simulations/{k}": v for k, v in sims.items()},
            "critical_state": cs,
            "fits/M": m.dataset,
            "fits/csl": csl.dataset,
            "fits/grading_law": law.dataset,
            "fits/csl_joint": joint.dataset,
            "fits/csl_comparison": compare_csl_routes(law, joint),
            "comparison": cmp,
        },
        path,
        mode="w",
    )
    out = report.build_report(path, tmp_path / "pipeline.html")
    if os.environ.get("TRIAXDS_KEEP_REPORT"):  # to look at the page by hand
        shutil.copy(out, os.environ["TRIAXDS_KEEP_REPORT"])
    text = out.read_text()
    # every figure drawn by triaxds.figures, none failed
    drawn = re.findall(r'<figure data-figure="([^"]+)">', text)
    assert (
        drawn
        == [
            "triaxds.figures.tests.plot_tests",
            "triaxds.figures.csl.plot_csl",
            "triaxds.figures.mohr.plot_mohr_coulomb",
            "triaxds.figures.csl.plot_grading_law",
        ]
        + ["triaxds.figures.compare.plot_comparison_panels"] * 2
    )  # nine conditions: small multiples of q and e
    assert _section_ids(text) == {"inventory", "critical-states", "fits", "comparison", "provenance"}
    # the numbers of the fits are the ones shown
    M, se = float(m.dataset.M.values[0]), float(m.dataset.M_stderr.values[0])
    assert f"{report.fmt(M)} ± {report.fmt(se, 2)}" in text
    a_e = float(joint.dataset.a_e.values[0])
    assert report.fmt(a_e) in text and "Two-stage vs joint fit of Eq. 4" in text
    assert "lmfit reports" in text and "[[Model]]" in text
    # ranked comparison: Model-Cu (5 % off) ranks before Model-Ig (8 % off)
    ranked = text[text.index("Ranked candidates") :]
    assert ranked.index("Model-Cu") < ranked.index("Model-Ig")
    # provenance carries the archive's history line written by to_archive
    assert "to_archive: wrote" in text


def test_a_failing_figure_is_named_not_replaced(tmp_path, monkeypatch):
    # Eq. 3 fails inside triaxds.figures.csl.plot_csl: the report names that figure and its error, and draws
    # no other figure in its place
    import triaxds.figures.csl as csl_figures

    def broken(*args, **kwargs):
        raise ValueError("Eq. 3 exploded")

    monkeypatch.setattr(csl_figures, "critical_void_ratio", broken)
    with pytest.warns(report.FigureWarning, match=r"triaxds\.figures\.csl\.plot_csl\) failed: ValueError: Eq. 3"):
        out = report.build_report(_archive_tree(), tmp_path / "broken.html")
    text = out.read_text()
    assert text.count("Figure not drawn:") == 2  # the CSL figure of each material
    assert text.count("<code>triaxds.figures.csl.plot_csl</code> failed: ValueError: Eq. 3 exploded") == 2
    drawn = re.findall(r'<figure data-figure="([^"]+)">', text)
    assert len(drawn) == 12 and "triaxds.figures.csl.plot_csl" not in drawn
    assert '<span class="n">2</span><span class="l">figures failed</span>' in text
    with pytest.warns(report.FigureWarning):
        md = report.build_report(_archive_tree(("critical_state", "fits")), tmp_path / "broken.md", format="md")
    assert "**Figure not drawn:** " in md.read_text()
    assert "<code>triaxds.figures.csl.plot_csl</code> failed: ValueError: Eq. 3 exploded" in md.read_text()


def test_values_that_cannot_be_right_are_not_shown_as_results(tmp_path):
    tree = _archive_tree(("critical_state", "fits"))
    cs = tree["critical_state"].to_dataset()
    e = cs["e_cs"].values.copy()
    e[1] = -0.05  # a negative void ratio
    tree["critical_state"] = xr.DataTree(cs.assign(e_cs=("test", e, cs["e_cs"].attrs)))
    csl = tree["fits/csl"].to_dataset()
    se = csl["lambda_stderr"].values.copy()
    se[0, 0] = 0.05  # an error ten times its value (lambda ~ 0.0093)
    tree["fits/csl"] = xr.DataTree(csl.assign(lambda_stderr=(csl["lambda_stderr"].dims, se)))
    text = report.build_report(tree, tmp_path / "honest.html").read_text()
    assert "impossible (-0.05 ≤ 0)" in text
    lam = float(csl["lambda"].values[0, 0])
    assert f"not determined ({report.fmt(lam)} ± 0.05)" in text
    assert f"{report.fmt(lam)} ± 0.05<" not in text  # never as a plain result
    assert "value(s) not determined by the data" in text


def _count_blocks(monkeypatch, per_block: int, module) -> list[int]:
    """Blocks of ``per_block`` tests (of 120 samples, six variables), counted where ``module`` reads them."""
    from triaxds import blocks

    seen = []
    orig = blocks.iter_test_blocks

    def counting(ds, variables, **kw):
        for b in orig(ds, variables, **kw):
            seen.append(b.sizes["test"])
            yield b

    monkeypatch.setattr(blocks, "BLOCK_BYTES", 8 * 120 * 6 * per_block)
    monkeypatch.setattr(module, "iter_test_blocks", counting)
    return seen


def test_tests_read_block_by_block_give_the_same_report(tmp_path, monkeypatch):
    import triaxds.io.archive as archive

    path = tmp_path / "blocks.nc"
    monkeypatch.setattr(archive, "CHUNK_BYTES", 8 * 120 * 3)  # storage chunks of three tests' records
    triaxds.to_archive(_tests(), path, mode="w")
    one = report.build_report(path, tmp_path / "one.html").read_text()
    import triaxds.report.discover as discover

    seen = _count_blocks(monkeypatch, 3, discover)
    many = report.build_report(path, tmp_path / "many.html").read_text()
    assert max(seen) <= 3 and len(seen) >= 5

    def tables(t):
        return re.sub(r"report created \(UTC\)</td><td>[^<]*|created [^<]*UTC|base64,[A-Za-z0-9+/=]+", "", t)

    assert tables(one) == tables(many)


def test_critical_state_verb_reads_blocks_and_gives_the_same_states(tmp_path, monkeypatch):
    import triaxds.io.archive as archive
    from triaxds import blocks
    from triaxds.critical_state import extract_critical_state

    data = _tests()
    monkeypatch.setattr(archive, "CHUNK_BYTES", 8 * 120 * 4)  # storage chunks of four tests' records
    path = triaxds.to_archive(data, tmp_path / "cs.nc", mode="w")
    sizes = _count_blocks(monkeypatch, 4, blocks)
    assert cli_main(["critical-state", str(path)]) == 0
    assert sizes == [4, 4, 4, 2]
    got = triaxds.open_archive(path)["critical_state"].to_dataset()
    want = extract_critical_state(data)
    for v in want.data_vars:
        np.testing.assert_array_equal(got[v].values, want[v].values)
    assert got.attrs["source_group"] == "/tests"


def test_cli_names_a_failed_figure_in_one_line(tmp_path, monkeypatch, capsys):
    import triaxds.figures.csl as csl_figures

    archive = triaxds.to_archive(
        {"critical_state": _critical_states(_tests(materials=("m",)))}, tmp_path / "cs.nc", mode="w"
    )
    monkeypatch.setattr(csl_figures, "_scatter", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("no ink")))
    assert cli_main(["report", str(archive), "-o", str(tmp_path / "r.html")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "triaxds: warning: report: figure 'm: critical states in q–p′ and e–log p′; colour = Cu, marker "
        "= confinement' (triaxds.figures.csl.plot_csl) failed: RuntimeError: no ink"
    ]


def test_test_figure_caption_names_the_colour_the_figure_uses(tmp_path):
    # one grading at two pressures (as a lab's Toyoura programme): the figure colours by confinement,
    # and the caption must say so, not "colour = Cu"
    ds = triaxds.build_tests([_curve("toyoura", "experiment", 1.5, pc, "drained", 0.80) for pc in (100.0, 400.0)])
    text = report.build_report(xr.DataTree.from_dict({"tests": ds}), tmp_path / "one_grading.html").read_text()
    assert "colour = confinement p′0" in text and "colour = Cu" not in text


def test_compression_tests_get_their_own_e_log_p_figure(tmp_path):
    """A material with an isotropic compression test beside triaxial tests: the report draws the isotropic
    test in e-log p' alone (it has no q to put in the shearing panels, which would be empty) and the
    shearing figure counts the triaxial tests only; no figure fails (a FigureWarning is an error here)."""
    from pathlib import Path

    from triaxds.reproduce import grainlearning_file

    fix = Path(__file__).resolve().parent / "data" / "fixtures" / "compression"
    iso = triaxds.read_table(
        fix / "iso_dense_MPa.csv",
        columns={"p'": "p", "Void ratio": "e"},
        material="toyoura",
        test_type="isotropic_compression",
        test_id="ISO-D1",
    )
    tri = triaxds.read_table(
        grainlearning_file("TriaxExperimental_Test_0.5.data"),
        columns={"e_z": "eps_a", "e_v": "eps_v", "s33_over_s11": "stress_ratio"},
        units={"eps_a": "%", "eps_v": "%"},
        material="toyoura",
        drainage="drained",
        confinement=500.0,
        e0=0.68,
        test_id="GL-0.5MPa",
    )
    archive = triaxds.to_archive(triaxds.combine([iso, tri]), tmp_path / "mixed.nc", mode="w")
    text = report.build_report(archive, tmp_path / "mixed.html").read_text()
    assert "all 1 isotropic compression test(s) — e–log p′" in text
    assert "all 1 drained test(s)" in text  # the triaxial test alone, not 2
    assert "all 2 drained test(s)" not in text


def test_a_bound_on_M_is_shown_as_not_determined_with_its_reason(tmp_path):
    # GrainLearning's Toyoura tests all still dilate at the end of their records: the ratio their
    # final-window averages fit is above M (stress-dilatancy); the report says so and shows no M
    from triaxds.critical_state import extract_critical_state, fit_M
    from triaxds.reproduce import grainlearning_tests

    cs = extract_critical_state(grainlearning_tests())
    fm = fit_M(cs, include_all=True).dataset
    tree = xr.DataTree.from_dict({"/critical_state": cs, "/fits/M": fm})
    text = report.build_report(tree, tmp_path / "bound.html").read_text()
    table = text[text.index("Parameters (/fits/M)") :]
    table = table[: table.index("</table>")]
    assert table.count("not determined") == 2  # M and phi_cs
    assert report.fmt(float(fm.M.item())) not in table
    assert f"M &lt; {float(cs.eta_cs.min()):.3g}" in text and "still dilate" in text


def test_a_markdown_report_never_removes_a_folder_of_the_users(tmp_path):
    """``report A.nc -o X.md`` used to delete an existing ``X_files/`` with whatever the user kept there
    (issue 29 item 2): a folder holding anything triaxds did not write is refused and left as it was; the
    folder of an earlier report (its manifest lists every file) is replaced."""
    mine = tmp_path / "notes_files"
    mine.mkdir()
    (mine / "my_photo.jpg").write_bytes(b"not triaxds's")
    with pytest.raises(triaxds.TriaxdsError, match="holds files triaxds did not write \\(my_photo.jpg\\)"):
        report.build_report(_archive_tree(("tests",)), tmp_path / "notes.md", format="md")
    assert (mine / "my_photo.jpg").read_bytes() == b"not triaxds's" and not (tmp_path / "notes.md").exists()
    out = tmp_path / "ok.md"
    report.build_report(_archive_tree(("tests",)), out, format="md")
    report.build_report(_archive_tree(("tests",)), out, format="md")  # its own folder: replaced
    (tmp_path / "ok_files" / "added.txt").write_text("a user's note")
    with pytest.raises(triaxds.TriaxdsError, match="added.txt"):
        report.build_report(_archive_tree(("tests",)), out, format="md")
    assert (tmp_path / "ok_files" / "added.txt").read_text() == "a user's note"


def test_the_comparison_draws_every_condition_twelve_a_figure():
    from triaxds.report.sections import MAX_CONDITIONS, MAX_PANELS, condition_pages

    conds = [("m", 1.0, "drained", float(p)) for p in range(18)]
    pages = condition_pages(conds)
    assert [len(c) for c, _ in pages] == [MAX_PANELS, 18 - MAX_PANELS]  # every one of 18, none twice
    assert pages[0][0] + pages[1][0] == conds
    assert [n for _, n in pages] == [" (conditions 1-12 of 18)", " (conditions 13-18 of 18)"]
    assert condition_pages(conds[:5]) == [(conds[:5], "")]
    many = [("m", 1.0, "drained", float(p)) for p in range(MAX_CONDITIONS + 1)]
    ((shown, note),) = condition_pages(many)
    assert len(shown) == MAX_PANELS and f"showing {MAX_PANELS} of {MAX_CONDITIONS + 1} conditions" in note


def test_the_report_says_which_csl_a_calibrated_set_uses():
    from triaxds.report.sections import csl_rows

    ds = xr.Dataset(
        {"e_ref": ((), 0.934, {"units": "1"}), "lam": ((), 0.019, {"units": "1"}), "G0": ((), 100.0, {"units": "1"})},
        attrs={"csl_source": "the Eq. 3 fit of 4 critical states", "model": '{"xi": 0.7, "p_at": 101.3}'},
    )
    rows = dict(csl_rows(ds))
    assert rows == {
        "from": "the Eq. 3 fit of 4 critical states",
        "e_ref": "0.934",
        "lambda": "0.019",
        "xi": "0.7",
        "p_at": "101.3 kPa",
    }
    assert csl_rows(ds.drop_vars(["e_ref", "lam"])) == []  # a set without a CSL has no such table


def test_the_inventory_counts_the_simulated_tests_per_status(tmp_path):
    """Issue 26: the report counts a simulation's tests per status (from its status variable), and names
    each test's status; measured tests, which have none, show a dash."""
    from triaxds.drivers import simulate, test_programme
    from triaxds.models import ModelCu

    prog = test_programme(
        material="dem", Cu=[1.0, 1.1, 3.6], confinement=[500.0, 500.0, 200.0], e0=[0.687, 0.687, 0.6],
        drainage="undrained", eps_max=0.2,
    )  # fmt: skip
    with pytest.warns(RuntimeWarning, match="liquefied"):
        sim = simulate(ModelCu.from_preset("dem"), prog, n_increments=200)
    lab = sim.drop_vars(["status", "status_message"]).assign_coords(source=("test", ["lab"] * 3))
    lab = lab.assign_coords(test_id=("test", ["L1", "L2", "L3"])).pipe(triaxds.schema.index_tests)
    path = triaxds.to_archive(lab, tmp_path / "a.nc", mode="w")
    triaxds.to_archive(sim, path, group="simulations/model_cu")
    text = report.build_report(path, tmp_path / "r.md", format="md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| dem |")]
    assert any("| Model-Cu |" in r and r.rstrip().endswith("| ok 2, liquefied 1 |") for r in rows), rows
    assert any("| lab |" in r and r.rstrip().endswith("| — |") for r in rows), rows
    assert re.search(r"\| dem-programme-Cu3\.6\S* \| Model-Cu \|.*\| liquefied \|", text)
