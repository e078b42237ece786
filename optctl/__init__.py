"""optctl — optimisation-based control of hydraulic parallel manipulators.

The package root stays light on purpose: importing :mod:`optctl` loads only the
exception tree, so :mod:`optctl.models` and :mod:`optctl.estimators` can depend on it
without cycles. Import subpackages explicitly (``from optctl.models import stewart``);
``optctl.Rig`` (:class:`optctl.rig.Rig`, the front door: your own platform) is loaded
on first use.
"""

from __future__ import annotations

from optctl.exceptions import (
    CodegenError,
    ConfigError,
    ExperimentError,
    ModelError,
    OptctlError,
    SimulationDiverged,
    SolverError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "OptctlError",
    "ConfigError",
    "ModelError",
    "SolverError",
    "CodegenError",
    "ExperimentError",
    "SimulationDiverged",
    "Rig",
]


def __getattr__(name: str):
    # lazy: ``optctl.Rig`` imports the models (CasADi) only when first used, so
    # ``import optctl`` stays light
    if name == "Rig":
        from optctl.rig import Rig

        return Rig
    raise AttributeError(f"module 'optctl' has no attribute {name!r}")
