r"""Public builders of the force-commanding linear MPCs (one recipe for experiments and codegen).

Both the linear-MPC cascades of ``compare-analytic-mpc`` and the embedded-OSQP
packages of :mod:`optctl.codegen.mpc_osqp` / :mod:`optctl.codegen.mpc_law` build their
QP from the same masked outer-loop model (per leg ``[q, v, F]``, input the desired
force ``F*``, :mod:`optctl.mpc.linear`) and the same kind of weights and bounds. This
module is that one recipe:

- :func:`leg_mpc_kwargs` — the :class:`~optctl.mpc.linear.LinearMPC` keywords from
  physical quantities: stage weight :math:`Q = q_p C^\top C + \mathrm{diag}(0, q_v,
  q_F)` per leg, :math:`R = r I`, state bounds per leg (stroke, velocity, force; each
  optionally soft), input and input-rate bounds, QP scaling. Every keyword has the
  name and unit of the quantity it sets.
- :func:`linear_mpc_for_rig` — the whole design for a rig (an
  :class:`optctl.rig.Rig` or a design :class:`~optctl.models.stewart.Platform`), the
  recipe justified in ``experiments/compare_analytic_mpc.py``: coupled joint-space
  model :math:`M_q = J^{-\top} M J^{-1}` at the neutral pose (or one leg's masked
  model with its diagonal mass, ``leg=i``), weights from the outer-loop bandwidth
  (:math:`q_p = \omega_c^4 \bar m^2 r`: LQR poles of a Butterworth pair at
  :math:`\omega_c` for a mass driven by a force), desired force within the supply
  range, its rate within a fraction of the inner loop's force-rate authority, stroke
  and velocity bounds from the stroke and the valve's full-opening speeds (soft).
  Returns a :class:`LinearMPCDesign` whose :meth:`~LinearMPCDesign.build` makes the
  linear, cross-coupled or offset-free MPC.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from optctl.exceptions import ConfigError

__all__ = ["leg_mpc_kwargs", "linear_mpc_for_rig", "LinearMPCDesign", "VARIANTS"]

#: What :meth:`LinearMPCDesign.build` can make.
VARIANTS = ("linear", "crosscoupled", "offset-free")


def _legs(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ConfigError(f"leg_mpc_kwargs: {name} must be a number or {n} values (one per leg), got shape {a.shape}")
    return a


def leg_mpc_kwargs(
    n: int,
    *,
    A,
    B,
    E=None,
    dt_s: float,
    N: int,
    q_pos_per_m2: float,
    r_force_per_N2: float,
    q_vel_s2_per_m2: float = 0.0,
    q_force_per_N2: float = 0.0,
    stroke_lb_m=-np.inf,
    stroke_ub_m=np.inf,
    v_lb_m_s=-np.inf,
    v_ub_m_s=np.inf,
    F_lb_N=-np.inf,
    F_ub_N=np.inf,
    u_lb_N=-np.inf,
    u_ub_N=np.inf,
    du_lb_N_s=-np.inf,
    du_ub_N_s=np.inf,
    soft_stroke: bool = False,
    soft_velocity: bool = False,
    soft_weight: tuple[float, float] | None = None,
    x_scale: Sequence[float] = (0.01, 0.1, 1e4),
    u_scale_N: float = 1e4,
    preview: bool = False,
    settings: dict | None = None,
) -> dict[str, Any]:
    r"""Keywords of :class:`~optctl.mpc.linear.LinearMPC` (and its variants) for ``n`` legs.

    States interleaved per leg ``[q_i - q_{n,i}, v_i, F_i]`` (m, m/s, N), input the
    desired leg forces (N).

    Parameters
    ----------
    n : int
        Number of legs.
    A, B, E : array_like
        Discrete model (``E``: disturbance input, the lumped leg load), e.g. from
        :func:`optctl.mpc.linear.masked_actuator_model` or
        :func:`optctl.mpc.linear.joint_space_masked_model`. ``A, B`` are not part of
        the returned keywords (they are positional for ``LinearMPC``); ``E`` is.
    dt_s, N : float, int
        Sample period [s] and horizon [samples].
    q_pos_per_m2, q_vel_s2_per_m2, q_force_per_N2 : float
        Stage weights on the position error [1/m^2] (through ``C``), velocity
        [s^2/m^2] and force [1/N^2] deviations.
    r_force_per_N2 : float
        Input weight [1/N^2].
    stroke_lb_m, stroke_ub_m, v_lb_m_s, v_ub_m_s, F_lb_N, F_ub_N : float or (n,)
        State bounds per leg (position relative to the model's origin).
    u_lb_N, u_ub_N, du_lb_N_s, du_ub_N_s : float
        Desired-force bounds [N] and rate bounds [N/s].
    soft_stroke, soft_velocity : bool
        Soften the stroke / velocity bounds (exact penalty ``soft_weight``).
    soft_weight : (float, float), optional
        ``(quadratic, linear)`` slack weights (``None``: LinearMPC's default).
    x_scale : (3,) sequence
        Typical magnitudes of ``[q, v, F]`` (QP scaling), repeated per leg.
    u_scale_N : float
        Typical input magnitude [N].
    preview, settings
        As in :class:`~optctl.mpc.linear.LinearMPC`.

    Returns
    -------
    dict
        ``dt_s, N, Q, R, C, E, x_lb, x_ub, u_lb, u_ub, du_lb, du_ub, x_scale, u_scale``
        and, where given, ``soft_x, soft_weight, preview, settings``.
    """
    n = int(n)
    if n < 1:
        raise ConfigError(f"leg_mpc_kwargs: n must be >= 1, got {n}")
    A = np.asarray(A, dtype=float)
    if A.shape != (3 * n, 3 * n) or np.asarray(B).shape != (3 * n, n):
        raise ConfigError(f"leg_mpc_kwargs: A must be ({3 * n}, {3 * n}) and B ({3 * n}, {n}) for {n} legs, "
                          f"got {A.shape} and {np.asarray(B).shape}")
    if not q_pos_per_m2 > 0 or not r_force_per_N2 > 0:
        raise ConfigError("leg_mpc_kwargs: q_pos_per_m2 and r_force_per_N2 must be > 0")
    C = np.zeros((n, 3 * n))
    C[np.arange(n), 3 * np.arange(n)] = 1.0
    Q = q_pos_per_m2 * C.T @ C
    if q_vel_s2_per_m2 or q_force_per_N2:
        Q = Q + np.diag([0.0, float(q_vel_s2_per_m2), float(q_force_per_N2)] * n)

    def stack(a, b, c):
        return np.ravel(np.column_stack([_legs(a, n, "a lower/upper stroke bound"), _legs(b, n, "a velocity bound"),
                                         _legs(c, n, "a force bound")]))

    kw: dict[str, Any] = dict(
        dt_s=float(dt_s), N=int(N), Q=Q, R=r_force_per_N2 * np.eye(n), C=C,
        E=None if E is None else np.asarray(E, dtype=float),
        x_lb=stack(stroke_lb_m, v_lb_m_s, F_lb_N), x_ub=stack(stroke_ub_m, v_ub_m_s, F_ub_N),
        u_lb=u_lb_N, u_ub=u_ub_N, du_lb=du_lb_N_s, du_ub=du_ub_N_s,
        x_scale=[float(v) for v in x_scale] * n, u_scale=[float(u_scale_N)] * n,
    )
    if len(x_scale) != 3:
        raise ConfigError(f"leg_mpc_kwargs: x_scale needs 3 values ([q, v, F]), got {len(x_scale)}")
    if soft_stroke or soft_velocity:
        kw["soft_x"] = [bool(soft_stroke), bool(soft_velocity), False] * n
    if soft_weight is not None:
        kw["soft_weight"] = tuple(soft_weight)
    if preview:
        kw["preview"] = True
    if settings is not None:
        kw["settings"] = dict(settings)
    return kw


@dataclass
class LinearMPCDesign:
    """A rig's force-commanding linear MPC design (:func:`linear_mpc_for_rig`).

    Attributes
    ----------
    A, B : ndarray
        Discrete model at the neutral pose.
    kwargs : dict
        :func:`leg_mpc_kwargs` output (everything but ``A, B``).
    legs : tuple of int
        The legs modelled (all, or the one of ``leg=i``).
    q_neutral_m : ndarray
        Neutral leg lengths of those legs [m] (the model's position origin).
    info : dict
        Derived quantities (JSON-ready): ``q_p_per_m2, m_bar_kg, ki_model_per_s,
        F_range_N, dF_max_N_s, v_max_m_s, W_sync, F_static_N, Mq_diag_kg``.
    """

    A: np.ndarray
    B: np.ndarray
    kwargs: dict[str, Any]
    legs: tuple[int, ...]
    q_neutral_m: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def build(self, variant: str = "linear", *, name: str | None = None, **overrides: Any):
        """The MPC: ``"linear"`` (:class:`~optctl.mpc.linear.LinearMPC`), ``"crosscoupled"``
        (:class:`~optctl.mpc.crosscoupled.CrossCoupledMPC`, ``W_sync`` = ``info["W_sync"]``,
        nominal sync matrix at the neutral lengths) or ``"offset-free"``
        (:class:`~optctl.mpc.offset_free.OffsetFreeMPC`, measured disturbance).
        ``overrides`` replace LinearMPC keywords (e.g. ``warm_start=False``)."""
        kw = {**self.kwargs, **overrides}
        if variant == "linear":
            from optctl.mpc.linear import LinearMPC

            return LinearMPC(self.A, self.B, name=name or "mpc-linear", **kw)
        if variant == "crosscoupled":
            from optctl.mpc.crosscoupled import CrossCoupledMPC

            kw.setdefault("W_sync", self.info["W_sync"])
            kw.setdefault("q0_m", self.q_neutral_m)
            kw.setdefault("T_update", "nominal")
            return CrossCoupledMPC(self.A, self.B, name=name or "mpc-crosscoupled", **kw)
        if variant == "offset-free":
            from optctl.mpc.offset_free import OffsetFreeMPC

            kw.setdefault("estimator", "measured")
            return OffsetFreeMPC(self.A, self.B, name=name or "mpc-offset-free", **kw)
        raise ConfigError(f"unknown MPC variant {variant!r}; use one of {', '.join(VARIANTS)}")


def linear_mpc_for_rig(
    rig,
    *,
    leg: int | None = None,
    N: int = 20,
    dt_s: float | None = None,
    ki_per_s: float = 150.0,
    ki_lag: float = 1.46,
    omega_c_rad_s: float = 50.0,
    r_force_per_N2: float = 1e-6,
    df_fraction: float = 0.5,
    v_fraction: float = 0.85,
    stroke_margin_m: float = 0.010,
    soft_weight: tuple[float, float] = (1e6, 1e4),
    osqp_max_iter: int = 400,
    osqp_eps: float = 1e-3,
    preview: bool = True,
) -> LinearMPCDesign:
    r"""The force-commanding linear MPC of ``rig`` (module docstring; defaults = the
    settings of ``compare-analytic-mpc``).

    Parameters
    ----------
    rig : optctl.rig.Rig or optctl.models.stewart.Platform
        Anything with ``platform()`` (a rig) or a design platform itself.
    leg : int, optional
        ``None``: all legs, coupled through :math:`M_q` (pose-independent model at the
        neutral pose); ``i``: leg ``i`` alone (masked model with mass ``M_q[i, i]``).
    N : int
        Horizon [samples].
    dt_s : float, optional
        Sample period [s]; default the rig's control period (a platform: 2 ms).
    ki_per_s : float
        Gain of the force inner loop under the MPC [1/s]; the model's force lag is
        ``ki_per_s / ki_lag`` (the 500 Hz loop's effective lag, ``laws/cascade.py``).
    omega_c_rad_s : float
        Outer-loop bandwidth [rad/s]: ``q_p = omega_c^4 m_bar^2 r``.
    r_force_per_N2 : float
        Input weight [1/N^2] (scale only).
    df_fraction : float
        Desired-force rate bound as a fraction of the inner loop's input gain at
        mid-stroke (:func:`optctl.laws.cascade.g_floor` / 0.02).
    v_fraction : float
        Velocity bound as a fraction of the full-opening speeds against the mean static
        leg load (:func:`optctl.laws.mpc_cascade.valve_velocity_limits`).
    stroke_margin_m : float
        Stroke band kept free at each end [m].
    soft_weight : (float, float)
        Exact-penalty weights of the soft stroke and velocity bounds.
    osqp_max_iter, osqp_eps : int, float
        OSQP iteration budget per solve and tolerances (scaled QP).
    preview : bool
        The reference is the ``N + 1`` future samples.

    Returns
    -------
    LinearMPCDesign
    """
    from optctl.laws.cascade import force_limits, g_floor
    from optctl.laws.mpc_cascade import valve_velocity_limits
    from optctl.mpc.linear import joint_space_masked_model, masked_actuator_model

    d = rig.platform() if hasattr(rig, "platform") and callable(rig.platform) else rig
    if dt_s is None:
        dt_s = float(getattr(rig, "dt_s", 0.002))
    n_all = d.n
    if leg is not None and not 0 <= int(leg) < n_all:
        raise ConfigError(f"linear_mpc_for_rig: leg must be in 0..{n_all - 1} (or None for all legs), got {leg}")
    X0 = d.X0
    J = d.jacobian_num(X0)
    Ji = np.linalg.inv(J) if n_all == 6 else np.linalg.pinv(J)
    M, _, G = (np.asarray(v, float) for v in d.dynamics(X0, np.zeros(6)))
    Mq = Ji.T @ M @ Ji
    F_static = np.linalg.solve(J.T, G.reshape(-1)) if n_all == 6 else np.linalg.lstsq(J.T, G.reshape(-1), rcond=None)[0]
    q_n_all = d.lengths(X0)
    cyl = d.cylinder
    ki_model = ki_per_s / ki_lag
    if leg is None:
        f = joint_space_masked_model(d, ki_model, dt_s)
        A, B, E = (np.asarray(v, float) for v in f(np.r_[np.zeros(4 * n_all), X0]))
        legs = tuple(range(n_all))
    else:
        i = int(leg)
        mdl = masked_actuator_model(float(Mq[i, i]), ki_model, dt_s, n=1)
        A, B, E = mdl["A"], mdl["B"], mdl["E"]
        legs = (i,)
    n = len(legs)
    qn = np.asarray(q_n_all, float)[list(legs)] if leg is not None else q_n_all
    m_bar = float(np.mean(np.diag(Mq)))
    q_p = omega_c_rad_s**4 * m_bar**2 * r_force_per_N2
    Fmin, Fmax = force_limits(cyl)
    g_mid = g_floor(cyl) / 0.02
    v_ext, v_ret = valve_velocity_limits(cyl, float(np.mean(F_static)))
    lo = d.params.q_min_m + stroke_margin_m - qn
    hi = d.params.q_min_m + d.params.stroke_m - stroke_margin_m - qn
    kw = leg_mpc_kwargs(
        n, A=A, B=B, E=E, dt_s=dt_s, N=N, q_pos_per_m2=q_p, r_force_per_N2=r_force_per_N2,
        stroke_lb_m=lo, stroke_ub_m=hi, v_lb_m_s=-v_fraction * v_ret, v_ub_m_s=v_fraction * v_ext,
        u_lb_N=Fmin, u_ub_N=Fmax, du_lb_N_s=-df_fraction * g_mid, du_ub_N_s=df_fraction * g_mid,
        soft_stroke=True, soft_velocity=True, soft_weight=soft_weight, preview=preview,
        settings={"max_iter": osqp_max_iter, "eps_abs": osqp_eps, "eps_rel": osqp_eps},
    )
    # settings first, as compare-analytic-mpc always built them (keyword order is not semantic)
    kw = {"settings": kw.pop("settings"), **kw}
    info = {
        "q_p_per_m2": q_p, "m_bar_kg": m_bar, "ki_model_per_s": ki_model, "F_range_N": (Fmin, Fmax),
        "dF_max_N_s": df_fraction * g_mid, "v_max_m_s": (v_fraction * v_ext, v_fraction * v_ret),
        "W_sync": q_p * float(np.mean(q_n_all)) ** 2 / 4.0, "F_static_N": F_static.tolist(),
        "Mq_diag_kg": np.diag(Mq).tolist(),
    }
    return LinearMPCDesign(A, B, kw, legs, np.asarray(qn, float), info)
