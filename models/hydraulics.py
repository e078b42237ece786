r"""Valve-controlled hydraulic cylinders (seed 001 model), symbolic and numeric.

Chamber 1 is the cap side (area :math:`A_1`), chamber 2 the rod side (:math:`A_2`);
the piston displacement is :math:`x_L = q - q_0` (leg length minus fully retracted
length), :math:`x_L \in [0, L]`. Pressures are absolute [Pa]. From Pi & Wang,
*Mechatronics* 2010 (seed 001, Eqs. 1–6):

.. math::

    V_1(x_L)\,\dot P_1 &= \beta(P_1)\,\bigl(-A_1 \dot x_L + Q_1 - C_t (P_1 - P_2)\bigr) \\
    V_2(x_L)\,\dot P_2 &= \beta(P_2)\,\bigl( A_2 \dot x_L - Q_2 + C_t (P_1 - P_2)\bigr) \\
    V_1 = V_{10} + A_1 x_L, &\qquad V_2 = V_{20} + A_2 (L - x_L) \\
    Q_1 = k_q x_v \sqrt[\ast]{\Delta P_1}, &\qquad
    \Delta P_1 = \begin{cases} P_s - P_1 & x_v \ge 0 \\ P_1 - P_r & x_v < 0 \end{cases} \\
    Q_2 = k_q x_v \sqrt[\ast]{\Delta P_2}, &\qquad
    \Delta P_2 = \begin{cases} P_2 - P_r & x_v \ge 0 \\ P_s - P_2 & x_v < 0 \end{cases}

:math:`\sqrt[\ast]{\cdot}` is the signed, regularised root
:math:`\sqrt[\ast]{d} = d\,(d^2 + d_r^2)^{-1/4}`: equal to :math:`\operatorname{sign}(d)\sqrt{|d|}`
for :math:`|d| \gg d_r`, smooth through zero (no NaN, finite derivative), and it lets
flow reverse when a chamber is pushed above supply — what a real valve does.

Cavitation floor: the plant uses a pressure-dependent bulk modulus
:math:`\beta(P) = \beta_e P^2 / (P^2 + p_{knee}^2)` (air release softens the oil at low
absolute pressure), so :math:`\dot P \to 0` as :math:`P \to 0` and absolute pressure
never goes negative. The design model (controllers) uses the constant :math:`\beta_e`.

Valve: the design side is static, :math:`x_v = u` (normalised spool opening, seed 001
"valve dynamics neglected"); the plant side is a second-order spool
:math:`\ddot x_v = \omega_v^2 (\operatorname{sat}(u) - x_v) - 2\zeta\omega_v \dot x_v` with a
spool rate limit and the stroke limit :math:`|x_v| \le 1` applied to the flow.

Friction (plant): :math:`F_f = F_c\,\dot x_L/\sqrt{\dot x_L^2 + v_c^2} + b\,\dot x_L`, opposing motion.

The flow gain follows Moog's rating convention (rated flow at the rated total drop,
half of it across each land): :math:`k_q = Q_N / \sqrt{\Delta p_N / 2}`.

Every function below works on CasADi ``SX``/``MX`` symbols and on floats, so the same
expressions build the simulator, the laws and the generated C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from optctl.models.config import Field

__all__ = [
    "CylinderParams",
    "CYLINDER_SCHEMA",
    "load_cylinder",
    "cylinder_from_sections",
    "ssqrt",
    "chamber_volumes",
    "orifice_flows",
    "valve_drops",
    "bulk_modulus",
    "pressure_rates",
    "fluid_force",
    "friction_force",
    "valve_rates",
    "inner_loop_fg",
    "hydraulic_natural_frequency",
    "equilibrium_pressures",
]

# hi=...: generous physical bounds; a typo (1e308 Pa) is a ConfigError stating the range
CYLINDER_SCHEMA: dict[str, dict[str, Field]] = {
    "cylinder": {
        "d_piston_m": Field(positive=True, hi=10.0),
        "d_rod_m": Field(nonneg=True, hi=10.0),
        "stroke_m": Field(positive=True, hi=100.0),
        "V10_m3": Field(positive=True, hi=10.0),
        "V20_m3": Field(positive=True, hi=10.0),
        "Ct_m3_per_s_Pa": Field(nonneg=True, hi=1.0e-6),
        "F_coulomb_N": Field(nonneg=True, hi=1.0e7),
        "b_viscous_Ns_per_m": Field(nonneg=True, hi=1.0e9),
        "v_coulomb_m_s": Field(positive=True, hi=10.0),
        "symmetric": Field("bool", optional=True, default=False),
        "A_eff_m2": Field(positive=True, optional=True, default=None, hi=100.0),
    },
    "valve": {
        "Q_rated_m3_s": Field(positive=True, hi=10.0),
        "dp_rated_Pa": Field(positive=True, hi=1.0e9),
        "omega_v_rad_s": Field(positive=True, hi=1.0e6),
        "zeta_v": Field(positive=True, hi=100.0),
        "v_spool_max_per_s": Field(positive=True, hi=1.0e4),
        "u_max": Field(positive=True, hi=1.0e3),
    },
    "fluid": {
        "p_supply_Pa": Field(positive=True, hi=1.0e9),
        "p_return_Pa": Field(nonneg=True, hi=1.0e9),
        "beta_e_Pa": Field(positive=True, hi=1.0e11),
        "p_knee_Pa": Field(nonneg=True, hi=1.0e9),
        "dp_reg_Pa": Field(positive=True, hi=1.0e9),
    },
}


@dataclass(frozen=True)
class CylinderParams:
    """Parameters of one valve-controlled cylinder (SI, absolute pressures).

    For a single-rod cylinder ``A1_m2 > A2_m2``; for the symmetric (double-rod)
    variant ``A1_m2 == A2_m2`` and ``symmetric`` is true.
    """

    A1_m2: float  # cap-side piston area [m^2]
    A2_m2: float  # rod-side annulus area [m^2]
    stroke_m: float  # piston stroke L [m]
    V10_m3: float  # cap-side dead volume [m^3]
    V20_m3: float  # rod-side dead volume [m^3]
    Ct_m3_per_s_Pa: float  # internal leakage coefficient [m^3/(s Pa)]
    beta_e_Pa: float  # effective bulk modulus [Pa]
    p_supply_Pa: float  # supply pressure (absolute) [Pa]
    p_return_Pa: float  # return pressure (absolute) [Pa]
    kq: float  # flow gain at full opening [m^3/s/sqrt(Pa)]
    dp_reg_Pa: float  # sqrt regularisation width [Pa]
    p_knee_Pa: float  # air-release knee of beta(P) (0 disables) [Pa]
    F_coulomb_N: float  # Coulomb friction [N]
    b_viscous_Ns_per_m: float  # viscous friction [N s/m]
    v_coulomb_m_s: float  # tanh smoothing velocity [m/s]
    omega_v_rad_s: float  # spool natural frequency [rad/s]
    zeta_v: float  # spool damping ratio [-]
    v_spool_max_per_s: float  # spool rate limit [1/s]
    u_max: float  # command limit (normalised) [-]
    symmetric: bool = False

    def with_(self, **changes: Any) -> "CylinderParams":
        """A copy with some fields changed (parameter mismatch studies)."""
        return replace(self, **changes)


def cylinder_from_sections(sec: dict[str, dict[str, Any]], source: str = "") -> CylinderParams:
    """Build :class:`CylinderParams` from validated ``[cylinder]``, ``[valve]``, ``[fluid]``."""
    from optctl.exceptions import ConfigError

    c, v, f = sec["cylinder"], sec["valve"], sec["fluid"]
    if c["symmetric"]:
        if c["A_eff_m2"] is not None:
            A1 = A2 = c["A_eff_m2"]
        else:
            A1 = A2 = math.pi / 4 * (c["d_piston_m"] ** 2 - c["d_rod_m"] ** 2)
    else:
        A1 = math.pi / 4 * c["d_piston_m"] ** 2
        A2 = A1 - math.pi / 4 * c["d_rod_m"] ** 2
    if A2 <= 0:
        raise ConfigError(f"{source}: [cylinder] d_rod_m: rod must be thinner than the piston")
    if f["p_return_Pa"] >= f["p_supply_Pa"]:
        raise ConfigError(f"{source}: [fluid] p_return_Pa: must be below p_supply_Pa")
    kq = v["Q_rated_m3_s"] / math.sqrt(v["dp_rated_Pa"] / 2.0)
    return CylinderParams(
        A1_m2=A1,
        A2_m2=A2,
        stroke_m=c["stroke_m"],
        V10_m3=c["V10_m3"],
        V20_m3=c["V20_m3"],
        Ct_m3_per_s_Pa=c["Ct_m3_per_s_Pa"],
        beta_e_Pa=f["beta_e_Pa"],
        p_supply_Pa=f["p_supply_Pa"],
        p_return_Pa=f["p_return_Pa"],
        kq=kq,
        dp_reg_Pa=f["dp_reg_Pa"],
        p_knee_Pa=f["p_knee_Pa"],
        F_coulomb_N=c["F_coulomb_N"],
        b_viscous_Ns_per_m=c["b_viscous_Ns_per_m"],
        v_coulomb_m_s=c["v_coulomb_m_s"],
        omega_v_rad_s=v["omega_v_rad_s"],
        zeta_v=v["zeta_v"],
        v_spool_max_per_s=v["v_spool_max_per_s"],
        u_max=v["u_max"],
        symmetric=bool(c["symmetric"]),
    )


def load_cylinder(name_or_path: str | Path = "zju6dof") -> CylinderParams:
    """Load the cylinder, valve and fluid sections of a platform parameter file.

    Only the ``[cylinder]``, ``[valve]`` and ``[fluid]`` sections are validated here;
    other sections of the same file belong to the platform model.
    """
    from optctl.models.config import read_toml, validate

    path, data = read_toml(name_or_path)
    sub = {k: data.get(k, {}) for k in CYLINDER_SCHEMA}
    sec = validate(sub, CYLINDER_SCHEMA, str(path))
    return cylinder_from_sections(sec, str(path))


def _if(c, a, b):
    """``a if c else b`` for floats and CasADi symbols alike."""
    if isinstance(c, (bool, int, float)):
        return a if c else b
    return ca.if_else(c, a, b)


def ssqrt(d, d_reg):
    r"""Signed regularised square root :math:`d\,(d^2 + d_r^2)^{-1/4}` (smooth, no NaN)."""
    # two square roots, not pow(., 0.25): the hardware sqrt is ~5x cheaper in the plant loop
    sq = ca.sqrt if isinstance(d, (ca.SX, ca.MX, ca.DM)) else np.sqrt
    return d / sq(sq(d * d + d_reg * d_reg))


def chamber_volumes(xL, p: CylinderParams):
    """Chamber volumes ``(V1, V2)`` [m^3] at piston displacement ``xL`` [m]."""
    return p.V10_m3 + p.A1_m2 * xL, p.V20_m3 + p.A2_m2 * (p.stroke_m - xL)


def orifice_flows(xv, P1, P2, p: CylinderParams):
    r"""Valve flows ``(Q1, Q2)`` [m^3/s]: into chamber 1 and out of chamber 2.

    ``xv`` is the normalised spool opening (positive extends). Both sign branches of
    seed 001 Eq. (3); continuous at ``xv = 0`` because the flow vanishes there.
    """
    dP1, dP2 = valve_drops(xv >= 0, P1, P2, p)
    return p.kq * xv * ssqrt(dP1, p.dp_reg_Pa), p.kq * xv * ssqrt(dP2, p.dp_reg_Pa)


def valve_drops(extending, P1, P2, p: CylinderParams):
    """Pressure drops ``(dP1, dP2)`` across the two metering lands [Pa].

    Extending: supply -> chamber 1, chamber 2 -> return; retracting the reverse.
    """
    dP1 = _if(extending, p.p_supply_Pa - P1, P1 - p.p_return_Pa)
    dP2 = _if(extending, P2 - p.p_return_Pa, p.p_supply_Pa - P2)
    return dP1, dP2


def bulk_modulus(P, p: CylinderParams, *, air_release: bool = True):
    r"""Effective bulk modulus [Pa]: :math:`\beta_e P^2/(P^2 + p_{knee}^2)` (plant) or :math:`\beta_e`."""
    if not air_release or p.p_knee_Pa == 0.0:
        return p.beta_e_Pa
    Pp = _if(P > 0, P, 0.0) if not isinstance(P, (int, float)) else max(P, 0.0)
    return p.beta_e_Pa * Pp * Pp / (Pp * Pp + p.p_knee_Pa**2)


def pressure_rates(xL, vL, P1, P2, xv, p: CylinderParams, *, air_release: bool = True):
    """Chamber pressure derivatives ``(dP1/dt, dP2/dt)`` [Pa/s] (seed 001 Eqs. 1–2).

    Parameters
    ----------
    xL, vL : piston displacement [m] and velocity [m/s] (positive extends)
    P1, P2 : absolute chamber pressures [Pa]
    xv : normalised spool opening (already stroke-limited)
    air_release : use the pressure-dependent bulk modulus (plant) instead of beta_e
    """
    V1, V2 = chamber_volumes(xL, p)
    Q1, Q2 = orifice_flows(xv, P1, P2, p)
    QL = p.Ct_m3_per_s_Pa * (P1 - P2)
    b1 = bulk_modulus(P1, p, air_release=air_release)
    b2 = bulk_modulus(P2, p, air_release=air_release)
    return b1 / V1 * (-p.A1_m2 * vL + Q1 - QL), b2 / V2 * (p.A2_m2 * vL - Q2 + QL)


def fluid_force(P1, P2, p: CylinderParams):
    """Net fluid force on the piston ``Fp = A1 P1 - A2 P2`` [N] (positive extends)."""
    return p.A1_m2 * P1 - p.A2_m2 * P2


def friction_force(vL, p: CylinderParams):
    r"""Seal friction [N], Coulomb (smoothed) + viscous; it opposes ``vL``.

    .. math:: F_f = F_c \frac{\dot x_L}{\sqrt{\dot x_L^2 + v_c^2}} + b\,\dot x_L

    The algebraic smooth sign has the same role as :math:`\tanh(\dot x_L / v_c)`
    (within 0.1 F_c for |v| > 3 v_c) and is cheaper in the plant's inner loop.
    """
    sq = ca.sqrt if isinstance(vL, (ca.SX, ca.MX, ca.DM)) else np.sqrt
    return p.F_coulomb_N * vL / sq(vL * vL + p.v_coulomb_m_s**2) + p.b_viscous_Ns_per_m * vL


def _sat(x, lim):
    if isinstance(x, (int, float)):
        return min(max(x, -lim), lim)
    return ca.fmin(ca.fmax(x, -lim), lim)


def valve_rates(xv, vv, u, p: CylinderParams):
    r"""Plant-side spool dynamics ``(dxv/dt, dvv/dt)``.

    .. math::

        \dot x_v = \operatorname{sat}_{v_{max}}(v_v), \qquad
        \dot v_v = \omega_v^2 (\operatorname{sat}_{u_{max}}(u) - x_v) - 2 \zeta \omega_v v_v

    The flow uses the stroke-limited opening ``sat(xv, 1)`` (see :func:`spool_opening`).
    """
    us = _sat(u, p.u_max)
    return _sat(vv, p.v_spool_max_per_s), p.omega_v_rad_s**2 * (us - xv) - 2 * p.zeta_v * p.omega_v_rad_s * vv


def spool_opening(xv):
    """Stroke-limited spool opening used by the flow law."""
    return _sat(xv, 1.0)


__all__.append("spool_opening")


def inner_loop_fg(xL, vL, P1, P2, branch, p: CylinderParams):
    r"""Design model of the force dynamics :math:`\dot F_p = f + g u` (seed 001 Eq. 10).

    .. math::

        f &= -\dot x_L \beta_e \left(\frac{A_1^2}{V_1} + \frac{A_2^2}{V_2}\right)
             - \beta_e C_t (P_1 - P_2)\left(\frac{A_1}{V_1} + \frac{A_2}{V_2}\right) \\
        g &= \beta_e k_q \left(\frac{A_1 \sqrt[\ast]{\Delta P_1}}{V_1}
             + \frac{A_2 \sqrt[\ast]{\Delta P_2}}{V_2}\right)

    with the static valve :math:`x_v = u` and :math:`\Delta P_{1,2}` chosen by
    ``branch`` (+1: extending, :math:`u \ge 0`; −1: retracting). ``g > 0`` on both
    branches while the pressures lie between return and supply.
    """
    V1, V2 = chamber_volumes(xL, p)
    b = p.beta_e_Pa
    f = -vL * b * (p.A1_m2**2 / V1 + p.A2_m2**2 / V2) - b * p.Ct_m3_per_s_Pa * (P1 - P2) * (
        p.A1_m2 / V1 + p.A2_m2 / V2
    )
    dP1, dP2 = valve_drops(branch >= 0, P1, P2, p)
    g = b * p.kq * (p.A1_m2 * ssqrt(dP1, p.dp_reg_Pa) / V1 + p.A2_m2 * ssqrt(dP2, p.dp_reg_Pa) / V2)
    return f, g


def hydraulic_natural_frequency(xL: float, m_kg: float, p: CylinderParams) -> float:
    r"""Hydraulic natural frequency :math:`\sqrt{\beta_e (A_1^2/V_1 + A_2^2/V_2)/m}` [rad/s]."""
    V1, V2 = chamber_volumes(xL, p)
    return math.sqrt(p.beta_e_Pa * (p.A1_m2**2 / V1 + p.A2_m2**2 / V2) / m_kg)


def equilibrium_pressures(F_load_N: float, p: CylinderParams) -> tuple[float, float]:
    r"""Chamber pressures holding a static load with the valve centred.

    With a critically lapped valve at null and leakage, the steady state satisfies
    :math:`A_1 P_1 - A_2 P_2 = F` and :math:`Q_1 = Q_2` at :math:`x_v \to 0`, i.e.
    equal pressure drops :math:`P_s - P_1 = P_2 - P_r` (the null-pressure balance of a
    matched valve). Returns ``(P1, P2)`` [Pa].
    """
    A1, A2 = p.A1_m2, p.A2_m2
    # A1 P1 - A2 (Ps + Pr - P1) = F
    P1 = (F_load_N + A2 * (p.p_supply_Pa + p.p_return_Pa)) / (A1 + A2)
    return P1, p.p_supply_Pa + p.p_return_Pa - P1
