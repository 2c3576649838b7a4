"""Public names of a package, imported from its modules on first use.

A package's ``__init__`` lists its public names and the module that defines each; the module is
imported when the name is first asked for, so importing the package stays cheap (torch, MuJoCo
or OpenCV load only with the name that needs them)::

    __getattr__, __dir__, __all__ = lazy_exports(__name__, {"Camera": "camera"})
"""
from __future__ import annotations

import importlib
import sys
from typing import Callable


def lazy_exports(package: str, exports: dict[str, str], submodules: tuple[str, ...] = (),
                 aliases: dict[str, str] | None = None) -> tuple[Callable, Callable, list[str]]:
    """``(__getattr__, __dir__, __all__)`` for the package named ``package``.

    Args:
        exports: public name -> the package's module (relative name) that defines it.
        submodules: modules also reachable as attributes (``package.name`` imports them).
        aliases: public name -> the name it has in its module, where the two differ.
    """
    aliases = aliases or {}
    names = [*exports, *submodules]

    def __getattr__(name: str):
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{exports[name]}"), aliases.get(name, name))
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__, names
