r"""The 2-DOF redundantly actuated planar 3-RRR parallel manipulator (seeds 003, 004).

Three RR chains from the base joints :math:`A_i` meet at the end-effector
:math:`P = q_e = [x\ y]^T`; the base joints :math:`q_a = [q_{a1}\ q_{a2}\ q_{a3}]^T`
are actuated, the elbows :math:`q_b` (angle of link 2 *relative to* link 1) are passive.
Shang et al., IEEE TCST 17(2) 2009, Sec. II (eqs. 1-16) and Shang, Cong & Ge, WCICA
2011, Sec. II (eqs. 1-3).

Kinematics
----------
For chain :math:`i`, with :math:`d_i = P - A_i`, :math:`r_i = |d_i|`, the inverse
kinematics on the elbow branch :math:`\sigma_i = \pm 1` is

.. math::

    q_{ai} = \varphi_i + \sigma_i \alpha_i,\quad
    \alpha_i = \arccos\frac{r_i^2 + l_1^2 - l_2^2}{2 l_1 r_i},\quad
    q_{bi} = -\sigma_i\Big(\pi - \arccos\frac{l_1^2 + l_2^2 - r_i^2}{2 l_1 l_2}\Big),

where :math:`\varphi_i` is the direction of :math:`d_i`, measured from a fixed
reference direction (base to workspace centre) so it never wraps inside the workspace.
The forward kinematics uses all three encoders: the elbows
:math:`B_i = A_i + l_1 [\cos q_{ai}\ \sin q_{ai}]^T` are all at distance :math:`l_2`
from :math:`P`, so :math:`P` is the circumcentre of :math:`B_1 B_2 B_3` (a 2x2 linear
solve; exact for consistent angles, the equidistant point otherwise).
:math:`J = \partial q_a / \partial q_e` (3x2) and :math:`J_p = \partial q_b/\partial q_e`
are the active and passive Jacobians (003 eq. 3), :math:`q_a' = J q_e'`.

Singularity measure: :math:`\min(\min_i |\sin q_{bi}|,\ \sigma_2(D)/\sigma_1(D))`,
:math:`D` the rows :math:`(P - B_i)^T/l_2`: the first term vanishes when a chain is
stretched or folded (serial singularity, :math:`J` unbounded), the second when all
three distal links are parallel (parallel singularity, :math:`q_e` uncontrollable).

Dynamics
--------
Cutting the chains at :math:`P` gives three 2-link serial arms (003 eq. 7; 004 eq. 1),
:math:`\theta = [q_a;\ q_b]`, open-chain inertia :math:`M(\theta)` block-diagonal,
:math:`C(\theta,\theta')` from the Christoffel symbols, the end-effector point mass
carried by chain 1. With :math:`\theta' = G q_e'`, :math:`G = [J;\ J_p]`:

* task space (004 eq. 3):
  :math:`M_e q_e'' + C_e q_e' + J^T f_a = J^T \tau_a`, :math:`M_e = G^T M G`,
  :math:`C_e` from the Christoffel symbols of :math:`M_e(q_e)` (so :math:`M_e' - 2C_e`
  is skew-symmetric);
* active-joint space (003 eqs. 5-16): :math:`q_b' = W q_a'`, :math:`W = J_p J^+`,
  :math:`Q = [I;\ W]`, :math:`M_a = Q^T M Q` (positive definite),
  :math:`C_a = Q^T(M Q' + C Q)`; the closure of the three active joints
  :math:`\Phi(q_a) = 0` has differential :math:`A = n^T`, :math:`n = j_1\times j_2/|j_1\times j_2|`
  (:math:`j_k` the columns of :math:`J`, so :math:`A J = 0`), and

  .. math::

      M_a q_a'' + C_a q_a' + f_a + A^T\lambda = \tau_a,\qquad A q_a'' + A' q_a' = 0,

  with the internal-force multiplier by linear projection (003 eq. 16)

  .. math::

      \lambda = (A M_a^{-1} A^T)^{-1}\big(A M_a^{-1}(\tau_a - C_a q_a' - f_a) + A' q_a'\big).

Friction (003 eq. 8, 004 eq. 2): :math:`f_a = f_c \tanh(q_a'/v_\epsilon) + f_v q_a'`.
Torques along :math:`n` (the null space of :math:`J^T`) only load the mechanism
internally; :math:`J^T\tau_a = F` is the redundancy-resolution problem.

All configuration-dependent terms are functions of :math:`q_e` (the two independent
coordinates); a controller evaluates them at :math:`q_e = \mathrm{FK}(q_a)`. Every
``casadi.Function`` is built once in :class:`Planar3RRR`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError, ModelError
from optctl.models.config import Field, load_params, params_path

__all__ = ["SCHEMA", "Planar3RRRParams", "Planar3RRR", "load_planar3rrr", "S_RING"]

# Accepted physical ranges (SI), generous for a table-top planar robot: a typo such as
# 1e308 kg is a ConfigError naming the key, never a non-finite torque.
SCHEMA = {
    "geometry": {
        "A1_m": Field("vector", length=2, lo=-100.0, hi=100.0),
        "A2_m": Field("vector", length=2, lo=-100.0, hi=100.0),
        "A3_m": Field("vector", length=2, lo=-100.0, hi=100.0),
        "l1_m": Field(positive=True, hi=100.0),
        "l2_m": Field(positive=True, hi=100.0),
        "elbow_sign": Field("vector", length=3, allowed=(1.0, -1.0)),
    },
    "links": {
        "m1_kg": Field(positive=True, hi=1.0e5),
        "lc1_m": Field(nonneg=True, hi=100.0),
        "I1_kgm2": Field(positive=True, hi=1.0e6),
        "m2_kg": Field(positive=True, hi=1.0e5),
        "lc2_m": Field(nonneg=True, hi=100.0),
        "I2_kgm2": Field(positive=True, hi=1.0e6),
        "m_ee_kg": Field(nonneg=True, hi=1.0e5),
        "J_rotor_kgm2": Field(nonneg=True, hi=1.0e6),
    },
    "friction": {
        "f_c_Nm": Field("vector", length=3, nonneg=True, hi=1.0e6),
        "f_v_Nms": Field("vector", length=3, nonneg=True, hi=1.0e6),
        "v_eps_rad_s": Field(positive=True, hi=1.0e3),
    },
    "drive": {"tau_max_Nm": Field(positive=True, hi=1.0e6), "bandwidth_Hz": Field(positive=True, hi=1.0e6)},
    "sensor": {
        "dt_s": Field(positive=True, hi=10.0),
        "counts_per_rev": Field("int", positive=True, hi=2.0**31),
        "substeps": Field("int", positive=True, hi=1.0e4),
    },
    "plant_mismatch": {
        "mass_factor": Field(positive=True, hi=100.0),
        "inertia_factor": Field(positive=True, hi=100.0),
        "rotor_factor": Field(positive=True, hi=100.0),
        "f_c_factor": Field(nonneg=True, hi=100.0),
        "f_v_factor": Field(nonneg=True, hi=100.0),
    },
    "singularity": {"min_measure": Field(positive=True, hi=1.0e6)},
    # the simulated plant's imperfections (optctl.sim.planar_plant); every key optional,
    # absent = the ideal rigid plant of earlier versions (the shipped file sets them)
    "imperfections": {
        "compliance": Field("bool", optional=True, default=False),
        "k_gear_Nm_rad": Field("vector", length=3, positive=True, hi=1.0e8, optional=True, default=[1.0e4] * 3),
        "d_gear_Nms_rad": Field("vector", length=3, nonneg=True, hi=1.0e5, optional=True, default=[0.0] * 3),
        "calibration": Field("bool", optional=True, default=False),
        "dA1_m": Field("vector", length=2, lo=-0.05, hi=0.05, optional=True, default=[0.0, 0.0]),
        "dA2_m": Field("vector", length=2, lo=-0.05, hi=0.05, optional=True, default=[0.0, 0.0]),
        "dA3_m": Field("vector", length=2, lo=-0.05, hi=0.05, optional=True, default=[0.0, 0.0]),
        "dl1_m": Field("vector", length=3, lo=-0.05, hi=0.05, optional=True, default=[0.0] * 3),
        "dl2_m": Field("vector", length=3, lo=-0.05, hi=0.05, optional=True, default=[0.0] * 3),
        "encoder_offset_rad": Field("vector", length=3, lo=-0.5, hi=0.5, optional=True, default=[0.0] * 3),
        "ripple": Field("bool", optional=True, default=False),
        "ripple_frac": Field(nonneg=True, hi=0.5, optional=True, default=0.0),
        "cogging_Nm": Field(nonneg=True, hi=1.0e3, optional=True, default=0.0),
        "ripple_periods_per_rev": Field(positive=True, hi=1.0e5, optional=True, default=1200.0),
        "stribeck": Field("bool", optional=True, default=False),
        "f_s_factor": Field(lo=1.0, hi=10.0, optional=True, default=1.0),
        "v_s_rad_s": Field(positive=True, hi=100.0, optional=True, default=0.02),
        "quantisation": Field("bool", optional=True, default=True),
        "drive_dynamics": Field("bool", optional=True, default=True),
        "delay_samples": Field("int", lo=0, hi=1, optional=True, default=0),
    },
}

#: Ring synchronisation matrix: ``eps = S e`` gives [e1-e2, e2-e3, e3-e1] (003 eq. 21).
S_RING = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, -1.0], [-1.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Planar3RRRParams:
    """Geometry, inertia and friction of the planar 3-RRR (SI units)."""

    A_m: tuple[tuple[float, float], ...]  # [m] base joints A1..A3
    l1_m: float  # [m] proximal link length
    l2_m: float  # [m] distal link length
    elbow_sign: tuple[float, float, float]  # [-] +1/-1 branch per chain
    m1_kg: float
    lc1_m: float
    I1_kgm2: float
    m2_kg: float
    lc2_m: float
    I2_kgm2: float
    m_ee_kg: float
    J_rotor_kgm2: float
    f_c_Nm: tuple[float, float, float]
    f_v_Nms: tuple[float, float, float]
    v_eps_rad_s: float
    tau_max_Nm: float
    bandwidth_Hz: float
    dt_s: float
    counts_per_rev: int
    substeps: int
    min_measure: float
    mismatch: dict
    imperfections: dict = field(default_factory=dict)  # [imperfections] (plant only)
    l1_delta_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] per-chain length errors (true plant)
    l2_delta_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "Planar3RRRParams":
        """From validated sections; ``source`` (the file) names the origin in errors."""
        g, lk, fr = d["geometry"], d["links"], d["friction"]
        for s in g["elbow_sign"]:
            if s not in (1.0, -1.0):
                raise ConfigError(f"{source}: [geometry] elbow_sign: each entry must be +1 or -1, got {s}")
        return cls(
            A_m=(tuple(g["A1_m"]), tuple(g["A2_m"]), tuple(g["A3_m"])),
            l1_m=g["l1_m"],
            l2_m=g["l2_m"],
            elbow_sign=tuple(g["elbow_sign"]),
            **{k: lk[k] for k in lk},
            f_c_Nm=tuple(fr["f_c_Nm"]),
            f_v_Nms=tuple(fr["f_v_Nms"]),
            v_eps_rad_s=fr["v_eps_rad_s"],
            tau_max_Nm=d["drive"]["tau_max_Nm"],
            bandwidth_Hz=d["drive"]["bandwidth_Hz"],
            dt_s=d["sensor"]["dt_s"],
            counts_per_rev=d["sensor"]["counts_per_rev"],
            substeps=d["sensor"]["substeps"],
            min_measure=d["singularity"]["min_measure"],
            mismatch=dict(d["plant_mismatch"]),
            imperfections=dict(d.get("imperfections", {})),
        )

    def true_plant(self, calibration: bool | None = None) -> "Planar3RRRParams":
        """The mismatched parameters of the simulated plant (``[plant_mismatch]``).

        With ``calibration`` (default: ``[imperfections] calibration``) the true
        geometry also differs from the nominal one: base joints moved by ``dA*_m``,
        per-chain link lengths ``l1_m + dl1_m[i]``, ``l2_m + dl2_m[i]`` (the encoder
        offsets are a sensor error, applied by the plant's measurement).
        """
        f = self.mismatch
        im = self.imperfections
        cal = bool(im.get("calibration", False)) if calibration is None else bool(calibration)
        geo = {}
        if cal:
            geo = dict(
                A_m=tuple(tuple(float(a) + float(b) for a, b in zip(self.A_m[i], im[f"dA{i + 1}_m"])) for i in range(3)),
                l1_delta_m=tuple(float(v) for v in im["dl1_m"]),
                l2_delta_m=tuple(float(v) for v in im["dl2_m"]),
            )
        return replace(
            self,
            **geo,
            m1_kg=self.m1_kg * f["mass_factor"],
            m2_kg=self.m2_kg * f["mass_factor"],
            m_ee_kg=self.m_ee_kg * f["mass_factor"],
            I1_kgm2=self.I1_kgm2 * f["inertia_factor"],
            I2_kgm2=self.I2_kgm2 * f["inertia_factor"],
            J_rotor_kgm2=self.J_rotor_kgm2 * f["rotor_factor"],
            f_c_Nm=tuple(c * f["f_c_factor"] for c in self.f_c_Nm),
            f_v_Nms=tuple(c * f["f_v_factor"] for c in self.f_v_Nms),
        )

    def chain_inertia(self, i: int) -> tuple[float, float, float, float, float, float]:
        """``(m1, lc1, I1_eff, m2, lc2, I2)`` of chain ``i``; chain 0 carries the end-effector.

        ``I1_eff`` adds the reflected rotor inertia (a rotor on the joint axis adds to
        the link's inertia about the axis, planar motion).
        """
        m2, lc2, I2 = self.m2_kg, self.lc2_m, self.I2_kgm2
        if i == 0 and self.m_ee_kg > 0:
            me, l2 = self.m_ee_kg, self.l2_m + self.l2_delta_m[0]
            m2n = m2 + me
            lc2n = (m2 * lc2 + me * l2) / m2n
            I2 = I2 + m2 * (lc2 - lc2n) ** 2 + me * (l2 - lc2n) ** 2
            m2, lc2 = m2n, lc2n
        return (self.m1_kg, self.lc1_m, self.I1_kgm2 + self.J_rotor_kgm2, m2, lc2, I2)


def load_planar3rrr(name_or_path: str | Path = "planar3rrr") -> Planar3RRRParams:
    """Load and validate ``models/params/planar3rrr.toml`` (or another file)."""
    path = params_path(name_or_path)
    return Planar3RRRParams.from_dict(load_params(path, SCHEMA), str(path))


def _u(a):
    return ca.vertcat(ca.cos(a), ca.sin(a))


class Planar3RRR:
    r"""Kinematics and dynamics of the planar 3-RRR as ``casadi.Function`` objects.

    Parameters
    ----------
    params : Planar3RRRParams
        From :func:`load_planar3rrr`; use ``params.true_plant()`` for the plant.

    Attributes
    ----------
    All ``casadi.Function``, built once in the constructor:

    f_ik : (q_e[2]) -> (q_a[3], q_b[3])
    f_fk : (q_a[3]) -> (q_e[2])
    f_jac : (q_e) -> (J[3x2], J_p[3x2])
    f_sing : (q_e) -> (measure)
    f_task : (q_e, v_e[2]) -> (M_e[2x2], C_e[2x2], J[3x2], Jdot_v[3])   # Jdot_v = J' v_e
    f_jdot : (q_e, v_e) -> (Jdot[3x2])   # time derivative of J along v_e
    f_active : (q_e, v_a[3]) -> (M_a[3x3], C_a[3x3], A[1x3], Adot_v[1])
    f_friction : (v_a) -> (f_a[3])
    f_fd_task : (q_e, v_e, tau_a[3]) -> (a_e[2])
    f_fd_active : (q_e, v_a, tau_a) -> (a_a[3], lambda)
    f_open : (theta[6], dtheta[6]) -> (M[6x6], C[6x6])   # theta = [q_a; q_b]
    """

    def __init__(self, params: Planar3RRRParams) -> None:
        self.params = p = params
        self.A = np.array(p.A_m, dtype=float)
        self.l1, self.l2 = p.l1_m, p.l2_m  # nominal lengths
        self.l1v = [p.l1_m + d for d in p.l1_delta_m]  # per chain (differ on a miscalibrated plant)
        self.l2v = [p.l2_m + d for d in p.l2_delta_m]
        centre = self.A.mean(axis=0)
        self._phi_ref = [math.atan2(*(centre - a)[::-1]) for a in self.A]
        self._build()

    # ---------------------------------------------------------------- building
    def _ik_expr(self, P):
        p = self.params
        qa, qb = [], []
        for i in range(3):
            d = P - self.A[i]
            r2 = ca.dot(d, d)
            r = ca.sqrt(r2)
            c0, s0 = math.cos(self._phi_ref[i]), math.sin(self._phi_ref[i])
            # angle of d from the reference direction (no wrap inside the workspace)
            dphi = ca.atan2(c0 * d[1] - s0 * d[0], c0 * d[0] + s0 * d[1])
            phi = self._phi_ref[i] + dphi
            l1, l2 = self.l1v[i], self.l2v[i]
            alpha = ca.acos((r2 + l1**2 - l2**2) / (2 * l1 * r))
            gamma = ca.acos((l1**2 + l2**2 - r2) / (2 * l1 * l2))
            sg = p.elbow_sign[i]
            qa.append(phi + sg * alpha)
            qb.append(-sg * (math.pi - gamma))
        return ca.vertcat(*qa), ca.vertcat(*qb)

    def _open_chain(self, th, dth):
        """Block-diagonal open-chain M and Christoffel C, theta = [q_a; q_b]."""
        p = self.params
        M = ca.SX.zeros(6, 6)
        C = ca.SX.zeros(6, 6)
        for i in range(3):
            m1, lc1, I1, m2, lc2, I2 = p.chain_inertia(i)
            l1 = self.l1v[i]
            a = I1 + m1 * lc1**2 + I2 + m2 * (l1**2 + lc2**2)
            b = m2 * l1 * lc2
            d = I2 + m2 * lc2**2
            qb = th[3 + i]
            dqa, dqb = dth[i], dth[3 + i]
            ia, ib = i, 3 + i
            M[ia, ia] = a + 2 * b * ca.cos(qb)
            M[ia, ib] = d + b * ca.cos(qb)
            M[ib, ia] = d + b * ca.cos(qb)
            M[ib, ib] = d
            h = -b * ca.sin(qb)
            C[ia, ia] = h * dqb
            C[ia, ib] = h * (dqa + dqb)
            C[ib, ia] = -h * dqa
        return M, C

    @staticmethod
    def _christoffel(M, q, v):
        n = q.shape[0]
        dM = ca.jacobian(ca.vec(M), q)
        Mk = [ca.reshape(dM[:, k], n, n) for k in range(n)]
        t1 = sum((Mk[k] * v[k] for k in range(n)), ca.SX.zeros(n, n))
        t2 = ca.horzcat(*[Mk[j] @ v for j in range(n)])
        t3 = ca.vertcat(*[(Mk[i] @ v).T for i in range(n)])
        return 0.5 * (t1 + t2 - t3)

    def _build(self) -> None:
        p = self.params
        qe = ca.SX.sym("q_e", 2)
        ve = ca.SX.sym("v_e", 2)
        va = ca.SX.sym("v_a", 3)
        qa_s = ca.SX.sym("q_a", 3)
        tau = ca.SX.sym("tau_a", 3)
        th = ca.SX.sym("theta", 6)
        dth = ca.SX.sym("dtheta", 6)

        qa, qb = self._ik_expr(qe)
        self.f_ik = ca.Function("p3rrr_ik", [qe], [qa, qb], ["q_e"], ["q_a", "q_b"])
        J = ca.jacobian(qa, qe)
        Jp = ca.jacobian(qb, qe)
        self.f_jac = ca.Function("p3rrr_jac", [qe], [J, Jp], ["q_e"], ["J", "J_p"])

        # forward kinematics: circumcentre of the elbows
        # (|P - B_i|^2 = l2_i^2, differences of the three: linear in P)
        B = [self.A[i] + self.l1v[i] * _u(qa_s[i]) for i in range(3)]
        Mcc = 2 * ca.vertcat((B[1] - B[0]).T, (B[2] - B[0]).T)
        L2 = [v**2 for v in self.l2v]
        rhs = ca.vertcat(ca.dot(B[1], B[1]) - ca.dot(B[0], B[0]) - L2[1] + L2[0],
                         ca.dot(B[2], B[2]) - ca.dot(B[0], B[0]) - L2[2] + L2[0])
        det = Mcc[0, 0] * Mcc[1, 1] - Mcc[0, 1] * Mcc[1, 0]
        Minv = ca.vertcat(ca.horzcat(Mcc[1, 1], -Mcc[0, 1]), ca.horzcat(-Mcc[1, 0], Mcc[0, 0])) / det
        self.f_fk = ca.Function("p3rrr_fk", [qa_s], [Minv @ rhs], ["q_a"], ["q_e"])
        cc_cond = ca.fabs(det) / (ca.norm_2(Mcc[0, :]) * ca.norm_2(Mcc[1, :]))
        self.f_fk_cond = ca.Function("p3rrr_fk_cond", [qa_s], [cc_cond], ["q_a"], ["cond"])

        # singularity measure
        Bq = [self.A[i] + self.l1v[i] * _u(qa[i]) for i in range(3)]
        D = ca.vertcat(*[((qe - Bq[i]) / self.l2v[i]).T for i in range(3)])
        DtD = D.T @ D
        tr, dt_ = DtD[0, 0] + DtD[1, 1], DtD[0, 0] * DtD[1, 1] - DtD[0, 1] ** 2
        disc = ca.sqrt(ca.fmax(tr**2 / 4 - dt_, 0))
        s_ratio = ca.sqrt(ca.fmax(tr / 2 - disc, 0) / (tr / 2 + disc))
        serial = ca.mmin(ca.fabs(ca.sin(qb)))
        self.f_sing = ca.Function(
            "p3rrr_sing", [qe], [ca.fmin(serial, s_ratio)], ["q_e"], ["measure"]
        )

        # open chain
        Mo, Co = self._open_chain(th, dth)
        self.f_open = ca.Function("p3rrr_open", [th, dth], [Mo, Co], ["theta", "dtheta"], ["M", "C"])

        # task space (004 eq. 3)
        G = ca.vertcat(J, Jp)
        Mo_q, _ = self._open_chain(ca.vertcat(qa, qb), ca.SX.zeros(6))
        Me = G.T @ Mo_q @ G
        Me = 0.5 * (Me + Me.T)
        Ce = self._christoffel(Me, qe, ve)
        Jdot = ca.jtimes(J, qe, ve)
        Jdot_v = Jdot @ ve
        self.f_jdot = ca.Function("p3rrr_jdot", [qe, ve], [Jdot], ["q_e", "v_e"], ["Jdot"])
        self.f_task = ca.Function(
            "p3rrr_task", [qe, ve], [Me, Ce, J, Jdot_v], ["q_e", "v_e"], ["M_e", "C_e", "J", "Jdot_v"]
        )

        # friction (003 eq. 8)
        fa = ca.DM(p.f_c_Nm) * ca.tanh(va / p.v_eps_rad_s) + ca.DM(p.f_v_Nms) * va
        self.f_friction = ca.Function("p3rrr_friction", [va], [fa], ["v_a"], ["f_a"])

        # active-joint space (003 eqs. 5-16)
        Jpinv = ca.solve(J.T @ J, J.T)
        W = Jp @ Jpinv
        Q = ca.vertcat(ca.SX.eye(3), W)
        ve_a = Jpinv @ va
        Wdot = ca.jtimes(W, qe, ve_a)
        Qdot = ca.vertcat(ca.SX.zeros(3, 3), Wdot)
        _, Co_q = self._open_chain(ca.vertcat(qa, qb), Q @ va)
        Ma = Q.T @ Mo_q @ Q
        Ma = 0.5 * (Ma + Ma.T)
        Ca = Q.T @ (Mo_q @ Qdot + Co_q @ Q)
        ncr = ca.vertcat(
            J[1, 0] * J[2, 1] - J[2, 0] * J[1, 1],
            J[2, 0] * J[0, 1] - J[0, 0] * J[2, 1],
            J[0, 0] * J[1, 1] - J[1, 0] * J[0, 1],
        )
        n = ncr / ca.norm_2(ncr)
        A = n.T
        Adot_v = ca.jtimes(n, qe, ve_a).T @ va
        self.f_active = ca.Function(
            "p3rrr_active", [qe, va], [Ma, Ca, A, Adot_v], ["q_e", "v_a"], ["M_a", "C_a", "A", "Adot_v"]
        )

        # forward dynamics, task form
        fa_e = self.f_friction(J @ ve)
        ae = ca.solve(Me, J.T @ (tau - fa_e) - Ce @ ve)
        self.f_fd_task = ca.Function(
            "p3rrr_fd_task", [qe, ve, tau], [ae], ["q_e", "v_e", "tau_a"], ["a_e"]
        )
        # forward dynamics, active form with the projected multiplier (003 eq. 16)
        rhs_a = tau - Ca @ va - self.f_friction(va)
        Minv_rhs = ca.solve(Ma, rhs_a)
        Minv_At = ca.solve(Ma, A.T)
        lam = (A @ Minv_rhs + Adot_v) / (A @ Minv_At)
        aa = Minv_rhs - Minv_At * lam
        self.f_fd_active = ca.Function(
            "p3rrr_fd_active", [qe, va, tau], [aa, lam], ["q_e", "v_a", "tau_a"], ["a_a", "lambda"]
        )

    # ---------------------------------------------------------------- numeric helpers
    def check_pose(self, q_e: np.ndarray) -> float:
        """Singularity measure at ``q_e``; :class:`ModelError` if out of workspace or near singular."""
        q_e = np.asarray(q_e, dtype=float).reshape(2)
        for i in range(3):
            r = float(np.linalg.norm(q_e - self.A[i]))
            l1, l2 = self.l1v[i], self.l2v[i]
            if not (abs(l1 - l2) < r < l1 + l2):
                raise ModelError(
                    f"pose {q_e.tolist()} m is outside the workspace of chain {i + 1} "
                    f"(|P - A{i + 1}| = {r:.4f} m, reachable ({abs(l1 - l2):.3f}, {l1 + l2:.3f}) m)"
                )
        m = float(self.f_sing(q_e))
        if not m >= self.params.min_measure:
            raise ModelError(
                f"pose {q_e.tolist()} m is near a singularity (measure {m:.4f} < "
                f"min_measure {self.params.min_measure}); move away from stretched/folded chains"
            )
        return m

    def ik(self, q_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_a, q_b)`` [rad] at ``q_e`` [m]; :class:`ModelError` near singular poses."""
        self.check_pose(q_e)
        qa, qb = self.f_ik(np.asarray(q_e, dtype=float))
        return np.asarray(qa).ravel(), np.asarray(qb).ravel()

    def fk(self, q_a: np.ndarray) -> np.ndarray:
        """``q_e`` [m] from the three active angles; :class:`ModelError` if ill-conditioned."""
        q_a = np.asarray(q_a, dtype=float).reshape(3)
        c = float(self.f_fk_cond(q_a))
        if not c > 1e-3:
            raise ModelError(f"forward kinematics ill-conditioned at q_a = {q_a.tolist()} (elbows collinear)")
        q_e = np.asarray(self.f_fk(q_a)).ravel()
        self.check_pose(q_e)
        return q_e

    def jacobians(self, q_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J, J_p)`` at ``q_e`` (checks the pose)."""
        self.check_pose(q_e)
        J, Jp = self.f_jac(np.asarray(q_e, dtype=float))
        return np.asarray(J), np.asarray(Jp)

    def pinocchio_model(self):
        """The open-chain system as a Pinocchio model plus the two tip-closure constraints.

        Returns ``(model, constraint_models, joint_order)`` (constraint models as a
        ``pin.StdVec_RigidConstraintModel``); ``joint_order[k]`` is the
        index of ``theta = [q_a; q_b]`` held by Pinocchio's ``q[k]``. Chain 1's tip is
        joined to the tips of chains 2 and 3 by 3-D point contacts (the z rows are
        trivially satisfied in the plane; solve with a proximal setting).
        """
        import pinocchio as pin

        p = self.params
        model = pin.Model()
        order = []
        tips = []
        for i in range(3):
            m1, lc1, I1, m2, lc2, I2 = p.chain_inertia(i)
            j1 = model.addJoint(
                0, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([*self.A[i], 0.0])), f"a{i + 1}"
            )
            model.appendBodyToJoint(
                j1, pin.Inertia(m1, np.array([lc1, 0, 0]), np.diag([1e-4, 1e-4, I1])), pin.SE3.Identity()
            )
            j2 = model.addJoint(
                j1, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([self.l1v[i], 0, 0])), f"b{i + 1}"
            )
            model.appendBodyToJoint(
                j2, pin.Inertia(m2, np.array([lc2, 0, 0]), np.diag([1e-4, 1e-4, I2])), pin.SE3.Identity()
            )
            order += [i, 3 + i]
            tips.append(j2)
        model.gravity.setZero()  # horizontal mechanism: gravity acts along the joint axes
        tip = [pin.SE3(np.eye(3), np.array([self.l2v[i], 0, 0])) for i in range(3)]
        cms = pin.StdVec_RigidConstraintModel()
        for k in (1, 2):
            cms.append(
                pin.RigidConstraintModel(
                    pin.ContactType.CONTACT_3D, model, tips[0], tip[0], tips[k], tip[k], pin.ReferenceFrame.LOCAL
                )
            )
        return model, cms, order
