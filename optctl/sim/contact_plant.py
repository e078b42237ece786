r"""The 6-DOF hydraulic platform coupled with an environment (seed 002 (a), (c)).

Coupling choice: **inside the integration.** The environment's wrench is a CasADi
expression of the platform state (:mod:`optctl.models.environment`), evaluated in
every RK4 stage at the plant rate (5 kHz by default), together with the environment's
own dynamics (the 7th actuator and second carriage end of the test rig; the docking
target's clock). The test-rig link (1e7 N/m axial, 5e7 N/m along the joint axes) on
the 300 kg carriage end has modes at 30–65 Hz; holding its force over a 2 ms control
period (explicit ZOH coupling through the platform's ``w`` input) adds a half-period
delay to a stiff spring, which injects energy at those modes and, for the stiffer
contacts, destabilises the simulation (``tests/test_seed002ac.py`` presses the
end-effector on a 5e7 N/m face with closed valves and checks it stays bounded). The external wrench input ``w`` of
:class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant` is kept as an
additional disturbance.

The platform part reuses the lead plant's building blocks exactly: the true
(mismatched) platform, the perturbed per-leg cylinders and valve null bias are taken
from a :class:`HydraulicPlatformPlant` built with the same arguments, and the leg
equations are the same calls (:func:`optctl.models.hydraulics.pressure_rates`,
``valve_rates``, ``friction_force``, ``Platform.ne_rates``). The period map (RK4
substeps via ``mapaccum``, quaternion renormalisation) is compiled to C once.

The rig's hardware imperfections (``[imperfections]``, :mod:`optctl.models.imperfections`)
reach the contact plants the same way: ``imperfections=`` has the meaning and the
default of the platform plant (``None``: the file's section, on when ``enabled =
true``); the levels and per-valve draws are the platform plant's
(:class:`~optctl.sim.hydraulic_platform.PlantImperfections`), the legs' command
passes the same command path
(:func:`~optctl.sim.hydraulic_platform.imperfect_command_path`: one-sample delay,
DAC, valve hysteresis), the RK4 stages call the same
:func:`~optctl.sim.hydraulic_platform.platform_rates` with the imperfections (lap,
flow-gain asymmetry and nonlinearity, null bias and drift, Stribeck friction, pump +
accumulator supply state, hose compliance in the chamber volumes) with the
environment's states integrated in the same stages, and the sensors carry the
offset and span errors (:class:`ContactPlant`). Off, every map is the ideal one bit
for bit.

Discrete environment states (the docking latch) are updated once per control period
after the integration, from the true signals at the end of the period. They are part
of the plant state vector, so ``advance`` stays a function of ``(x, u, w)``.

Sensors are what the paper's rigs have, each with noise, quantisation and the
first-order anti-alias low-pass of the platform parameter file:

- :class:`TestRigPlant` (002 (a)): leg lengths, per-leg axial load cells, the 7th
  actuator's length and load cell, chamber pressures. No force plate.
- :class:`DockingPlant` (002 (c)): leg lengths, chamber pressures, a 6-axis force
  plate between platform and end-effector (reads the force the end-effector exerts on
  the environment plus the end-effector's inertial force :math:`m_E \ddot p`), the
  relative pose target − end-effector from vision (lower frame rate, latency, noise,
  held between frames) and the latch sensor.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from optctl.codegen.build import compile_function
from optctl.models import imperfections as im
from optctl.models.environment import ArticulatedLink, DockingTarget, Environment, load_environment_params
from optctl.models.stewart import Platform, quat_to_rot
from optctl.sim.hydraulic_platform import (HydraulicPlatformPlant, PlantImperfections, imperfect_command_path,
                                           platform_rates, rk4_period_function)
from optctl.sim.loop import Plant

__all__ = ["ContactPlant", "TestRigPlant", "DockingPlant", "build_contact_functions"]


def build_contact_functions(platform: Platform, cylinders, u_bias: np.ndarray, env: Environment,
                            dt_s: float, n_sub: int, name: str = "cpl",
                            imperfections: PlantImperfections | None = None) -> tuple[ca.Function, ca.Function]:
    """Period map ``(x, u, w, d) -> x_next`` and output map ``(x, u, w, d) -> o``.

    ``x = [platform (13 + 4n), environment (env.nx)]``, ``u = [legs (n), env inputs]``,
    ``d`` the environment's discrete state (held over the period). Output rows:
    ``q, qd, P1, P2, Fp, Fleg, xv`` (n each), ``X (6), twist (6), a_com (3)``, then
    ``env.sig_names``.

    With ``imperfections`` (:class:`~optctl.sim.hydraulic_platform.PlantImperfections`)
    the platform part is the imperfect plant's: ``x = [platform (13 + 4n), p_s, t,
    u_delayed (n), u_play (n), environment (env.nx)]`` (the layout of
    :func:`~optctl.sim.hydraulic_platform.build_plant_functions`, then the
    environment); per period the legs' command passes
    :func:`~optctl.sim.hydraulic_platform.imperfect_command_path` (delay, DAC, play)
    and is held over the RK4 substeps, in which
    :func:`~optctl.sim.hydraulic_platform.platform_rates` with the imperfections
    (shaped opening, null bias and drift, Stribeck friction, supply state) and the
    environment are integrated together. The environment's inputs ``u[n:]`` are not
    delayed. The output map has one more, last row: the supply pressure ``p_s`` [Pa];
    it reads the legs' held command from ``u_play`` in ``x``.
    """
    n = platform.n
    if imperfections is not None:
        return _build_imperfect_contact_functions(platform, cylinders, u_bias, env, dt_s, n_sub, name, imperfections)
    npx = 13 + 4 * n
    nx = npx + env.nx
    nu = n + env.nu
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", 6)
    d = ca.SX.sym("d", max(env.nd, 1))
    xdot, o = _contact_rates(platform, cylinders, u_bias, env, x[:npx], x[npx:], u[:n], u[n:], w, d, None)
    ode = ca.Function(f"{name}_ode", [x, u, w, d], [xdot], ["x", "u", "w", "d"], ["xdot"], {"cse": True})
    step = rk4_period_function(ode, dt_s, n_sub, name)
    out = ca.Function(f"{name}_out", [x, u, w, d], [o], ["x", "u", "w", "d"], ["o"])
    return step, out


def _contact_rates(platform, cylinders, u_bias, env, xp, xe, u_legs, u_env, w, d, pim):
    """Platform and environment rates at one stage and the output rows (see
    :func:`build_contact_functions`): the environment's wrench on the platform at the
    stage's pose and twist, the platform's legs of
    :func:`~optctl.sim.hydraulic_platform.platform_rates` (``pim``: with the
    imperfections; the output then ends with ``p_s``)."""
    s = xp[:13]
    X, tw = platform.ne_pose(s)
    R = quat_to_rot(s[3:7])
    xe_dot, w_env, sig = env.rates(X[:3], R, tw[:3], tw[3:], xe, u_env, d)
    xp_dot, ps = platform_rates(platform, cylinders, u_bias, xp, u_legs, w + w_env, imperfections=pim)
    rows = [ps["q"], ps["qd"], ps["P1"], ps["P2"], ps["Fp"], ps["Fleg"], ps["xv"], X, tw, ps["sdot"][7:10], sig]
    if pim is not None:
        rows.append(ps["p_s"])
    return ca.vertcat(xp_dot, xe_dot), ca.vertcat(*rows)


def _build_imperfect_contact_functions(platform, cylinders, u_bias, env, dt_s, n_sub, name, pim):
    """:func:`build_contact_functions` with :class:`PlantImperfections` (see there)."""
    n = platform.n
    nc = 13 + 4 * n + 2  # continuous platform states: ideal + [p_s, t]
    ne = env.nx
    nu = n + env.nu
    # continuous part [platform (nc), environment (ne)], integrated together in every RK4 stage
    xc = ca.SX.sym("x", nc + ne)
    uh = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", 6)
    d = ca.SX.sym("d", max(env.nd, 1))
    xdot, _ = _contact_rates(platform, cylinders, u_bias, env, xc[:nc], xc[nc:], uh[:n], uh[n:], w, d, pim)
    ode = ca.Function(f"{name}_ode", [xc, uh, w, d], [xdot], ["x", "u", "w", "d"], ["xdot"], {"cse": True})
    cstep = rk4_period_function(ode, dt_s, n_sub, name)
    # the discrete command path of the legs, once per period (the platform plant's)
    x = ca.MX.sym("x", nc + 2 * n + ne)
    u = ca.MX.sym("u", nu)
    wm = ca.MX.sym("w", 6)
    dm = ca.MX.sym("d", max(env.nd, 1))
    ud, up = x[nc:nc + n], x[nc + n:nc + 2 * n]
    up_next, ud_next = imperfect_command_path(pim.levels, cylinders[0].u_max, ud, up, u[:n])
    xcn = cstep(ca.vertcat(x[:nc], x[nc + 2 * n:]), ca.vertcat(up_next, u[n:]), wm, dm)
    x_next = ca.vertcat(xcn[:nc], ud_next, up_next, xcn[nc:])
    step = ca.Function(f"{name}_step", [x, u, wm, dm], [x_next], ["x", "u", "w", "d"], ["x_next"])
    # output map: the signals at x, the legs' spool command held in x (u_play)
    xs = ca.SX.sym("x", nc + 2 * n + ne)
    us = ca.SX.sym("u", nu)
    ws = ca.SX.sym("w", 6)
    ds = ca.SX.sym("d", max(env.nd, 1))
    _, o = _contact_rates(platform, cylinders, u_bias, env, xs[:nc], xs[nc + 2 * n:], xs[nc + n:nc + 2 * n], us[n:],
                          ws, ds, pim)
    out = ca.Function(f"{name}_out", [xs, us, ws, ds], [o], ["x", "u", "w", "d"], ["o"])
    return step, out


class ContactPlant(Plant):
    """Platform + environment, integrated together (see module docstring).

    Parameters
    ----------
    env_builder : callable
        ``env_builder(true_platform, cylinders, X_init) -> Environment`` (the
        environment is placed relative to the start pose).
    platform, dt_s, plant_rate_hz, mismatch, mismatch_seed, X_init, noise, payload_kg
        As :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`.
    compiled : bool
        Compile the period and output maps to C (cached).
    imperfections : None, bool or Imperfections
        The hardware imperfections of the platform, with the meaning and default of
        :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`: ``None`` the
        design's ``[imperfections]`` section (on when ``enabled = true``), ``False``
        the ideal plant, ``True`` the file's levels even when ``enabled = false``, an
        :class:`~optctl.models.imperfections.Imperfections` those levels. The levels,
        the per-valve draws, the line compliance and the kinematic calibration error
        are those of the platform plant built with the same arguments (its
        :attr:`~HydraulicPlatformPlant.imperfections`), integrated by the same calls
        (:func:`build_contact_functions`). The sensors get the offset and span errors
        of the section, ``y_j = (1 + s_j) y_j,true + o_j`` before noise,
        quantisation and low-pass: the leg lengths, chamber pressures and leg load
        cells take the platform plant's draws for those channels; the environment's
        own length / force sensors (7th actuator, force plate forces) are drawn from
        the stream ``[mismatch_seed, 15, 2]`` with the ``q_*`` / ``f_*`` levels (the
        force plate's torques, the vision and the latch have no level and are not
        changed). The environment's own actuators (the 7th actuator, the latch) keep
        their ideal models and undelayed commands.

    Plant state ``[platform (37), environment (env.nx), discrete (env.nd)]``; with the
    imperfections ``[platform (37), p_s, t, u_delayed (n), u_play (n), environment
    (env.nx), discrete (env.nd)]`` (the platform plant's state, then the environment).
    """

    def __init__(self, env_builder, platform: str | Platform = "zju6dof", *, dt_s: float = 0.002,
                 plant_rate_hz: float = 5000.0, mismatch=True, mismatch_seed: int = 0,
                 X_init: np.ndarray | None = None, noise: bool = True, payload_kg: float | None = None,
                 compiled: bool = True, imperfections: bool | im.Imperfections | None = None) -> None:
        base = HydraulicPlatformPlant(platform, dt_s=dt_s, plant_rate_hz=plant_rate_hz, mismatch=mismatch,
                                      mismatch_seed=mismatch_seed, load_cells=True, X_init=X_init,
                                      noise=noise, payload_kg=payload_kg, compiled=False,
                                      imperfections=imperfections)
        self.base = base
        self.design = base.design
        self.true_platform = base.true_platform
        self.cylinders = base.cylinders
        self.mismatch_report = base.mismatch_report
        self.mismatch_seed = int(mismatch_seed)
        #: :class:`~optctl.sim.hydraulic_platform.PlantImperfections` of the platform, or ``None``
        self.imperfections: PlantImperfections | None = base.imperfections
        self.dt_s = base.dt_s
        self.n = base.n
        self.X_init = base.X_init
        self.noise = noise
        self.env = env_builder(self.true_platform, self.cylinders, self.X_init)
        self.npx = base.nx  # 13 + 4n (+ 2 + 2n with the imperfections)
        self.nu = self.n + self.env.nu
        self.nw = 6
        self._step_f, self._out_f = build_contact_functions(
            self.true_platform, self.cylinders, base.u_bias, self.env, self.dt_s, base.n_sub,
            imperfections=self.imperfections)
        if compiled:
            self._step = compile_function(self._step_f)
            self._out = compile_function(self._out_f)
        else:
            self._step = lambda *a: np.asarray(self._step_f(*a)).reshape(-1)
            self._out = lambda *a: np.asarray(self._out_f(*a)).reshape(-1)
        n = self.n
        self._onames = (["q", "qd", "P1", "P2", "Fp", "Fleg", "xv"], n)
        self._o_X = 7 * n
        self._o_sig = 7 * n + 15
        self.sens = self.design.params.sensors
        self._u_last = np.zeros(self.nu)
        self._cache: tuple | None = None
        self.q_min_m = self.true_platform.params.q_min_m
        self.q_max_m = self.q_min_m + self.true_platform.params.stroke_m

    # -- state layout ----------------------------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        npx, ne = self.npx, self.env.nx
        return x[:npx], x[npx:npx + ne], x[npx + ne:]

    def _d(self, x: np.ndarray) -> np.ndarray:
        d = self.split(x)[2]
        return d if d.size else np.zeros(1)

    def outputs(self, x: np.ndarray, u: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every true signal at state ``x`` (dict of arrays)."""
        uu = self._u_last if u is None else u
        c = self._cache
        if c is not None and np.array_equal(c[0], x) and np.array_equal(c[1], uu):
            return c[2]
        o = np.asarray(self._out(x[: self.npx + self.env.nx], uu, np.zeros(6), self._d(x))).reshape(-1)
        n = self.n
        names, _ = self._onames
        out = {k: o[i * n:(i + 1) * n].copy() for i, k in enumerate(names)}
        b = self._o_X
        out["X"] = o[b:b + 6].copy()
        out["twist"] = o[b + 6:b + 12].copy()
        out["a_com"] = o[b + 12:b + 15].copy()
        for j, k in enumerate(self.env.sig_names):
            out[k] = np.array(o[self._o_sig + j])
        if self.imperfections is not None:
            out["p_s"] = o[self._o_sig + len(self.env.sig_names):].copy()
        # measure, truth and the discrete update evaluate the same state: evaluate once
        self._cache = (np.array(x, copy=True), np.array(uu, copy=True), out)
        return out

    # -- Plant interface ------------------------------------------------------------------
    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        xp = self.base.initial_state(rng)
        return np.concatenate([xp, self.env.initial_state(), self.env.initial_discrete()])

    def advance(self, x, u, w):
        u = np.asarray(u, dtype=float)
        self._u_last = u
        xc = x[: self.npx + self.env.nx]
        d = self._d(x)
        xn = np.asarray(self._step(xc, u, np.asarray(w, dtype=float), d)).reshape(-1)
        if self.env.nd:
            o = self.outputs(np.concatenate([xn, d]), u)
            dn = self.env.discrete_update(d, u[self.n:], {k: float(o[k]) for k in self.env.sig_names})
            return np.concatenate([xn, dn])
        return xn

    def truth(self, x):
        o = dict(self.outputs(x))
        xe = self.split(x)[1]
        for i, k in enumerate(self.env.x_names):
            o[k] = np.array(xe[i])
        if self.env.nd:
            o["latched"] = np.array(self.split(x)[2][0])
        return o

    def check(self, x):
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        q = self.outputs(x)["q"]
        lo = np.where(q < self.q_min_m)[0]
        hi = np.where(q > self.q_max_m)[0]
        if lo.size:
            return f"leg {lo[0] + 1} hit its retracted end stop (q = {q[lo[0]]:.4f} m)"
        if hi.size:
            return f"leg {hi[0] + 1} hit its extended end stop (q = {q[hi[0]]:.4f} m)"
        return None

    # -- sensor helpers -------------------------------------------------------------------
    def _sensor_calibration(self, channels) -> None:
        """Per-channel span and offset errors of the measured (low-passed) channels.

        ``channels``: ``(kind, count)`` in measurement order; ``"q"``, ``"P1"``,
        ``"P2"``, ``"Fleg"`` take the platform plant's draws of those leg channels
        (its layout ``[q, P1, P2, F]``, load cells on); ``"length"`` / ``"force"`` are
        environment sensors, drawn (span, then offset, per entry of ``channels``) from
        the stream ``[mismatch_seed, 15, 2]`` with the ``q_*`` / ``f_*`` levels;
        ``"none"`` is left exact. Without imperfections nothing is applied.
        """
        self._calibrated = self.imperfections is not None
        if not self._calibrated:
            return
        lv = self.imperfections.levels
        n = self.n
        brep = self.base.mismatch_report["imperfections"]
        bg, bo = np.asarray(brep["sensor_gain"], dtype=float), np.asarray(brep["sensor_offset"], dtype=float)
        leg = {"q": slice(0, n), "P1": slice(n, 2 * n), "P2": slice(2 * n, 3 * n), "Fleg": slice(3 * n, 4 * n)}
        extra = {"length": (lv.q_scale_sd, lv.q_offset_sd_m), "force": (lv.f_scale_sd, lv.f_offset_sd_N)}
        rng = np.random.default_rng([self.mismatch_seed, 15, 2])
        g, o = [], []
        for kind, k in channels:
            if kind in leg:
                g.append(bg[leg[kind]])
                o.append(bo[leg[kind]])
            elif kind in extra:
                sc, off = extra[kind]
                g.append(1.0 + sc * rng.standard_normal(k))
                o.append(off * rng.standard_normal(k))
            else:
                g.append(np.ones(k))
                o.append(np.zeros(k))
        self._s_gain, self._s_off = np.concatenate(g), np.concatenate(o)
        rep = dict(self.mismatch_report["imperfections"])
        rep["sensor_channels"] = [[kind, int(k)] for kind, k in channels]
        rep["sensor_gain"], rep["sensor_offset"] = self._s_gain.tolist(), self._s_off.tolist()
        self.mismatch_report = {**self.mismatch_report, "imperfections": rep}

    def _calibrate(self, raw: np.ndarray) -> np.ndarray:
        return self._s_gain * raw + self._s_off if self._calibrated else raw

    def _noisy(self, raw, sd, quant, rng):
        if not self.noise:
            return raw
        raw = raw + sd * rng.standard_normal(raw.size)
        qq = np.where(quant > 0, quant, 1.0)
        return np.where(quant > 0, np.round(raw / qq) * qq, raw)


class TestRigPlant(ContactPlant):
    r"""002 (a) train carriage-end test rig: platform + articulated link + 7th actuator.

    ``u = [legs (6), u7]``; ``y = [l (6) m, f (6) N, l7 m, f7 N, P1 (6), P2 (6) Pa]``
    (the layout of :func:`optctl.laws.compliant.parallel_force_law`). ``l`` are the leg
    lengths, ``f`` the load cells (rod force, positive pushes), ``l7`` the 7th piston
    displacement.

    The platform defaults to ``testrig6dof`` (``models/params/testrig6dof.toml``), the
    rig the ``[test_rig]`` section of ``environment.toml`` is sized for (full-scale
    link, 7th actuator mid-stroke of its 1.0 m cylinder). Any other platform is given
    as ``platform=`` (e.g. ``"zju6dof"``, the rig before issue 15) with an
    ``env_params`` whose ``[test_rig]`` fits it (link length, ``x7_mid_m`` inside its
    stroke): :func:`optctl.experiments.seed002a_test_rig.rig_environment` derives one.
    The 7th actuator is the first leg's cylinder of the true platform.
    """

    __test__ = False  # not a pytest class

    def __init__(self, env_params: dict[str, Any] | None = None, **kw) -> None:
        sec = (env_params or load_environment_params())["test_rig"]
        kw.setdefault("platform", "testrig6dof")

        def build(tp, cyls, X_init):
            from optctl.models.stewart import rotation_zyx

            R0 = np.asarray(rotation_zyx(*X_init[3:]))
            A0 = X_init[:3] + R0 @ np.asarray(sec["r_A_m"])
            return ArticulatedLink(sec, cyls[0], A0)

        super().__init__(build, **kw)
        n = self.n
        s = self.sens
        self.ny = 4 * n + 2
        sd = [s["q_noise_m"]] * n + [s["f_noise_N"]] * n + [s["q_noise_m"], s["f_noise_N"]] + [s["p_noise_Pa"]] * 2 * n
        qu = [s["q_quant_m"]] * n + [s["f_quant_N"]] * n + [s["q_quant_m"], s["f_quant_N"]] + [s["p_quant_Pa"]] * 2 * n
        self._sd = np.array(sd) if self.noise else np.zeros(self.ny)
        self._quant = np.array(qu) if self.noise else np.zeros(self.ny)
        self._alpha = math.exp(-2 * math.pi * s["f_lpf_Hz"] * self.dt_s)
        self._sensor_calibration([("q", n), ("Fleg", n), ("length", 1), ("force", 1), ("P1", n), ("P2", n)])

    def _raw(self, x):
        o = self.outputs(x)
        xe = self.split(x)[1]
        return self._calibrate(np.concatenate([o["q"], o["Fleg"], [xe[0], float(o["f7_N"])], o["P1"], o["P2"]]))

    def initial_sensor_state(self, x0):
        return self._raw(x0)

    def measure(self, x, s, rng):
        raw = self._noisy(self._raw(x), self._sd, self._quant, rng)
        y = self._alpha * s + (1 - self._alpha) * raw
        return y, y

    def check(self, x):
        why = super().check(x)
        if why:
            return why
        x7 = self.split(x)[1][0]
        if not 0.0 < x7 < self.env.cyl.stroke_m:
            return f"7th actuator hit its end stop (x7 = {x7:.4f} m)"
        return None


class DockingPlant(ContactPlant):
    r"""002 (c) auto-docking: platform + end-effector + moving target, force plate, vision.

    ``u = [legs (6), lock_cmd]``; ``y = [l (6), P1 (6), P2 (6), F (6) force plate,
    e_q (6) vision relative pose target − EE, latched]`` (the layout of
    :class:`optctl.sequencer.SequencedController`).

    Vision model: a frame every ``1/rate_Hz`` (a multiple of ``dt_s``), showing the
    relative pose ``latency_s`` old plus Gaussian noise, held until the next frame.
    The sensor state carries the delay line, so ``measure`` stays pure.
    """

    def __init__(self, env_params: dict[str, Any] | None = None, **kw) -> None:
        ep = env_params or load_environment_params()
        sec = ep["docking"]

        def build(tp, cyls, X_init):
            from optctl.models.stewart import rotation_zyx

            R0 = np.asarray(rotation_zyx(*X_init[3:]))
            return DockingTarget(sec, X_init[:3] + R0 @ np.asarray(sec["r_E_m"]))

        super().__init__(build, **kw)
        n = self.n
        s = self.sens
        vis = ep["vision"]
        fp = ep["force_plate"]
        self.m_E = float(sec["m_E_kg"])
        self.frame_every = int(round(1.0 / (vis["rate_Hz"] * self.dt_s)))
        self.delay = int(round(vis["latency_s"] / self.dt_s))
        if self.frame_every < 1 or abs(self.frame_every * self.dt_s * vis["rate_Hz"] - 1) > 1e-9:
            raise ValueError("vision rate_Hz must divide the control rate")
        self.vis_sd = np.array([*vis["noise_m"], vis["noise_rad"], vis["noise_rad"], vis["noise_rad"]])
        if not self.noise:
            self.vis_sd[:] = 0.0
        self.ny = 3 * n + 6 + 6 + 1
        self.n_filt = 3 * n + 6  # low-passed channels (legs, pressures, plate)
        sd = [s["q_noise_m"]] * n + [s["p_noise_Pa"]] * 2 * n + [fp["noise_N"]] * 3 + [fp["noise_Nm"]] * 3
        qu = [s["q_quant_m"]] * n + [s["p_quant_Pa"]] * 2 * n + [fp["quant_N"]] * 6
        self._sd = np.array(sd) if self.noise else np.zeros(self.n_filt)
        self._quant = np.array(qu) if self.noise else np.zeros(self.n_filt)
        a_leg = math.exp(-2 * math.pi * s["f_lpf_Hz"] * self.dt_s)
        a_fp = math.exp(-2 * math.pi * fp["lpf_Hz"] * self.dt_s)
        self._alpha = np.array([a_leg] * 3 * n + [a_fp] * 6)
        self._sensor_calibration([("q", n), ("P1", n), ("P2", n), ("force", 3), ("none", 3)])

    def relative_pose(self, o: dict[str, np.ndarray]) -> np.ndarray:
        """True relative pose target − EE: translation and (target attitude 0) − EE attitude."""
        return np.array([float(o["e_x_m"]), float(o["e_y_m"]), float(o["e_z_m"]), *(-o["X"][3:6])])

    def _raw(self, o):
        f = np.array([float(o["fc_x_N"]), float(o["fc_y_N"]), float(o["fc_z_N"])])
        plate = np.concatenate([-f + self.m_E * o["a_com"], np.zeros(3)])
        return self._calibrate(np.concatenate([o["q"], o["P1"], o["P2"], plate]))

    # sensor state: [filtered (n_filt), held vision (6), frame counter, delay line ((delay+1) x 6)]
    def initial_sensor_state(self, x0):
        o = self.outputs(x0)
        e = self.relative_pose(o)
        return np.concatenate([self._raw(o), e, [0.0], np.tile(e, self.delay + 1)])

    def measure(self, x, s, rng):
        o = self.outputs(x)
        nf = self.n_filt
        raw = self._noisy(self._raw(o), self._sd, self._quant, rng)
        filt = self._alpha * s[:nf] + (1 - self._alpha) * raw
        held = s[nf:nf + 6]
        k = int(s[nf + 6])
        line = s[nf + 7:].reshape(self.delay + 1, 6)
        line = np.vstack([line[1:], self.relative_pose(o)])  # newest last
        if k % self.frame_every == 0:
            held = line[0] + self.vis_sd * rng.standard_normal(6)
        latched = float(self.split(x)[2][0])
        y = np.concatenate([filt, held, [latched]])
        s_next = np.concatenate([filt, held, [float((k + 1) % self.frame_every)], line.ravel()])
        return y, s_next
