r"""The realistic 6-DOF hydraulic platform plant (one compiled call per control period).

Plant = rigid moving body (Newton–Euler, quaternion state, :mod:`optctl.models.stewart`)
+ one valve-controlled cylinder per leg (:mod:`optctl.models.hydraulics`): chamber
pressure dynamics with the orifice law on both branches, leakage, position-dependent
volumes, air-release bulk modulus (cavitation floor), a second-order servo-valve spool
with rate and stroke limits, valve null bias, and seal friction. The piston
displacement is :math:`x_{L,i} = q_i - q_{min}`. Each leg pushes the platform with
:math:`F_i = A_1 P_{1,i} - A_2 P_{2,i} - F_{f,i}(\dot q_i)`.

State (``nx = 13 + 4 n``): ``[r_c(3), quat(4), v_c(3), omega_b(3), P1(n), P2(n), xv(n), vv(n)]``.

Integration: fixed-step RK4 at ``plant_rate_hz`` (default 5 kHz, 10 substeps per 2 ms
control period) with the valve command held (zero-order hold). Why 5 kHz: the fastest
modes are the valve spool (:math:`\omega_v = 628` rad/s, :math:`\zeta = 0.7`) and the
hydraulic leg modes (~45 Hz at mid-stroke, ~120 Hz near the stroke ends where a
chamber's volume is small); RK4's stability limit is :math:`|\lambda| h < 2.8`, and at
:math:`h = 0.2` ms the fastest eigenvalue (~1.5e3 rad/s near the ends) gives
:math:`|\lambda| h \approx 0.3`, an accuracy margin of ~10 (checked in
``tests/test_hydraulic_platform.py`` against a 20 kHz reference). The whole period —
10 RK4 steps and the quaternion renormalisation — is one CasADi function compiled to C
(``mapaccum`` keeps the generated code small), cached by content hash.

Sensors (what a controller sees): leg lengths, chamber pressures, optionally load-cell
leg forces; each with Gaussian noise, quantisation and a first-order low-pass at the
control rate (the seeds low-pass filter all measured signals). Parameter mismatch
(``mismatch=True``) perturbs the plant against the design parameter file: valve flow
gains per leg, bulk modulus, friction, leakage and payload mass; the perturbation is
drawn from ``mismatch_seed`` and recorded in :attr:`HydraulicPlatformPlant.mismatch_report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import casadi as ca
import numpy as np

from optctl.codegen.build import compile_function
from optctl.models import hydraulics as hy
from optctl.models import imperfections as im
from optctl.exceptions import ConfigError
from optctl.models.config import validate
from optctl.models.stewart import PLATFORM_SCHEMA, Platform, composite_body, load_platform, quat_to_rot
from optctl.sim.loop import Plant

__all__ = ["MismatchSpec", "HydraulicPlatformPlant", "PlantImperfections", "build_plant_functions", "platform_rates",
           "rk4_period_function", "true_platform", "imperfect_command_path", "THETA_CYLINDER_FIELDS", "plant_theta",
           "theta_size"]

#: Cylinder fields that a *parametric* plant takes as numeric inputs (``theta``, see
#: :func:`plant_theta`): every number of the leg equations except those that decide
#: their form (``p_knee_Pa == 0`` switches air release off, ``u_max`` is also the DAC
#: range of the imperfect command path, ``symmetric`` is a flag).
THETA_CYLINDER_FIELDS = ("A1_m2", "A2_m2", "stroke_m", "V10_m3", "V20_m3", "Ct_m3_per_s_Pa", "beta_e_Pa",
                         "p_supply_Pa", "p_return_Pa", "kq", "dp_reg_Pa", "F_coulomb_N", "b_viscous_Ns_per_m",
                         "v_coulomb_m_s", "omega_v_rad_s", "zeta_v", "v_spool_max_per_s")


def theta_size(n: int) -> int:
    """Length of a parametric plant's ``theta`` for ``n`` legs (:func:`plant_theta`)."""
    return Platform.NE_BODY_SIZE + (len(THETA_CYLINDER_FIELDS) + 1) * n


def plant_theta(platform: Platform, cylinders: Sequence[hy.CylinderParams], u_bias: np.ndarray) -> np.ndarray:
    r"""The physical numbers of a plant as one vector ``theta`` (parametric plants).

    ``theta = [body (22: m_kg, c_m, I_c_kgm2, inv I_c_kgm2; Platform.ne_body_vector),
    leg 1 .. n cylinder fields (THETA_CYLINDER_FIELDS each), u_bias (n)]``. A plant
    built with ``parametric=True`` reads these at run time instead of holding them as
    constants of its generated code, so every plant of one structure (joint geometry,
    leg count, rates, imperfection levels and draws, sensors) shares one compiled
    object: the payload, bulk modulus, valve flow gain, friction, ... of a campaign's
    samples are just different inputs.
    """
    legs = [[float(getattr(c, f)) for f in THETA_CYLINDER_FIELDS] for c in cylinders]
    return np.concatenate([platform.ne_body_vector(), np.asarray(legs, dtype=float).reshape(-1),
                           np.asarray(u_bias, dtype=float).reshape(-1)])


def _split_theta(theta, n: int):
    """``(body, symbolic cylinders, u_bias)`` views of a symbolic ``theta`` (:func:`plant_theta`)."""
    nb, nf = Platform.NE_BODY_SIZE, len(THETA_CYLINDER_FIELDS)
    body = theta[:nb]
    legs = [theta[nb + i * nf: nb + (i + 1) * nf] for i in range(n)]
    return body, legs, theta[nb + n * nf: nb + n * nf + n]


def _symbolic_cylinders(cylinders: Sequence[hy.CylinderParams], legs) -> list[hy.CylinderParams]:
    return [c.with_(**{f: th[k] for k, f in enumerate(THETA_CYLINDER_FIELDS)}) for c, th in zip(cylinders, legs)]


@dataclass(frozen=True)
class PlantImperfections:
    """The hardware imperfections of one plant: the levels (``[imperfections]``,
    :class:`optctl.models.imperfections.Imperfections`) and this plant's per-valve draws.

    With it the plant state grows by ``2 + 2n`` entries after the ``13 + 4n`` of the
    ideal plant: ``[p_s, t]`` (supply pressure [Pa] and time [s], integrated with the
    rest) and the discrete ``[u_delayed (n), u_play (n)]`` (the command waiting one
    sample, the output of the valve's hysteresis play operator).
    """

    levels: im.Imperfections
    draws: im.LegImperfections

    @staticmethod
    def extra_states(n: int) -> int:
        return 2 + 2 * n


@dataclass(frozen=True)
class MismatchSpec:
    """How the simulated plant differs from the design parameter file.

    Each ``*_sd`` is the standard deviation of a per-leg relative perturbation; the
    ``*_scale`` entries are deterministic biases (what real rigs show: entrained air
    lowers the bulk modulus, seals wear, payloads are not what the file says).
    """

    kq_sd: float = 0.05  # valve flow gain spread between legs [-]
    beta_scale: float = 0.85  # effective bulk modulus vs file [-]
    friction_scale: float = 1.3  # Coulomb and viscous friction vs file [-]
    friction_sd: float = 0.2  # spread between legs [-]
    leakage_scale: float = 2.0  # internal leakage vs file [-]
    payload_scale: float = 1.1  # payload mass vs file [-]
    omega_v_sd: float = 0.1  # valve bandwidth spread [-]
    null_bias_sd: float = 0.0  # valve null bias [normalised command]


def platform_rates(
    platform: Platform,
    cylinders: Sequence[hy.CylinderParams],
    u_bias: np.ndarray,
    xp,
    u_legs,
    w_total,
    faults=None,
    imperfections: "PlantImperfections | None" = None,
    body=None,
) -> tuple[ca.SX, dict[str, ca.SX]]:
    r"""State derivative of the platform + legs and the signals it is built from.

    The one place the leg equations are assembled (the contact plants reuse it):
    per leg the pressure rates, fluid force, friction and spool dynamics of
    :mod:`optctl.models.hydraulics`; the legs push the Newton–Euler body with
    :math:`F_i = F_{p,i} - F_{f,i}`, plus the external wrench ``w_total``.

    ``faults`` (optional, ``1 + 2n`` symbols) makes plant
    faults inputs of the physics (:mod:`optctl.sim.faults`): ``[supply_scale,
    spool_free (n), bypass_Ct (n)]`` — the supply pressure is ``supply_scale *
    p_supply_Pa`` on every metering land; a leg with ``spool_free = 0`` has a jammed
    spool (its rates are zero, the opening stays where it is); ``bypass_Ct``
    [m^3/(s Pa)] adds a cross-port leak (piston-seal blow-by, an open bypass) to the
    internal leakage. ``faults = None`` builds exactly the fault-free equations.

    ``imperfections`` (optional, :class:`PlantImperfections`): ``xp`` then holds two
    more states ``[p_s, t]`` (supply pressure, time) and the legs get the
    imperfections of :mod:`optctl.models.imperfections` (shaped valve opening,
    Stribeck friction, null bias with slow drift, pump + accumulator supply); ``None``
    builds exactly the ideal equations.

    ``body`` (optional, 22 symbols, :meth:`Platform.ne_body_vector`): the rigid body
    as an input (:meth:`Platform.ne_body_functions`) instead of ``platform``'s
    constants; ``cylinders`` and ``u_bias`` may then hold symbols too (a parametric
    plant, :func:`plant_theta`). ``None`` builds exactly the constant-body equations.

    Returns
    -------
    xp_dot : SX (13 + 4n, + 2 with imperfections)
    signals : dict with ``q, qd, Fp, Fleg, P1, P2, xv, sdot`` (+ ``p_s``)
    """
    n = platform.n
    s = xp[:13]
    P1, P2, xv, vv = (xp[13 + k * n : 13 + (k + 1) * n] for k in range(4))
    if body is None:
        ne_legs, ne_rates = platform.ne_legs, platform.ne_rates
    else:
        rates_b, legs_b, _ = platform.ne_body_functions()
        ne_legs, ne_rates = (lambda s_: legs_b(s_, body)), (lambda s_, F_, w_: rates_b(s_, F_, w_, body))
    q, qd, _ = ne_legs(s)
    qmin = platform.params.q_min_m
    Fp, Ff, dP1, dP2, dxv, dvv = ([] for _ in range(6))
    imp = None if imperfections is None else imperfections.levels
    if imp is not None:
        dr = imperfections.draws
        ps, tt = xp[13 + 4 * n], xp[14 + 4 * n]
        Q_supply = 0.0
    for i, c in enumerate(cylinders):
        cf = c
        if imp is not None and imp.supply_dynamics:
            cf = cf.with_(p_supply_Pa=ps)
        if faults is not None:
            cf = cf.with_(p_supply_Pa=cf.p_supply_Pa * faults[0], Ct_m3_per_s_Pa=c.Ct_m3_per_s_Pa + faults[1 + n + i])
        op = hy.spool_opening(xv[i])
        bias = u_bias[i] if isinstance(u_bias, (ca.SX, ca.MX)) else float(u_bias[i])
        if imp is not None:
            op = im.shaped_opening(op, imp.spool_overlap, float(dr.asymmetry[i]), imp.flow_gain_nonlinearity)
            Q1, Q2 = hy.orifice_flows(op, P1[i], P2[i], cf)
            Q_supply = Q_supply + ca.if_else(op >= 0, Q1, -Q2)  # drawn from the supply
            bias = bias + float(dr.null_bias[i])
            if dr.drift_amplitude[i] > 0:
                bias = bias + float(dr.drift_amplitude[i]) * ca.sin(float(dr.drift_omega_rad_s[i]) * tt
                                                                    + float(dr.drift_phase_rad[i]))
        a, b = hy.pressure_rates(q[i] - qmin, qd[i], P1[i], P2[i], op, cf, air_release=True)
        dP1.append(a)
        dP2.append(b)
        Fp.append(hy.fluid_force(P1[i], P2[i], c))
        if imp is None:
            Ff.append(hy.friction_force(qd[i], c))
        else:
            Ff.append(im.stribeck_friction(qd[i], c.F_coulomb_N, c.b_viscous_Ns_per_m, c.v_coulomb_m_s,
                                           imp.friction_breakaway_ratio, imp.stribeck_velocity_m_s))
        e, f = hy.valve_rates(xv[i], vv[i], u_legs[i] + bias, c)
        if faults is not None:
            e, f = faults[1 + i] * e, faults[1 + i] * f
        dxv.append(e)
        dvv.append(f)
    Fp_v, Ff_v = ca.vertcat(*Fp), ca.vertcat(*Ff)
    Fleg = Fp_v - Ff_v
    sdot = ne_rates(s, Fleg, w_total)
    xp_dot = ca.vertcat(sdot, *dP1, *dP2, *dxv, *dvv)
    sig = {"q": q, "qd": qd, "Fp": Fp_v, "Fleg": Fleg, "P1": P1, "P2": P2, "xv": xv, "sdot": sdot}
    if imp is not None:
        if imp.supply_dynamics:
            # gas accumulator: beta_acc / V_acc = kappa p_s / V_gas; pump flow-limited and compensated
            pN = cylinders[0].p_supply_Pa
            V_gas = imp.accumulator_gas_V_m3 * (pN / ca.fmax(ps, 1e5)) ** (1.0 / imp.gas_kappa)  # isentropic
            dps = imp.gas_kappa * ps / V_gas * (im.pump_flow(ps, tt, pN, imp) - Q_supply)
        else:
            dps = ca.SX(0.0)
        xp_dot = ca.vertcat(xp_dot, dps, 1.0)
        sig["p_s"] = ps
    return xp_dot, sig


def rk4_period_function(ode: ca.Function, dt_s: float, n_sub: int, name: str) -> ca.Function:
    """``n_sub`` RK4 steps of ``ode(x, *held)`` over ``dt_s`` as one function (mapaccum).

    The first input of ``ode`` is the state (platform first: its quaternion at
    ``x[3:7]`` is renormalised at the end of the period); the others are held
    (zero-order hold) over the period.
    """
    h = dt_s / n_sub
    xs = ode.sx_in()
    x, held = xs[0], xs[1:]
    k1 = ode(x, *held)
    k2 = ode(x + h / 2 * k1, *held)
    k3 = ode(x + h / 2 * k2, *held)
    k4 = ode(x + h * k3, *held)
    rk4 = ca.Function(f"{name}_rk4", xs, [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)], {"cse": True})
    xm = ca.MX.sym("x", x.shape[0])
    hm = [ca.MX.sym(ode.name_in(i + 1), ode.size1_in(i + 1)) for i in range(len(held))]
    cat = ca.vertcat(*hm)
    sizes = np.cumsum([0] + [ode.size1_in(i + 1) for i in range(len(held))])
    hs = ca.MX.sym("held", cat.shape[0])
    acc = ca.Function(f"{name}_acc", [xm, hs], [rk4(xm, *[hs[sizes[i]:sizes[i + 1]] for i in range(len(held))])])
    multi = acc.mapaccum(f"{name}_multi", n_sub)
    xe = multi(xm, ca.repmat(cat, 1, n_sub))[:, -1]
    qn = xe[3:7] / ca.norm_2(xe[3:7])
    x_next = ca.vertcat(xe[:3], qn, xe[7:])
    names = ["x"] + [ode.name_in(i + 1) for i in range(len(held))]
    return ca.Function(f"{name}_step", [xm, *hm], [x_next], names, ["x_next"])


def build_plant_functions(
    platform: Platform,
    cylinders: Sequence[hy.CylinderParams],
    u_bias: np.ndarray,
    dt_s: float,
    n_sub: int,
    name: str = "hpp",
    fault_inputs: bool = False,
    imperfections: PlantImperfections | None = None,
    parametric: bool = False,
) -> tuple[ca.Function, ca.Function]:
    """The plant's period map ``(x, u, w) -> x_next`` and output map ``x -> y_true``.

    Output map rows: ``q, qd, qdd, P1, P2, Fp, Fleg, xv`` (each n), then pose X (6),
    twist t (6) and platform acceleration (origin linear, angular; base frame) (6).

    With ``fault_inputs`` the period map is ``(x, u, w, f) -> x_next`` with the
    plant-fault vector ``f`` (``1 + 2n``, held over the period; see
    :func:`platform_rates` and :mod:`optctl.sim.faults`); ``f = [1, 1...1, 0...0]``
    is the healthy plant. Without it (default) nothing changes.

    With ``imperfections`` the state is ``[ideal (13 + 4n), p_s, t, u_delayed (n),
    u_play (n)]`` (:class:`PlantImperfections`) and, per period, the command passes
    the computation delay, the DAC (saturation, quantisation) and the hysteresis
    play operator before it is held over the RK4 substeps; the output map then has
    one more row, the supply pressure ``p_s`` [Pa].

    With ``parametric`` both maps take one more, last input ``theta``
    (:func:`plant_theta` of ``platform``, ``cylinders``, ``u_bias``): the rigid body,
    the cylinder numbers and the valve null biases are read from it instead of being
    constants of the graph; the values in ``cylinders`` / ``u_bias`` / the body of
    ``platform`` are then unused (only the structure is). Same equations, same
    operations: the result equals the constant form's to rounding.
    """
    n = platform.n
    th = ca.SX.sym("theta", theta_size(n)) if parametric else None
    if th is None:
        body, cyl, ub = None, cylinders, u_bias
    else:
        body, legs, ub = _split_theta(th, n)
        cyl = _symbolic_cylinders(cylinders, legs)
    if imperfections is not None:
        return _build_imperfect_functions(platform, cyl, ub, dt_s, n_sub, name, fault_inputs, imperfections, th, body)
    nx = 13 + 4 * n
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", n)
    w = ca.SX.sym("w", 6)
    held, names = [u, w], ["x", "u", "w"]
    fz = None
    if fault_inputs:
        fz = ca.SX.sym("f", 1 + 2 * n)
        held.append(fz)
        names.append("f")
    if th is not None:
        held.append(th)
        names.append("theta")
    xdot, sig = platform_rates(platform, cyl, ub, x, u, w, faults=fz, body=body)
    ode = ca.Function(f"{name}_ode", [x, *held], [xdot], names, ["xdot"], {"cse": True})
    step = rk4_period_function(ode, dt_s, n_sub, name)
    y = _output_rows(platform, x[:13], sig, body)
    oi, on = ([x, u, w], ["x", "u", "w"]) if th is None else ([x, u, w, th], ["x", "u", "w", "theta"])
    out = ca.Function(f"{name}_out", oi, [y], on, ["y"])
    return step, out


def _output_rows(platform: Platform, s, sig, body=None) -> ca.SX:
    qd, sdot = sig["qd"], sig["sdot"]
    qdd = ca.jtimes(qd, s, sdot)
    if body is None:
        X, tw = platform.ne_pose(s)
        c = ca.DM(platform.params.c_m)
    else:
        X, tw = platform.ne_body_functions()[2](s, body)
        c = body[1:4]
    # platform acceleration (what the accelerometers see): origin and angular, base frame
    Rq = quat_to_rot(s[3:7])
    rc_o = Rq @ c
    om = Rq @ s[10:13]
    alpha = Rq @ sdot[10:13]
    a_o = sdot[7:10] - ca.cross(alpha, rc_o) - ca.cross(om, ca.cross(om, rc_o))
    return ca.vertcat(sig["q"], qd, qdd, sig["P1"], sig["P2"], sig["Fp"], sig["Fleg"], sig["xv"], X, tw, a_o, alpha)


def imperfect_command_path(imp: im.Imperfections, u_max: float, u_delayed, u_play, u):
    r"""The discrete valve command path of an imperfect plant, once per control period.

    With computation delay :math:`d` (``computation_delay_samples``, 0 or 1) the
    command reaching the DAC is :math:`u_{k-d}`; the DAC saturates and quantises it
    (:func:`optctl.models.imperfections.dac` over :math:`[-u_{max}, u_{max}]`), and the
    valve's hysteresis play operator of width ``valve_hysteresis`` acts on the result:

    .. math::

        u_{play,k+1} = \operatorname{play}\bigl(u_{play,k},\,
                       \operatorname{DAC}(u_{k-d})\bigr),

    which is the command held over the RK4 substeps of the period.

    Parameters
    ----------
    imp : Imperfections
        The levels.
    u_max : float
        Valve command range (the DAC range) [normalised command].
    u_delayed, u_play : (n,) symbols
        The states ``u_delayed`` (the command waiting one sample) and ``u_play`` (the
        play operator's output).
    u : (n,) symbols
        The controller's command of this period.

    Returns
    -------
    u_held : (n,)
        The command held over this period (also the next ``u_play``).
    u_delayed_next : (n,)
        The next ``u_delayed`` (``u`` with the delay, else unchanged).

    Shared by :func:`build_plant_functions` and the contact plants
    (:func:`optctl.sim.contact_plant.build_contact_functions`).
    """
    u_cmd = u_delayed if imp.computation_delay_samples else u
    u_dac = im.dac(u_cmd, u_max, imp.dac_bits, imp.amp_saturation)
    up_next = im.play_operator(u_play, u_dac, imp.valve_hysteresis)
    return up_next, (u if imp.computation_delay_samples else u_delayed)


def _build_imperfect_functions(platform, cylinders, u_bias, dt_s, n_sub, name, fault_inputs, pim, th=None,
                               body=None):
    """:func:`build_plant_functions` with :class:`PlantImperfections` (see there; ``th``,
    ``body``: the symbolic ``theta`` of a parametric plant and its body part)."""
    n = platform.n
    imp = pim.levels
    nc = 13 + 4 * n + 2
    xc = ca.SX.sym("x", nc)
    uh = ca.SX.sym("u", n)
    w = ca.SX.sym("w", 6)
    held = [uh, w]
    names = ["x", "u", "w"]
    fz = None
    if fault_inputs:
        fz = ca.SX.sym("f", 1 + 2 * n)
        held.append(fz)
        names.append("f")
    if th is not None:
        held.append(th)
        names.append("theta")
    xdot, sig = platform_rates(platform, cylinders, u_bias, xc, uh, w, faults=fz, imperfections=pim, body=body)
    ode = ca.Function(f"{name}_ode", [xc, *held], [xdot], names, ["xdot"], {"cse": True})
    cstep = rk4_period_function(ode, dt_s, n_sub, name)
    # the discrete command path, once per period
    x = ca.MX.sym("x", nc + 2 * n)
    u = ca.MX.sym("u", n)
    wm = ca.MX.sym("w", 6)
    ins = [x, u, wm]
    if fault_inputs:
        fm = ca.MX.sym("f", 1 + 2 * n)
        ins.append(fm)
    if th is not None:
        ins.append(ca.MX.sym("theta", th.shape[0]))
    ud, up = x[nc:nc + n], x[nc + n:]
    up_next, ud_next = imperfect_command_path(imp, cylinders[0].u_max, ud, up, u)
    xc_next = cstep(x[:nc], up_next, *ins[2:])
    x_next = ca.vertcat(xc_next, ud_next, up_next)
    step = ca.Function(f"{name}_step", ins, [x_next], names, ["x_next"])
    # output map: the signals at x, with the spool command held in x
    xs = ca.SX.sym("x", nc + 2 * n)
    us = ca.SX.sym("u", n)
    ws = ca.SX.sym("w", 6)
    _, sig = platform_rates(platform, cylinders, u_bias, xs[:nc], xs[nc + n:], ws, imperfections=pim, body=body)
    y = ca.vertcat(_output_rows(platform, xs[:13], sig, body), sig["p_s"])
    oi, on = ([xs, us, ws], ["x", "u", "w"]) if th is None else ([xs, us, ws, th], ["x", "u", "w", "theta"])
    out = ca.Function(f"{name}_out", oi, [y], on, ["y"])
    return step, out


class HydraulicPlatformPlant(Plant):
    """6-DOF (n-leg) hydraulic platform plant with sensors, for :func:`optctl.sim.simulate`.

    Parameters
    ----------
    platform : str or Platform
        Design parameter file name/path, or a built :class:`Platform` (the *design*
        model; the plant is derived from it, perturbed if ``mismatch``).
    dt_s : float
        Control period [s] (500 Hz default, as the seeds).
    plant_rate_hz : float
        RK4 rate [Hz]; must be an integer multiple of the control rate.
    mismatch : bool or MismatchSpec
        Perturb the plant against the design file (``True`` = default spec).
    mismatch_seed : int
        Seed of the perturbation draw (kept apart from the sensor-noise seed so all
        controllers of an experiment see the same plant).
    load_cells : bool
        Add per-leg load-cell forces to the measurement.
    payload_kg, payload_com_m : optional
        Payload mass and COM (platform frame) of the *true* plant.
    X_init : (6,) optional
        Initial pose (at rest, pressures at static equilibrium).
    noise : bool
        Sensor noise and quantisation on (off only for tests of the loop itself).
    accelerometers : bool
        Add the platform acceleration (origin linear, angular; base frame; 6 values)
        fused from the accelerometers to the measurement.
    joint_error_m : float
        Geometric model error: the true joint positions differ from the design file
        by independent N(0, joint_error_m^2) offsets per coordinate (drawn from
        ``mismatch_seed``), so the controller's kinematics are slightly wrong.
    imperfections : None, bool or Imperfections
        Hardware imperfections (:mod:`optctl.models.imperfections`): ``None`` (default)
        takes the design's ``[imperfections]`` section (on when ``enabled = true``);
        ``False`` the ideal plant whatever the file says; ``True`` the file's levels
        even when ``enabled = false``; an
        :class:`~optctl.models.imperfections.Imperfections` those levels. The
        per-valve and per-sensor draws come from ``mismatch_seed`` (a stream of its
        own: the mismatch draws are unchanged) and are recorded in
        :attr:`mismatch_report` under ``"imperfections"``.
    parametric : bool
        Build the period and output maps with the plant's physical numbers as an input
        (:func:`plant_theta`, held in :attr:`fused_theta`) instead of constants: plants
        that differ only in those numbers (payload, bulk modulus, valve flow gain,
        friction, leakage, null bias, ...) share one compiled plant and one compiled
        fused loop per law (a campaign compiles once, not once per sample). Equal to
        the constant form to rounding; ``False`` (default) is the constant form.
    u_bias : sequence of float, optional
        The valves' null biases [normalised command], one per leg, instead of the
        mismatch's draw (every other draw unchanged: the same random stream is
        consumed); recorded in ``mismatch_report`` (``u_bias``, ``u_bias_source``).
    """

    def __init__(
        self,
        platform: str | Platform = "zju6dof",
        *,
        dt_s: float = 0.002,
        plant_rate_hz: float = 5000.0,
        mismatch: bool | MismatchSpec = True,
        mismatch_seed: int = 0,
        load_cells: bool = False,
        payload_kg: float | None = None,
        payload_com_m: Sequence[float] | None = None,
        X_init: np.ndarray | None = None,
        noise: bool = True,
        compiled: bool = True,
        accelerometers: bool = False,
        joint_error_m: float = 0.0,
        imperfections: bool | im.Imperfections | None = None,
        parametric: bool = False,
        u_bias: Sequence[float] | None = None,
    ) -> None:
        design = load_platform(platform) if isinstance(platform, str) else platform
        self.design = design
        self.dt_s = float(dt_s)
        n_sub = plant_rate_hz * dt_s
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ValueError("plant_rate_hz * dt_s must be a positive integer")
        self.n_sub = int(round(n_sub))
        spec = MismatchSpec() if mismatch is True else (mismatch or None)
        rng = np.random.default_rng(mismatch_seed)
        self.true_platform, pay = true_platform(
            design, payload_kg, payload_com_m, 1.0 if spec is None else spec.payload_scale
        )
        n = design.n
        if joint_error_m > 0:
            from dataclasses import replace as _replace

            gp = np.random.default_rng([mismatch_seed, 7])
            tp = self.true_platform.params
            self.true_platform = Platform(
                _replace(tp, a=tp.a + joint_error_m * gp.standard_normal(tp.a.shape),
                         b=tp.b + joint_error_m * gp.standard_normal(tp.b.shape)),
                self.true_platform.cylinder,
            )
        self.n = n
        c0 = design.cylinder
        cyls = []
        u_bias_given = u_bias
        u_bias = np.zeros(n)
        report: dict[str, object] = {"payload_kg": pay}
        for i in range(n):
            if spec is None:
                cyls.append(c0)
                continue
            cyls.append(
                c0.with_(
                    kq=c0.kq * (1 + spec.kq_sd * rng.standard_normal()),
                    beta_e_Pa=c0.beta_e_Pa * spec.beta_scale,
                    F_coulomb_N=c0.F_coulomb_N * spec.friction_scale * max(0.2, 1 + spec.friction_sd * rng.standard_normal()),
                    b_viscous_Ns_per_m=c0.b_viscous_Ns_per_m * spec.friction_scale,
                    Ct_m3_per_s_Pa=c0.Ct_m3_per_s_Pa * spec.leakage_scale,
                    omega_v_rad_s=c0.omega_v_rad_s * max(0.3, 1 + spec.omega_v_sd * rng.standard_normal()),
                )
            )
            u_bias[i] = spec.null_bias_sd * rng.standard_normal()
        if spec is not None:
            report.update(
                kq_rel=[c.kq / c0.kq for c in cyls],
                F_coulomb_N=[c.F_coulomb_N for c in cyls],
                omega_v_rad_s=[c.omega_v_rad_s for c in cyls],
                beta_e_Pa=cyls[0].beta_e_Pa,
                u_bias=u_bias.tolist(),
            )
        if u_bias_given is not None:
            ub = np.asarray(u_bias_given, dtype=float).reshape(-1)
            if ub.size != n:
                raise ValueError(f"u_bias: {n} values expected, got {ub.size}")
            u_bias = ub.copy()
            report.update(u_bias=u_bias.tolist(), u_bias_source="given (u_bias=)")
        levels = _resolve_imperfections(design, imperfections)
        irng = np.random.default_rng([mismatch_seed, 15])
        self.imperfections: PlantImperfections | None = None
        if levels is not None:
            self.imperfections = PlantImperfections(levels, im.draw_leg_imperfections(levels, n, irng))
            joint_offsets = None
            if levels.joint_position_sd_m > 0:  # kinematic calibration error: true joint centres off the file
                jrng = np.random.default_rng([mismatch_seed, 15, 1])
                da = levels.joint_position_sd_m * jrng.standard_normal((n, 3))
                db = levels.joint_position_sd_m * jrng.standard_normal((n, 3))
                tp = self.true_platform.params
                self.true_platform = Platform(replace(tp, a=tp.a + da, b=tp.b + db), self.true_platform.cylinder)
                joint_offsets = {"base_joint_offsets_m": da.tolist(), "platform_joint_offsets_m": db.tolist()}
            if levels.line_V_m3 > 0:  # hose wall compliance: extra effective chamber volume
                cyls = [c.with_(V10_m3=c.V10_m3 + levels.line_V_m3 * c.beta_e_Pa / levels.line_beta_Pa,
                                V20_m3=c.V20_m3 + levels.line_V_m3 * c.beta_e_Pa / levels.line_beta_Pa)
                        for c in cyls]
            report["imperfections"] = {"levels": {k: getattr(levels, k) for k in levels.__dataclass_fields__},
                                       **self.imperfections.draws.to_dict(), **(joint_offsets or {})}
        self.cylinders = cyls
        self.u_bias = u_bias
        self.mismatch_report = report
        self.nu = n
        self.nw = 6
        self.load_cells = load_cells
        self.noise = noise
        self.X_init = design.X0.copy() if X_init is None else np.asarray(X_init, dtype=float)
        self.parametric = bool(parametric)
        #: ``theta`` of a parametric plant (:func:`plant_theta`; the input of its maps and
        #: of its fused period, :mod:`optctl.sim.fused`), ``None`` for the constant form.
        self.fused_theta: np.ndarray | None = None
        self.nx = 13 + 4 * n + (0 if self.imperfections is None else PlantImperfections.extra_states(n))
        if self.parametric:
            self.fused_theta = plant_theta(self.true_platform, cyls, u_bias)
            self._step_fp, self._out_fp = build_plant_functions(
                self.true_platform, cyls, u_bias, self.dt_s, self.n_sub, imperfections=self.imperfections,
                parametric=True)
            # the (x, u, w) maps of the plant interface (FMI export, ...): theta fixed to this plant's
            th = ca.DM(self.fused_theta)
            xm, um, wm = ca.MX.sym("x", self.nx), ca.MX.sym("u", n), ca.MX.sym("w", 6)
            self._step_f = ca.Function("hpp_step", [xm, um, wm], [self._step_fp(xm, um, wm, th)],
                                       ["x", "u", "w"], ["x_next"])
            self._out_f = ca.Function("hpp_out", [xm, um, wm], [self._out_fp(xm, um, wm, th)],
                                      ["x", "u", "w"], ["y"])
            if compiled:
                step_c, out_c = compile_function(self._step_fp), compile_function(self._out_fp)
            else:
                step_c = lambda *a: np.asarray(self._step_fp(*a)).reshape(-1)  # noqa: E731
                out_c = lambda *a: np.asarray(self._out_fp(*a)).reshape(-1)  # noqa: E731
            tv = self.fused_theta
            self._step = lambda x, u, w: step_c(x, u, w, tv)
            self._out = lambda x, u, w: out_c(x, u, w, tv)
        else:
            self._step_f, self._out_f = build_plant_functions(
                self.true_platform, cyls, u_bias, self.dt_s, self.n_sub, imperfections=self.imperfections
            )
            if compiled:
                self._step = compile_function(self._step_f)
                self._out = compile_function(self._out_f)
            else:
                self._step = lambda *a: np.asarray(self._step_f(*a)).reshape(-1)
                self._out = lambda *a: np.asarray(self._out_f(*a)).reshape(-1)
        sens = design.params.sensors
        self.accelerometers = accelerometers
        self._ny = 3 * n + (n if load_cells else 0) + (6 if accelerometers else 0)
        sd = [sens["q_noise_m"]] * n + [sens["p_noise_Pa"]] * 2 * n
        qu = [sens["q_quant_m"]] * n + [sens["p_quant_Pa"]] * 2 * n
        if load_cells:
            sd += [sens["f_noise_N"]] * n
            qu += [sens["f_quant_N"]] * n
        if accelerometers:
            sd += [sens["acc_noise_m_s2"]] * 6
            qu += [0.0] * 6
        self._sd = np.array(sd) if noise else np.zeros(self._ny)
        self._quant = np.array(qu) if noise else np.zeros(self._ny)
        # sensor calibration errors (imperfections): y = (1 + scale) raw + offset, per channel
        self._s_gain = np.ones(self._ny)
        self._s_off = np.zeros(self._ny)
        if levels is not None:
            off = [levels.q_offset_sd_m] * n + [levels.p_offset_sd_Pa] * 2 * n
            sc = [levels.q_scale_sd] * n + [levels.p_scale_sd] * 2 * n
            if load_cells:
                off += [levels.f_offset_sd_N] * n
                sc += [levels.f_scale_sd] * n
            off += [0.0] * (6 if accelerometers else 0)
            sc += [0.0] * (6 if accelerometers else 0)
            self._s_gain = 1.0 + np.array(sc) * irng.standard_normal(self._ny)
            self._s_off = np.array(off) * irng.standard_normal(self._ny)
            report["imperfections"]["sensor_gain"] = self._s_gain.tolist()
            report["imperfections"]["sensor_offset"] = self._s_off.tolist()
        self._calibrated = levels is not None
        self._inv_quant = np.where(self._quant > 0, 1.0 / np.where(self._quant > 0, self._quant, 1.0), 0.0)
        self._quant_safe = np.where(self._quant > 0, self._quant, 0.0)
        self._no_quant = (self._quant <= 0).astype(float)
        self._alpha = math.exp(-2 * math.pi * sens["f_lpf_Hz"] * self.dt_s)
        self.q_min_m = self.true_platform.params.q_min_m
        self.q_max_m = self.q_min_m + self.true_platform.params.stroke_m
        self._u_last = np.zeros(n)
        self._w_last = np.zeros(6)
        self._o_cache: tuple[np.ndarray, np.ndarray] | None = None

    # -- layout helpers ------------------------------------------------------------
    @property
    def ny(self) -> int:
        return self._ny

    def y_names(self) -> list[str]:
        n = self.n
        names = [f"q{i + 1}_m" for i in range(n)] + [f"P1_{i + 1}_Pa" for i in range(n)]
        names += [f"P2_{i + 1}_Pa" for i in range(n)]
        if self.load_cells:
            names += [f"F{i + 1}_N" for i in range(n)]
        if self.accelerometers:
            names += ["ax_m_s2", "ay_m_s2", "az_m_s2", "alpha_x_rad_s2", "alpha_y_rad_s2", "alpha_z_rad_s2"]
        return names

    # -- Plant interface -------------------------------------------------------------
    def initial_state(self, rng: np.random.Generator) -> np.ndarray:
        tp = self.true_platform
        s = tp.ne_state(self.X_init)
        F = tp.static_leg_forces(self.X_init)
        P = np.array([hy.equilibrium_pressures(Fi, c) for Fi, c in zip(F, self.cylinders)])
        x = np.concatenate([s, P[:, 0], P[:, 1], np.zeros(2 * self.n)])  # spool centred at rest
        if self.imperfections is None:
            return x
        # supply charged to its nominal pressure, t = 0, no command waiting, play output centred
        return np.concatenate([x, [self.cylinders[0].p_supply_Pa, 0.0], np.zeros(2 * self.n)])

    def _outputs(self, x: np.ndarray) -> np.ndarray:
        # measure, truth and check all read the same x: evaluate the output map once
        if self._o_cache is not None and self._o_cache[0] is x:
            return self._o_cache[1]
        o = np.asarray(self._out(x, self._u_last, self._w_last)).reshape(-1)
        self._o_cache = (x, o)
        return o

    def _y_rows(self) -> list[int]:
        """Rows of the output map that the sensors read, in measurement order."""
        n = self.n
        rows = list(range(0, n)) + list(range(3 * n, 5 * n))
        if self.load_cells:
            rows += list(range(6 * n, 7 * n))
        if self.accelerometers:
            rows += list(range(8 * n + 12, 8 * n + 18))
        return rows

    def _raw_y(self, o: np.ndarray) -> np.ndarray:
        r = o[self._y_rows()]
        return self._s_gain * r + self._s_off if self._calibrated else r

    def initial_sensor_state(self, x0: np.ndarray) -> np.ndarray:
        return self._raw_y(self._outputs(x0))

    # -- sensor model (shared by the Python loop and the fused C loop) ---------------
    @property
    def alpha(self) -> float:
        """Discrete first-order low-pass pole at the control rate."""
        return self._alpha

    @property
    def raw_noise_dim(self) -> int:
        return self._ny

    @property
    def noise_sd(self) -> np.ndarray:
        return self._sd

    def raw_measure(self, x: np.ndarray) -> np.ndarray:
        """Noise-free sensor signals at ``x``: lengths, pressures (, load cells)."""
        return self._raw_y(self._outputs(x))

    def quantise(self, v):
        """Round to the sensor resolution (``floor(v/q + 1/2) q``; identity where q = 0)."""
        fl = np.floor if isinstance(v, np.ndarray) else ca.floor
        return fl(v * self._inv_quant + 0.5) * self._quant_safe + v * self._no_quant

    def measure(self, x, s, rng):
        raw = self.raw_measure(x)
        if self.noise:
            raw = self.quantise(raw + self._sd * rng.standard_normal(raw.size))
        y = self._alpha * s + (1 - self._alpha) * raw
        return y, y

    def fused_period(self, law, delay: int = 0) -> ca.Function:
        """One control period (sensors, ``law``, plant) as a CasADi function; see :mod:`optctl.sim.fused`.

        A parametric plant's period takes a ninth input ``theta`` (:attr:`fused_theta`).
        """
        n, ny = self.n, self._ny
        xp = ca.MX.sym("xp", self.nx)
        s = ca.MX.sym("s", ny)
        c = ca.MX.sym("c", law.nx)
        yp = ca.MX.sym("yprev", ny)
        r = ca.MX.sym("r", law.nr)
        eps = ca.MX.sym("eps", ny)
        w = ca.MX.sym("w", 6)
        p = ca.MX.sym("p", law.np_)
        th = ca.MX.sym("theta", self.fused_theta.size) if self.parametric else None
        o = self._out_f(xp, ca.DM.zeros(n), w) if th is None else self._out_fp(xp, ca.DM.zeros(n), w, th)
        raw = o[self._y_rows()]
        if self._calibrated:
            raw = ca.DM(self._s_gain) * raw + ca.DM(self._s_off)
        if self.noise:
            meas = raw + ca.DM(self._sd) * eps
            meas = ca.floor(meas * ca.DM(self._inv_quant) + 0.5) * ca.DM(self._quant_safe) + meas * ca.DM(self._no_quant)
        else:
            meas = raw
        y = self._alpha * s + (1 - self._alpha) * meas
        y_ctrl = yp if delay else y
        u, c_next, st, dg = law.function(c, y_ctrl, r, p)
        x_next = self._step_f(xp, u, w) if th is None else self._step_fp(xp, u, w, th)
        ins, names = [xp, s, c, yp, r, eps, w, p], ["xp", "s", "c", "yprev", "r", "eps", "w", "p"]
        if th is not None:
            ins, names = ins + [th], names + ["theta"]
        return ca.Function(
            "fused_period", ins,
            [x_next, y, c_next, y, y, u, st, dg, o],
            names,
            ["xp_next", "s_next", "c_next", "yprev_next", "y", "u", "status", "diag", "truth"],
        )

    def truth_from_vector(self, O: np.ndarray) -> dict[str, np.ndarray]:
        """Split logged output vectors (N, no) into the :meth:`truth` dictionary."""
        n = self.n
        names = ("q", "qd", "qdd", "P1", "P2", "Fp", "Fleg", "xv")
        d = {k: O[:, i * n : (i + 1) * n] for i, k in enumerate(names)}
        d["X"] = O[:, 8 * n : 8 * n + 6]
        d["twist"] = O[:, 8 * n + 6 : 8 * n + 12]
        d["acc"] = O[:, 8 * n + 12 : 8 * n + 18]
        if self.imperfections is not None:
            d["p_s"] = O[:, 8 * n + 18]
        return d

    def check_vector(self, O: np.ndarray) -> tuple[int, str] | None:
        """First sample (column of ``O``, outputs × N) that left the envelope, and why."""
        q = O[: self.n, :]
        bad = ~np.all(np.isfinite(O), axis=0) | np.any(q < self.q_min_m, axis=0) | np.any(q > self.q_max_m, axis=0)
        if not bad.any():
            return None
        j = int(np.argmax(bad))
        col = O[:, j]
        if not np.all(np.isfinite(col)):
            return j, "non-finite plant state"
        qj = col[: self.n]
        lo = np.where(qj < self.q_min_m)[0]
        if lo.size:
            return j, f"leg {lo[0] + 1} hit its retracted end stop (q = {qj[lo[0]]:.4f} m)"
        hi = np.where(qj > self.q_max_m)[0]
        return j, f"leg {hi[0] + 1} hit its extended end stop (q = {qj[hi[0]]:.4f} m)"

    def advance(self, x, u, w):
        self._u_last = np.asarray(u, dtype=float)
        self._w_last = np.asarray(w, dtype=float)
        return np.asarray(self._step(x, self._u_last, self._w_last)).reshape(-1)

    def truth(self, x):
        o = self._outputs(x)
        n = self.n
        names = ("q", "qd", "qdd", "P1", "P2", "Fp", "Fleg", "xv")
        d = {k: o[i * n : (i + 1) * n].copy() for i, k in enumerate(names)}
        d["X"] = o[8 * n : 8 * n + 6].copy()
        d["twist"] = o[8 * n + 6 : 8 * n + 12].copy()
        d["acc"] = o[8 * n + 12 : 8 * n + 18].copy()
        if self.imperfections is not None:
            d["p_s"] = o[8 * n + 18 : 8 * n + 19].copy()
        return d

    def check(self, x):
        if not np.all(np.isfinite(x)):
            return "non-finite plant state"
        q = self._outputs(x)[: self.n]
        if q.min() >= self.q_min_m and q.max() <= self.q_max_m:
            return None
        lo = np.where(q < self.q_min_m)[0]
        hi = np.where(q > self.q_max_m)[0]
        if lo.size:
            return f"leg {lo[0] + 1} hit its retracted end stop (q = {q[lo[0]]:.4f} m)"
        if hi.size:
            return f"leg {hi[0] + 1} hit its extended end stop (q = {q[hi[0]]:.4f} m)"
        return None


def _resolve_imperfections(design: Platform, spec) -> im.Imperfections | None:
    """The imperfection levels of a plant built from ``design`` (see the ``imperfections`` keyword)."""
    if spec is False:
        return None
    if isinstance(spec, im.Imperfections):
        return spec
    if spec is not None and spec is not True:
        raise ConfigError(f"imperfections must be None, True, False or an Imperfections object, got {spec!r}")
    sec = (design.params.sections or {}).get("imperfections")
    if spec is True:
        return im.imperfections_from_sections({**(sec or {}), "enabled": True})
    return im.imperfections_from_sections(sec)


def true_platform(
    design: Platform,
    payload_kg: float | None = None,
    payload_com_m: Sequence[float] | None = None,
    payload_scale: float = 1.0,
) -> tuple[Platform, float]:
    """The plant's rigid body: the design object with its payload replaced, in memory.

    Derived from ``design`` itself (its joints, stroke, cylinder and the validated
    ``[body]`` section it was built from, ``design.params.sections``), never by
    re-reading a file: overrides made in memory are kept and a platform built in
    memory works. The payload mass is ``payload_kg`` (default: the design's) times
    ``payload_scale``; ``payload_com_m`` (platform frame) replaces the payload COM.

    Returns
    -------
    platform : Platform
        ``design`` itself when nothing changes, else a new model.
    payload_kg : float
        The true payload mass [kg].

    Raises
    ------
    ConfigError
        The payload must change but ``design`` was built from bare
        :class:`~optctl.models.stewart.PlatformParams` without its sections.
    """
    P = design.params
    sec = P.sections
    if sec is None:
        if payload_kg is None and payload_com_m is None and payload_scale == 1.0:
            return design, float("nan")
        raise ConfigError(
            f"{P.source}: the plant must change the payload but the design platform was built from "
            "PlatformParams without its sections: build it with optctl.Rig(...).platform() or "
            "load_platform(...), or use mismatch=MismatchSpec(payload_scale=1.0) and no payload_kg/payload_com_m"
        )
    body = dict(sec["body"])
    base = float(body["m_payload_kg"]) if payload_kg is None else float(payload_kg)
    body["m_payload_kg"] = base * float(payload_scale)
    if payload_com_m is not None:
        body["c_payload_m"] = [float(v) for v in payload_com_m]
    body = validate({"body": body}, {"body": PLATFORM_SCHEMA["body"]}, f"{P.source} (plant payload)")["body"]
    if body == sec["body"]:
        return design, body["m_payload_kg"]
    m, c, I = composite_body(body, P.b)
    tp = replace(P, m_kg=m, c_m=c, I_c_kgm2=I, sections={**sec, "body": body})
    return Platform(tp, design.cylinder), body["m_payload_kg"]
