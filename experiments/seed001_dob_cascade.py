"""seed001-dob-cascade — observer-based cascade control in joint space (Pi & Wang 2010, Fig. 5-10, 12).

The paper's slow experiment: heave ``z = 1.540 + 0.050 sin(pi t / 8)`` m, other pose
coordinates held, 500 Hz control on the realistic 6-DOF hydraulic platform (valve
dynamics, friction, sensor noise, parameter mismatch). Controllers ``cascade-dob``,
``cascade-prior-lo/mid/hi``, ``p-ff``, ``pid``; every tuned controller found by the same
recorded coordinate search (see :mod:`optctl.experiments._seed001_common`, which holds
the whole procedure, metrics and plots).
"""

from __future__ import annotations

import numpy as np

from optctl.experiments._seed001_common import Seed001Experiment

__all__ = ["EXPERIMENT"]

EXPERIMENT = Seed001Experiment(
    name="seed001-dob-cascade",
    description=(
        "seed 001: cascade (force inner loop + DOB + sliding outer loop) vs fixed-prior variants, "
        "P+velocity feed-forward and PID on the 6-DOF hydraulic platform, heave 50 mm sin(pi t/8)"
    ),
    omega_rad_s=np.pi / 8,  # [rad/s] paper: z = 1540 + 50 sin(pi t / 8) mm
    amplitude_m=0.050,
    default_duration_s=32.0,  # two periods
    ci_duration_s=8.0,  # half a period: includes the velocity reversal at t = 4 s
    tune_s=6.0,  # includes the velocity reversal at t = 4 s
)
