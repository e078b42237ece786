r"""Allocation-aware MPC + seed-001 force inner loop on the redundant shaking table.

Issue 8, formulation 5, as a controller of ``seed002b-shaking-table``: one QP plans
the motion *and* the distribution of the wrench over the :math:`n = 8` actuators
(:class:`optctl.mpc.linear.AllocationAwareMPC`, model
:func:`optctl.mpc.linear.allocation_aware_model`), the seed-001 feedback-linearising
force loop (Pi & Wang, Mechatronics 2010, eqs. 29-37;
:func:`optctl.laws.cascade.inner_loop_expr`, symmetric cylinder) tracks the planned
forces. Same shape as :class:`optctl.laws.shaking_table.CascadeQPController` with the
MPC in place of "task-space PID -> wrench -> QP allocation":

.. math::

    \hat X_k &= \mathrm{FK}(q_k;\ \hat X_{k-1}),\qquad
    \hat{\dot X}_k = a\,\hat{\dot X}_{k-1} + (1 - a)(\hat X_k - \hat X_{k-1})/T \\
    \hat f_k &= A (P_1 - P_2) - \hat F_f(J \hat{\dot X}_k)
      \qquad\text{(leg force = fluid force - friction model)}\\
    f^\star &= \text{first move of}\ \min \sum_{j=0}^{N-1}
      \lVert X_j - X^r_j\rVert^2_{Q_X} + \lVert \dot X_j - \dot X^r_j\rVert^2_{Q_{\dot X}}
      + W_{int}\, f_j^\top P_N f_j + r_f \lVert f^\star_j - \bar f_j\rVert^2 + \text{terminal} \\
    &\quad \text{s.t.}\ M_0 \ddot X = J_0^\top f - w,\ \dot f = k_i (f^\star - f)\ \text{(ZOH)},\
       \underline f \le f^\star_j \le \overline f \\
    u &= \text{seed-001 inner loop}(F_{pd} = f^\star + \hat F_f,\ \dot F_{pd} = 0,\ k_i)

:math:`w = \hat G(\hat X) + \hat C \hat{\dot X}` (design model, measured disturbance),
:math:`M_0, J_0` the design model at the home pose (a time-invariant QP; the 60 mm
heave changes :math:`J` by a few per cent, which the feedback absorbs). The inner loop
runs *without* the :math:`\dot F_{pd}` feed-forward so that the closed inner loop is
exactly the first-order lag :math:`\dot f = k_i (f^\star - f)` the MPC predicts
(as :class:`optctl.laws.mpc_cascade.MPCForceCascade`, which found
:math:`k_i \approx 150` /s the right inner-loop gain under an MPC).

Reference preview. The step protocol gives the current ``[X_d, Xd_d, Xdd_d]`` only;
the horizon's positions are its second-order Taylor extrapolation
:math:`X^r_j = X_d + \dot X_d jT + \tfrac12 \ddot X_d (jT)^2` (for the 2 Hz, 60 mm
heave and N = 15 (30 ms) the truncation error is below
:math:`A\omega^3 (NT)^3/6 = 0.3` mm). The MPC's steady-state targets are replaced by
dynamically consistent ones (:class:`_TrajectoryTargetMPC`): :math:`\bar X_j = X^r_j`,
:math:`\bar{\dot X}_j = \dot X^r_j`, :math:`\bar f_j = (J_0^\top)^+ (M_0 \ddot X^r_j + w)`
(minimum norm: zero internal force), :math:`\bar f^\star_j = \bar f_j + \dot{\bar f}_j/k_i`.
A slow integral of the position error shifts the reference
(:math:`X^r \leftarrow X^r + k_{I} \int (X_d - \hat X) dt`, clamped) to remove the
offset the payload / friction mismatch leaves (the MPC has no disturbance model);
:math:`k_I = 2` /s, some 40 times below the position bandwidth :math:`\omega_c`, so it
does not change the designed loop.

Weights (analytic starts; two of them then searched):

- :math:`r_f = 1/(p_s A)^2 = 1/(36.4\ \text{kN})^2 = 7.5\cdot10^{-10}` per N²
  (Bryson's rule on the actuator force scale);
- :math:`W_{int}` from the null-space pole (:func:`internal_force_weight`): in the
  null space of :math:`J_0^\top` the force states do not move the table, so each
  null direction is the scalar loop :math:`f^+ = a f + b f^\star`,
  :math:`a = e^{-k_i T}`, :math:`b = 1 - a`, cost :math:`W_{int} f^2 + r_f f^{\star 2}`,
  whose LQR pole is :math:`p = a - bK`. Inverting the scalar DARE for a chosen
  :math:`p` (:math:`K = (a - p)/b`, :math:`P = r_f K/(b p)`,
  :math:`W_{int} = P(1 - a^2 + abK)`) gives the weight. We take
  :math:`p = e^{-2 k_i T} = 0.55` (internal force decays at twice the inner-loop
  rate): :math:`W_{int} = 3.1\, r_f`. Bryson's rule
  (:math:`W_{int} = 1/(0.1\ \text{MPa}\cdot A)^2 = 7.9\cdot10^4 r_f`) was tried first:
  it makes the null-space loop dead-beat (:math:`p \approx 0`, :math:`K = 2.86`),
  which the valve and pressure-filter delays the model omits do not tolerate: with
  the tuning's 1.5 x valve-gain margin run the internal force rose to 17 MPa rms;
- :math:`Q_{\dot X} = 0`;
- :math:`Q_{X,j}` per task axis from a target closed-loop bandwidth
  :math:`\omega_c`: with the minimum-norm split :math:`f = (J_0^\top)^+ F`, a wrench
  component :math:`F_j` costs :math:`r_f [(J_0^\top J_0)^{-1}]_{jj} F_j^2`; for the
  decoupled axis :math:`M_{0,jj}\ddot X_j = F_j` the LQR with weights
  :math:`(Q_{X,j}, r_{eff,j})` closes the Butterworth loop
  :math:`s^2 + \sqrt2\,\omega_c s + \omega_c^2` with
  :math:`\omega_c^4 = Q_{X,j}/(r_{eff,j} M_{0,jj}^2)`, hence
  :math:`Q_{X,j} = \omega_c^4\, r_f\, [(J_0^\top J_0)^{-1}]_{jj}\, M_{0,jj}^2`
  (one bandwidth for all six axes; ``Q_Xdot = 0`` keeps :math:`\zeta = 1/\sqrt2`).
  The analytic start is :math:`\omega_c = k_i/2 = 75` rad/s (below the 150 /s force
  lag the model carries, far below the valve and oil-column modes it does not).

``seed002b-shaking-table`` refines :math:`\omega_c` and :math:`W_{int}` from these
starts with the experiment's recorded coordinate search
(``experiments/_seed002b_common.tune``, the same cost and 1.5 x valve-gain margin run as
every controller there). Seed 0 picks :math:`\omega_c = 210` rad/s and
:math:`W_{int} = 1.87\cdot10^{-8} = 25\, r_f` (null-space pole 0.24): the prediction
carries the 150 /s force lag, so the MPC can close the position loop above it. The first
attempt, plain Bryson weights throughout (:math:`Q_X = 1/(1\ \text{mm})^2 =
1/(1\ \text{mrad})^2 = 10^6`, i.e. :math:`\omega_c` 190-420 rad/s depending on the axis,
:math:`Q_{\dot X} = 1/(0.05\ \text{m/s})^2`, the dead-beat :math:`W_{int}`), made the
planned forces chatter between the bounds on the experiment plant (peak internal force
6.8 MPa, worse than position-only).

Controller state (explicit): ``[X_hat (6), Xd_hat (6), int e (6), E (n m), MPC state
(plan, multipliers, rho, counters), ...]``; the only memory outside it is OSQP's
factorisation / warm-start workspace (solve time, not solution). ``diag`` =
``[f_star (n) N, F_r (m) N, qp_status, qp_iter, qp_us, step_us, fk_res_m]``.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from optctl.allocation import force_bounds, null_basis_function
from optctl.exceptions import ConfigError
from optctl.laws.cascade import inner_loop_expr
from optctl.laws.shaking_table import fk_iterations_expr, home_null_basis, reference_layout
from optctl.models.hydraulics import friction_force
from optctl.models.stewart import Platform
from optctl.mpc.linear import AllocationAwareMPC
from optctl.protocol import Controller, Status, StepInfo

__all__ = ["MPC_ALLOC_WEIGHTS", "MPCAllocController", "internal_force_weight"]

#: Weights (module docstring): omega_c_rad_s target LQR bandwidth [rad/s] (sets Q_X per axis),
#: Q_Xdot [s^2/m^2], W_internal [1/N^2] = 1/(0.1 MPa x 0.0013 m^2)^2, r_force [1/N^2] = 1/(28 MPa x 0.0013 m^2)^2.
#: W_internal None = :func:`internal_force_weight` with the pole exp(-2 ki T).
MPC_ALLOC_WEIGHTS = {"omega_c_rad_s": 75.0, "q_Xdot": 0.0, "W_internal": None, "r_force": 1.0 / (28e6 * 0.0013) ** 2}


def internal_force_weight(ki_per_s: float, dt_s: float, r_force: float, pole: float | None = None) -> float:
    r"""Internal-force weight giving the null-space LQR pole ``pole`` (module docstring).

    .. math::

        a = e^{-k_i T},\ b = 1 - a,\ K = \frac{a - p}{b},\ P = \frac{r_f K}{b p},\
        W_{int} = P\,(1 - a^2 + a b K)

    ``pole`` defaults to :math:`e^{-2 k_i T}`; it must lie in ``(0, a)``.
    """
    a = float(np.exp(-ki_per_s * dt_s))
    b = 1.0 - a
    p = a * a if pole is None else float(pole)
    if not 0.0 < p < a:
        raise ConfigError(f"internal_force_weight: pole must be in (0, {a:.3f}), got {p}")
    K = (a - p) / b
    P = r_force * K / (b * p)
    return float(P * (1.0 - a * a + a * b * K))


class _TrajectoryTargetMPC(AllocationAwareMPC):
    """:class:`AllocationAwareMPC` with dynamically consistent targets along the preview."""

    def setup_targets(self, M0: np.ndarray, J0: np.ndarray, ki: float, dt: float) -> None:
        self._M0, self._JTp, self._ki, self._T = M0, np.linalg.pinv(J0.T), float(ki), float(dt)

    def targets(self, refs, d, A, B, E=None):
        k, n, T = self.k_task, self.n_act, self._T
        X = np.asarray(refs, float)  # (N+1, k) previewed positions (quadratic in time)
        Xe = np.vstack([2 * X[0] - X[1], X, 2 * X[-1] - X[-2]])
        Xd = (Xe[2:] - Xe[:-2]) / (2 * T)
        Xdd = (Xe[2:] - 2 * Xe[1:-1] + Xe[:-2]) / T**2
        w = np.asarray(d, float).reshape(-1)
        fbar = (Xdd @ self._M0.T + w) @ self._JTp.T  # (N+1, n)
        xs = np.hstack([X, Xd, fbar])
        us = fbar[:-1] + (fbar[1:] - fbar[:-1]) / (self._ki * T)
        return xs, us


class MPCAllocController(Controller):
    r"""Allocation-aware MPC -> per-actuator seed-001 force loop (module docstring).

    Parameters
    ----------
    platform : Platform
        Design model (``n > 6`` symmetric cylinders).
    dt_s : float
        Control period [s].
    N : int
        Horizon [samples].
    ki_per_s : float
        Inner force-loop gain [1/s], also the lag of the MPC's model.
    k_int_per_s : float
        Gain of the reference-shifting position integral [1/s].
    wc_v_rad_s : float
        Cut-off of the pose-rate filter [rad/s].
    weights : dict, optional
        Overrides of :data:`MPC_ALLOC_WEIGHTS` (e.g. ``{"omega_c_rad_s": 100.0}``).
    compiled : bool
        Run the two CasADi parts as generated C.
    """

    def __init__(self, platform: Platform, dt_s: float = 0.002, *, N: int = 15, ki_per_s: float = 150.0,
                 k_int_per_s: float = 2.0, wc_v_rad_s: float = 2 * np.pi * 30, weights: dict | None = None,
                 fk_iters: int = 2, int_max: float = 0.02, compiled: bool = True, name: str = "mpc-alloc",
                 osqp_settings: dict | None = None) -> None:
        n = platform.n
        if n <= 6:
            raise ConfigError(f"MPCAllocController: needs n > 6 actuators, got {n}")
        c = platform.cylinder
        if not c.symmetric:
            raise ConfigError("MPCAllocController: assumes symmetric cylinders (A1 = A2)")
        w = dict(MPC_ALLOC_WEIGHTS)
        unknown = set(weights or {}) - set(w)
        if unknown:
            raise ConfigError(f"MPCAllocController: unknown weights {sorted(unknown)}")
        w.update(weights or {})
        if w["W_internal"] is None:
            w["W_internal"] = internal_force_weight(ki_per_s, dt_s, w["r_force"])
        self.weights = w
        self.platform, self.cyl, self.name, self.dt_s = platform, c, name, float(dt_s)
        self.n, self.m = n, n - 6
        self.ki, self.k_int, self.wcv, self.int_max = float(ki_per_s), float(k_int_per_s), float(wc_v_rad_s), float(int_max)
        self.lay = reference_layout(n)
        self.E_ref = home_null_basis(platform)
        X0 = platform.X0
        self.X0 = X0.copy()
        J0 = platform.jacobian_num(X0)
        M0 = np.asarray(platform.dynamics(X0, np.zeros(6))[0], float)
        self.f_min, self.f_max = force_bounds(c.p_supply_Pa, c.p_return_Pa, np.full(n, c.A1_m2))
        # per-axis position weight from the target LQR bandwidth (module docstring):
        # q_j = omega_c^4 r_f [(J0^T J0)^-1]_jj M0_jj^2
        q_X = w["omega_c_rad_s"] ** 4 * w["r_force"] * np.diag(np.linalg.inv(J0.T @ J0)) * np.diag(M0) ** 2
        self.q_X = q_X
        self.mpc = _TrajectoryTargetMPC(
            M0, J0, self.ki, dt_s=self.dt_s, N=int(N), q_X=q_X, q_Xdot=w["q_Xdot"],
            W_internal=w["W_internal"], r_force=w["r_force"], f_lb=self.f_min, f_ub=self.f_max,
            preview=True, x_scale=[0.01] * 6 + [0.1] * 6 + [1e4] * n, u_scale=[1e4] * n,
            settings=osqp_settings, name=name + "-qp")
        self.mpc.setup_targets(M0, J0, self.ki, self.dt_s)
        self.N = int(N)
        self._no = 18 + n * self.m
        self.ny, self.nr, self.nu = 3 * n + 6, 18 + self.m + n, n
        self.nx = self._no + self.mpc.nx
        self.np_ = 0
        self.y_names = tuple(f"y{i}" for i in range(self.ny))
        self.u_names = tuple(f"u{i + 1}" for i in range(n))
        self.diag_names = tuple([f"f_star{i + 1}_N" for i in range(n)] + [f"F_r{j}_N" for j in range(self.m)]
                                + ["qp_status", "qp_iter", "qp_us", "step_us", "fk_res_m"])
        self._pre_f, self._inner_f = self._build(fk_iters)
        if compiled:
            from optctl.codegen.build import compile_function

            self._pre, self._inner = compile_function(self._pre_f), compile_function(self._inner_f)
        else:
            self._pre = lambda *a: [np.asarray(v) for v in self._pre_f(*a)]
            self._inner = lambda *a: [np.asarray(v) for v in self._inner_f(*a)]

    def _build(self, fk_iters: int) -> tuple[ca.Function, ca.Function]:
        P, n, m, dt, c = self.platform, self.n, self.m, self.dt_s, self.cyl
        nbf = null_basis_function(n, 6)
        xo = ca.SX.sym("xo", self._no)
        y = ca.SX.sym("y", 3 * n + 6)
        r = ca.SX.sym("r", 6)
        X_prev, Xd_prev, I_e = xo[0:6], xo[6:12], xo[12:18]
        E_prev = ca.reshape(xo[18:], n, m)
        q, P1, P2 = y[:n], y[n : 2 * n], y[2 * n : 3 * n]
        X, fk_res, _ = fk_iterations_expr(P, X_prev, q, fk_iters)
        J = P.jacobian(X)[0]
        E, _ = nbf(E_prev, J)
        a = float(np.exp(-self.wcv * dt))
        Xd = a * Xd_prev + (1 - a) * (X - X_prev) / dt
        _, Cxd, G = P.dynamics(X, Xd)
        vL = J @ Xd
        f_hat = c.A1_m2 * (P1 - P2) - friction_force(vL, c)
        I_n = ca.fmin(ca.fmax(I_e + dt * (r - X), -self.int_max), self.int_max)
        w = G + Cxd
        Fr = E.T @ (c.A1_m2 * (P1 - P2))
        pre = ca.Function("mpca_pre", [xo, y, r], [X, Xd, f_hat, w, vL, ca.vertcat(X, Xd, I_n, ca.vec(E)), Fr, fk_res],
                          ["xo", "y", "r"], ["X", "Xd", "f_hat", "w", "vL", "xo_next", "Fr", "fk_res"])
        qi, P1i, P2i, vLi, fs = (ca.SX.sym(s, n) for s in ("q", "P1", "P2", "vL", "fs"))
        Fpd = fs + friction_force(vLi, c)  # fluid force = leg force + friction
        Fl = (c.p_supply_Pa - c.p_return_Pa) * c.A1_m2
        Fpd = ca.fmin(ca.fmax(Fpd, -Fl), Fl)
        il = inner_loop_expr(c, qi - P.params.q_min_m, vLi, P1i, P2i, Fpd, ca.SX.zeros(n), self.ki)
        sat = ca.SX(0)
        for i in range(n):
            sat = ca.fmax(sat, il["sat"][i])
        inner = ca.Function("mpca_inner", [qi, P1i, P2i, vLi, fs], [il["u"], sat], ["q", "P1", "P2", "vL", "fs"], ["u", "sat"])
        return pre, inner

    # ------------------------------------------------------------------ protocol
    def default_params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        from optctl.allocation import track_null_basis

        P, n = self.platform, self.n
        X = P.X0.copy()
        if y0 is not None and np.all(np.isfinite(np.asarray(y0)[:n])):
            Xg, status, _ = P.fk(np.asarray(y0[:n], float), P.X0, tol_m=1e-12, max_iter=30)
            if status >= 0 and np.all(np.isfinite(Xg)):
                X = Xg
        E, _, _ = track_null_basis(self.E_ref, P.jacobian_num(X))
        xo = np.concatenate([X, np.zeros(12), E.reshape(-1, order="F")])
        y_mpc = None
        if y0 is not None and np.all(np.isfinite(y0)):
            _, _, f_hat, w, _, _, _, _ = self._pre(xo, np.asarray(y0, float), X)
            y_mpc = np.concatenate([X - self.X0, np.zeros(6), np.asarray(f_hat).reshape(-1), np.asarray(w).reshape(-1)])
        return np.concatenate([xo, self.mpc.initial_state(y_mpc)])

    def _preview(self, ref: np.ndarray, offset: np.ndarray) -> np.ndarray:
        tj = self.dt_s * np.arange(self.N + 1)[:, None]
        X = ref[0:6] + ref[6:12] * tj + 0.5 * ref[12:18] * tj**2
        return (X - self.X0 + offset).reshape(-1)

    def step(self, state, y, ref, params=None):
        t0 = time.perf_counter()
        n, m, no = self.n, self.m, self._no
        state = np.asarray(state, float)
        y = np.asarray(y, float)
        ref = np.asarray(ref, float)
        ndiag = len(self.diag_names)
        if not (np.isfinite(y).all() and np.isfinite(ref).all() and np.isfinite(state).all()):
            return np.zeros(n), state.copy(), StepInfo(int(Status.E_NONFINITE), np.zeros(ndiag))
        xo, xm = state[:no], state[no:]
        X, Xd, f_hat, w, vL, xo_n, Fr, fk_res = (np.asarray(v, float).reshape(-1) for v in self._pre(xo, y, ref[0:6]))
        y_mpc = np.concatenate([X - self.X0, Xd, f_hat, w])
        t1 = time.perf_counter()
        f_star, xm_n, info = self.mpc.step(xm, y_mpc, self._preview(ref, self.k_int * xo_n[12:18]))
        qp_us = 1e6 * (time.perf_counter() - t1)
        u, sat = self._inner(y[:n], y[n : 2 * n], y[2 * n : 3 * n], vL, f_star)
        u = np.asarray(u, float).reshape(-1)
        st = int(info.status)
        if st == int(Status.OK) and float(np.asarray(sat).reshape(-1)[0]) > 0:
            st = int(Status.SATURATED)
        new = np.concatenate([xo_n, xm_n])
        if not (np.isfinite(new).all() and np.isfinite(u).all()):
            return np.zeros(n), state.copy(), StepInfo(int(Status.E_NONFINITE), np.zeros(ndiag))
        step_us = 1e6 * (time.perf_counter() - t0)
        diag = np.concatenate([f_star, Fr, [info.diag[2], info.diag[0], qp_us, step_us, fk_res[0]]])
        return u, new, StepInfo(st, diag)
