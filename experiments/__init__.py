"""Scripted experiments (installed as :mod:`optctl.experiments`).

One file per experiment, readable top to bottom; each defines ``EXPERIMENT``, an
:class:`optctl.runner.Experiment`. ``optctl list`` discovers them.
"""

from __future__ import annotations

__all__: list[str] = []
