"""C-source text helpers shared by the package generator and the vendored-solver cores.

Kept apart from :mod:`optctl.codegen.package` so that the modules the package
generator depends on (the target registry, the embedded-OSQP law cores) can use them
without importing the generator back (no import cycle).
"""

from __future__ import annotations

import re

from optctl.exceptions import CodegenError

__all__ = ["sanitize_prefix", "strip_unused_stdio"]


def sanitize_prefix(name: str) -> str:
    """A valid lower-case C identifier prefix from ``name`` (``"PID-3 axes"`` -> ``pid_3_axes``)."""
    p = re.sub(r"[^0-9a-zA-Z_]+", "_", name).strip("_").lower()
    p = re.sub(r"_+", "_", p)
    if not p:
        raise CodegenError(f"cannot make a C prefix from {name!r}; pass prefix=")
    if p[0].isdigit():
        p = "c_" + p
    return p


def strip_unused_stdio(src: str) -> str:
    """CasADi's conic runtime (qrqp) includes ``<stdio.h>``/``<stdarg.h>`` for its
    optional iteration printout, compiled only under ``CASADI_SNPRINTF`` (never
    defined here). Drop the includes so the core needs no stdio; ``<stddef.h>``
    still gives ``size_t``. A core that *uses* stdio is refused by the caller."""
    if "<stdio.h>" not in src:
        return src
    src = src.replace("#include <stdio.h>\n", "#include <stddef.h>\n").replace("#include <stdarg.h>\n", "")
    return src
