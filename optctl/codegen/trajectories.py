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

- :func:`platform_compliant_inputs`: inputs of the seed-002 compliant laws. Leg
  lengths and pressures come from the same PID closed loop; the contact channels
  (load cells, 7th actuator, force plate, vision error) are *synthetic* seeded
  sinusoids of physical size (hundreds of N, mm), because the compliant laws' own
  contact experiments are not wired here. They exercise every branch of the
  arithmetic, which is what the C-vs-Python replay checks.
- :func:`planar_closed_loop`: a planar 3-RRR law closes the loop on
  :class:`optctl.sim.planar_plant.PlanarPlant` (``planar3rrr`` parameters, plant
  mismatch on, encoder noise seed ``seed``) along :func:`planar_circle` (radius 30 mm
  about (0.29, 0.25) m, tangential acceleration 2 m/s^2 up to 0.2 m/s), given as the
  task reference ``[p, p', p'', theta, theta']`` (8) or the active-joint reference
  ``[q_d, q_d', q_d'']`` (9) by inverse kinematics.

The platform makers take ``rig`` (an :class:`optctl.rig.Rig`; ``None`` = the built-in
``zju6dof``): the loop then closes on that rig's simulated plant
(``rig.plant(mismatch=True, mismatch_seed=0)``) at its control period, and the heave
amplitude is ``min(50 mm, 0.25 x rig.heave_range_m())`` so every rig gets a feasible
reference (the built-in rig's is exactly the 50 mm above).

Every run is deterministic (seeded) and short; the plant's compiled step is cached by
:mod:`optctl.codegen.build`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from optctl.protocol import CasadiLaw, Controller

__all__ = [
    "platform_closed_loop",
    "platform_estimator_inputs",
    "platform_compliant_inputs",
    "planar_circle",
    "planar_closed_loop",
    "masked_mpc_closed_loop",
]


def _pose_reference(plant, n_steps: int, rig=None):
    from optctl.sim.reference import SineAxis, sine_pose_trajectory

    t = np.arange(n_steps) * plant.dt_s
    heave = 0.050 if rig is None else min(0.050, 0.25 * rig.heave_range_m())
    axes = [SineAxis(axis=2, amplitude=heave, freq_hz=0.5), SineAxis(axis=3, amplitude=0.02, freq_hz=1.0)]
    return sine_pose_trajectory(plant.design.X0, axes, t, ramp_s=0.1)


_RIGS: dict[str, object] = {}  # content hash -> Rig (the caches below are keyed by content)


def _rig_key(rig) -> str:
    if rig is None:
        return ""
    _RIGS.setdefault(rig.content_hash, rig)
    return rig.content_hash


@lru_cache(maxsize=4)
def _plant_of(dt_s: float, rig_key: str):
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

    if rig_key:
        return _RIGS[rig_key].plant(dt_s=dt_s, mismatch=True, mismatch_seed=0)
    return HydraulicPlatformPlant("zju6dof", dt_s=dt_s, mismatch=True, mismatch_seed=0)


def _plant(dt_s: float, rig=None):
    return _plant_of(float(dt_s), _rig_key(rig))


def platform_closed_loop(
    law: Controller, *, seconds: float = 0.4, seed: int = 0, pose: bool = False, rig=None
) -> tuple[np.ndarray, np.ndarray]:
    """Inputs ``(Y, R)`` the law saw closing the loop on the 6-DOF platform.

    Parameters
    ----------
    law : Controller
        Takes ``y = [q (6), P1 (6), P2 (6)]`` (extra measurement entries are not
        provided) and a joint (``pose=False``) or pose (``pose=True``) reference.
    seconds : float
        Duration [s]; the run stops earlier if the plant leaves its envelope.
    rig : Rig, optional
        Close the loop on this rig's simulated plant (default: ``zju6dof``).
    """
    from optctl.sim.loop import simulate
    from optctl.sim.reference import joint_reference

    plant = _plant(float(law.dt_s), rig)
    N = int(round(seconds / plant.dt_s))
    X, Xd, Xdd = _pose_reference(plant, N, rig)
    ref = np.hstack([X, Xd, Xdd]) if pose else joint_reference(plant.design, X, Xd, Xdd)
    tr = simulate(plant, law, ref, seed=seed)
    return tr.y, tr.ref


@lru_cache(maxsize=4)
def _pid_run(dt_s: float, seconds: float, seed: int, rig_key: str = "") -> tuple[np.ndarray, np.ndarray]:
    from optctl.laws.pid import joint_pid_law

    rig = _RIGS[rig_key] if rig_key else None
    law = joint_pid_law(6 if rig is None else rig.n_legs, dt_s)
    Y, _ = platform_closed_loop(law, seconds=seconds, seed=seed, rig=rig)
    return Y, np.zeros((len(Y), 0))


def platform_estimator_inputs(
    law: CasadiLaw, kind: str, *, seconds: float = 0.4, seed: int = 0, rig=None
) -> tuple[np.ndarray, np.ndarray]:
    """Estimator inputs from the PID closed loop: ``kind`` ``"q"`` or ``"v_Fp"``
    (on ``rig``'s plant when given)."""
    Y, R = _pid_run(float(law.dt_s), float(seconds), int(seed), _rig_key(rig))
    n = 6 if rig is None else rig.n_legs
    q = Y[:, :n]
    if kind == "q":
        return q.copy(), R
    if kind == "v_Fp":
        cyl = _plant(float(law.dt_s), rig).design.cylinder
        v = np.vstack([np.zeros((1, n)), np.diff(q, axis=0) / law.dt_s])
        Fp = cyl.A1_m2 * Y[:, n : 2 * n] - cyl.A2_m2 * Y[:, 2 * n : 3 * n]
        return np.hstack([v, Fp]), R
    raise ValueError(f"unknown estimator input kind {kind!r}")



def planar_circle(dt_s: float, n: int, centre=(0.29, 0.25), radius_m: float = 0.03,
                  speed_m_s: float = 0.2, a_t_m_s2: float = 2.0) -> np.ndarray:
    r"""Task reference (n, 8) ``[x, y, x', y', x'', y'', theta, theta']`` on a circle.

    Arc length :math:`s(t)` accelerates at ``a_t`` until ``speed`` then cruises;
    :math:`\varphi = \pi/2 + s/R`, :math:`p = c + R e_r`, :math:`\dot p = \dot s e_t`,
    :math:`\ddot p = \ddot s e_t - \dot s^2 / R\, e_r`, tangent angle
    :math:`\theta = \varphi + \pi/2`.
    """
    c = np.asarray(centre, dtype=float)
    ta = speed_m_s / a_t_m_s2
    out = np.empty((n, 8))
    for k in range(n):
        t = k * dt_s
        if t < ta:
            s, sd, sdd = 0.5 * a_t_m_s2 * t * t, a_t_m_s2 * t, a_t_m_s2
        else:
            s, sd, sdd = 0.5 * a_t_m_s2 * ta * ta + speed_m_s * (t - ta), speed_m_s, 0.0
        phi = np.pi / 2 + s / radius_m
        er = np.array([np.cos(phi), np.sin(phi)])
        et = np.array([-np.sin(phi), np.cos(phi)])
        out[k] = np.r_[c + radius_m * er, sd * et, sdd * et - sd * sd / radius_m * er, phi + np.pi / 2, sd / radius_m]
    return out


@lru_cache(maxsize=2)
def _planar():
    from optctl.models.planar3rrr import Planar3RRR, load_planar3rrr

    p = load_planar3rrr()
    return p, Planar3RRR(p)


def planar_closed_loop(law: Controller, *, joint: bool, seconds: float = 0.3,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Inputs ``(Y, R)`` a planar 3-RRR law saw closing the loop on the planar plant."""
    from optctl.sim.loop import simulate
    from optctl.sim.planar_plant import PlanarPlant

    params, model = _planar()
    N = int(round(seconds / params.dt_s))
    task = planar_circle(params.dt_s, N)
    if joint:
        ref = np.empty((N, 9))
        for k in range(N):
            qa, _ = model.ik(task[k, 0:2])
            _, _, J, Jdv = model.f_task(task[k, 0:2], task[k, 2:4])
            J = np.asarray(J)
            ref[k] = np.r_[np.asarray(qa, dtype=float).ravel(), J @ task[k, 2:4],
                           J @ task[k, 4:6] + np.asarray(Jdv, dtype=float).ravel()]
    else:
        ref = task
    plant = PlanarPlant(params, tuple(task[0, 0:2]))
    tr = simulate(plant, law, ref, seed=seed)
    return tr.y, tr.ref


def platform_compliant_inputs(law: CasadiLaw, kind: str, *, seconds: float = 0.4,
                              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Inputs for ``parallel_force`` (``kind="parallel"``, y 26 / r 13) or
    ``hybrid_impedance`` (``kind="hybrid"``, y 30 / r 18) laws (see module doc)."""
    Yp, _ = _pid_run(float(law.dt_s), float(seconds), int(seed))
    N = len(Yp)
    n = 6
    q, P1, P2 = Yp[:, :n], Yp[:, n : 2 * n], Yp[:, 2 * n : 3 * n]
    t = np.arange(N)[:, None] * law.dt_s
    ph = np.arange(n)[None, :]
    rng = np.random.default_rng(seed + 17)
    X, _, _ = _pose_reference(_plant(float(law.dt_s)), N)
    if kind == "parallel":
        f = 200.0 * np.sin(2 * np.pi * 2.0 * t + ph) + rng.normal(0, 2.0, (N, n))  # [N] load cells
        l7 = q[:, :1] + 1e-3 * np.sin(2 * np.pi * 1.0 * t)  # [m]
        f7 = 100.0 * np.sin(2 * np.pi * 1.5 * t)  # [N]
        Y = np.hstack([q, f, l7, f7, P1, P2])
        f_d = np.tile(np.array([50.0, 0, 0, 0, 0, 0]), (N, 1))  # [N] force change from tare
        R = np.hstack([X, f_d, q[:1, :1] * np.ones((N, 1))])
        return Y, R
    if kind == "hybrid":
        F = 100.0 * np.sin(2 * np.pi * 2.0 * t + ph) + rng.normal(0, 1.0, (N, n))  # [N, N m]
        e_q = 1e-3 * np.sin(2 * np.pi * 1.0 * t + ph)  # [m, rad] vision error, held
        e_q = np.repeat(e_q[::5], 5, axis=0)[:N]
        Y = np.hstack([q, P1, P2, F, e_q])
        R = np.hstack([np.zeros((N, n)), np.tile([0, 0, 20.0, 0, 0, 0], (N, 1)), np.ones((N, n))])
        return Y, R
    raise ValueError(f"unknown compliant input kind {kind!r}")


def masked_mpc_closed_loop(
    law: Controller, model: dict, *, steps: int = 150, seed: int = 0, d_max: float = 3000.0,
    internal_d: bool = False, amp_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    r"""Inputs ``(Y, R)`` of a linear MPC law closing the loop on its own discrete model.

    :math:`x_{k+1} = A x_k + B u_k + E d` with a constant seeded load
    :math:`d \sim U(-d_{max}, d_{max})` [N] per leg and a seeded multi-sine position
    reference (0.05–0.15 m, 0.5–3 Hz per output, 0.1 s fade-in; the same family as
    :func:`optctl.codegen.mpc_osqp.record_qp_sequence`). ``y = [x, d]`` (a measured
    disturbance, as from the seed-001 DOB) or ``y = x`` when ``internal_d`` (the
    law estimates ``d`` itself). A previewing law (``law.nr`` a multiple of the
    output count) gets the reference over its horizon. ``amp_scale`` multiplies the
    reference amplitudes (a rig with a shorter stroke; 1 = the family above).
    """
    A, B, E = (np.asarray(model[k], float) for k in ("A", "B", "E"))
    C = np.asarray(model["C"], float)
    rng = np.random.default_rng(seed)
    n_out = C.shape[0]
    amp = rng.uniform(0.05, 0.15, n_out) * float(amp_scale)
    fr = rng.uniform(0.5, 3.0, n_out)
    ph = rng.uniform(0, 2 * np.pi, n_out)
    d = rng.uniform(-d_max, d_max, E.shape[1])
    n_stage = law.nr // n_out

    def ref_at(t: np.ndarray) -> np.ndarray:
        return amp * np.sin(2 * np.pi * fr * t[:, None] + ph) * np.minimum(1.0, t[:, None] / 0.1)

    x = np.zeros(A.shape[0])
    y0 = x if internal_d else np.r_[x, d]
    s = law.initial_state(y0)
    Y, R = [], []
    for k in range(steps):
        t = (k + np.arange(n_stage)) * law.dt_s
        r = ref_at(t).ravel()
        y = x.copy() if internal_d else np.r_[x, d]
        Y.append(y)
        R.append(r)
        u, s, _ = law.step(s, y, r)
        x = A @ x + B @ u + E @ d
    return np.array(Y), np.array(R)
