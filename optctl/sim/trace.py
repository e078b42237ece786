"""The logged signals of one closed-loop run (:func:`optctl.sim.simulate`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trace"]


@dataclass
class Trace:
    """Logged closed-loop signals; every array has time along axis 0."""

    t_s: np.ndarray
    y: np.ndarray
    u: np.ndarray
    ref: np.ndarray
    status: np.ndarray
    diag: np.ndarray
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    diverged: bool = False
    message: str = ""
    step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # controller compute time

    @property
    def n(self) -> int:
        return len(self.t_s)
