"""The registry of constitutive models: one place where models are found by name.

The command line (``--model model-cu``), the presets (their ``"model"`` entry) and the paper's workflow
look models up here.  A new model registers itself from its own module::

    from triaxds.models.registry import register

    @register
    class MyModel:
        source = "My-Model"
        ...

after which ``get_model("my-model")`` finds it; nothing else in triaxds needs to change.

The models of triaxds itself are listed by name and place (:data:`BUILTIN_MODELS`, ``"module:Class"``) and
imported when one is first asked for: this module imports no model, so that the modules below the models
(the schema reads a calibration's parameter units through :func:`get_model`) can use it without an import
circle through the models.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping
from typing import Any

from ..exceptions import ModelError
from ..presets import PRESETS, get_preset

#: the models of triaxds: name (the class's ``source``) -> ``"module:Class"``, imported on first use
BUILTIN_MODELS = {
    "Model-Cu": "triaxds.models.model_cu:ModelCu",
    "Model-Ig": "triaxds.models.model_ig:ModelIg",
    "NorSand": "triaxds.models.norsand:NorSand",
}


def _key(name: str) -> str:
    return str(name).strip().lower().replace("_", "-")


class ModelTable(MutableMapping[str, type]):
    """Model name -> model class, a mapping whose built-in models are imported when first read.

    An entry is a class (registered) or its ``"module:Class"`` place (a built-in model not imported yet);
    reading it imports the module, whose ``@register`` puts the class in its place.
    """

    def __init__(self, places: dict[str, str]):
        self._entries: dict[str, type | str] = dict(places)

    def __getitem__(self, name: str) -> type:
        entry = self._entries[name]
        if isinstance(entry, str):
            entry = self._resolve(name, entry)
        return entry

    def __setitem__(self, name: str, cls: type) -> None:
        self._entries[name] = cls

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._entries))

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"ModelTable({self._entries!r})"

    def entry(self, name: str) -> type | str:
        """The class registered as ``name``, or its ``"module:Class"`` place where not imported yet."""
        return self._entries[name]

    def _resolve(self, name: str, place: str) -> type:
        """Import the model at ``place`` (``"module:Class"``); its module registers it under ``name``."""
        module, _, qualname = place.partition(":")
        cls = getattr(importlib.import_module(module), qualname)
        self._entries[name] = cls  # a module that does not register itself is held all the same
        return cls


#: model name (its ``source``, e.g. ``"Model-Cu"``) -> model class (the built-in ones imported on first use)
MODELS = ModelTable(BUILTIN_MODELS)


def _place(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def register(cls: type) -> type:
    """Add a model class (following :class:`~triaxds.models.protocol.TriaxialModel`) under its ``source``."""
    source = getattr(cls, "source", None)
    if not isinstance(source, str) or not source:
        raise ModelError(f"{cls.__name__}: a model needs a class attribute 'source' (its name) to be registered")
    for k in MODELS:
        other = MODELS.entry(k)
        if _key(k) == _key(source) and other is not cls and other != _place(cls):
            where = other if isinstance(other, str) else f"{other.__module__}.{other.__name__}"
            raise ModelError(f"a model called {source!r} is registered already ({where})")
    MODELS[source] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a model from the registry (tests of model doubles)."""
    MODELS.pop(_name(name), None)


def cli_names() -> list[str]:
    """Model names as the command line spells them (``model-cu``, ``model-ig``, ...)."""
    return sorted(_key(k) for k in MODELS)


def _name(name: str) -> str:
    """The registered name that ``name`` spells (``"model_cu"`` -> ``"Model-Cu"``); a ModelError if none."""
    for k in MODELS:
        if _key(k) == _key(name):
            return k
    raise ModelError(f"model {name!r} is not available in this installation (known: {cli_names()})")


def get_model(name: str) -> Any:
    """The model class called ``name`` (``"Model-Cu"``, ``"model-cu"`` and ``"model_cu"`` are one name)."""
    return MODELS[_name(name)]


def presets_for(name: str) -> list[str]:
    """Names of the presets of :mod:`triaxds.presets` that hold parameters of the model ``name``."""
    source = get_model(name).source
    return [k for k, pre in PRESETS.items() if _key(pre.get("model", "")) == _key(source)]


def from_preset(name: str, **kwargs):
    """The model of the preset ``name`` (its ``"model"`` entry picks the class), built by ``from_preset``."""
    pre = get_preset(name)
    if "model" not in pre:
        raise ModelError(f"preset {name!r} names no model")
    return get_model(pre["model"]).from_preset(name, **kwargs)


__all__ = [
    "BUILTIN_MODELS",
    "MODELS",
    "ModelTable",
    "cli_names",
    "from_preset",
    "get_model",
    "presets_for",
    "register",
    "unregister",
]
