r"""Simulated planar 3-RRR with torque-source servo drives (seeds 003, 004).

The true plant is richer than the controllers' design model:

* rigid closed-chain dynamics in the task coordinates (004 eq. 3) with the
  **mismatched** parameters of ``[plant_mismatch]`` (heavier links, more Coulomb
  friction, less viscous friction, smaller rotor inertia),
* torque-source servo drives: the command is saturated at :math:`\pm\tau_{max}` and
  followed through the closed current loop, first order,

  .. math::

      \dot\tau_{act} = \omega_{bw}\,(\mathrm{sat}(u) - \tau_{act}),

* zero-order hold over the 2 ms period, integrated with ``substeps`` RK4 steps
  (one ``casadi.Function`` built once and compiled with
  :func:`optctl.codegen.build.compile_function`),
* encoders on the three active joints: the true angle plus white jitter of
  ``noise_counts`` counts, quantised to ``counts_per_rev``.

State :math:`x = [q_e\ (2)\ \mathrm{[m]},\ q_e'\ (2)\ \mathrm{[m/s]},\ \tau_{act}\ (3)\ \mathrm{[N\,m]}]`;
disturbance :math:`w` (3): joint torques [N m] added at the joints.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from optctl.codegen.build import compile_function
from optctl.models.planar3rrr import Planar3RRR, Planar3RRRParams
from optctl.sim.loop import Plant

__all__ = ["PlanarPlant", "plant_step_function"]


def plant_step_function(model: Planar3RRR, dt_s: float, substeps: int) -> ca.Function:
    """``(x[7], u[3], w[3]) -> x_next[7]``: saturation, drive lag, RK4 over ``dt_s``."""
    p = model.params
    x = ca.SX.sym("x", 7)
    u = ca.SX.sym("u", 3)
    w = ca.SX.sym("w", 3)
    wbw = 2 * math.pi * p.bandwidth_Hz
    u_sat = ca.fmin(ca.fmax(u, -p.tau_max_Nm), p.tau_max_Nm)

    def f(xx):
        qe, ve, ta = xx[0:2], xx[2:4], xx[4:7]
        ae = model.f_fd_task(qe, ve, ta + w)
        return ca.vertcat(ve, ae, wbw * (u_sat - ta))

    h = dt_s / substeps
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    rk4 = ca.Function("p3rrr_rk4", [x, u, w], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    # the substeps call one RK4 step function (small generated C, fast compile)
    xm, um, wm = ca.MX.sym("x", 7), ca.MX.sym("u", 3), ca.MX.sym("w", 3)
    xk = xm
    for _ in range(substeps):
        xk = rk4(xk, um, wm)
    x, u, w = xm, um, wm
    return ca.Function("p3rrr_plant_step", [x, u, w], [xk], ["x", "u", "w"], ["x_next"])


class PlanarPlant(Plant):
    """The simulated planar 3-RRR (a :class:`optctl.sim.loop.Plant`).

    Parameters
    ----------
    params : Planar3RRRParams
        Nominal parameters; the plant uses ``params.true_plant()`` unless
        ``mismatch=False``.
    q_e0 : array_like
        Start pose [m] (the reference's first sample).
    x0_sigma_m : float
        Standard deviation of the random initial pose offset [m] (seeded).
    noise_counts : float
        Encoder jitter before quantisation [counts].
    """

    nu = 3
    nw = 3

    def __init__(
        self,
        params: Planar3RRRParams,
        q_e0,
        *,
        mismatch: bool = True,
        x0_sigma_m: float = 1e-4,
        noise_counts: float = 0.3,
        compiled: bool = True,
    ) -> None:
        self.params = params
        true = params.true_plant() if mismatch else params
        self.model = Planar3RRR(true)
        self.dt_s = params.dt_s
        self.q_e0 = np.asarray(q_e0, dtype=float).reshape(2)
        self.model.check_pose(self.q_e0)
        self.x0_sigma_m = float(x0_sigma_m)
        self.noise_counts = float(noise_counts)
        self.count_rad = 2 * math.pi / params.counts_per_rev  # [rad] one encoder count
        fstep = plant_step_function(self.model, self.dt_s, params.substeps)
        self.step_function = fstep
        self._step = compile_function(fstep) if compiled else fstep
        self._ik = compile_function(self.model.f_ik) if compiled else self.model.f_ik
        self._sing = self.model.f_sing

    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        q = self.q_e0 + self.x0_sigma_m * rng.standard_normal(2)
        return np.r_[q, 0.0, 0.0, 0.0, 0.0, 0.0]

    def initial_sensor_state(self, x0: np.ndarray) -> np.ndarray:
        return np.zeros(0)

    def advance(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(self._step(x, u, w), dtype=float).reshape(7)

    def joint_angles(self, x: np.ndarray) -> np.ndarray:
        qa, _ = self._ik(x[0:2])
        return np.asarray(qa, dtype=float).reshape(3)

    def measure(self, x, s, rng):
        qa = self.joint_angles(x)
        counts = np.round(qa / self.count_rad + self.noise_counts * rng.standard_normal(3))
        return counts * self.count_rad, s

    def truth(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "q_e_m": x[0:2].copy(),
            "v_e_m_s": x[2:4].copy(),
            "q_a_rad": self.joint_angles(x),
            "tau_act_Nm": x[4:7].copy(),
        }

    def check(self, x: np.ndarray) -> str | None:
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        m = float(self._sing(x[0:2]))
        if not m > self.params.min_measure:
            return f"end-effector at {x[0:2].round(4).tolist()} m reached a singular pose (measure {m:.3f})"
        return None
