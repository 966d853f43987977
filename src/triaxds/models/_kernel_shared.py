"""Numba steps shared by the batch kernels of Model-Cu (:mod:`._kernels_cu`) and NorSand (:mod:`.norsand_kernel`).

Both kernels integrate a triaxial element test strain increment by strain increment with one unknown, the
plastic multiplier: the moduli and the flow direction are taken at the start of the increment, so the loading
constraint makes every end-of-increment quantity linear in the multiplier (:func:`linear_increment`), and the
consistency condition f = 0 at the end of the increment is solved by a bracketed Newton iteration
(:func:`solve_multiplier`).  A failed return mapping is retried on split increments (:func:`split_increment`).
What differs between the models -- the yield function and its derivative, the hardening, the status a
failure gets -- is the model's compiled ``residual`` and ``step``, bound to the namedtuple class of their
constants (``ctx``) by :func:`bind_residual` and :func:`bind_step`.  The shared code calls
:func:`residual_of` and :func:`step_of`, which numba resolves at compile time from the type of ``ctx`` (an
``overload``): one specialisation per model, a direct call, and the kernels stay cacheable (a compiled
function passed as an argument is not).

The helpers are ``register_jitable``: callable from the kernels (compiled into them) and from Python (tests),
where :func:`residual_of` and :func:`step_of` look the function up by ``type(ctx)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba.extending import overload, register_jitable

from ..equations import E_RICHART

__all__: list[str] = []  # private module: the kernels' shared steps

DRAINED, UNDRAINED, ISOTROPIC, CONSTANT_P, OEDOMETRIC = 0, 1, 2, 3, 4
#: loading programme name -> the kernels' code
LOADING_CODES = {
    "drained": DRAINED,
    "undrained": UNDRAINED,
    "isotropic": ISOTROPIC,
    "constant_p": CONSTANT_P,
    "oedometric": OEDOMETRIC,
}

# status codes per specimen (EXTENSION and COLLAPSE are NorSand's only)
OK, NAN, NO_CONVERGENCE, LIQUEFIED, BAD_STATE, EXTENSION, COLLAPSE = 0, 1, 2, 3, 4, 5, 6

# The upper bound of the void ratio, past which a state is outside the model (status BAD_STATE).  The
# two models need different values, so the sub-stepping driver takes it as an argument:
#: Model-Cu: the void-ratio function (2.97 - e)^2/(1 + e) of its elastic moduli (Eqs. 6-7) has its minimum
#: at e = 2.97 and grows beyond it (a looser specimen would get stiffer), so 2.97 bounds the model's domain;
#: the same number is the constant of Eqs. 6-7 and the bound of the e0 accepted by ``ModelCu``
E_MAX_MODEL_CU = E_RICHART
#: NorSand: none of its equations bounds e (its elasticity depends on p' only); 5 is the largest e0 it
#: accepts, the range of its CSL constants (Gamma, e_ref of ``NorSandParameters``), and a state beyond it is
#: a run-away integration rather than a soil
E_MAX_NORSAND = 5.0

#: "no upper bound" of the plastic multiplier, and the largest finite |f| of the Newton iteration
NO_BOUND = 1e300
#: an upper bound of the multiplier below this is a real one (bisect), above it none (double the multiplier)
FINITE_BOUND = 1e299

# outcomes of the Newton iteration, mapped to a status by each model
CONVERGED, NOT_FINITE, BRACKET_CLOSED, TOO_MANY_ITERATIONS = 0, 1, 2, 3

#: no counts yet: (largest |f|, plastic steps, residual evaluations, split increments) of a specimen
NO_COUNTS = (0.0, 0, 0, 0)
#: namedtuple class of a model's constants -> its residual, its step
_RESIDUALS: dict[type, Callable[..., Any]] = {}
_STEPS: dict[type, Callable[..., Any]] = {}


def bind_residual(ctx_class: type, residual: Callable[..., Any]) -> None:
    """Make ``residual(multiplier, ctx) -> (f, df/dmultiplier, end state tuple)`` the one
    :func:`residual_of` calls for a ``ctx`` of the namedtuple class ``ctx_class``."""
    _RESIDUALS[ctx_class] = residual


def bind_step(ctx_class: type, step: Callable[..., Any]) -> None:
    """Make ``step(h, state, ctx, guess) -> (code, state, d eps_v, |f|, evaluations, multiplier)`` the one
    :func:`step_of` calls for a ``ctx`` of the namedtuple class ``ctx_class``."""
    _STEPS[ctx_class] = step


def residual_of(lmb, ctx):
    """The yield function at the end of the increment for multiplier ``lmb``, by the model of ``ctx``:
    (f, df/dmultiplier, end state tuple)."""
    return _RESIDUALS[type(ctx)](lmb, ctx)


def step_of(h, state, ctx, guess):
    """One (sub-)increment ``h`` from ``state`` by the model of ``ctx`` with Newton start ``guess``:
    (code, state, d eps_v, ``|f|``, evaluations, multiplier (0: elastic))."""
    return _STEPS[type(ctx)](h, state, ctx, guess)


def _bound_function(table: dict[type, Callable[..., Any]], ctx) -> Callable[..., Any] | None:
    """The function bound to the numba type of ``ctx`` (a namedtuple type), None for another type."""
    cls = getattr(ctx, "instance_class", None)
    return table.get(cls) if isinstance(cls, type) else None


@overload(residual_of, inline="always", jit_options={"error_model": "numpy"})
def _residual_of_overload(lmb, ctx):
    fn = _bound_function(_RESIDUALS, ctx)
    if fn is None:
        return None

    def impl(lmb, ctx):
        return fn(lmb, ctx)

    return impl


@overload(step_of, inline="always", jit_options={"error_model": "numpy"})
def _step_of_overload(h, state, ctx, guess):
    fn = _bound_function(_STEPS, ctx)
    if fn is None:
        return None

    def impl(h, state, ctx, guess):
        return fn(h, state, ctx, guess)

    return impl


@register_jitable(inline="always", error_model="numpy")
def volumetric_coefficients(loading, deps, dil, gmod, kmod, k_fluid):
    """Volumetric strain of an increment as ``alpha + beta * multiplier`` from the loading constraint.

    Parameters
    ----------
    loading : loading code (:data:`LOADING_CODES`)
    deps : axial strain increment [1]
    dil : plastic dilatancy d eps_v^p / d multiplier [1]
    gmod, kmod : shear and bulk moduli [kPa]
    k_fluid : bulk modulus of the pore fluid in undrained loading [kPa] (>= 1e300: constant volume)

    Returns
    -------
    alpha, beta : [1]
    """
    if loading == DRAINED:  # d sigma_r = 0  <=>  dq = 3 dp'
        c = kmod + gmod / 3.0
        return gmod * deps / c, (kmod * dil - gmod) / c
    if loading == UNDRAINED:  # no drainage: d eps_v = d eps_v^p K/(K_f + K), 0 for a rigid fluid
        return 0.0, (dil * kmod / (k_fluid + kmod) if k_fluid < NO_BOUND else 0.0)
    if loading == ISOTROPIC:  # eps_r = eps_a: d eps_d = 0
        return 3.0 * deps, 0.0
    if loading == OEDOMETRIC:  # eps_r = 0: d eps_v = d eps_a
        return deps, 0.0
    return 0.0, dil  # constant p': d eps_v = d eps_v^p


@register_jitable(inline="always", error_model="numpy")
def linear_increment(loading, deps, dil, gmod, kmod, k_fluid):
    """Volumetric strain, p' and q of an increment, each linear in the plastic multiplier.

    Hypoelasticity dp' = K (d eps_v - dil dl), dq = 3G (deps - d eps_v/3 - dl), with d eps_v from
    :func:`volumetric_coefficients` (same parameters).

    Returns
    -------
    alpha, beta : d eps_v = alpha + beta dl [1]
    pa, pb : dp' = pa + pb dl [kPa]
    qa, qb : dq = qa + qb dl [kPa]
    """
    alpha, beta = volumetric_coefficients(loading, deps, dil, gmod, kmod, k_fluid)
    pa = kmod * alpha
    pb = kmod * (beta - dil)
    qa = 3.0 * gmod * (deps - alpha / 3.0)
    qb = -gmod * (beta + 3.0)
    return alpha, beta, pa, pb, qa, qb


@register_jitable(inline="always", error_model="numpy")
def multiplier_bound(p, pa, pb, p_min):
    """Largest plastic multiplier that keeps p' >= p_min at the end of the increment (p' = p + pa + pb dl).

    Returns
    -------
    bound : [1]; :data:`NO_BOUND` when p' does not fall with the multiplier; <= 0: p' falls below p_min
        whatever the multiplier (liquefaction)
    """
    if pb < 0.0:
        return (p_min - p - pa) / pb
    return NO_BOUND


@register_jitable(inline="always", error_model="numpy")
def start_from_guess(ctx, lguess, hi, f, df, end):
    """The previous increment's multiplier as the start of the Newton iteration (monotonic loading).

    ``f, df, end`` are returned unchanged when the guess is not usable (0 or beyond the bound ``hi``).

    Returns
    -------
    plastic : f(guess) >= 0, which proves f(0) > 0 (f falls with the multiplier): no elastic trial needed
    lmb, f, df, end : the start (lmb = 0: none)
    """
    if lguess > 0.0 and lguess < hi:
        f, df, end = residual_of(lguess, ctx)
        return f >= 0.0, lguess, f, df, end
    return False, 0.0, f, df, end


@register_jitable(inline="always", error_model="numpy")
def start_from_trial(lmb, f, df, end, ft, dft, endt):
    """Start of the Newton iteration once the elastic trial (``ft, dft, endt``) is plastic: the guess when
    f(guess) < 0 < f(0) (it lies close to the root), else the trial state (multiplier 0)."""
    if lmb > 0.0 and f == f:
        return lmb, f, df, end
    return 0.0, ft, dft, endt


@register_jitable(inline="always", error_model="numpy")
def next_multiplier(lmb, f, df, lo, hi):
    """Newton step from ``lmb``, or bisection (doubling without an upper bound) when it leaves ``(lo, hi)``."""
    new = lmb - f / df if df < 0.0 else -1.0
    if not (new > lo and new < hi):
        new = 0.5 * (lo + hi) if hi < FINITE_BOUND else 2.0 * lo + 1e-8
    return new


@register_jitable(inline="always", error_model="numpy")
def solve_multiplier(ctx, lmb, f, df, end, hi, f_tol, max_iter, gap):
    """Safeguarded Newton iteration for the plastic multiplier with f(multiplier) = 0 (f falls with it).

    Parameters
    ----------
    ctx : the constants of the model's residual (:func:`residual_of`)
    lmb, f, df, end : the start
    hi : upper bound of the multiplier (:data:`NO_BOUND`: none); the lower one is 0
    f_tol : tolerance on ``|f|``;  max_iter : residual evaluations at most
    gap : relative width of the bracket at which it counts as closed (no root inside)

    Returns
    -------
    outcome : :data:`CONVERGED`, :data:`NOT_FINITE`, :data:`BRACKET_CLOSED` or :data:`TOO_MANY_ITERATIONS`
    lmb, f, end : the last iterate
    iterations : residual evaluations counted as the kernels report them
    hi : the final upper bound
    """
    lo = 0.0
    for it in range(max_iter):
        if not (abs(f) <= NO_BOUND):
            return NOT_FINITE, lmb, f, end, it, hi
        if abs(f) <= f_tol and lmb > 0.0:
            return CONVERGED, lmb, f, end, it + 1, hi
        if f > 0.0:
            lo = lmb
        else:
            hi = lmb
        if hi - lo <= gap * hi:
            return BRACKET_CLOSED, lmb, f, end, it + 1, hi
        lmb = next_multiplier(lmb, f, df, lo, hi)
        f, df, end = residual_of(lmb, ctx)
    return TOO_MANY_ITERATIONS, lmb, f, end, max_iter, hi


@register_jitable(inline="always", error_model="numpy")
def substep_status(code, p, e, p_min, e_max):
    """Status of a (sub-)increment's end state: the step's ``code``, else LIQUEFIED below ``p_min`` [kPa] or
    BAD_STATE with the void ratio outside (0, ``e_max``), else OK."""
    if code != OK:
        return code
    if p < p_min:
        return LIQUEFIED
    if not (e > 0.0 and e < e_max):
        return BAD_STATE
    return OK


@register_jitable(inline="always", error_model="numpy")
def ends_the_specimen(code, nsub, max_split, p, p_min):
    """Whether a failed increment ends the specimen (no further split): a state outside the model, a NaN,
    yield in extension, p' already below ``p_min``, or the largest split ``max_split`` reached."""
    if code == BAD_STATE or code == NAN or code == EXTENSION:
        return True
    return nsub >= max_split or (code == LIQUEFIED and p < p_min)


@register_jitable(inline="always", error_model="numpy")
def split_increment(deps, state, ctx, rate, counts, max_split, p_min, e_max):
    """One strain increment of one specimen, split into 2, 4, ... sub-increments while the return mapping fails.

    Parameters
    ----------
    deps : the strain increment [1]
    state : the state at its start, a tuple whose items 0 and 2 are p' [kPa] and e [1]
    ctx : the constants of the model's step (:func:`step_of`)
    rate : d(multiplier)/d(strain) of the last plastic sub-increment (0: none), the Newton start guess
    counts : the specimen's counters so far: (largest ``|f|`` of a plastic step, plastic steps, residual
        evaluations, split increments)
    max_split : largest number of sub-increments;  p_min : p' ending the specimen [kPa]
    e_max : upper bound of the void ratio [1] (:data:`E_MAX_MODEL_CU`, :data:`E_MAX_NORSAND`)

    Returns
    -------
    code : OK or the status that ends the specimen
    state, d eps_v : the end state (the failing one if not OK) and the volumetric strain of the increment
    rate, counts : updated
    """
    f_max, n_plastic, n_eval, n_split = counts
    nsub = 1
    while True:
        h = deps / nsub
        s = state
        ev = 0.0
        code = OK
        for _s in range(nsub):
            code, s, dv, fa, its, lm = step_of(h, s, ctx, rate * h)
            n_eval += its
            code = substep_status(code, s[0], s[2], p_min, e_max)
            if code != OK:
                break
            if lm > 0.0:
                n_plastic += 1
                if fa > f_max:
                    f_max = fa
                rate = lm / h
            else:
                rate = 0.0
            ev += dv
        if code == OK or ends_the_specimen(code, nsub, max_split, s[0], p_min):
            return code, s, ev, rate, (f_max, n_plastic, n_eval, n_split)
        nsub *= 2
        n_split += 1


@register_jitable(inline="always", error_model="numpy")
def record_sample(outs, i, rec, values):
    """Write ``values[j]`` into ``outs[j][i, rec]`` (a tuple of 2-D float arrays, a tuple of floats)."""
    for j in range(len(outs)):
        outs[j][i, rec] = values[j]


@register_jitable(error_model="numpy")  # not inlined: numba's IR inlining loses a loop over the tuple here
def fill_unreached(outs, i, rec):
    """NaN in the samples ``rec, rec + 1, ...`` of row ``i`` of every array of ``outs``: the samples a
    specimen ended early (liquefaction, failure) did not reach."""
    for j in range(len(outs)):
        o = outs[j]
        for c in range(rec, o.shape[1]):
            o[i, c] = np.nan


def status_words(status, texts: dict[int, str], p_min_ratio: float) -> tuple[np.ndarray, list[str]]:
    """The per-specimen status codes of a kernel in the words of the model protocol.

    Parameters
    ----------
    status : int array (n,) of status codes
    texts : status code -> why, for the failures
    p_min_ratio : p'/p'0 at which a specimen is taken as liquefied [1]

    Returns
    -------
    flags : str array (n,) of ``"ok"``, ``"liquefied"`` or ``"failed"``
    messages : list (n,) of why a specimen was flagged (empty for ``"ok"``)
    """
    liquefied = f"p' fell below {p_min_ratio:g} p'0 (static liquefaction); the test ends early"
    words = {OK: "ok", LIQUEFIED: "liquefied"}
    flags = np.array([words.get(int(s), "failed") for s in status], dtype=object).astype(str)
    messages = ["" if s == OK else liquefied if s == LIQUEFIED else texts[int(s)] for s in status]
    return flags, messages


def split_reference_increment(step, state, deps: float, max_split: int, p_min: float, e_max: float):
    """Plain-Python twin of :func:`split_increment` for the models' scalar reference implementations.

    Parameters
    ----------
    step : ``step(state, h) -> (code, state, d eps_v, |f|, evaluations, plastic)`` for one sub-increment
    state : the state at the start (items 0 and 2: p' [kPa], e [1]);  deps : the strain increment [1]
    max_split, p_min [kPa], e_max [1] : as :func:`split_increment`

    Returns
    -------
    code : OK or the status that ends the specimen
    state, d eps_v : the end state (the failing one if not OK) and the volumetric strain of the increment
    plastic sub-increments, largest ``|f|`` : of the accepted split (0 when the increment fails)
    evaluations, splits : counters of every try
    """
    nsub = 1
    n_eval = 0
    n_split = 0
    while True:
        s, ev, code, n_plastic, f_max = state, 0.0, OK, 0, 0.0
        for _ in range(nsub):
            code, s, dv, fa, its, plastic = step(s, deps / nsub)
            n_eval += its
            code = substep_status(code, s[0], s[2], p_min, e_max)
            if code != OK:
                break
            n_plastic += int(plastic)
            f_max = max(f_max, fa)
            ev += dv
        if code == OK:
            return OK, s, ev, n_plastic, f_max, n_eval, n_split
        if ends_the_specimen(code, nsub, max_split, s[0], p_min):
            return code, s, ev, 0, 0.0, n_eval, n_split
        nsub *= 2
        n_split += 1
