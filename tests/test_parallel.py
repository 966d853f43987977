"""The kernels on several threads give bit-identical results to one thread (seeded programmes with
dense, loose, liquefying and failing specimens), whatever the chunking."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from triaxds import parallel
from triaxds.models import ModelCu, ModelIg
from triaxds.parallel import chunks, get_threads, threads

ARRAYS = ("eps_a", "eps_v", "q", "p", "e", "u")


def _programme(n, seed, e_lo, e_hi, cu_hi):
    rng = np.random.default_rng(seed)
    return dict(
        Cu=rng.uniform(1.0, cu_hi, n),
        confinement=rng.choice([50.0, 100.0, 400.0, 1000.0], n),
        e0=rng.uniform(e_lo, e_hi, n),
        eps_max=rng.uniform(0.05, 0.3, n),
    )


def _run(model, loading, kw, n_threads):
    with threads(n_threads), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the liquefied specimens are flagged, on purpose
        return model.integrate_batch(loading, n_increments=400, record_every=4, **kw)


def _assert_identical(a, b):
    for k in ARRAYS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # NaN where NaN, every other bit equal
    np.testing.assert_array_equal(a["status"], b["status"])
    np.testing.assert_array_equal(a["info"]["n_plastic_steps"], b["info"]["n_plastic_steps"])
    assert a["info"]["max_abs_f"] == b["info"]["max_abs_f"]
    assert a["info"]["messages"] == b["info"]["messages"]


@pytest.mark.parametrize("loading", ["drained", "undrained", "constant_p"])
def test_model_cu_threads_bit_identical(loading):
    model = ModelCu.from_preset("dem")
    kw = _programme(97, seed=16, e_lo=0.55, e_hi=0.80, cu_hi=6.0)
    one = _run(model, loading, kw, 1)
    if loading == "undrained":
        # the programme must exercise the flag path: loose specimens liquefy, the batch goes on
        assert (one["status"] == "liquefied").any() and (one["status"] == "ok").any()
    for n in (2, 3, 8):
        _assert_identical(one, _run(model, loading, kw, n))


@pytest.mark.parametrize("loading", ["drained", "undrained", "constant_p"])
def test_model_ig_threads_bit_identical(loading):
    model = ModelIg.from_preset("glass_beads_ig")
    kw = _programme(61, seed=17, e_lo=0.50, e_hi=0.75, cu_hi=20.0)
    one = _run(model, loading, kw, 1)
    if loading == "undrained":
        assert (one["status"] != "ok").any() and (one["status"] == "ok").any()
    for n in (2, 5):
        _assert_identical(one, _run(model, loading, kw, n))


def test_failed_specimens_flagged_on_every_thread_count():
    # a return mapping that cannot converge fails some specimens; every other specimen is unaffected
    tight = ModelCu.from_preset("dem", max_iter=2, max_split=1, f_tol=1e-300)
    kw = dict(Cu=np.linspace(1.0, 5.0, 9), confinement=100.0, e0=0.7, eps_max=0.05)
    one = _run(tight, "drained", kw, 1)
    assert (one["status"] == "failed").all()
    _assert_identical(one, _run(tight, "drained", kw, 4))


def test_chunks_cover_every_row_once():
    for n_rows in (1, 2, 7, 100, 1001):
        for nt in (1, 2, 3, 16):
            parts = chunks(n_rows, nt)
            rows = [i for a, b in parts for i in range(a, b)]
            assert rows == list(range(n_rows))
            assert len(parts) <= max(1, nt) * parallel.CHUNKS_PER_THREAD
    assert chunks(0, 4) == []


def test_thread_setting_and_context(monkeypatch):
    monkeypatch.setenv("TRIAXDS_NUM_THREADS", "3")
    assert parallel.default_threads() == 3
    with threads(2):
        assert get_threads() == 2
        with threads(1):
            assert get_threads() == 1
        assert get_threads() == 2
    assert get_threads() == 3
    from triaxds.exceptions import TriaxdsError

    with pytest.raises(TriaxdsError, match=">= 1"):
        parallel.set_threads(0)


def test_an_error_in_a_chunk_is_raised():
    seen = []

    def kernel(a, b):
        seen.append((a, b))
        if a == 0:
            raise ValueError("chunk 0")

    with threads(2), pytest.raises(ValueError, match="chunk 0"):
        parallel.run_chunks(kernel, 10)
    assert sorted(seen) == chunks(10, 2)
