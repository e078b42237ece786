r"""Recorded closed-loop input trajectories for the generated C tests and SIL checks.

A generated package's C test replays the inputs ``(y_k, r_k)`` a law saw in a closed
loop and compares the C outputs with the Python law's. The inputs come from here:

- :func:`platform_closed_loop`: the law itself closes the loop on the realistic 6-DOF
  hydraulic platform (:class:`optctl.sim.hydraulic_platform.HydraulicPlatformPlant`,
  ``zju6dof``, plant mismatch seed 0, sensor-noise seed ``seed``) tracking a heave
  (50 mm, 0.5 Hz) plus roll (0.02 rad, 1 Hz) sinusoid with a 0.1 s fade-in; the
  reference is given in joint space (``[q_d, qd_d, qdd_d]`` by inverse kinematics)
  or as a pose (``[X_d, Xd_d, Xdd_d]``). Default 0.4 s = 200 steps at 500 Hz.
- :func:`platform_estimator_inputs`: estimator inputs taken from a closed loop of the
  joint PID (:func:`optctl.laws.pid.joint_pid_law`, default gains) on the same plant:
  measured leg lengths ``q`` [m], or ``[v, Fp]`` with :math:`v` the backward
  difference of ``q`` [m/s] and :math:`F_p = A_1 P_1 - A_2 P_2` [N] from the measured
  pressures (what the DOB of seed 001 is fed).

Every run is deterministic (seeded) and short; the plant's compiled step is cached by
:mod:`optctl.codegen.build`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from optctl.protocol import CasadiLaw, Controller

__all__ = ["platform_closed_loop", "platform_estimator_inputs"]


def _pose_reference(plant, n_steps: int):
    from optctl.sim.reference import SineAxis, sine_pose_trajectory

    t = np.arange(n_steps) * plant.dt_s
    axes = [SineAxis(axis=2, amplitude=0.050, freq_hz=0.5), SineAxis(axis=3, amplitude=0.02, freq_hz=1.0)]
    return sine_pose_trajectory(plant.design.X0, axes, t, ramp_s=0.1)


@lru_cache(maxsize=4)
def _plant(dt_s: float):
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

    return HydraulicPlatformPlant("zju6dof", dt_s=dt_s, mismatch=True, mismatch_seed=0)


def platform_closed_loop(
    law: Controller, *, seconds: float = 0.4, seed: int = 0, pose: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Inputs ``(Y, R)`` the law saw closing the loop on the 6-DOF platform.

    Parameters
    ----------
    law : Controller
        Takes ``y = [q (6), P1 (6), P2 (6)]`` (extra measurement entries are not
        provided) and a joint (``pose=False``) or pose (``pose=True``) reference.
    seconds : float
        Duration [s]; the run stops earlier if the plant leaves its envelope.
    """
    from optctl.sim.loop import simulate
    from optctl.sim.reference import joint_reference

    plant = _plant(float(law.dt_s))
    N = int(round(seconds / plant.dt_s))
    X, Xd, Xdd = _pose_reference(plant, N)
    ref = np.hstack([X, Xd, Xdd]) if pose else joint_reference(plant.design, X, Xd, Xdd)
    tr = simulate(plant, law, ref, seed=seed)
    return tr.y, tr.ref


@lru_cache(maxsize=4)
def _pid_run(dt_s: float, seconds: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from optctl.laws.pid import joint_pid_law

    law = joint_pid_law(6, dt_s)
    Y, _ = platform_closed_loop(law, seconds=seconds, seed=seed)
    return Y, np.zeros((len(Y), 0))


def platform_estimator_inputs(
    law: CasadiLaw, kind: str, *, seconds: float = 0.4, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Estimator inputs from the PID closed loop: ``kind`` ``"q"`` or ``"v_Fp"``."""
    Y, R = _pid_run(float(law.dt_s), float(seconds), int(seed))
    n = 6
    q = Y[:, :n]
    if kind == "q":
        return q.copy(), R
    if kind == "v_Fp":
        cyl = _plant(float(law.dt_s)).design.cylinder
        v = np.vstack([np.zeros((1, n)), np.diff(q, axis=0) / law.dt_s])
        Fp = cyl.A1_m2 * Y[:, n : 2 * n] - cyl.A2_m2 * Y[:, 2 * n : 3 * n]
        return np.hstack([v, Fp]), R
    raise ValueError(f"unknown estimator input kind {kind!r}")

