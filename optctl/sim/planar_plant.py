r"""Simulated planar 3-RRR with harmonic-drive servo joints (seeds 003, 004).

The true plant is richer than the controllers' design model (a rigid, exactly known
mechanism with the rotor inertia lumped on the joint and tanh-Coulomb + viscous
friction). Each imperfection below is one switch of ``[imperfections]`` in
``models/params/planar3rrr.toml`` (values, reasons and the calibration are stated
there); ``PlanarPlant(..., realism=False)`` switches all the new ones off and is
exactly the earlier ideal plant (rigid, exact geometry, quantised encoders, drive lag
and saturation):

* **parameter mismatch** ``[plant_mismatch]`` (heavier links, more Coulomb friction,
  less viscous friction, smaller rotor inertia);
* **joint/gear compliance** (``compliance``): each active joint is a motor rotor
  (reflected inertia :math:`J_r`, joint side) coupled to its link through the
  harmonic drive's torsional stiffness and damping,

  .. math::

      \tau_{s,i} = k_i(\theta_{m,i} - q_{a,i}) + d_i(\theta_{m,i}' - q_{a,i}'),\qquad
      J_r\theta_{m}'' = \tau_m - f(\theta_m') - \tau_s,\qquad
      M_e q_e'' + C_e q_e' = J^T(\tau_s + w),

  with :math:`M_e, C_e` of the links alone (rotor moved to the motor side) and the
  gear friction on the motor side. Adds six states :math:`\theta_m, \theta_m'`. The
  encoders sit on the motors (``counts_per_rev`` counts the motor encoder through
  the 50:1 gear), so they read :math:`\theta_m`, not the link angle;
* **kinematic calibration error** (``calibration``): the plant's base joints and
  per-chain link lengths differ from the nominal geometry
  (:meth:`~optctl.models.planar3rrr.Planar3RRRParams.true_plant`), and every encoder
  reads with a constant zero offset (homing error); the controllers keep the nominal
  geometry, so their forward kinematics of the readings is biased and the three
  readings are mutually inconsistent (the closure of the nominal model does not hold
  for them);
* **torque ripple** (``ripple``): :math:`\tau_m = \tau_{act}(1 + r\sin(n\theta)) + c\sin(n\theta + \pi/3)`
  with :math:`\theta` the motor angle (joint side) and :math:`n` periods per joint
  revolution (PMSM 6th electrical harmonic x pole pairs x gear ratio);
* **Stribeck friction** (``stribeck``):
  :math:`f = (f_c + (f_s - f_c)e^{-(v/v_s)^2})\tanh(v/v_\epsilon) + f_v v`,
  :math:`f_s = f_{s,factor} f_c` (breakaway above Coulomb);
* **encoder quantisation** (``quantisation``): white jitter of ``noise_counts``
  counts, then rounding to ``counts_per_rev``;
* **current loop and torque saturation** (``drive_dynamics``): the command is
  saturated at :math:`\pm\tau_{max}` and followed through the closed current loop,
  first order, :math:`\tau_{act}' = \omega_{bw}(\mathrm{sat}(u) - \tau_{act})`
  (without it the saturated command acts at once);
* **one-sample delay** (``delay_samples = 1``): the torque computed from the samples
  of period :math:`k` is applied during period :math:`k+1` (computation and
  communication time of a 2 ms servo cycle); adds three states.

Zero-order hold over the 2 ms period, ``substeps`` RK4 steps (one ``casadi.Function``
built once and compiled with :func:`optctl.codegen.build.compile_function`).

State :math:`x = [q_e\ (2)\ \mathrm{[m]},\ q_e'\ (2),\ \theta_m\ (3)\ \mathrm{[rad]},\
\theta_m'\ (3),\ \tau_{act}\ (3)\ \mathrm{[N\,m]},\ u_{k-1}\ (3)]` (the compliance and
delay blocks only when switched on; :attr:`PlanarPlant.index` names the slices);
disturbance :math:`w` (3): joint torques [N m] added at the links.
"""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np

from optctl.codegen.build import compile_function
from optctl.models.planar3rrr import Planar3RRR, Planar3RRRParams
from optctl.sim.loop import Plant

__all__ = ["PlanarPlant", "plant_step_function", "realistic_step_function", "IMPERFECTIONS", "stribeck_friction"]

#: The switches of ``[imperfections]`` (``realism=False`` turns the first six off).
IMPERFECTIONS = ("compliance", "calibration", "ripple", "stribeck", "delay", "quantisation", "drive_dynamics")


def plant_step_function(model: Planar3RRR, dt_s: float, substeps: int) -> ca.Function:
    """``(x[7], u[3], w[3]) -> x_next[7]``: the ideal rigid plant (saturation, drive lag, RK4)."""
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

    return _rk4_steps(f, x, u, w, dt_s, substeps, 7)


def _rk4_steps(f, x, u, w, dt_s, substeps, nx, post=None):
    h = dt_s / substeps
    # the right-hand side is one SX function called four times per RK4 step, and the
    # substeps call one RK4 step function (small generated C, fast compile)
    rhs = ca.Function("p3rrr_rhs", [x, u, w], [f(x)])
    xs, us, ws = ca.MX.sym("x", nx), ca.MX.sym("u", 3), ca.MX.sym("w", 3)
    k1 = rhs(xs, us, ws)
    k2 = rhs(xs + h / 2 * k1, us, ws)
    k3 = rhs(xs + h / 2 * k2, us, ws)
    k4 = rhs(xs + h * k3, us, ws)
    rk4 = ca.Function("p3rrr_rk4", [xs, us, ws], [xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    xm, um, wm = ca.MX.sym("x", nx), ca.MX.sym("u", 3), ca.MX.sym("w", 3)
    xk = xm
    for _ in range(substeps):
        xk = rk4(xk, um, wm)
    if post is not None:
        xk = post(xm, xk, um)
    return ca.Function("p3rrr_plant_step", [xm, um, wm], [xk], ["x", "u", "w"], ["x_next"])


def stribeck_friction(v, f_c, f_v, v_eps: float, f_s_factor: float = 1.0, v_s: float = 0.02):
    r"""Stribeck + viscous friction torque (casadi or numpy):
    :math:`(f_c + (f_s - f_c)e^{-(v/v_s)^2})\tanh(v/v_\epsilon) + f_v v`, :math:`f_s = f_{s,factor} f_c`."""
    lib = ca if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np
    fc = ca.DM(f_c) if lib is ca else np.asarray(f_c, float)
    fv = ca.DM(f_v) if lib is ca else np.asarray(f_v, float)
    level = fc * (1.0 + (f_s_factor - 1.0) * lib.exp(-((v / v_s) ** 2)))
    return level * lib.tanh(v / v_eps) + fv * v


def realistic_step_function(true: Planar3RRRParams, opts: dict, dt_s: float, substeps: int):
    """``(x, u[3], w[3]) -> x_next``, the plant with the imperfections ``opts`` (see module doc).

    ``true`` are the plant's (mismatched, possibly miscalibrated) parameters. Returns
    ``(function, index, link_model)``: ``index`` maps block names to state slices.
    """
    comp, delay = bool(opts["compliance"]), int(opts["delay_samples"])
    drive = bool(opts["drive_dynamics"])
    idx, n = {}, 0
    for name, size, on in (("q_e", 2, True), ("v_e", 2, True), ("theta_m", 3, comp), ("omega_m", 3, comp),
                           ("tau_act", 3, True), ("u_prev", 3, delay > 0)):
        if on:
            idx[name] = slice(n, n + size)
            n += size
    # links alone (rotor on the motor side) when compliant; rigid model otherwise
    link_p = replace(true, J_rotor_kgm2=0.0) if comp else true
    link = Planar3RRR(link_p)
    J_r = true.J_rotor_kgm2
    wbw = 2 * math.pi * true.bandwidth_Hz
    tmax = true.tau_max_Nm
    fs = float(opts["f_s_factor"]) if opts["stribeck"] else 1.0
    vs = float(opts["v_s_rad_s"])
    rip = bool(opts["ripple"])
    r_frac, cog, n_rip = float(opts["ripple_frac"]), float(opts["cogging_Nm"]), float(opts["ripple_periods_per_rev"])
    k = ca.DM(opts["k_gear_Nm_rad"])
    d = ca.DM(opts["d_gear_Nms_rad"])

    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", 3)
    w = ca.SX.sym("w", 3)
    u_in = x[idx["u_prev"]] if delay else u
    u_sat = ca.fmin(ca.fmax(u_in, -tmax), tmax)

    def fric(v):
        return stribeck_friction(v, true.f_c_Nm, true.f_v_Nms, true.v_eps_rad_s, fs, vs)

    def f(xx):
        qe, ve = xx[idx["q_e"]], xx[idx["v_e"]]
        tau_d = xx[idx["tau_act"]] if drive else u_sat
        Me, Ce, J, _ = link.f_task(qe, ve)
        qa, _ = link.f_ik(qe)
        th = xx[idx["theta_m"]] if comp else qa
        tau_m = tau_d
        if rip:
            tau_m = tau_d * (1.0 + r_frac * ca.sin(n_rip * th)) + cog * ca.sin(n_rip * th + math.pi / 3)
        if comp:
            wm = xx[idx["omega_m"]]
            tau_s = k * (th - qa) + d * (wm - J @ ve)
            ae = ca.solve(Me, J.T @ (tau_s + w) - Ce @ ve)
            am = (tau_m - fric(wm) - tau_s) / J_r
            parts = [ve, ae, wm, am]
        else:
            ae = ca.solve(Me, J.T @ (tau_m + w - fric(J @ ve)) - Ce @ ve)
            parts = [ve, ae]
        parts.append(wbw * (u_sat - xx[idx["tau_act"]]) if drive else ca.SX.zeros(3))
        if delay:
            parts.append(ca.SX.zeros(3))
        return ca.vertcat(*parts)

    def post(xm, xk, um):
        # the delay line takes this period's command; without the current loop the
        # tau_act block logs the saturated command that acted during the period
        out = [xk[i] for i in range(n)]
        if not drive:
            acted = xm[idx["u_prev"]] if delay else um
            acted = ca.fmin(ca.fmax(acted, -tmax), tmax)
            for j, i in enumerate(range(idx["tau_act"].start, idx["tau_act"].stop)):
                out[i] = acted[j]
        if delay:
            for j, i in enumerate(range(idx["u_prev"].start, idx["u_prev"].stop)):
                out[i] = um[j]
        return ca.vertcat(*out)

    fn = _rk4_steps(f, x, u, w, dt_s, substeps, n, post=post)
    return fn, idx, link


class PlanarPlant(Plant):
    """The simulated planar 3-RRR (a :class:`optctl.sim.loop.Plant`).

    Parameters
    ----------
    params : Planar3RRRParams
        Nominal parameters; the plant uses ``params.true_plant()`` unless
        ``mismatch=False`` (then also the exact geometry).
    q_e0 : array_like
        Start pose [m] (the reference's first sample).
    mismatch : bool
        Use the ``[plant_mismatch]`` (and calibration) parameters.
    realism : bool
        Use the ``[imperfections]`` of ``params`` (default). ``False``: the ideal
        plant (rigid, exact geometry, no ripple/Stribeck/delay; quantisation, drive
        lag and saturation kept), the plant of earlier versions.
    imperfections : dict, optional
        Overrides of single ``[imperfections]`` keys (e.g. ``{"compliance": False}``).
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
        realism: bool = True,
        imperfections: dict | None = None,
        x0_sigma_m: float = 1e-4,
        noise_counts: float = 0.3,
        compiled: bool = True,
    ) -> None:
        from optctl.models.config import validate
        from optctl.models.planar3rrr import SCHEMA

        self.params = params
        defaults = validate({}, {"imperfections": SCHEMA["imperfections"]}, "<defaults>")["imperfections"]
        opts = {**defaults, **(params.imperfections or {})}
        if not realism:
            opts.update(compliance=False, calibration=False, ripple=False, stribeck=False, delay_samples=0,
                        quantisation=True, drive_dynamics=True)
        unknown = sorted(set(imperfections or {}) - set(opts))
        if unknown:
            from optctl.exceptions import ConfigError

            raise ConfigError(f"PlanarPlant: unknown imperfection {unknown[0]!r}; allowed: {sorted(opts)}")
        opts.update(imperfections or {})
        self.opts = opts
        true = params.true_plant(calibration=bool(opts["calibration"]) and mismatch) if mismatch else params
        self.true_params = true
        self.dt_s = params.dt_s
        self.q_e0 = np.asarray(q_e0, dtype=float).reshape(2)
        self.x0_sigma_m = float(x0_sigma_m)
        self.noise_counts = float(noise_counts)
        self.count_rad = 2 * math.pi / params.counts_per_rev  # [rad] one encoder count
        self.offset_rad = np.asarray(opts["encoder_offset_rad"], float) if (opts["calibration"] and mismatch) else np.zeros(3)
        ideal = not (opts["compliance"] or opts["ripple"] or opts["stribeck"] or opts["delay_samples"]) and opts[
            "drive_dynamics"]
        if ideal:
            self.model = Planar3RRR(true)
            fstep = plant_step_function(self.model, self.dt_s, params.substeps)
            self.index = {"q_e": slice(0, 2), "v_e": slice(2, 4), "tau_act": slice(4, 7)}
        else:
            fstep, self.index, self.model = realistic_step_function(true, opts, self.dt_s, params.substeps)
        self.nx = int(fstep.size1_in(0))
        self.model.check_pose(self.q_e0)
        self.step_function = fstep
        self._step = compile_function(fstep) if compiled else fstep
        self._ik = compile_function(self.model.f_ik) if compiled else self.model.f_ik
        self._sing = self.model.f_sing

    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        q = self.q_e0 + self.x0_sigma_m * rng.standard_normal(2)
        return self.rest_state(q)

    def rest_state(self, q_e) -> np.ndarray:
        """The state at rest at pose ``q_e`` [m] (gears unloaded, drives at zero torque)."""
        x = np.zeros(self.nx)
        x[0:2] = q_e
        if "theta_m" in self.index:
            qa, _ = self._ik(np.asarray(q_e, float))
            x[self.index["theta_m"]] = np.asarray(qa, float).ravel()
        return x

    def initial_sensor_state(self, x0: np.ndarray) -> np.ndarray:
        return np.zeros(0)

    def advance(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(self._step(x, u, w), dtype=float).reshape(self.nx)

    def joint_angles(self, x: np.ndarray) -> np.ndarray:
        """True link-side active joint angles [rad] (true geometry)."""
        qa, _ = self._ik(x[0:2])
        return np.asarray(qa, dtype=float).reshape(3)

    def encoder_angles(self, x: np.ndarray) -> np.ndarray:
        """What the encoders read without jitter and quantisation [rad]: the motor-side
        angle (the link angle on a rigid plant) plus the encoder zero offset."""
        th = x[self.index["theta_m"]] if "theta_m" in self.index else self.joint_angles(x)
        return th + self.offset_rad

    def measure(self, x, s, rng):
        q = self.encoder_angles(x)
        c = q / self.count_rad + self.noise_counts * rng.standard_normal(3)
        if self.opts["quantisation"]:
            c = np.round(c)
        return c * self.count_rad, s

    def truth(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "q_e_m": x[0:2].copy(),
            "v_e_m_s": x[2:4].copy(),
            "q_a_rad": self.joint_angles(x),
            "q_enc_rad": self.encoder_angles(x),
            "tau_act_Nm": x[self.index["tau_act"]].copy(),
        }

    def check(self, x: np.ndarray) -> str | None:
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        m = float(self._sing(x[0:2]))
        if not m > self.params.min_measure:
            return f"end-effector at {x[0:2].round(4).tolist()} m reached a singular pose (measure {m:.3f})"
        return None
