"""The interface every constitutive model of triaxds follows, and the layout of its results.

:func:`triaxds.drivers.simulate`, :func:`triaxds.calibration.calibrate` and :func:`triaxds.compare.compare`
rely on this interface only: a model that follows it runs through all three without a change anywhere
else.  Models are found by name in the registry of :mod:`triaxds.models.registry`.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from ..exceptions import ModelError

#: loading programmes every model integrates (see :mod:`triaxds.drivers`)
LOADINGS = ("drained", "undrained", "isotropic", "constant_p", "oedometric")
#: the per-sample arrays of a result, each of shape (n specimens, m samples)
ARRAYS = ("eps_a", "eps_v", "q", "p", "e", "u")
#: values of the per-specimen ``status`` array
STATUSES = ("ok", "liquefied", "failed")
#: keys every model puts in ``info`` (a model may add its own beyond these)
INFO_KEYS = ("source", "loading", "tolerance", "max_abs_f", "n_plastic_steps", "messages", "scheme")
#: values of ``errors``: flag a failed specimen and go on, or raise
ERRORS = ("flag", "raise")


@runtime_checkable
class TriaxialModel(Protocol):
    """A constitutive model of triaxial element tests.

    Attributes
    ----------
    source : str
        Name of the model, stored as the ``source`` of simulated tests (``"Model-Cu"``, ``"Model-Ig"``).
    material : str or None
        Material the parameters belong to; :func:`~triaxds.drivers.simulate` refuses tests of another
        material.  None: any material.
    params : triaxds.models.params.Parameters
        The typed parameter set (frozen dataclass with units and ranges).  Calibration varies it with
        ``params.replace(**values)`` on a shallow copy of the model, so a model reads its parameters at
        integration time and caches nothing derived from them.

    Methods
    -------
    to_dict() -> dict
        JSON-able parameters and modelling choices, with ``"model": source`` and ``"parameters"``;
        :meth:`from_dict` is its inverse.
    from_dict(d) -> model  (classmethod)
    integrate_batch(loading, *, Cu, confinement, e0, eps_max, n_increments=2000, path=None, record_every=1,
                    reference=False, errors="flag", **options) -> dict
        Integrate n specimens of one loading programme, strain controlled, compression positive.

        loading : ``"drained"`` (constant cell pressure, dq = 3 dp'), ``"undrained"`` (d eps_v = 0),
            ``"isotropic"`` (eps_r = eps_a), ``"constant_p"`` (dp' = 0) or ``"oedometric"`` (eps_r = 0:
            one-dimensional compression).
        Cu [1], confinement p'0 [kPa], e0 [1], eps_max [1] : scalars or arrays (n,), broadcast.
        n_increments : equal axial-strain increments from 0 to eps_max (ignored when ``path`` is given).
        path : optional 1-D array of eps_a / eps_max values starting at 0 (it may decrease: unloading).
        record_every : keep every k-th increment (it must divide the number of increments).
        reference : integrate with the model's plain-Python reference implementation (slow; for tests).
        errors : ``"flag"`` (default) -- a specimen that liquefies (p' falls to ~0) or whose integration
            fails is flagged in ``status``, its samples after that point are NaN, a ``RuntimeWarning``
            names it and the other specimens go on; ``"raise"`` -- :class:`~triaxds.exceptions.ModelError`
            naming the specimen.  Invalid inputs (unknown loading, e0 out of range, ...) always raise.
        **options : model-specific keyword options; an unknown one is a ModelError.

    Notes
    -----
    The result of ``integrate_batch`` (checked by :func:`check_result`):

    ``eps_a, eps_v, q, p, e, u`` : float arrays (n, m), m = increments / record_every + 1 (increments:
        ``n_increments``, or ``len(path) - 1``): axial and volumetric strain [1], deviator stress q and
        mean effective stress p' [kPa], void ratio e = e0 - (1 + e0) eps_v [1], excess pore pressure u [kPa] (undrained, constant
        cell pressure: u = p'0 + q/3 - p'; 0 otherwise).  Samples after a flagged specimen's end are NaN.
    ``status`` : str array (n,), one of :data:`STATUSES`.
    ``info`` : dict with at least the keys :data:`INFO_KEYS`:
        ``source``, ``loading``; ``tolerance`` -- the yield-surface tolerance |f| of a plastic step [1];
        ``max_abs_f`` -- the largest |f| after a plastic step over the batch [1]; ``n_plastic_steps`` -- int
        array (n,) of plastic increments per specimen; ``messages`` -- list (n,) of str, why a specimen was
        flagged (empty for ``"ok"``); ``scheme`` -- the integration scheme in words.
    """

    source: ClassVar[str]
    material: str | None
    params: Any

    def to_dict(self) -> dict: ...

    @classmethod
    def from_dict(cls, d: dict) -> TriaxialModel: ...

    def integrate_batch(self, loading: str, *, Cu, confinement, e0, eps_max, n_increments: int = 2000,
                        path=None, record_every: int = 1, reference: bool = False, errors: str = "flag",
                        **options) -> dict: ...


def check_errors(errors: str) -> str:
    """``errors`` validated (one of :data:`ERRORS`)."""
    if errors not in ERRORS:
        raise ModelError(f"errors must be 'flag' or 'raise', got {errors!r}")
    return errors


def record_slice(n_increments: int, record_every, source: str) -> int:
    """``record_every`` validated against the number of increments."""
    r = int(record_every)
    if r < 1 or n_increments % r:
        raise ModelError(f"{source}: record_every={record_every} must divide the {n_increments} increments")
    return r


def check_result(out: dict, n: int, source: str) -> dict:
    """Check that ``out`` follows the result layout of :class:`TriaxialModel` for ``n`` specimens.

    Raises :class:`~triaxds.exceptions.ModelError` naming the model and what is wrong; returns ``out``.
    """
    missing = [k for k in (*ARRAYS, "status", "info") if k not in out]
    if missing:
        raise ModelError(f"{source}.integrate_batch returned no {missing}")
    shapes = {k: np.shape(out[k]) for k in ARRAYS}
    if len(set(shapes.values())) != 1 or len(shapes["q"]) != 2 or shapes["q"][0] != n:
        raise ModelError(f"{source}.integrate_batch: arrays must all be (n = {n}, m), got {shapes}")
    status = np.asarray(out["status"])
    if status.shape != (n,) or not set(status.tolist()) <= set(STATUSES):
        raise ModelError(f"{source}.integrate_batch: 'status' must be {n} values of {STATUSES}, got {status!r}")
    absent = [k for k in INFO_KEYS if k not in out["info"]]
    if absent:
        raise ModelError(f"{source}.integrate_batch: 'info' lacks {absent}")
    return out


def excess_pore_pressure(loading: str, p0, q, p) -> np.ndarray:
    r"""Excess pore pressure u [kPa] of the result layout, (n, m), NaN where p' is NaN.

    Undrained test at constant cell pressure (back pressure as datum): the total mean stress is
    :math:`p = p'_0 + q/3`, so :math:`u = p'_0 + q/3 - p'`; every other programme: u = 0.

    Parameters: loading, p0 (n,) [kPa], q and p (n, m) [kPa].
    """
    if loading == "undrained":
        u = np.asarray(p0, dtype=float)[:, None] + q / 3.0
        u -= p
        return u
    u = np.zeros(np.shape(p))
    u[np.isnan(p)] = np.nan
    return u


def flag_message(source: str, loading: str, status, messages, cu, p0, e0) -> str:
    """One line naming the flagged specimens of a batch (for the warning or the error)."""
    status = np.asarray(status)
    bad = np.flatnonzero(status != "ok")
    j = int(bad[0])
    kinds = ", ".join(f"{int((status == s).sum())} {s}" for s in STATUSES[1:] if (status == s).any())
    return (f"{source} {loading}: {bad.size} specimen(s) flagged ({kinds}), first specimen {j} "
            f"(Cu = {float(cu[j]):g}, p'0 = {float(p0[j]):g} kPa, e0 = {float(e0[j]):g}): {messages[j]}")


__all__ = ["TriaxialModel", "LOADINGS", "ARRAYS", "STATUSES", "INFO_KEYS", "ERRORS", "check_result",
           "check_errors", "record_slice", "flag_message", "excess_pore_pressure"]
