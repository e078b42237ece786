"""Analytic control laws, one module per law family; each a step-protocol law."""

from __future__ import annotations

__all__: list[str] = []
