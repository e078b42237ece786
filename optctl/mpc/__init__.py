"""MPC variants built on the same CasADi models; each a step-protocol law."""

from __future__ import annotations

__all__: list[str] = []
