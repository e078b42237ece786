r"""Environments a hydraulic platform touches (seed 002 (a) and (c)), symbolic.

Each environment is a small set of CasADi expressions the contact plant
(:mod:`optctl.sim.contact_plant`) evaluates **inside every RK4 stage**, from the
platform's pose and twist, so stiff contacts are integrated at the plant rate (5 kHz)
and not held over a control period. An environment provides

- ``nx`` continuous states (its own dynamics), ``nu`` extra inputs, ``nd`` discrete
  states (updated once per control period, e.g. a latch),
- :meth:`Environment.rates` ``(p_o, R, v_o, omega, xe, ue, d) -> (xe_dot, w, sig)``:
  state rates, the wrench ``w = [f; m]`` on the platform (force at the platform
  origin and moment, base frame, the ``w`` input of the Newton–Euler model) and
  named signals ``sig`` (true contact forces, angles) for sensors and metrics.

Three environments (parameters in ``models/params/environment.toml``):

:class:`SpringDamperConstraint` — a stiff spring–damper along chosen task directions
:math:`n_j` at a platform point :math:`P = p_o + R r_c`:

.. math::

    \delta_j = n_j^T (P - P_0), \qquad
    f = -\sum_j n_j \,\bigl(k_j \delta_j + c_j n_j^T \dot P\bigr)
    \quad (\text{unilateral: only while } \delta_j > 0 \text{, never pulling}).

:class:`ArticulatedLink` — the carriage-end test rig of 002 (a) (§II-A, Fig. 1): the
articulated equipment is a link of length :math:`L` with revolute joints at
:math:`A = p_o + R r_A` (carriage end on the platform) and :math:`B` (the second
carriage end, on slide guides along y, pushed by the 7th hydraulic actuator). A link
with a joint at each end carries only axial force (two-force member), modelled as a
very stiff spring–damper :math:`T = k (\ell - L) + c \dot\ell`, :math:`\ell = \|B - A\|`,
plus the revolute joints' constraint along their axis (x). The swing angle is
:math:`\theta = \operatorname{atan2}(y_A - y_B, z_B - z_A)`. The 7th actuator is the
same valve-controlled cylinder model as the legs (:mod:`optctl.models.hydraulics`)
driving the mass :math:`m_B` of the second carriage end against guide friction.

:class:`DockingTarget` — the auto-docking target of 002 (c) (§IV-A, Fig. 7): a target
on a 3-axis sliding table moving on prescribed, rounded triangle waves in y and z,
with a pin hole; the end-effector carries the guide pin. With relative position
:math:`e = p_T - E` (target minus end-effector point :math:`E = p_o + R r_E`) and pin
depth :math:`d = L_{pin} - e_x`:

- hole wall with a 45° lead-in chamfer: radial room
  :math:`r(d) = c_{lr} + \max(0, r_{ch} - d)`; radial misalignment
  :math:`\rho = \|e_{yz}\|`; wall penetration :math:`\delta_w = \rho - r(d)`; face
  penetration :math:`\delta_f = d`. The contact acts on the *smaller* penetration
  (minimum-distance rule), so a pin aligned within the chamfer is guided in and a
  misaligned pin hits the target face — the guide pins engage only when aligned
  within tolerance, with no hidden memory. In the chamfer the wall normal is at 45°
  (force components radial and axial).
- end-effector face against the target face: :math:`\delta = -e_x`.
- latch (discrete state): closes when commanded with :math:`|e_x| <` ``capture_x_m``
  and :math:`\rho <` ``capture_r_m``, opens when the command drops; while latched a
  3-axis spring–damper holds :math:`e = 0`.

Sign conventions: every force here is the force **on the platform** (end-effector);
the force plate reads the opposite (the force the end-effector exerts).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError
from optctl.models import hydraulics as hy
from optctl.models.config import Field, load_params

__all__ = [
    "ENVIRONMENT_SCHEMA",
    "load_environment_params",
    "Environment",
    "SpringDamperConstraint",
    "ArticulatedLink",
    "DockingTarget",
    "rounded_triangle",
    "point_kinematics",
]

_V3 = Field("vector", length=3)
ENVIRONMENT_SCHEMA: dict[str, dict[str, Field]] = {
    "constraint": {
        "k_N_per_m": Field(positive=True),
        "c_Ns_per_m": Field(nonneg=True),
        "r_c_m": _V3,
    },
    "test_rig": {
        "workspace_scale": Field(positive=True),
        "link_length_m": Field(positive=True),
        "k_axial_N_per_m": Field(positive=True),
        "c_axial_Ns_per_m": Field(nonneg=True),
        "k_joint_N_per_m": Field(positive=True),
        "c_joint_Ns_per_m": Field(nonneg=True),
        "r_A_m": _V3,
        "m_B_kg": Field(positive=True),
        "F_guide_coulomb_N": Field(nonneg=True),
        "b_guide_Ns_per_m": Field(nonneg=True),
        "v_guide_coulomb_m_s": Field(positive=True),
        "x7_mid_m": Field(positive=True),
    },
    "docking": {
        "r_E_m": _V3,
        "m_E_kg": Field(positive=True),
        "target_start_m": _V3,
        "target_amp_m": Field("vector", length=3, nonneg=True),
        "target_speed_m_s": Field("vector", length=3, nonneg=True),
        "corner_rho": Field(positive=True),
        "pin_length_m": Field(positive=True),
        "clearance_m": Field(positive=True),
        "chamfer_m": Field(nonneg=True),
        "k_wall_N_per_m": Field(positive=True),
        "c_wall_Ns_per_m": Field(nonneg=True),
        "k_face_N_per_m": Field(positive=True),
        "c_face_Ns_per_m": Field(nonneg=True),
        "k_lock_N_per_m": Field(positive=True),
        "c_lock_Ns_per_m": Field(nonneg=True),
        "capture_x_m": Field(positive=True),
        "capture_r_m": Field(positive=True),
    },
    "vision": {
        "rate_Hz": Field(positive=True),
        "latency_s": Field(nonneg=True),
        "noise_m": Field("vector", length=3, nonneg=True),
        "noise_rad": Field(nonneg=True),
    },
    "force_plate": {
        "noise_N": Field(nonneg=True),
        "noise_Nm": Field(nonneg=True),
        "quant_N": Field(nonneg=True),
        "lpf_Hz": Field(positive=True),
    },
}


def load_environment_params(name_or_path: str | Path = "environment") -> dict[str, dict[str, Any]]:
    """Load and validate ``models/params/environment.toml`` (or another file)."""
    sec = load_params(name_or_path, ENVIRONMENT_SCHEMA)
    d = sec["docking"]
    if not 0.0 < d["corner_rho"] < 1.0:
        raise ConfigError(f"[docking] corner_rho: must lie in (0, 1), got {d['corner_rho']}")
    return sec


def point_kinematics(p_o, R, v_o, omega, r_local) -> tuple[Any, Any, Any]:
    r"""Position, velocity and base-frame arm of a platform point :math:`P = p_o + R r`.

    Returns ``(P, P_dot, R r)`` with :math:`\dot P = v_o + \omega \times (R r)`.
    """
    arm = R @ ca.DM(r_local)
    return p_o + arm, v_o + ca.cross(omega, arm), arm


def _wrench(f, arm):
    return ca.vertcat(f, ca.cross(arm, f))


def rounded_triangle(t, amp: float, speed: float, rho: float):
    r"""Triangle wave of amplitude ``amp`` and peak speed ``speed`` with rounded corners.

    .. math::

        y(t) = A \frac{\arcsin(\rho \sin \Omega t)}{\arcsin \rho}, \qquad
        \Omega = \frac{v \arcsin\rho}{A \rho}

    :math:`\rho \to 1` is the sharp triangle (speed :math:`\pm v`); :math:`\rho < 1`
    rounds the reversals (finite acceleration, as a stepper-driven table). Starts at
    0 moving in +. Works on CasADi symbols; ``amp = 0`` gives 0.
    """
    if amp <= 0.0 or speed <= 0.0:
        return 0.0 * t
    Om = speed * math.asin(rho) / (amp * rho)
    return amp * ca.asin(rho * ca.sin(Om * t)) / math.asin(rho)


class Environment(ABC):
    """Something the platform touches; see the module docstring for the interface."""

    nx: int = 0
    nu: int = 0
    nd: int = 0
    x_names: tuple[str, ...] = ()
    sig_names: tuple[str, ...] = ()

    @abstractmethod
    def initial_state(self) -> np.ndarray:
        """Continuous environment state at t = 0."""

    def initial_discrete(self) -> np.ndarray:
        return np.zeros(self.nd)

    @abstractmethod
    def rates(self, p_o, R, v_o, omega, xe, ue, d) -> tuple[Any, Any, Any]:
        """``(xe_dot[nx], w[6] on the platform, sig[len(sig_names)])`` (CasADi)."""

    def discrete_update(self, d: np.ndarray, ue: np.ndarray, sig: dict[str, float]) -> np.ndarray:
        """Discrete state after a control period (default: unchanged)."""
        return d


class SpringDamperConstraint(Environment):
    r"""Stiff spring–damper along task directions at a platform point (see module doc).

    Parameters
    ----------
    P0_m : (3,) anchor (base frame), the constraint surface passes through it
    directions : (k, 3) unit vectors (base frame)
    k_N_per_m, c_Ns_per_m : (k,) stiffness and damping per direction
    r_c_m : (3,) contact point in the platform frame
    unilateral : bool
        Contact pushes only (``delta > 0`` penetrating along ``+n``), never pulls.
    """

    def __init__(self, P0_m, directions, k_N_per_m, c_Ns_per_m, r_c_m, unilateral: bool = False) -> None:
        N = np.atleast_2d(np.asarray(directions, float))
        if N.shape[1] != 3 or np.any(np.abs(np.linalg.norm(N, axis=1) - 1) > 1e-9):
            raise ConfigError("constraint directions must be unit 3-vectors")
        self.P0 = np.asarray(P0_m, float).reshape(3)
        self.N = N
        self.k = np.broadcast_to(np.asarray(k_N_per_m, float), (len(N),)).copy()
        self.c = np.broadcast_to(np.asarray(c_Ns_per_m, float), (len(N),)).copy()
        self.r_c = np.asarray(r_c_m, float).reshape(3)
        self.unilateral = unilateral
        self.sig_names = tuple(f"delta{j + 1}_m" for j in range(len(N))) + ("fx_N", "fy_N", "fz_N")

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def rates(self, p_o, R, v_o, omega, xe, ue, d):
        P, Pd, arm = point_kinematics(p_o, R, v_o, omega, self.r_c)
        f = 0 * P
        deltas = []
        for j, n in enumerate(self.N):
            nn = ca.DM(n)
            delta = ca.dot(nn, P - ca.DM(self.P0))
            mag = self.k[j] * delta + self.c[j] * ca.dot(nn, Pd)
            if self.unilateral:
                mag = ca.if_else(delta > 0, ca.fmax(mag, 0), 0)
            f = f - nn * mag
            deltas.append(delta)
        return ca.DM.zeros(0, 1), _wrench(f, arm), ca.vertcat(*deltas, f)


class ArticulatedLink(Environment):
    r"""Carriage-end articulated equipment + 7th actuator (002 (a)); see module doc.

    Parameters
    ----------
    sec : dict
        The ``[test_rig]`` section of the environment file.
    cylinder : CylinderParams
        The 7th actuator (a valve-controlled cylinder along +y, chamber 1 = cap).
    A0_m : (3,) joint A at the start pose (base frame). B sits at
        ``A0 + (0, 0, L)`` with the 7th actuator at ``x7_mid_m``: zero swing at start.

    States ``[x7, v7, P1_7, P2_7, xv7, vv7]`` (piston displacement [m], velocity,
    chamber pressures [Pa], spool position and rate); input ``u7``.
    """

    nx = 6
    nu = 1
    x_names = ("x7_m", "v7_m_s", "P1_7_Pa", "P2_7_Pa", "xv7", "vv7")
    sig_names = ("fA_x_N", "fA_y_N", "fA_z_N", "tension_N", "swing_rad", "f7_N", "yB_m", "zB_m",
                 "yA_m", "zA_m")

    def __init__(self, sec: dict[str, Any], cylinder: hy.CylinderParams, A0_m, u_bias: float = 0.0) -> None:
        self.p = dict(sec)
        self.cyl = cylinder
        self.A0 = np.asarray(A0_m, float).reshape(3)
        self.L = float(sec["link_length_m"])
        self.B0 = self.A0 + np.array([0.0, 0.0, self.L])
        self.x7_mid = float(sec["x7_mid_m"])
        self.u_bias = float(u_bias)
        if not 0 < self.x7_mid < cylinder.stroke_m:
            raise ConfigError(f"[test_rig] x7_mid_m = {self.x7_mid} must lie inside the 7th stroke {cylinder.stroke_m}")

    def yB_of_x7(self, x7):
        """Second carriage-end position along y [m] for a 7th piston displacement."""
        return self.B0[1] + (x7 - self.x7_mid)

    def x7_of_yB(self, yB):
        return self.x7_mid + (yB - self.B0[1])

    def initial_state(self) -> np.ndarray:
        P1, P2 = hy.equilibrium_pressures(0.0, self.cyl)
        return np.array([self.x7_mid, 0.0, P1, P2, -self.u_bias, 0.0])

    def rates(self, p_o, R, v_o, omega, xe, ue, d):
        s = self.p
        c = self.cyl
        A, Ad, arm = point_kinematics(p_o, R, v_o, omega, s["r_A_m"])
        x7, v7, P1, P2, xv, vv = (xe[i] for i in range(6))
        B = ca.vertcat(self.B0[0], self.yB_of_x7(x7), self.B0[2])
        Bd = ca.vertcat(0, v7, 0)
        dv = B - A
        ell = ca.sqrt(ca.sumsqr(dv[1:3]))
        n = ca.vertcat(0, dv[1], dv[2]) / ell  # link axis in the joints' plane (y-z)
        elld = ca.dot(n, Bd - Ad)
        T = s["k_axial_N_per_m"] * (ell - self.L) + s["c_axial_Ns_per_m"] * elld  # tension
        # revolute-joint axis constraint (x): A's x is tied to B's
        fx = s["k_joint_N_per_m"] * dv[0] + s["c_joint_Ns_per_m"] * (Bd[0] - Ad[0])
        fA = T * n + ca.vertcat(fx, 0, 0)  # on the platform
        fB_y = -fA[1]
        # 7th actuator + carriage end B on the guides (rod mass lumped into m_B)
        op = hy.spool_opening(xv)
        dP1, dP2 = hy.pressure_rates(x7, v7, P1, P2, op, c, air_release=True)
        F7 = hy.fluid_force(P1, P2, c) - hy.friction_force(v7, c)
        Fg = s["F_guide_coulomb_N"] * ca.tanh(v7 / s["v_guide_coulomb_m_s"]) + s["b_guide_Ns_per_m"] * v7
        a7 = (F7 - Fg + fB_y) / s["m_B_kg"]
        dxv, dvv = hy.valve_rates(xv, vv, ue[0] + self.u_bias, c)
        xdot = ca.vertcat(v7, a7, dP1, dP2, dxv, dvv)
        swing = ca.atan2(A[1] - B[1], B[2] - A[2])
        sig = ca.vertcat(fA, T, swing, F7, B[1], B[2], A[1], A[2])
        return xdot, _wrench(fA, arm), sig


class DockingTarget(Environment):
    r"""Moving docking target with a chamfered pin hole and a latch (002 (c)); see module doc.

    Parameters
    ----------
    sec : dict
        The ``[docking]`` section of the environment file.
    E0_m : (3,) end-effector point at the start pose (base frame); the target's
        start position ``target_start_m`` is relative to it (the paper's inertial
        frame has its origin at the end-effector's start position).

    Continuous state ``[t]`` (time drives the target's table); discrete state
    ``[latched]``; input ``[lock_cmd]``.
    """

    nx = 1
    nu = 1
    nd = 1
    x_names = ("t_s",)
    sig_names = ("fc_x_N", "fc_y_N", "fc_z_N", "e_x_m", "e_y_m", "e_z_m", "pT_x_m", "pT_y_m", "pT_z_m",
                 "rho_m", "depth_m", "E_x_m", "E_y_m", "E_z_m", "vT_y_m_s", "vT_z_m_s")

    def __init__(self, sec: dict[str, Any], E0_m) -> None:
        self.p = dict(sec)
        self.E0 = np.asarray(E0_m, float).reshape(3)
        self.pT0 = self.E0 + np.asarray(sec["target_start_m"], float)

    def initial_state(self) -> np.ndarray:
        return np.zeros(1)

    def target(self, t):
        """Target position and velocity (base frame) at time ``t`` (CasADi)."""
        s = self.p
        ts = ca.SX.sym("t")
        pos = ca.vertcat(*[self.pT0[i] + rounded_triangle(ts, s["target_amp_m"][i], s["target_speed_m_s"][i],
                                                        s["corner_rho"]) for i in range(3)])
        f = ca.Function("target", [ts], [pos, ca.jacobian(pos, ts)])
        return f(t)

    def target_numeric(self, t: np.ndarray) -> np.ndarray:
        """Target positions (N, 3) at times ``t`` (for plots and references)."""
        return np.array([np.asarray(self.target(float(tk))[0]).ravel() for tk in np.atleast_1d(t)])

    def rates(self, p_o, R, v_o, omega, xe, ue, d):
        s = self.p
        E, Ed, arm = point_kinematics(p_o, R, v_o, omega, s["r_E_m"])
        pT, vT = self.target(xe[0])
        e = pT - E
        ed = vT - Ed
        rho = ca.sqrt(e[1] ** 2 + e[2] ** 2 + 1e-12)
        ur = ca.vertcat(0, e[1], e[2]) / rho  # radial unit, from EE axis toward the hole axis
        depth = s["pin_length_m"] - e[0]
        ch = s["chamfer_m"]
        room = s["clearance_m"] + ca.fmax(0.0, ch - depth)
        dw = rho - room
        in_chamfer = depth < ch
        rhod = ca.dot(ur, ed)
        # wall (pin against hole): active when inserted, penetrating and the wall is the nearer surface
        wall = ca.logic_and(ca.logic_and(depth > 0, dw > 0), dw <= depth)
        Nw = ca.fmax(0.0, s["k_wall_N_per_m"] * dw + s["c_wall_Ns_per_m"] * rhod)
        c45 = math.sqrt(0.5)
        f_wall = ca.if_else(in_chamfer, Nw * c45 * ur - ca.vertcat(Nw * c45, 0, 0), Nw * ur)
        f_wall = ca.if_else(wall, f_wall, ca.DM.zeros(3))
        # pin tip against the target face (misaligned: pin cannot enter)
        tip = ca.logic_and(ca.logic_and(depth > 0, dw > depth), e[0] > 0)
        Nt = ca.fmax(0.0, s["k_face_N_per_m"] * depth - s["c_face_Ns_per_m"] * ed[0])
        f_tip = ca.if_else(tip, ca.vertcat(-Nt, 0, 0), ca.DM.zeros(3))
        # end-effector face against the target face
        Nf = ca.fmax(0.0, s["k_face_N_per_m"] * (-e[0]) - s["c_face_Ns_per_m"] * ed[0])
        f_face = ca.if_else(e[0] < 0, ca.vertcat(-Nf, 0, 0), ca.DM.zeros(3))
        # latch: 3-axis spring-damper to e = 0 (replaces the wall contact while closed)
        f_lock = s["k_lock_N_per_m"] * e + s["c_lock_Ns_per_m"] * ed
        latched = d[0] > 0.5
        f = ca.if_else(latched, f_lock + f_face, f_wall + f_tip + f_face)
        xdot = ca.vertcat(1.0)
        sig = ca.vertcat(f, e, pT, rho, depth, E, vT[1], vT[2])
        return xdot, _wrench(f, arm), sig

    def discrete_update(self, d: np.ndarray, ue: np.ndarray, sig: dict[str, float]) -> np.ndarray:
        s = self.p
        cmd = float(ue[0]) > 0.5
        if not cmd:
            return np.zeros(1)
        if d[0] > 0.5:
            return np.ones(1)
        capture = abs(sig["e_x_m"]) < s["capture_x_m"] and sig["rho_m"] < s["capture_r_m"]
        return np.ones(1) if capture else np.zeros(1)
