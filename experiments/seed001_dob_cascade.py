"""seed001-dob-cascade — observer-based cascade control in joint space (Pi & Wang 2010, Fig. 5-10, 12).

The paper's slow experiment: heave ``z = 1.540 + 0.050 sin(pi t / 8)`` m, other pose
coordinates held, 500 Hz control on the realistic 6-DOF hydraulic platform (valve
dynamics, friction, sensor noise, parameter mismatch). Controllers ``cascade-dob``,
``cascade-prior-lo/mid/hi``, ``p-ff``, ``pid``; every tuned controller found by the same
recorded coordinate search (see :mod:`optctl.experiments._seed001_common`, which holds
the whole procedure, metrics and plots).

Plant imperfections (issue 15; ``[imperfections]`` of ``models/params/zju6dof.toml``,
``docs/plant.md``): the built-in rig ships the section with ``enabled = false``, so the
package run is on the ideal servo plant. The levels stated in that file (one set for
every experiment and controller: one-sample delay, 16-bit DAC, null bias 1 % + drift
0.5 %, valve hysteresis 3 %, lap 3 %, flow-gain asymmetry 5 % / nonlinearity 10 %,
Stribeck breakaway 2 x Coulomb, hose compliance, 96 L/min pump + 10 L accumulator,
sensor offsets/span errors, joint-centre kinematic error 0.3 mm) were not switched on
by default because the seed-000 calibration target (PID maximum task error 3.3-13.2 mm,
from forward kinematics of the measured leg lengths) is not reached with sourced
levels: 2.5-3.0 mm (``docs/plant.md``, calibration record). On that plant switched on
(``optctl run seed001-dob-cascade --rig FILE``, a copy of the file with
``enabled = true``; every controller retuned by the procedure above, mismatch seed 0)
``rmse_joint_mm`` on noise seeds 0 / 7 / 11: cascade-dob 0.298 / 0.295 / 0.303,
cascade-prior-lo 0.296 / 0.308 / 0.313, -mid 0.300 / 0.292 / 0.292, -hi 0.367 / 0.336 /
0.338, p-ff 0.384 / 0.389 / 0.382, pid 0.227 / 0.229 / 0.226; nothing saturates or
diverges. Disagreement with the paper (and with issue 15's done-when): on the
imperfect plant the tuned PID beats cascade-dob by 1.29-1.34x in RMS joint error,
and cascade-dob is 1.26-1.32x, not >= 1.5x, below p-ff. The joint-centre error does not enter
this metric (true leg lengths against the joint reference). The tuned gains come
from the grid/coordinate search of :mod:`optctl.tuning`, not yet from
:mod:`optctl.tuning_policy` (no robustness set, no ``robust_ok``).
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
    tune_s=17.0,  # the 1 s fade-in + one whole period: both directions and both reversals (t = 4, 12 s)
)
