"""Symbolic plant models (installed as :mod:`optctl.models`).

Each model is built once as CasADi ``Function`` objects that the simulator runs,
MPC differentiates and :mod:`optctl.codegen` emits as C. Parameter files live in
``optctl/models/params/*.toml`` and are validated on load by :mod:`optctl.models.config`.
"""

from __future__ import annotations

__all__: list[str] = []
