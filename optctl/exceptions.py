"""The optctl exception tree.

Every error optctl raises on purpose derives from :class:`OptctlError`; messages say
what to fix. This module is a leaf: ``optctl.models`` and ``optctl.estimators`` may
import it without pulling in the rest of the toolkit.
"""

from __future__ import annotations

__all__ = [
    "OptctlError",
    "ConfigError",
    "ModelError",
    "SolverError",
    "CodegenError",
    "ExperimentError",
    "SimulationDiverged",
]


class OptctlError(Exception):
    """Base class of every error optctl raises on purpose."""


class ConfigError(OptctlError):
    """A parameter file, experiment option or user argument is invalid."""


class ModelError(OptctlError):
    """A model cannot be evaluated where asked (singular pose, out of workspace)."""


class SolverError(OptctlError):
    """A numerical solver could not be set up (failures during a run are data)."""


class CodegenError(OptctlError):
    """C generation, compilation or loading failed."""


class ExperimentError(OptctlError):
    """An experiment name is unknown or an experiment is mis-specified."""


class SimulationDiverged(OptctlError):
    """A closed-loop run left the physical envelope (non-finite state, stroke)."""

    def __init__(self, message: str, t_s: float, quantity: str) -> None:
        super().__init__(message)
        self.t_s = t_s
        self.quantity = quantity
