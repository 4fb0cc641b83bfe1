"""Lazily imported package names: a package lists where each public name lives, and the module is
imported only when the name is first used (MuJoCo, GL, TorchRL and matplotlib start on demand)."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any


def lazy_names(namespace: dict[str, Any], where: Mapping[str, str]) -> None:
    """Gives the package whose globals are ``namespace`` a ``__getattr__`` and ``__dir__`` that import
    ``name`` from ``where[name]`` (a submodule name, or an absolute ``evf_rl.`` module) on first use,
    and caches it; ``__all__`` becomes the sorted names."""
    package = namespace["__name__"]

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        path = module if module.startswith("evf_rl.") else f"{package}.{module}"
        value = getattr(importlib.import_module(path), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where))

    namespace.update(__getattr__=__getattr__, __dir__=__dir__)
    namespace.setdefault("__all__", sorted(where))
