"""seed001-fast — the seed-001 comparison at the paper's faster heave, 50 mm sin(1.2 pi t) (Fig. 11).

Same plant, controllers, tuning procedure and metrics as ``seed001-dob-cascade``
(:mod:`optctl.experiments._seed001_common`), reference ``z = 1.540 + 0.050 sin(1.2 pi t)`` m
(0.6 Hz, peak leg speed ~0.18 m/s). The paper reports that the tracking error grows at
this frequency and attributes it to the servo-valve dynamics the design model
neglects; to test that attribution, ``settings.json`` also holds
``valve_attribution``: ``cascade-dob`` with the same gains on the same plant with a
10x faster servo valve.

Measured under the tuning policy (2026-12-24; :meth:`Seed001Experiment.tune`, 4 s tuning
run on noise seed 1000, 25 candidates per gain and round; built-in rig, ideal servo
plant, mismatch seed 0; reported 10 s on noise seed 0; 272 s including the tuning on 2
cores shared with other jobs, load average ~6), ``rmse_joint_mm``: cascade-dob 0.504,
cascade-prior-lo/mid/hi 55.0 / 57.6 / 63.5 (the fixed priors lose the reference, valve
saturated 85 % of the time), p-ff 1.63, p-ff-dir 4.30, pid 0.625. ``robust_ok`` on the
reported seed: cascade-dob and pid true; p-ff false (loop gain x 2: 10.6 mm against the
10 mm bound, true on the tuning seed); p-ff-dir false — its search (75 candidates) found
no candidate meeting the policy (a search limit: the one-gain optimum with
``Kv_ratio`` = 1.25, Kp 23.8, Kv 2.02 is robust at 0.62 mm on the tuning seed;
``docs/tuning.md``). Tuning: cascade-dob 248 candidates in two rounds (``phi`` range
extended down) / 548 simulations / 121 s; p-ff 48 / 123 / 20 s; p-ff-dir 74 / 289 / 33 s;
pid 74 / 249 / 43 s. The cascade beats the PID by 1.24x here (the paper: clearly), and
the 10x faster valve brings cascade-dob from 0.504 to 0.321 mm: the valve dynamics
explain about a third of the error at this frequency.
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
