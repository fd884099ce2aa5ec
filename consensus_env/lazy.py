"""Names a package serves from its modules on first access (PEP 562).

A package whose modules pull in a heavy library (PettingZoo, stable-baselines3,
torch) lists them in a mapping ``name -> module``; :func:`lazy_exports` returns the
package's ``__getattr__`` and ``__dir__``, which import the module the first time
one of its names is read and cache the value in the package namespace.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, names: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` of ``package`` serving ``names`` (name -> module)."""

    def __getattr__(name: str) -> Any:
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
