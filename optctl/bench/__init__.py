"""Benchmarks (``optctl bench NAME``): timing goals live here, never in unit tests.

Each module in this package defines ``DESCRIPTION: str`` and
``main(argv: list[str]) -> int``; ``optctl bench --list`` discovers them.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

__all__ = ["benchmarks"]


def benchmarks() -> dict[str, ModuleType]:
    """Every benchmark module, by name."""
    out: dict[str, ModuleType] = {}
    for m in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if m.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{m.name}")
        if hasattr(mod, "main"):
            out[m.name] = mod
    return out
