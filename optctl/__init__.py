"""optctl — optimisation-based control of hydraulic parallel manipulators.

The package root stays light on purpose: importing :mod:`optctl` loads only the
exception tree, so :mod:`optctl.models` and :mod:`optctl.estimators` can depend on it
without cycles. Import subpackages explicitly (``from optctl.models import stewart``).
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
]
