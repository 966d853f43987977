"""The registry of constitutive models: one place where models are found by name.

The command line (``--model model-cu``), the presets (their ``"model"`` entry) and the paper's workflow
look models up here.  A new model registers itself from its own module::

    from triaxds.models.registry import register

    @register
    class MyModel:
        source = "My-Model"
        ...

after which ``get_model("my-model")`` finds it; nothing else in triaxds needs to change.
"""

from __future__ import annotations

from typing import Any

from ..exceptions import ModelError

#: model name (its ``source``, e.g. ``"Model-Cu"``) -> model class
MODELS: dict[str, type] = {}


def _key(name: str) -> str:
    return str(name).strip().lower().replace("_", "-")


def register(cls: type) -> type:
    """Add a model class (following :class:`~triaxds.models.protocol.TriaxialModel`) under its ``source``."""
    source = getattr(cls, "source", None)
    if not isinstance(source, str) or not source:
        raise ModelError(f"{cls.__name__}: a model needs a class attribute 'source' (its name) to be registered")
    for k, other in MODELS.items():
        if _key(k) == _key(source) and other is not cls:
            raise ModelError(f"a model called {source!r} is registered already ({other.__module__}.{other.__name__})")
    MODELS[source] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a model from the registry (tests of model doubles)."""
    MODELS.pop(get_model(name).source, None)


def cli_names() -> list[str]:
    """Model names as the command line spells them (``model-cu``, ``model-ig``, ...)."""
    return sorted(_key(k) for k in MODELS)


def get_model(name: str) -> Any:
    """The model class called ``name`` (``"Model-Cu"``, ``"model-cu"`` and ``"model_cu"`` are one name)."""
    for k, cls in MODELS.items():
        if _key(k) == _key(name):
            return cls
    raise ModelError(f"model {name!r} is not available in this installation (known: {cli_names()})")


def presets_for(name: str) -> list[str]:
    """Names of the presets of :mod:`triaxds.presets` that hold parameters of the model ``name``."""
    from ..presets import PRESETS

    source = get_model(name).source
    return [k for k, pre in PRESETS.items() if _key(pre.get("model", "")) == _key(source)]


def from_preset(name: str, **kwargs):
    """The model of the preset ``name`` (its ``"model"`` entry picks the class), built by ``from_preset``."""
    from ..presets import get_preset

    pre = get_preset(name)
    if "model" not in pre:
        raise ModelError(f"preset {name!r} names no model")
    return get_model(pre["model"]).from_preset(name, **kwargs)


__all__ = ["MODELS", "cli_names", "from_preset", "get_model", "presets_for", "register", "unregister"]
