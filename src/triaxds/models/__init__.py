"""Constitutive models of triaxial element tests.

Every model follows :class:`~triaxds.models.protocol.TriaxialModel` (``source``, ``material``, ``params``,
``to_dict()``, ``from_dict()``, ``integrate_batch(loading, *, Cu, confinement, e0, eps_max, ...)`` with one
result layout), so that :func:`triaxds.drivers.simulate`, :func:`triaxds.calibration.calibrate` and
:func:`triaxds.compare.compare` run any of them.  Models register themselves by name in
:data:`~triaxds.models.registry.MODELS` (:func:`get_model`, :func:`from_preset`).
"""

from __future__ import annotations

# the models of triaxds (each registers itself on import): one import line each
from .model_cu import ModelCu
from .model_ig import IgParameters, ModelIg
from .norsand import NorSand, NorSandParameters
from .params import CuParameters, Parameters
from .protocol import TriaxialModel
from .registry import MODELS, from_preset, get_model, register

__all__ = [
    "MODELS",
    "CuParameters",
    "IgParameters",
    "ModelCu",
    "ModelIg",
    "NorSand",
    "NorSandParameters",
    "Parameters",
    "TriaxialModel",
    "from_preset",
    "get_model",
    "register",
]
