"""Cleaning of recorded loading branches: strain noise, reversals and seating readings.

The importers' "clean" step (:mod:`triaxds.io.tables`, :mod:`triaxds.io.ags4`, :mod:`triaxds.io.gdslab`):
triaxds stores monotonic loading, so a record's samples are sorted into the loading kept, measurement
noise (a step back within a tolerance) and unloading (a larger step back), and whatever is dropped is
recorded, never silently.  Pure functions on arrays; errors are :class:`~triaxds.exceptions.ReadError`
naming the file and field.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ReadError

__all__ = [
    "DEFAULT_SEATING_STRESS",
    "DEFAULT_STRAIN_TOLERANCE",
    "DEFAULT_STRESS_TOLERANCE",
    "ON_REVERSAL",
    "STRAIN_NOISE",
    "first_loading",
    "monotonic_strain",
]

#: largest step back of the axial strain [1] read as measurement noise (module docstring)
DEFAULT_STRAIN_TOLERANCE = 1e-3
STRAIN_NOISE = ("drop", "keep")
#: what a reader does with an unloading: raise (``"error"``), keep the loading before it (``"truncate"``) or
#: the loading envelope (``"envelope"``).  Not an ``errors=`` choice (triaxds.exceptions.Errors): besides
#: raising, it chooses which samples are the test, and nothing is flagged
ON_REVERSAL = ("error", "truncate", "envelope")


def _runs(lines: np.ndarray) -> str:
    """'12-15, 20' from sorted line numbers."""
    out, s = [], None
    for i, ln in enumerate(lines):
        if s is None:
            s = ln
        if i + 1 == len(lines) or lines[i + 1] != ln + 1:
            out.append(f"{s}" if s == ln else f"{s}-{ln}")
            s = None
    return ", ".join(out[:5]) + (" ..." if len(out) > 5 else "")


def _check_choice(path, field: str, option: str, value, choices: tuple[str, ...]) -> None:
    """A ReadError naming the file, the field and the option when ``value`` is none of ``choices``."""
    if value not in choices:
        raise ReadError(path, f"{option} must be one of {list(choices)}, got {value!r}", field)


def _line_numbers(lines, n: int) -> np.ndarray:
    """The file line of each of ``n`` samples: ``lines`` as given, else 1..n."""
    return np.arange(1, n + 1) if lines is None else np.asarray(lines)


def monotonic_strain(
    eps_a,
    *,
    tolerance: float = DEFAULT_STRAIN_TOLERANCE,
    noise: str = "drop",
    on_reversal: str = "error",
    path=None,
    lines=None,
    field: str = "eps_a",
):
    """Samples to keep and the axial strain to store for a record with strain noise (module docstring).

    A sample whose strain is below the running maximum by at most ``tolerance`` [1] is noise: dropped
    (``noise="drop"``) or kept with the strain held at the running maximum (``"keep"``).  A larger step
    back is a reversal: :class:`ReadError` (``on_reversal="error"``), the record is cut before it
    (``"truncate"``: the first loading branch), or the samples back by more than the tolerance are
    left out and the loading after them kept (``"envelope"``: the unload-reload loops left out).

    Returns
    -------
    keep : bool array (samples kept), eps : the stored strains of the kept samples, note : text
        recording what was done ('' when nothing), n : number of samples dropped or held.
    """
    _check_choice(path, field, "strain_noise", noise, STRAIN_NOISE)
    _check_choice(path, field, "on_reversal", on_reversal, ON_REVERSAL)
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ReadError(path, f"strain_tolerance must be a non-negative strain, got {tolerance!r}", field)
    eps = np.asarray(eps_a, float).copy()
    lines = _line_numbers(lines, eps.size)
    keep = np.ones(eps.size, bool)
    top, itop = -np.inf, 0
    noisy, backs, looped, cut = [], [], [], None
    for i, x in enumerate(eps):
        if x >= top:
            top, itop = x, i
            continue
        back = top - x
        if back <= tolerance * (1 + 1e-9):
            noisy.append(i)
            backs.append(back)
            continue
        if on_reversal == "error":
            raise ReadError(
                path,
                f"axial strain reverses at line {lines[i]}: {top:.6g} (line {lines[itop]}) -> "
                f"{x:.6g}, a step back of {back:.3g} > the noise tolerance {tolerance:g} "
                "(unloading or a cyclic stage?); triaxds stores monotonic loading: pass "
                "on_reversal='truncate' to keep the first loading branch, on_reversal='envelope' to "
                "leave the unload-reload loops out, or a larger strain_tolerance if this is noise",
                field,
            )
        if on_reversal == "envelope":
            looped.append(i)
            continue
        cut = itop + 1
        break
    notes = []
    if noisy:
        idx = np.array(noisy)
        what = "dropped" if noise == "drop" else "kept with eps_a held at the largest strain before them"
        notes.append(
            f"{idx.size} sample(s) at line(s) {_runs(lines[idx])} {what}: axial strain stepped back by "
            f"{min(backs):.2g}-{max(backs):.2g} (measurement noise, <= tolerance {tolerance:g})"
        )
        if noise == "drop":
            keep[idx] = False
        else:
            eps = np.maximum.accumulate(eps)
    if cut is not None:
        keep[cut:] = False
        notes.append(
            f"{eps.size - cut} sample(s) from line {lines[cut]} on dropped: the axial strain reverses "
            f"there (first loading branch kept, on_reversal='truncate')"
        )
    if looped:
        idx = np.array(looped)
        keep[idx] = False
        notes.append(
            f"{idx.size} sample(s) of unload-reload loops at line(s) {_runs(lines[idx])} dropped: the axial "
            f"strain is back by more than the tolerance there (virgin loading kept, on_reversal='envelope')"
        )
    n = int((~keep).sum()) + (len(noisy) if noise == "keep" else 0)
    return keep, eps[keep], "; ".join(notes), n


#: largest step back of the loading stress of a compression test read as noise, relative to the largest
#: stress reached so far [1]: a load-cell or pressure-transducer reading wanders by well under 1 %; an
#: unloading stage steps back by a factor (oedometer decrements halve or quarter the load)
DEFAULT_STRESS_TOLERANCE = 0.02


#: a compression record's leading samples loaded below this effective stress [kPa] are seating readings
#: (the 0 kPa reading of an oedometer before its first load increment): dropped and recorded
DEFAULT_SEATING_STRESS = 1.0


def first_loading(
    stress,
    *,
    tolerance: float = DEFAULT_STRESS_TOLERANCE,
    noise: str = "drop",
    on_reversal: str = "error",
    path=None,
    lines=None,
    field: str = "sigma_a",
    seating_stress: float = DEFAULT_SEATING_STRESS,
):
    """Samples of the first loading branch of a compression test (isotropic, oedometer).

    Leading samples loaded below ``seating_stress`` [kPa] are seating readings (the 0 kPa reading before
    the first load increment): dropped and recorded.  A sample whose loading stress lies below the
    largest reached so far by at most ``tolerance`` [1] of it is noise (dropped, or kept with
    ``noise="keep"``); a larger step back is an unloading stage.  Cyclic loading (unloading-reloading)
    is out of the scope of triaxds: an unloading stage is a :class:`ReadError` that says so, unless
    ``on_reversal="truncate"``, which keeps the first loading branch, or ``"envelope"``, which keeps the
    virgin loading (every sample loaded beyond all earlier ones: the unload-reload loops left out, the
    loading after them kept); what was dropped is recorded (never silently).

    Returns
    -------
    keep : bool array of the samples kept, note : text recording what was done ('' when nothing)
    """
    s = np.asarray(stress, float)
    if not (np.isfinite(tolerance) and 0 <= tolerance < 1):
        raise ReadError(path, f"stress_tolerance must be a fraction in [0, 1), got {tolerance!r}", field)
    if not (np.isfinite(seating_stress) and seating_stress >= 0):
        raise ReadError(path, f"seating_stress must be a stress >= 0 kPa, got {seating_stress!r}", field)
    _check_choice(path, field, "on_reversal", on_reversal, ON_REVERSAL)
    lines = _line_numbers(lines, s.size)
    n_seat = _seating_rows(s, seating_stress)
    keep = np.ones(s.size, bool)
    keep[:n_seat] = False
    notes = []
    if n_seat:
        notes.append(
            f"{n_seat} seating sample(s) at line(s) {_runs(lines[:n_seat])} dropped: {field} below "
            f"{seating_stress:g} kPa before loading"
        )
    rest, note = _first_loading_branch(s[n_seat:], tolerance, noise, on_reversal, path, lines[n_seat:], field)
    keep[n_seat:] = rest
    return keep, "; ".join(notes + ([note] if note else []))


def _seating_rows(s: np.ndarray, seating_stress: float) -> int:
    """The number of leading samples loaded below ``seating_stress`` (all of them: none is loaded)."""
    below = s < seating_stress
    return int(np.argmin(below)) if not below.all() else s.size


def _first_loading_branch(s, tolerance, noise, on_reversal, path, lines, field):
    """(keep, note) of :func:`first_loading` after the seating samples.  An unloading (down to 0 kPa, say) is
    judged as such first; what is kept must then be loaded by a positive stress."""
    if s.size == 0:
        raise ReadError(path, f"no sample of {field} above the seating stress: the record is never loaded", field)
    if not s[0] > 0:
        raise ReadError(
            path,
            f"the loading stress {field} is {s[0]:g} kPa at line {lines[0]}: a compression test is loaded by a "
            "positive effective stress (leading samples below seating_stress are dropped as seating)",
            field,
        )
    top = np.maximum.accumulate(s)
    # the last sample at the running maximum up to each sample (the stress an unloading falls from)
    itop = np.maximum.accumulate(np.where(s == top, np.arange(s.size), 0))
    back = 1.0 - s / top
    big = np.flatnonzero(back > tolerance * (1 + 1e-9))
    notes = []
    keep = np.ones(s.size, bool)
    if big.size:
        k = int(big[0])
        j = int(itop[k])
        if on_reversal == "error":
            raise ReadError(
                path,
                f"an unloading stage at line {lines[k]}: {field} falls from {s[j]:g} kPa (line "
                f"{lines[j]}) to {s[k]:g} kPa; cyclic loading (unloading-reloading) is out of the "
                "scope of triaxds, which stores first loading: pass on_reversal='truncate' to keep "
                "the first loading branch, or on_reversal='envelope' to keep the virgin loading "
                "(the unload-reload loops left out)",
                field,
            )
        if on_reversal == "truncate":
            keep[j + 1 :] = False
            notes.append(
                f"{s.size - j - 1} sample(s) from line {lines[j + 1]} on dropped: {field} falls from {s[j]:g} "
                f"to {s[k]:g} kPa there (an unloading stage; first loading kept, on_reversal='truncate')"
            )
        else:
            loop = ~_virgin(s, tolerance)
            keep &= ~loop
            notes.append(
                f"{int(loop.sum())} sample(s) of unload-reload loops at line(s) {_runs(lines[loop])} dropped "
                f"(virgin loading kept, on_reversal='envelope')"
            )
    noisy = np.flatnonzero(keep & (back > 0))
    if noisy.size:
        notes.append(
            f"{noisy.size} sample(s) at line(s) {_runs(lines[noisy])} "
            f"{'dropped' if noise == 'drop' else 'kept'}: {field} stepped back by at most "
            f"{100 * back[noisy].max():.2g} % (noise, <= tolerance {100 * tolerance:g} %)"
        )
        if noise == "drop":
            keep[noisy] = False
    bad = np.flatnonzero(keep & ~(s > 0))
    if bad.size:
        j = int(bad[0])
        raise ReadError(
            path,
            f"the loading stress {field} is {s[j]:g} kPa at line {lines[j]}: a compression test is loaded by a "
            "positive effective stress",
            field,
        )
    return keep, "; ".join(notes)


def _virgin(s: np.ndarray, tolerance: float) -> np.ndarray:
    """Samples on the virgin loading curve: not below the largest earlier stress by more than
    ``tolerance`` of it, and not on a reload below the largest stress reached before the last unloading."""
    out = np.ones(s.size, bool)
    top = -np.inf
    unloaded = False
    for i, x in enumerate(s):
        if x > top or (x == top and not unloaded):  # a reload back to the largest stress is still the loop
            top = x
            unloaded = False
        elif 1.0 - x / top > tolerance * (1 + 1e-9):
            unloaded = True
        out[i] = not unloaded
    return out
