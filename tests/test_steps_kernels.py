"""The shared steps of the Model-Cu and NorSand kernels (:mod:`triaxds.models._kernel_shared`), the batch
preamble of :mod:`triaxds.models.protocol`, and NorSand's threaded kernel: bit-identical on every thread
count, liquefied and failed specimens included."""

from __future__ import annotations

import itertools
import math
import warnings
from collections import namedtuple

import numpy as np
import pytest

from triaxds.exceptions import ModelError
from triaxds.models import NorSand
from triaxds.models import _kernel_shared as S
from triaxds.models.protocol import check_batch_call, report_flagged
from triaxds.parallel import threads

ARRAYS = ("eps_a", "eps_v", "q", "p", "e", "u", "p_i", "eps_qp")


# ------------------------------------------------------------------------------------------------
# NorSand on threads
# ------------------------------------------------------------------------------------------------
def _norsand_programme(model, n, seed):
    rng = np.random.default_rng(seed)
    p0 = rng.choice([50.0, 200.0, 400.0, 1000.0], n)
    psi0 = rng.uniform(-0.15, 0.25, n)  # dense to very loose: the loosest liquefy undrained
    return dict(Cu=1.0, confinement=p0, e0=psi0 + model.critical_void_ratio(p0), eps_max=rng.uniform(0.05, 0.3, n))


def _run(model, loading, kw, n_threads):
    with threads(n_threads), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the liquefied and failed specimens are flagged, on purpose
        return model.integrate_batch(loading, n_increments=400, record_every=4, **kw)


def _assert_identical(a, b):
    for k in ARRAYS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # NaN where NaN, every other bit equal
    np.testing.assert_array_equal(a["status"], b["status"])
    for k in ("n_plastic_steps", "max_abs_f_per_test"):
        np.testing.assert_array_equal(a["info"][k], b["info"][k], err_msg=k)
    for k in ("max_abs_f", "newton_iterations", "split_increments", "messages"):
        assert a["info"][k] == b["info"][k], k


@pytest.mark.parametrize("loading", ["drained", "undrained"])
def test_norsand_threads_bit_identical(loading):
    model = NorSand.from_preset("nerlerk_270_1")
    kw = _norsand_programme(model, 41, seed=25)
    one = _run(model, loading, kw, 1)
    if loading == "undrained":  # the programme exercises the flag path: loose specimens liquefy, the batch goes on
        assert (one["status"] == "liquefied").any() and (one["status"] == "ok").any()
    for n in (2, 3):
        _assert_identical(one, _run(model, loading, kw, n))


def test_norsand_failed_specimens_flagged_on_every_thread_count():
    # a return mapping that cannot converge fails the plastic specimens; the others are unaffected
    tight = NorSand.from_preset("nerlerk_270_1", max_iter=2, max_split=1, f_tol=1e-300)
    kw = _norsand_programme(tight, 13, seed=26)
    one = _run(tight, "undrained", kw, 1)
    assert (one["status"] == "failed").any()
    _assert_identical(one, _run(tight, "undrained", kw, 4))


# ------------------------------------------------------------------------------------------------
# the shared steps (register_jitable: plain Python functions when called from Python)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lmb", [0.0, 1e-4, 3e-3])
def test_linear_increment_obeys_each_loading_constraint(lmb):
    deps, dil, g, k = 1e-3, -0.2, 3.0e4, 5.0e4
    for name, code in S.LOADING_CODES.items():
        alpha, beta, pa, pb, qa, qb = S.linear_increment(code, deps, dil, g, k, math.inf)
        dev, dp, dq = alpha + beta * lmb, pa + pb * lmb, qa + qb * lmb
        # hypoelasticity with the plastic strains: dp' = K (d eps_v - dil dl), dq = 3G (deps - d eps_v/3 - dl)
        assert dp == pytest.approx(k * (dev - dil * lmb), rel=1e-12, abs=1e-9)
        assert dq == pytest.approx(3 * g * (deps - dev / 3 - lmb), rel=1e-12, abs=1e-9)
        constraint = {
            "drained": dq - 3 * dp,  # d sigma_r = 0
            "undrained": dev,  # rigid pore fluid: constant volume
            "isotropic": dev - 3 * deps,  # eps_r = eps_a
            "oedometric": dev - deps,  # eps_r = 0
            "constant_p": dp,
        }[name]
        assert constraint == pytest.approx(0.0, abs=1e-9), name
    # a compressible pore fluid: dp' = -K_f d eps_v
    alpha, beta, pa, pb, qa, qb = S.linear_increment(S.UNDRAINED, deps, dil, g, k, 1e6)
    assert pa + pb * lmb == pytest.approx(-1e6 * (alpha + beta * lmb), rel=1e-12, abs=1e-9)


def test_multiplier_bound_and_next_multiplier():
    assert S.multiplier_bound(100.0, -10.0, -1000.0, 1.0) == pytest.approx(0.089)  # p' = p_min there
    assert S.multiplier_bound(100.0, 10.0, 5.0, 1.0) == S.NO_BOUND  # p' rises with the multiplier
    assert S.multiplier_bound(100.0, -99.5, -1.0, 1.0) < 0  # below p_min whatever the multiplier
    assert S.next_multiplier(0.1, 1.0, -10.0, 0.0, 1.0) == pytest.approx(0.2)  # Newton inside the bracket
    assert S.next_multiplier(0.1, 10.0, -1.0, 0.0, 1.0) == 0.5  # Newton leaves it: bisection
    assert S.next_multiplier(0.1, 1.0, 1.0, 0.1, S.NO_BOUND) == pytest.approx(0.2 + 1e-8)  # no bound: doubling


Linear = namedtuple("Linear", "f0 slope")


def _linear_residual(lmb, ctx):
    f0, slope = ctx
    return f0 + slope * lmb, slope, (lmb, 0.0)


S.bind_residual(Linear, _linear_residual)


def test_solve_multiplier_outcomes():
    ctx = Linear(1.0, -2.0)  # f = 1 - 2 lmb, root 0.5
    f, df, end = _linear_residual(0.0, ctx)
    out = S.solve_multiplier(ctx, 0.0, f, df, end, S.NO_BOUND, 1e-12, 20, 1e-13)
    assert out[0] == S.CONVERGED and out[1] == pytest.approx(0.5) and out[4] == 2
    positive = Linear(1.0, 0.0)  # f > 0 for every multiplier below the bound 1: the bracket closes on it
    f, df, end = _linear_residual(0.0, positive)
    out = S.solve_multiplier(positive, 0.0, f, df, end, 1.0, 1e-12, 200, 1e-13)
    assert out[0] == S.BRACKET_CLOSED and out[1] == pytest.approx(1.0)
    out = S.solve_multiplier(ctx, 0.0, math.nan, -2.0, end, 1.0, 1e-12, 20, 1e-13)
    assert out[0] == S.NOT_FINITE and out[4] == 0
    out = S.solve_multiplier(positive, 0.0, 1.0, 0.0, end, S.NO_BOUND, 1e-12, 5, 1e-13)
    assert out[0] == S.TOO_MANY_ITERATIONS and out[4] == 5


def test_substep_status_and_the_end_of_a_specimen():
    assert S.substep_status(S.OK, 50.0, 0.7, 1.0, S.E_MAX_MODEL_CU) == S.OK
    assert S.substep_status(S.OK, 0.5, 0.7, 1.0, S.E_MAX_MODEL_CU) == S.LIQUEFIED
    assert S.substep_status(S.OK, 50.0, 3.0, 1.0, S.E_MAX_MODEL_CU) == S.BAD_STATE
    assert S.substep_status(S.OK, 50.0, 3.0, 1.0, S.E_MAX_NORSAND) == S.OK  # NorSand's wider bound
    assert S.substep_status(S.NAN, 50.0, 0.7, 1.0, S.E_MAX_MODEL_CU) == S.NAN
    for code in (S.BAD_STATE, S.NAN, S.EXTENSION):
        assert S.ends_the_specimen(code, 1, 64, 50.0, 1.0)
    assert not S.ends_the_specimen(S.NO_CONVERGENCE, 2, 64, 50.0, 1.0)
    assert S.ends_the_specimen(S.NO_CONVERGENCE, 64, 64, 50.0, 1.0)
    assert not S.ends_the_specimen(S.LIQUEFIED, 1, 64, 50.0, 1.0)  # no consistent state: split it
    assert S.ends_the_specimen(S.LIQUEFIED, 1, 64, 0.5, 1.0)  # p' below p_min: done


Fussy = namedtuple("Fussy", "h_max")


def _fussy_step(h, state, ctx, guess):
    """A step that fails on sub-increments above ``ctx.h_max``; plastic, with |f| = h."""
    p, q, e = state
    if h > ctx.h_max:
        return S.NO_CONVERGENCE, state, 0.0, 0.0, 3, -1.0
    return S.OK, (p + h, q, e - h), -h, h, 2, 10.0 * h


S.bind_step(Fussy, _fussy_step)


def test_split_increment_splits_until_the_step_succeeds():
    state = (100.0, 0.0, 0.7)
    code, s, ev, rate, (f_max, n_pl, n_eval, n_split, n_steps, err) = S.split_increment(
        0.4, state, Fussy(0.1), 0.0, S.NO_COUNTS, 64, 1.0, S.E_MAX_NORSAND
    )
    assert code == S.OK and n_split == 2 and n_steps == 4 and err == 0.0  # 1 and 2 sub-increments fail, 4 succeed
    assert s == pytest.approx((100.4, 0.0, 0.3)) and ev == pytest.approx(-0.4)
    assert n_eval == 3 + 3 + 4 * 2 and n_pl == 4 and f_max == pytest.approx(0.1) and rate == pytest.approx(10.0)
    # the counters go on from the specimen's counts so far
    _, _, _, _, counts = S.split_increment(
        0.4, state, Fussy(0.1), 0.0, (0.5, 1, 2, 3, 7, 0.25), 64, 1.0, S.E_MAX_NORSAND
    )
    assert counts == (0.5, 5, 16, 5, 11, 0.25)
    code, s, *_ = S.split_increment(0.4, state, Fussy(0.1), 0.0, S.NO_COUNTS, 2, 1.0, S.E_MAX_NORSAND)
    assert code == S.NO_CONVERGENCE and s == state  # the largest split reached
    code, *_ = S.split_increment(0.8, state, Fussy(1.0), 0.0, S.NO_COUNTS, 64, 1.0, S.E_MAX_NORSAND)
    assert code == S.BAD_STATE  # e = -0.1: outside the model, no split helps


def test_split_reference_increment_is_the_plain_twin():
    def step(s, h):
        code, s1, dv, fa, its, lm = _fussy_step(h, s, Fussy(0.1), 0.0)
        return code, s1, dv, fa, its, lm > 0

    code, s, ev, n_pl, f_max, n_eval, n_split = S.split_reference_increment(
        step, (100.0, 0.0, 0.7), 0.4, 64, 1.0, S.E_MAX_NORSAND
    )
    assert (code, n_split, n_pl, n_eval) == (S.OK, 2, 4, 14)
    assert s == pytest.approx((100.4, 0.0, 0.3)) and ev == pytest.approx(-0.4) and f_max == pytest.approx(0.1)


Growth = namedtuple("Growth", "k h_max")


def _growth_step(h, state, ctx, guess):
    """Forward Euler for dp/d eps = k p, dq/d eps = k q (exact: p0 exp(k eps)), first order; fails above
    ``ctx.h_max``.  Plastic (multiplier h), |f| = 0, one evaluation."""
    p, q, e, x, y = state
    if abs(h) > ctx.h_max:
        return S.NO_CONVERGENCE, state, 0.0, 0.0, 1, -1.0
    g = 1.0 + ctx.k * h
    return S.OK, (p * g, q * g, e, x + h, y), 0.0, 0.0, 1, abs(h)


S.bind_step(Growth, _growth_step)
START = (100.0, 50.0, 0.7, 0.0, 0.0)


def _growth_settings(rtol):
    return (rtol, 10.0, 1e-12, 100_000, 1)


def test_controlled_interval_reaches_the_exact_answer_and_converges_with_rtol():
    # exact p = 100 exp(5 * 0.3) = 448.17; fixed Euler steps of 1e-3 are 0.26 % off (first order)
    exact = 100.0 * math.exp(1.5)
    errors, steps = [], []
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6):
        code, s, _ev, _hm, _rate, counts = S.controlled_interval(
            0.3, START, Growth(5.0, 1.0), 0.3, 0.0, S.NO_COUNTS, _growth_settings(rtol), 1.0, 5.0
        )
        assert code == S.OK and s[3] == pytest.approx(0.3, abs=1e-12)  # the whole interval, no more
        assert s[1] / s[0] == pytest.approx(0.5, rel=1e-12)
        errors.append(abs(s[0] / exact - 1))
        steps.append(counts[4])
        assert counts[5] > 0 and counts[1] == counts[4]  # an error estimate per accepted (plastic) step
    # the extrapolated scheme is second order: a tenfold smaller rtol (local error ~ h^2) cuts the global
    # error about tenfold, with ~10^(1/2) times more steps
    assert errors[-1] < 1e-5 and all(a > 5 * b for a, b in itertools.pairwise(errors))
    assert all(2.0 < b / a < 4.5 for a, b in itertools.pairwise(steps)), steps


def test_controlled_interval_shrinks_on_failure_and_ends_at_the_smallest_step():
    settings = _growth_settings(1e-4)
    code, s, _, _hm, _, counts = S.controlled_interval(
        0.3, START, Growth(5.0, 1e-3), 0.3, 0.0, S.NO_COUNTS, settings, 1.0, 5.0
    )
    # failed tries are rejected steps; no growth right after one, so they stay fewer than the accepted ones
    assert code == S.OK and 0 < counts[3] < counts[4]
    assert s[0] == pytest.approx(100.0 * math.exp(1.5), rel=1e-3)
    code, s, *_ = S.controlled_interval(0.3, START, Growth(5.0, 1e-13), 0.3, 0.0, S.NO_COUNTS, settings, 1.0, 5.0)
    assert code == S.NO_CONVERGENCE and s == START  # nothing succeeds above h_min = 1e-12


Sampled = namedtuple("Sampled", "k h_max")
S.bind_step(Sampled, _growth_step)
S.bind_sample(Sampled, lambda ea, ev, s, ctx: (ea, s[0], s[3]))


def test_integrate_controlled_lands_on_every_recorded_knot_and_turns_at_reversals():
    coords = np.array([0.0, 0.05, 0.1, 0.2, 0.15, 0.3])  # a reversal at 0.2
    record = np.array([True, True, False, True, True, True])
    outs = (np.zeros((1, 5)), np.zeros((1, 5)), np.zeros((1, 5)))
    S.record_sample(outs, 0, 0, (0.0, START[0], 0.0))
    code, _counts, rec = S.integrate_controlled(
        0, START, Sampled(5.0, 1.0), np.diff(coords), coords, record, outs, _growth_settings(1e-6), 1.0, 5.0
    )
    assert code == S.OK and rec == 5
    np.testing.assert_array_equal(outs[0][0], coords[record])
    # x carries the signed strain walked: each recorded sample is the state exactly at its knot
    np.testing.assert_allclose(outs[2][0], [0.0, 0.05, 0.2, 0.15, 0.3], atol=1e-12)
    np.testing.assert_allclose(outs[1][0], 100.0 * np.exp(5.0 * np.array([0.0, 0.05, 0.2, 0.15, 0.3])), rtol=1e-5)
    # a failure ends the specimen and says how many samples it wrote
    code, _counts, rec = S.integrate_controlled(
        0, START, Sampled(5.0, 1e-13), np.diff(coords), coords, record, outs, _growth_settings(1e-6), 1.0, 5.0
    )
    assert code == S.NO_CONVERGENCE and rec == 1


def test_integrate_fixed_takes_one_increment_per_interval():
    # forward Euler on the growth law, one step per interval: p = 100 (1 + 5 h)^k exactly, the reversal too
    coords = np.array([0.0, 0.05, 0.1, 0.2, 0.15, 0.3])
    record = np.array([True, True, False, True, True, True])
    outs = (np.zeros((1, 5)), np.zeros((1, 5)), np.zeros((1, 5)))
    S.record_sample(outs, 0, 0, (0.0, START[0], 0.0))
    code, counts, rec = S.integrate_fixed(
        0, START, Sampled(5.0, 1.0), np.diff(coords), coords, record, outs, 64, 1.0, 5.0
    )
    assert code == S.OK and rec == 5 and counts[4] == 5 and counts[3] == 0 and counts[5] == 0.0
    p = 100.0 * np.cumprod(np.r_[1.0, 1.0 + 5.0 * np.diff(coords)])
    np.testing.assert_allclose(outs[1][0], p[record], rtol=1e-14)
    np.testing.assert_allclose(outs[2][0], coords[record], atol=1e-15)
    # an increment above h_max is split (2, 4, ... sub-increments) until its steps succeed
    code, counts, _ = S.integrate_fixed(
        0, START, Sampled(5.0, 0.03), np.diff(coords), coords, record, outs, 64, 1.0, 5.0
    )
    assert code == S.OK and counts[3] > 0 and counts[4] > 5


def test_integrate_controlled_reference_is_the_same_driver_on_a_plain_step():
    def step(s, h):
        code, s1, dv, fa, its, lm = _growth_step(h, s, Growth(5.0, 1e-3), 0.0)
        return code, s1, dv, fa, its, lm > 0

    coords = np.linspace(0.0, 0.3, 7)
    record = np.ones(7, bool)
    code, rows, counts = S.integrate_controlled_reference(
        step, lambda ea, ev, s: (ea, s[0]), START, np.diff(coords), coords, record, _growth_settings(1e-5), 1.0, 5.0
    )
    outs = (np.zeros((1, 7)), np.zeros((1, 7)))
    S.record_sample(outs, 0, 0, (0.0, START[0]))
    code2, counts2, rec = S.integrate_controlled(
        0, START, Sampled(5.0, 1e-3), np.diff(coords), coords, record, outs, _growth_settings(1e-5), 1.0, 5.0
    )
    assert code == code2 == S.OK and rec == len(rows) == 7
    np.testing.assert_allclose([r[1] for r in rows], outs[1][0], rtol=1e-14)
    assert counts[1:5] == counts2[1:5] and counts[5] == pytest.approx(counts2[5], rel=1e-12)
    assert rows[-1][1] == pytest.approx(100.0 * math.exp(1.5), rel=1e-4)


def test_record_sample_and_fill_unreached():
    outs = (np.zeros((2, 4)), np.zeros((2, 4)))
    S.record_sample(outs, 1, 0, (1.5, 2.5))
    S.fill_unreached(outs, 1, 2)
    np.testing.assert_array_equal(outs[0], [[0, 0, 0, 0], [1.5, 0, np.nan, np.nan]])
    np.testing.assert_array_equal(outs[1], [[0, 0, 0, 0], [2.5, 0, np.nan, np.nan]])


def test_status_words():
    flags, messages = S.status_words(np.array([S.OK, S.LIQUEFIED, S.NAN]), {S.NAN: "NaN"}, 1e-3)
    assert flags.tolist() == ["ok", "liquefied", "failed"] and flags.dtype.kind == "U"
    assert messages[0] == "" and "0.001 p'0 (static liquefaction)" in messages[1] and messages[2] == "NaN"


# ------------------------------------------------------------------------------------------------
# the batch preamble of every model
# ------------------------------------------------------------------------------------------------
def test_check_batch_call_and_report_flagged():
    assert check_batch_call("Model-X", "flag", {}) == "flag"
    with pytest.raises(ModelError, match=r"unknown Model-X integration option\(s\) \['a', 'b'\]"):
        check_batch_call("Model-X", "raise", {"b": 1, "a": 2})
    with pytest.raises(ModelError, match="errors must be 'flag' or 'raise'"):
        check_batch_call("Model-X", "skip", {})
    args = ("Model-X", "drained", np.array(["ok", "failed"]), ["", "why"], [1.0, 2.0], [100.0, 200.0], [0.6, 0.7])
    with pytest.warns(RuntimeWarning, match="specimen 1 .*why"):
        report_flagged(*args, stacklevel=2)
    with pytest.raises(ModelError, match="1 failed"):
        report_flagged(*args, errors="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report_flagged("Model-X", "drained", np.array(["ok"]), [""], [1.0], [100.0], [0.6])
