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
    return index_tests(ds)


#: attributes of the ``test`` index coordinate (a copy of ``test_id``)
TEST_INDEX_ATTRS = {"long_name": "test identifier (index of the test dimension, a copy of test_id)"}


def index_tests(ds: xr.Dataset) -> xr.Dataset:
    """Index the ``test`` dimension by ``test_id``, so that ``ds.sel(test="TMD_DR1")`` selects a test.

    Sets the dimension coordinate ``test`` to the values of the per-test coordinate ``test_id``
    (attributes :data:`TEST_INDEX_ATTRS`).  A dataset without ``test_id`` on ``test`` is returned
    unchanged.  Call it again after changing ``test_id``; :func:`validate` checks that both agree.
    Archives do not store the copy (:mod:`triaxds.io.archive` rebuilds it on read).
    """
    if TEST_DIM not in ds.dims or "test_id" not in ds.coords or ds["test_id"].dims != (TEST_DIM,):
        return ds
    ids = np.asarray(ds["test_id"].values).astype(str)
    if TEST_DIM in ds.coords and np.array_equal(np.asarray(ds[TEST_DIM].values).astype(str), ids) \
            and ds[TEST_DIM].attrs == TEST_INDEX_ATTRS and ds[TEST_DIM].dtype.kind == "U":
        return ds
    return ds.assign_coords({TEST_DIM: (TEST_DIM, ids, dict(TEST_INDEX_ATTRS))})


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _is_str_array(a: np.ndarray) -> bool:
    return a.dtype.kind in "USO"


#: most per-test messages of one kind listed before the rest are counted
MAX_LISTED = 20


def is_lazy(data) -> bool:
    """True when ``data`` (a variable's ``.data``) is a dask array: computed later, not in memory."""
    return type(data).__module__.split(".")[0] == "dask"


def _listed(msgs: list[str], what: str) -> list[str]:
    if len(msgs) <= MAX_LISTED:
        return msgs
    return msgs[:MAX_LISTED] + [f"... and {len(msgs) - MAX_LISTED} more test(s) with {what}"]


def value_violations(name: str, spec: Mapping, vals: np.ndarray, ids: Sequence[str] | None = None) -> list[str]:
    """Violations of the value rules of a registered variable (pure function of its values).

    Rules: finite values only (``inf``/``-inf`` are never valid data; NaN is padding or unknown),
    the range ``valid_min``..``valid_max`` (``exclusive_min`` for an open lower bound), NaN in a
    per-test coordinate unless ``allow_nan``, and for ``monotonic: increasing`` a non-decreasing record
    with NaN only as trailing padding.  ``vals`` holds whole records (rows) for the monotonic rule;
    ``ids`` names the rows.  Vectorised: O(n) in the number of values.
    """
    v: list[str] = []
    vals = np.asarray(vals, dtype=float)
    units = spec.get("units") or ""
    nan = np.isnan(vals)
    inf = np.isinf(vals)
    if inf.any():
        pos = vals[inf] > 0
        signs = [s for s, there in (("-inf", not pos.all()), ("inf", pos.any())) if there]
        v.append(f"'{name}' has {int(inf.sum())} non-finite value(s) ({', '.join(signs)}); the schema needs finite values")
    if spec["role"] == "test" and not spec.get("allow_nan") and nan.any():
        v.append(f"'{name}' is NaN for {int(nan.sum())} test(s)")
    finite = vals[~nan & ~inf]
    lo, hi = spec.get("valid_min"), spec.get("valid_max")
    if lo is not None and finite.size:
        bad = (finite <= lo) if spec.get("exclusive_min") else (finite < lo)
        if bad.any():
            v.append(f"'{name}' has {int(bad.sum())} value(s) below {lo} {units}".rstrip() + f" (min {finite.min():g})")
    if hi is not None and finite.size and (finite > hi).any():
        v.append(f"'{name}' has {int((finite > hi).sum())} value(s) above {hi} (max {finite.max():g})")
    if spec.get("monotonic") == "increasing" and vals.ndim == 2 and vals.size:
        n, m = vals.shape
        have = ~nan
        any_ = have.any(axis=1)
        last = m - 1 - np.argmax(have[:, ::-1], axis=1)
        inside = np.arange(m)[None, :] <= last[:, None]
        hole = (inside & nan).any(axis=1) & any_
        with np.errstate(invalid="ignore"):
            dec = (np.diff(vals, axis=1) < 0) & have[:, 1:] & have[:, :-1]
        down = dec.any(axis=1) & ~hole
        first = np.argmax(dec, axis=1) + 1

        def tid(i):
            return str(ids[i]) if ids is not None else str(i)

        v += _listed([f"'{name}' of test {tid(i)} has NaN inside the record (only trailing padding is allowed)"
                      for i in np.flatnonzero(hole)], "NaN inside the record")
        v += _listed([f"'{name}' of test {tid(i)} is not monotonic: decreases at step {int(first[i])}"
                      for i in np.flatnonzero(down)], "decreasing values")
    return v


def _checked_lazily(arr, name: str, spec: Mapping, ids: np.ndarray, source: str | None):
    """The dask array ``arr`` with its value rules checked block by block when it is computed."""

    def check(block, block_info=None):
        start, stop = block_info[0]["array-location"][0]
        bad = value_violations(name, spec, block, ids[start:stop])
        if bad:
            raise SchemaError(bad, source)
        return block

    if spec.get("monotonic") and arr.ndim == 2 and len(arr.chunks[1]) > 1:
        # the record rules need whole rows: check on row blocks, hand back the caller's chunks
        return arr.rechunk({1: -1}).map_blocks(check, dtype=arr.dtype, meta=arr._meta).rechunk(arr.chunks)
    return arr.map_blocks(check, dtype=arr.dtype, meta=arr._meta)


def validate(ds: xr.Dataset, *, source: str | None = None) -> xr.Dataset:
    """Check a tests dataset against the schema; raise :class:`SchemaError` listing every violation.

    Checked: schema version, dimensions, required variables and coordinates, canonical units,
    finite values, value ranges (``valid_min``/``valid_max``), allowed values of ``drainage``,
    monotonic axial strain within each test (NaN only as trailing padding), unique ``test_id`` and a
    ``test`` index equal to it.  Two tests with the same keys (material, Cu, confinement, drainage, e0)
    and different ids are replicates, not an error.  O(n) in the size of the dataset.

    Lazy (dask) per-sample variables are not read: the structure, units and per-test coordinates are
    checked now, and the values block by block when they are computed (:class:`SchemaError` then).

    Returns
    -------
    xarray.Dataset
        ``ds`` itself when every variable is in memory; else ``ds`` with its lazy variables wrapped
        in those checks.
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
    ids = np.asarray(ds["test_id"].values).astype(str) if "test_id" in ds.variables else None
    lazy: dict[str, Mapping] = {}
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
            if da.dtype.kind not in "USO" or (da.dtype.kind == "O" and not _is_str_array(np.asarray(da.values))):
                v.append(f"'{name}' must hold strings, found dtype {da.dtype}")
                continue
            if spec.get("nonempty"):
                blank = int((np.char.strip(np.asarray(da.values).astype(str)) == "").sum())
                if blank:
                    v.append(f"'{name}' is empty for {blank} test(s)")
        else:
            if da.dtype.kind not in "fiu":
                v.append(f"'{name}' must be numeric, found dtype {da.dtype}")
                continue
            units = da.attrs.get("units")
            if spec.get("units") is not None and units is None:
                v.append(f"'{name}' has no units attribute (expected '{spec['units']}')")
            elif spec.get("units") is not None and str(units) != spec["units"]:
                v.append(f"'{name}' has units '{units}', expected '{spec['units']}'")
            if is_lazy(da.data):
                lazy[name] = spec
            else:
                v += value_violations(name, spec, da.values, ids)
        if "allowed" in spec:
            bad = sorted(set(np.unique(np.asarray(da.values).astype(str))) - set(spec["allowed"]))
            if bad:
                v.append(f"'{name}' has value(s) {bad}, allowed {list(spec['allowed'])}")
    if ids is not None:
        uniq, counts = np.unique(ids, return_counts=True)
        dup = uniq[counts > 1]
        if dup.size:
            v.append(f"duplicate test_id {sorted(map(str, dup))[:MAX_LISTED]}"
                     + (f" and {dup.size - MAX_LISTED} more" if dup.size > MAX_LISTED else ""))
        if TEST_DIM in ds.coords and ds[TEST_DIM].dims == (TEST_DIM,):
            index = np.asarray(ds[TEST_DIM].values).astype(str)
            if not np.array_equal(index, ids):
                v.append(f"the '{TEST_DIM}' index differs from test_id for {int((index != ids).sum())} test(s) "
                         "(call triaxds.schema.index_tests(ds) after changing test_id)")
    if v:
        raise SchemaError(v, source)
    if not lazy:
        return ds
    out = ds.copy()
    for name, spec in lazy.items():
        out[name] = out[name].copy(data=_checked_lazily(ds[name].data, name, spec,
                                                        ids if ids is not None else np.arange(ds.sizes[TEST_DIM]).astype(str),
                                                        source))
    return out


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
    numbers); per-sample variables missing from a dataset are NaN there.  Duplicate test ids raise
    :class:`~triaxds.exceptions.SchemaError` (replicates, with the same keys and other ids, are kept).
    The result is indexed by ``test_id`` (:func:`index_tests`).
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
        ds = index_tests(ds.drop_encoding())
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
    five do not identify each test, and ``test_id`` when replicates share all six) and ``eps_a``, so that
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
    for extra in ("e0", "test_id"):  # replicates (same keys, other ids) are told apart by their ids
        if len(set(test_key_table(ds, keys))) < ds.sizes[TEST_DIM]:
            keys.append(extra)
    g = xr.Dataset(out, coords={"eps_a": ("eps_a", axis, cf_attrs("eps_a"))})
    g = g.assign_coords({k: (TEST_DIM, np.asarray(ds[k].values)) for k in keys})
    g = g.set_index({TEST_DIM: keys}).unstack(TEST_DIM)
    g = g.transpose(*keys, "eps_a")
    for k in keys:
        g[k].attrs = cf_attrs(k) if k in variables() else dict(ds[k].attrs)
    g.attrs = dict(ds.attrs)
    return g
