"""The registry of Python blocks that scenarios may name.

A scenario never runs code: it names a block type registered here and gives its parameters.
Blocks register themselves with ``@register("name")``; the shipped ones are imported lazily from
the modules in :data:`_BUILTIN_MODULES` so that importing :mod:`cosim` stays cheap. A package of
its own can register more blocks through the ``cosim.blocks`` entry-point group.
"""

from __future__ import annotations

import importlib
from typing import Callable, TypeVar

from .block import PythonBlock

B = TypeVar("B", bound=type[PythonBlock])

_REGISTRY: dict[str, type[PythonBlock]] = {}
_BUILTIN_MODULES = (
    "cosim.plants",
    "cosim.trajectories",
    "cosim.signals",
    "cosim.lti",
    "controllers",
)
_loaded = False
_plugins_loaded = False


def register(name: str) -> Callable[[B], B]:
    """Class decorator: make a :class:`PythonBlock` available to scenarios as ``block = name``."""

    def deco(cls: B) -> B:
        if not (isinstance(cls, type) and issubclass(cls, PythonBlock)):
            raise TypeError(f"@register('{name}') expects a PythonBlock subclass, got {cls!r}")
        other = _REGISTRY.get(name)
        if other is not None and other is not cls and other.__qualname__ != cls.__qualname__:
            raise TypeError(f"block type '{name}' is registered twice: {other} and {cls}")
        cls.type_name = name  # type: ignore[attr-defined]  # the name scenarios use, for summaries
        _REGISTRY[name] = cls
        return cls

    return deco


def _load(plugins: bool = True) -> None:
    """Import the shipped blocks, and with ``plugins`` those of the ``cosim.blocks`` entry points.
    Scanning the installed distributions for entry points costs 10-30 ms, so a name found among
    the shipped blocks does not wait for it."""
    global _loaded, _plugins_loaded
    if not _loaded:
        _loaded = True
        for mod in _BUILTIN_MODULES:
            importlib.import_module(mod)
    if plugins and not _plugins_loaded:
        _plugins_loaded = True
        from importlib.metadata import entry_points
        for ep in entry_points(group="cosim.blocks"):
            ep.load()


def get(name: str) -> type[PythonBlock] | None:
    _load(plugins=False)
    if name not in _REGISTRY:
        _load()
    return _REGISTRY.get(name)


def names() -> list[str]:
    _load()
    return sorted(_REGISTRY)
