"""The triaxds data schema (``triaxds-1.0``): variable registry, construction, CF metadata, validation.

A triaxds *tests dataset* holds one entry of the ``test`` dimension per triaxial test and the samples
of each test along ``step`` (NaN-padded where tests differ in length).  Per-test coordinates are
``test_id, material, source, Cu, confinement, drainage, e0``; per-sample variables are ``eps_a, q, p``
(required) and ``eps_v, e, u`` (where known), plus DEM diagnostics.  Units inside triaxds: kPa for
stresses, strain as a fraction, compression positive.

The machine-readable registry lives in ``data_schema/triaxds-1.0.json``; it drives the CF attributes
(:func:`apply_cf`), the validation (:func:`validate`) and the schema documentation.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping, Sequence
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr

from .exceptions import SchemaError

SCHEMA_VERSION = "triaxds-1.0"
CONVENTIONS = "CF-1.10"
TEST_DIM = "test"
STEP_DIM = "step"
#: per-test coordinates, in the order they are written
TEST_COORDS = ("test_id", "material", "source", "Cu", "confinement", "drainage", "e0")
#: coordinates that identify a test for matching and gridding (e0 last: it separates densities)
GRID_KEYS = ("material", "Cu", "confinement", "drainage", "source")
DRAINAGE_VALUES = ("drained", "undrained")


def _registry_path() -> Path:
    # Installed wheels carry data_schema/ inside the package; an editable checkout has it at the root.
    try:
        packaged = resources.files("triaxds") / "data_schema" / f"{SCHEMA_VERSION}.json"
        if packaged.is_file():
            return Path(str(packaged))
    except (ModuleNotFoundError, TypeError):  # pragma: no cover - odd importers
        pass
    return Path(__file__).resolve().parents[2] / "data_schema" / f"{SCHEMA_VERSION}.json"


@functools.cache
def load_registry() -> dict:
    """Return the schema registry (``data_schema/triaxds-1.0.json``) as a dict."""
    with open(_registry_path(), encoding="utf-8") as fh:
        reg = json.load(fh)
    if reg.get("schema") != SCHEMA_VERSION:  # pragma: no cover - packaging error
        raise SchemaError(f"registry file declares schema {reg.get('schema')!r}, expected {SCHEMA_VERSION!r}")
    return reg


def variables() -> dict[str, dict]:
    """Registry entries by variable name (name -> dict of role, units, long_name, range ...)."""
    return load_registry()["variables"]


def sample_variables() -> list[str]:
    """Names of the per-sample (test, step) variables the schema knows."""
    return [k for k, v in variables().items() if v["role"] == "sample"]


def cf_attrs(name: str) -> dict:
    """CF attributes (``units``, ``long_name``, valid range) of a registered variable."""
    spec = variables()[name]
    attrs = {"long_name": spec["long_name"]}
    if spec.get("units") is not None:
        attrs["units"] = spec["units"]
    return attrs


# --------------------------------------------------------------------------------------------
# construction
# --------------------------------------------------------------------------------------------
def build_tests(tests: Sequence[Mapping], *, attrs: Mapping | None = None, validate_result: bool = True) -> xr.Dataset:
    """Build a schema dataset from a list of tests.

    Parameters
    ----------
    tests : sequence of mappings
        One mapping per test with the per-test keys ``test_id, material, source, Cu, confinement,
        drainage, e0`` (``test_id`` is generated when absent, ``e0`` may be NaN) and 1-D arrays for the
        per-sample variables (``eps_a, q, p`` and optionally ``eps_v, e, u`` or any registered extra),
        all in internal units (kPa, strain as a fraction, compression positive).  A test without
        samples is allowed (a loading programme to be simulated).
        Any further scalar key is stored as a per-test coordinate (e.g. ``eps_max``).
    attrs : mapping, optional
        Global attributes of the dataset.
    validate_result : bool
        Run :func:`validate` on the result (default True).

    Returns
    -------
    xarray.Dataset
        Dimensions ``test`` and ``step``; samples NaN-padded; CF attributes from the registry.
    """
    if len(tests) == 0:
        raise SchemaError("no tests given")
    reg = variables()
    sample_names: list[str] = []
    extra_coords: list[str] = []
    for t in tests:
        for k, v in t.items():
            if k in TEST_COORDS:
                continue
            if np.ndim(v) == 1:
                if k not in sample_names:
                    sample_names.append(k)
            elif k not in extra_coords:
                extra_coords.append(k)
    nstep = max((len(np.asarray(t[k])) for t in tests for k in sample_names if k in t), default=0)
    data = {}
    for k in sample_names:
        arr = np.full((len(tests), nstep), np.nan)
        for i, t in enumerate(tests):
            if k in t:
                v = np.asarray(t[k], dtype=float)
                arr[i, : len(v)] = v
        data[k] = ((TEST_DIM, STEP_DIM), arr)
    coords: dict = {}
    for k in TEST_COORDS + tuple(extra_coords):
        vals = []
        for i, t in enumerate(tests):
            if k == "test_id" and "test_id" not in t:
                vals.append(default_test_id(t, i))
            elif k == "e0":
                vals.append(float(t.get("e0", np.nan)))
            elif k in t:
                vals.append(t[k])
            elif k in TEST_COORDS:
                raise SchemaError(f"test {i}: missing per-test key '{k}'")
            else:
                vals.append(np.nan)
        spec = reg.get(k)
        if spec is not None and spec["dtype"] == "str" or (spec is None and any(isinstance(v, str) for v in vals)):
            coords[k] = (TEST_DIM, np.array([str(v) for v in vals], dtype=str))
        else:
            coords[k] = (TEST_DIM, np.array(vals, dtype=float))
    ds = xr.Dataset(data, coords=coords, attrs=dict(attrs or {}))
    ds = apply_cf(ds)
    if validate_result:
        validate(ds)
    return ds


def default_test_id(t: Mapping, i: int) -> str:
    """A readable default test identifier from the test keys (``material_Cu_confinement_drainage_i``)."""
    return f"{t.get('material', 'test')}-{t.get('source', '')}-Cu{float(t.get('Cu', np.nan)):g}-p{float(t.get('confinement', np.nan)):g}-{t.get('drainage', '')}-{i}"


def apply_cf(ds: xr.Dataset) -> xr.Dataset:
    """Return ``ds`` with CF attributes from the registry and the schema's global attributes.

    Variables not in the registry are left as they are; the global ``schema`` and
    ``Conventions`` attributes are set.
    """
    ds = ds.copy()
    reg = variables()
    for name in list(ds.variables):
        if name in reg:
            attrs = dict(ds[name].attrs)
            attrs.update(cf_attrs(name))
            ds[name].attrs = attrs
    ds.attrs.setdefault("schema", SCHEMA_VERSION)
    ds.attrs.setdefault("Conventions", CONVENTIONS)
    return ds


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _is_str_array(a: np.ndarray) -> bool:
    return a.dtype.kind in "USO"


def validate(ds: xr.Dataset, *, source: str | None = None) -> xr.Dataset:
    """Check a tests dataset against the schema; raise :class:`SchemaError` listing every violation.

    Checked: schema version, dimensions, required variables and coordinates, canonical units,
    value ranges (``valid_min``/``valid_max``), allowed values of ``drainage``, monotonic axial strain
    within each test (NaN only as trailing padding), unique ``test_id`` and unique test keys.

    Returns ``ds`` unchanged when it is valid, so that it can be chained.
    """
    v: list[str] = []
    if not isinstance(ds, xr.Dataset):
        raise SchemaError(f"expected an xarray.Dataset, got {type(ds).__name__}", source)
    ver = ds.attrs.get("schema")
    if ver is not None and ver != SCHEMA_VERSION:
        v.append(f"schema version {ver!r} is not {SCHEMA_VERSION!r}")
    if TEST_DIM not in ds.dims:
        v.append(f"missing dimension '{TEST_DIM}'")
        raise SchemaError(v, source)
    reg = variables()
    # a dataset without samples is a loading programme (tests to simulate): no sample variable needed
    programme = ds.sizes.get(STEP_DIM, 0) == 0
    for name, spec in reg.items():
        present = name in ds.variables
        if spec.get("required") and not present and not (programme and spec["role"] == "sample"):
            v.append(f"missing {'coordinate' if spec['role'] == 'test' else 'variable'} '{name}'")
            continue
        if not present:
            continue
        da = ds[name]
        want_dims = (TEST_DIM,) if spec["role"] == "test" else (TEST_DIM, STEP_DIM)
        if da.dims != want_dims:
            v.append(f"'{name}' has dimensions {da.dims}, expected {want_dims}")
            continue
        if spec["dtype"] == "str":
            if not _is_str_array(da.values):
                v.append(f"'{name}' must hold strings, found dtype {da.dtype}")
                continue
        else:
            if da.dtype.kind not in "fiu":
                v.append(f"'{name}' must be numeric, found dtype {da.dtype}")
                continue
            units = da.attrs.get("units")
            if spec.get("units") is not None and units is None:
                v.append(f"'{name}' has no units attribute (expected '{spec['units']}')")
            elif spec.get("units") is not None and str(units) != spec["units"]:
                v.append(f"'{name}' has units '{units}', expected '{spec['units']}'")
            vals = np.asarray(da.values, dtype=float)
            finite = vals[np.isfinite(vals)]
            if spec["role"] == "test" and not spec.get("allow_nan") and np.isnan(vals).any():
                v.append(f"'{name}' is NaN for {int(np.isnan(vals).sum())} test(s)")
            lo, hi = spec.get("valid_min"), spec.get("valid_max")
            if lo is not None:
                bad = (finite <= lo) if spec.get("exclusive_min") else (finite < lo)
                if bad.any():
                    v.append(f"'{name}' has {int(bad.sum())} value(s) below {lo} {spec.get('units') or ''}".rstrip()
                             + f" (min {finite.min():g})")
            if hi is not None and (finite > hi).any():
                v.append(f"'{name}' has {int((finite > hi).sum())} value(s) above {hi} (max {finite.max():g})")
        if "allowed" in spec:
            bad = sorted({str(x) for x in da.values} - set(spec["allowed"]))
            if bad:
                v.append(f"'{name}' has value(s) {bad}, allowed {list(spec['allowed'])}")
        if spec.get("monotonic") == "increasing" and STEP_DIM in da.dims:
            vals = np.asarray(da.values, dtype=float)
            for i in range(vals.shape[0]):
                row = vals[i]
                fin = np.isfinite(row)
                if not fin.any():
                    continue
                last = np.flatnonzero(fin)[-1]
                if not fin[: last + 1].all():
                    v.append(f"'{name}' of test {_tid(ds, i)} has NaN inside the record (only trailing padding is allowed)")
                    continue
                d = np.diff(row[: last + 1])
                if (d < 0).any():
                    j = int(np.flatnonzero(d < 0)[0]) + 1
                    v.append(f"'{name}' of test {_tid(ds, i)} is not monotonic: decreases at step {j}")
    if "test_id" in ds.variables:
        ids = [str(x) for x in ds["test_id"].values]
        dup = sorted({x for x in ids if ids.count(x) > 1})
        if dup:
            v.append(f"duplicate test_id {dup}")
    if all(k in ds.variables for k in TEST_COORDS[1:]):
        keys = test_key_table(ds)
        seen: dict = {}
        for i, k in enumerate(keys):
            if k in seen:
                v.append(f"tests {_tid(ds, seen[k])} and {_tid(ds, i)} have the same keys {dict(zip(TEST_COORDS[1:], k))}")
            else:
                seen[k] = i
    if v:
        raise SchemaError(v, source)
    return ds


def _tid(ds: xr.Dataset, i: int) -> str:
    return str(ds["test_id"].values[i]) if "test_id" in ds.variables else str(i)


def test_key_table(ds: xr.Dataset, keys: Iterable[str] = TEST_COORDS[1:]) -> list[tuple]:
    """Per-test tuples of the given test coordinates (floats rounded to 9 significant digits)."""
    cols = []
    for k in keys:
        vals = ds[k].values
        if vals.dtype.kind in "f":
            cols.append([float(f"{x:.9g}") if np.isfinite(x) else None for x in vals])
        else:
            cols.append([str(x) for x in vals])
    return list(zip(*cols))


def combine(datasets: Sequence[xr.Dataset]) -> xr.Dataset:
    """Concatenate tests datasets along ``test`` (NaN-padding ``step``) and re-validate.

    Per-test coordinates present in some datasets only are filled (``""`` for strings, NaN for
    numbers); per-sample variables missing from a dataset are NaN there.  Duplicate test keys or
    ids raise :class:`~triaxds.exceptions.SchemaError`.
    """
    datasets = list(datasets)
    if not datasets:
        raise SchemaError("nothing to combine")
    for i, ds in enumerate(datasets):
        if not isinstance(ds, xr.Dataset) or TEST_DIM not in ds.dims:
            raise SchemaError(f"item {i} is not a tests dataset")
    nstep = max(ds.sizes.get(STEP_DIM, 0) for ds in datasets)
    coords: dict[str, str] = {}
    samples: dict[str, dict] = {}
    for ds in datasets:
        for c in ds.coords:
            if ds[c].dims == (TEST_DIM,):
                coords.setdefault(c, ds[c].dtype.kind)
        for v in ds.data_vars:
            if ds[v].dims == (TEST_DIM, STEP_DIM):
                samples.setdefault(v, dict(ds[v].attrs))
    parts = []
    for ds in datasets:
        ds = ds.drop_encoding()
        n = ds.sizes.get(STEP_DIM, 0)
        if n < nstep:
            ds = ds.pad({STEP_DIM: (0, nstep - n)})
        for c, kind in coords.items():
            if c not in ds.coords:
                fill = np.full(ds.sizes[TEST_DIM], "" if kind in "USO" else np.nan,
                               dtype=str if kind in "USO" else float)
                ds = ds.assign_coords({c: (TEST_DIM, fill)})
        for v, attrs in samples.items():
            if v not in ds.data_vars:
                ds[v] = ((TEST_DIM, STEP_DIM), np.full((ds.sizes[TEST_DIM], nstep), np.nan), attrs)
        parts.append(ds)
    out = xr.concat(parts, dim=TEST_DIM, data_vars="all", coords="different", compat="equals",
                    join="outer", combine_attrs="drop_conflicts")
    for c, kind in coords.items():
        if kind in "USO":
            out[c] = out[c].astype(str)
    out = apply_cf(out)
    return validate(out)


# --------------------------------------------------------------------------------------------
# selection and gridding
# --------------------------------------------------------------------------------------------
def sel_tests(ds: xr.Dataset, **keys) -> xr.Dataset:
    """Select the tests whose coordinates match ``keys`` (a value or a list of values each).

    Floats match with a relative tolerance of 1e-9; strings exactly.  Raises :class:`SchemaError`
    for an unknown key.
    """
    mask = np.ones(ds.sizes[TEST_DIM], dtype=bool)
    for k, want in keys.items():
        if k not in ds.coords and k not in ds.variables:
            raise SchemaError(f"unknown test key '{k}' (known: {[c for c in ds.coords if ds[c].dims == (TEST_DIM,)]})")
        vals = ds[k].values
        wants = list(want) if isinstance(want, (list, tuple, set, np.ndarray)) else [want]
        m = np.zeros_like(mask)
        for w in wants:
            if vals.dtype.kind in "fiu":
                m |= np.isclose(vals.astype(float), float(w), rtol=1e-9, atol=0.0)
            else:
                m |= np.array([str(x) == str(w) for x in vals])
        mask &= m
    return ds.isel({TEST_DIM: np.flatnonzero(mask)})


def to_grid(ds: xr.Dataset, step: float = 0.001, eps_max: float | None = None,
            variables_: Sequence[str] | None = None) -> xr.Dataset:
    """Resample every test onto a common axial-strain axis and index by the test keys.

    Each per-sample variable is interpolated linearly in ``eps_a`` onto ``0, step, 2 step, ...,
    eps_max`` (default: the largest strain reached); outside a test's strain range the value is NaN.
    The result is indexed by ``material, Cu, confinement, drainage, source`` (plus ``e0`` when those
    five do not identify each test) and ``eps_a``, so that
    ``grid.sel(material="hostun", Cu=2.5, confinement=100)`` works.
    """
    if step <= 0:
        raise SchemaError(f"grid step must be positive, got {step}")
    eps = np.asarray(ds["eps_a"].values, dtype=float)
    top = float(np.nanmax(eps)) if eps_max is None else float(eps_max)
    # rounded so that labels such as 0.3 select exactly
    axis = np.round(np.arange(0.0, top + 0.5 * step, step), 12)
    names = list(variables_ or [n for n in ds.data_vars if ds[n].dims == (TEST_DIM, STEP_DIM) and n != "eps_a"])
    out = {}
    for n in names:
        vals = np.asarray(ds[n].values, dtype=float)
        res = np.full((eps.shape[0], axis.size), np.nan)
        for i in range(eps.shape[0]):
            ok = np.isfinite(eps[i]) & np.isfinite(vals[i])
            if ok.sum() >= 2:
                res[i] = np.interp(axis, eps[i][ok], vals[i][ok], left=np.nan, right=np.nan)
        out[n] = ((TEST_DIM, "eps_a"), res, dict(ds[n].attrs))
    keys = list(GRID_KEYS)
    if len(set(test_key_table(ds, keys))) < ds.sizes[TEST_DIM]:
        keys.append("e0")
        if len(set(test_key_table(ds, keys))) < ds.sizes[TEST_DIM]:
            raise SchemaError("tests are not identified by (material, Cu, confinement, drainage, source, e0); "
                              "select a subset with sel_tests() before gridding")
    g = xr.Dataset(out, coords={"eps_a": ("eps_a", axis, cf_attrs("eps_a"))})
    g = g.assign_coords({k: (TEST_DIM, ds[k].values) for k in keys})
    g = g.set_index({TEST_DIM: keys}).unstack(TEST_DIM)
    g = g.transpose(*keys, "eps_a")
    for k in keys:
        g[k].attrs = cf_attrs(k)
    g.attrs = dict(ds.attrs)
    return g
