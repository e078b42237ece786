r"""Slotine–Li tracking controller of the planar 3-RRR in active-joint space (003 baseline).

Shang et al., IEEE TCST 17(2) 2009, Sec. IV, eqs. (44)-(47), after Slotine & Li
(1987/1991). With :math:`e = q_a - q_a^d`:

.. math::

    s = e' + \Lambda e, \qquad q_r' = q_d' - \Lambda e, \qquad q_r'' = q_d'' - \Lambda e',

    \tau_a = M_a q_r'' + C_a q_r' + \hat f_a + A^T\lambda_c - K_D s .

Same dynamics, friction and internal-force compensation, measurement front-end and
minimum-norm projection as the AJ-S law (:mod:`optctl.laws.ajs`); only the error
elimination differs (003 Sec. IV, last paragraph). With
:math:`V = \tfrac12 s^T M_a s`, :math:`V' = -s^T K_D s` (same skew-symmetry argument
and caveat as :func:`optctl.laws.ajs.build_ajs_law`).

Slotine–Li + integral (an extra baseline for 003, not in the paper): the AJ-S error
structure with the ring Laplacian replaced by the identity and no separate
synchronisation term,

.. math::

    E = e + \beta\int_0^t e\,dt,\quad r = E' + \Lambda E,\quad
    q_r' = q_d' - \beta e - \Lambda E,\quad
    \tau_a = M_a q_r'' + C_a q_r' + \hat f_a + A^T\lambda_c - K_D r,

so what AJ-S adds beyond integral action (the coupling through :math:`L = S^TS` and
:math:`K_\varepsilon`) is visible. :math:`V = \tfrac12 r^TM_ar` gives
:math:`V' = -r^TK_Dr`, then :math:`E \to 0` and, as :math:`E' = e' + \beta e`,
:math:`e \to 0`.
"""

from __future__ import annotations

from optctl.laws.ajs import TRACKING_I_PARAM_NAMES, TRACKING_PARAM_NAMES, build_joint_law
from optctl.models.planar3rrr import Planar3RRR
from optctl.protocol import CasadiLaw

__all__ = ["TRACKING_PARAM_NAMES", "TRACKING_I_PARAM_NAMES", "build_tracking_law", "build_tracking_i_law"]


def build_tracking_law(
    model: Planar3RRR,
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
) -> CasadiLaw:
    """The Slotine–Li tracking law (003 eq. 47) as a :class:`CasadiLaw` named ``"tracking"``.

    Signature as :func:`optctl.laws.ajs.build_ajs_law`; ``p = [Lambda, K_D, wc_v, wc_a]``.
    """
    return build_joint_law(model, "tracking", dt_s=dt_s, gains=gains, velocity=velocity, q_jerk=q_jerk)


def build_tracking_i_law(
    model: Planar3RRR,
    *,
    dt_s: float | None = None,
    gains: dict | None = None,
    velocity: str = "diff-lpf",
    q_jerk: float = 1e3,
) -> CasadiLaw:
    """Slotine–Li + integral (module doc) as a :class:`CasadiLaw` named ``"tracking-i"``.

    ``p = [Lambda, K_D, beta, wc_v, wc_a]`` (:data:`TRACKING_I_PARAM_NAMES`).
    """
    return build_joint_law(model, "tracking-i", dt_s=dt_s, gains=gains, velocity=velocity, q_jerk=q_jerk)
