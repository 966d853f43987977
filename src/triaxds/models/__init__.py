"""Constitutive models of triaxial element tests.

Every model follows :class:`~triaxds.models.protocol.TriaxialModel` (``source``, ``material``, ``params``,
``to_dict()``, ``from_dict()``, ``integrate_batch(loading, *, Cu, confinement, e0, eps_max, ...)`` with one
result layout), so that :func:`triaxds.drivers.simulate`, :func:`triaxds.calibration.calibrate` and
:func:`triaxds.compare.compare` run any of them.  Models register themselves by name in
:data:`~triaxds.models.registry.MODELS` (:func:`get_model`, :func:`from_preset`).

The models and their parameter classes are imported from their submodule on first use: importing the
package (as ``triaxds.models.registry`` does, which the schema uses) imports no model, so that no import
circle runs through the models.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .registry import MODELS, from_preset, get_model, register

# public name -> submodule of triaxds.models that defines it (imported on first use)
_EXPORTS = {
    "ModelCu": "model_cu",
    "IgParameters": "model_ig",
    "ModelIg": "model_ig",
    "NorSand": "norsand",
    "NorSandParameters": "norsand",
    "CuParameters": "params",
    "Parameters": "params",
    "TriaxialModel": "protocol",
}

if TYPE_CHECKING:  # the lazy names, spelled out for type checkers
    from .model_cu import ModelCu
    from .model_ig import IgParameters, ModelIg
    from .norsand import NorSand, NorSandParameters
    from .params import CuParameters, Parameters
    from .protocol import TriaxialModel


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value  # bound once: later look-ups find this object
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({n for n in globals() if n.startswith("__")} | set(__all__))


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
