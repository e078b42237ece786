"""Lazy package exports: a package's public names, imported from their submodule on first use.

Each package ``__init__`` lists ``_WHERE = {public name: submodule}`` and calls
:func:`lazy_exports`, which returns the module-level ``__getattr__`` and ``__dir__``
(PEP 562): importing the package loads none of its submodules, and ``pkg.name``
imports ``pkg.<submodule>`` once and caches the value in the package namespace. A leaf
(standard library only), so ``optctl.models`` and ``optctl.estimators`` may use it.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, Mapping

__all__ = ["lazy_exports"]


def lazy_exports(package: str, where: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose public names live in ``where``."""

    def __getattr__(name: str) -> Any:
        mod = where.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{mod}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
