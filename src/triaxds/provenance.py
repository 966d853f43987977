"""What a derived group was derived from, and whether that source has changed since.

A derived group (critical states from tests, fits from critical states) records the archive group it was
derived from and a digest of that group's content at the time (attributes :data:`SOURCE_ATTR` and
:data:`DIGEST_ATTR`).  When the source is later rewritten with other content (``critical-state`` re-run
with other thresholds), every group derived from the old content is *stale*: :func:`stale_groups` finds
them, the report says so beside them and ``triaxds validate`` lists them.  Nothing is deleted behind the
user's back; ``fit-csl`` replaces the whole family of fits it writes, so that a fit the new critical states
no longer support does not stay beside the new ones.
"""

from __future__ import annotations

import hashlib
from typing import cast

import numpy as np
import xarray as xr

#: attribute: the archive group a derived group was made from (``/tests``, ``/critical_state``)
SOURCE_ATTR = "triaxds_derived_from"
#: attribute: :func:`digest` of that group when the derived group was made
DIGEST_ATTR = "triaxds_source_digest"
#: variables up to this many bytes are hashed whole; larger ones by their size and nan-aware sum, min, max
WHOLE_BYTES = 64 * 2**20


def digest(ds: xr.Dataset) -> str:
    """A short digest (16 hex digits of SHA-256) of a dataset's variables: names, dimensions, dtypes and
    values (variables above :data:`WHOLE_BYTES`, e.g. the samples of a large lazy archive, by their
    nan-aware sum, minimum and maximum, computed block by block).  Attributes do not count."""
    h = hashlib.sha256()
    for name in sorted(map(str, ds.variables)):
        v = ds[name]
        h.update(f"{name}|{v.dims}|{v.shape}|{v.dtype}|".encode())
        if v.dtype.kind not in "biuf":
            h.update("\x1f".join(map(str, np.ravel(v.values))).encode())
        elif v.nbytes <= WHOLE_BYTES:
            h.update(np.ascontiguousarray(np.asarray(v.values)).tobytes())
        else:
            stats = [v.sum(skipna=True), v.min(skipna=True), v.max(skipna=True)]
            h.update(np.array([float(s.values) for s in stats]).tobytes())
    return h.hexdigest()[:16]


def derived_from(ds: xr.Dataset, source_path: str, source: xr.Dataset) -> xr.Dataset:
    """``ds`` with the attributes saying it was derived from the group ``source_path`` holding ``source``."""
    path = "/" + str(source_path).strip("/")
    return ds.assign_attrs({SOURCE_ATTR: path, DIGEST_ATTR: digest(source)})


def stale_groups(tree: xr.DataTree) -> dict[str, str]:
    """Groups of an archive whose source has changed or gone since they were derived: ``{path: why}``."""
    out: dict[str, str] = {}
    digests: dict[str, str | None] = {}
    for node in tree.subtree:
        src = node.attrs.get(SOURCE_ATTR)
        if not src:
            continue
        src = str(src)
        if src not in digests:
            try:
                # a source names a group (a variable path would fail here, as it always did)
                digests[src] = digest(cast(xr.DataTree, tree[src]).to_dataset(inherit=False))
            except KeyError:
                digests[src] = None
        now, then = digests[src], str(node.attrs.get(DIGEST_ATTR, ""))
        if now is None:
            out[node.path] = f"its source {src} is no longer in the archive"
        elif now != then:
            out[node.path] = f"{src} has changed since it was derived from it: derive it again"
    return out


__all__ = [
    "DIGEST_ATTR",
    "SOURCE_ATTR",
    "WHOLE_BYTES",
    "derived_from",
    "digest",
    "stale_groups",
]
