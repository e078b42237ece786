"""Closed-loop simulation: plants, sensors, the loop and metrics."""

from __future__ import annotations

from optctl.sim.faults import Fault, FaultyPlant
from optctl.sim.loop import Plant, Trace, simulate

__all__ = ["Plant", "Trace", "simulate", "Fault", "FaultyPlant"]
