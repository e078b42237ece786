"""seed001-fast — the seed-001 comparison at the paper's faster heave, 50 mm sin(1.2 pi t) (Fig. 11).

Same plant, controllers, tuning procedure and metrics as ``seed001-dob-cascade``
(:mod:`optctl.experiments._seed001_common`), reference ``z = 1.540 + 0.050 sin(1.2 pi t)`` m
(0.6 Hz, peak leg speed ~0.18 m/s). The paper reports that the tracking error grows at
this frequency and attributes it to the servo-valve dynamics the design model
neglects; to test that attribution, ``settings.json`` also holds
``valve_attribution``: ``cascade-dob`` with the same gains on the same plant with a
10x faster servo valve.
"""

from __future__ import annotations

import numpy as np

from optctl.experiments._seed001_common import Seed001Experiment

__all__ = ["EXPERIMENT"]

EXPERIMENT = Seed001Experiment(
    name="seed001-fast",
    description=(
        "seed 001 at the faster heave 50 mm sin(1.2 pi t): cascade + DOB vs priors, P-FF and PID; "
        "error growth, and how much of it the valve dynamics explain (10x faster valve run)"
    ),
    omega_rad_s=1.2 * np.pi,  # [rad/s] paper: z = 1540 + 50 sin(1.2 pi t) mm
    amplitude_m=0.050,
    default_duration_s=10.0,  # six periods
    ci_duration_s=4.0,
    tune_s=4.0,
    valve_attribution=True,
)
