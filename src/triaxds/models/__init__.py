"""Constitutive models of triaxial element tests.

Every model follows the interface of ``.notes/HELPERS.md`` (``source``, ``to_dict()``,
``integrate_batch(loading, *, Cu, confinement, e0, eps_max, n_increments, **opts)``) so that
:func:`triaxds.drivers.simulate` runs any of them.
"""

from __future__ import annotations

from .params import CuParameters, Parameters  # noqa: F401
from .model_cu import ModelCu  # noqa: F401

# further models: one import line each
from .model_ig import IgParameters, ModelIg  # noqa: F401,E402
