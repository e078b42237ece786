r"""Nonlinear MPC on the full valve-controlled cylinder: the valve commanded directly.

Design model (seed 001, Pi & Wang, Mechatronics 2010, eqs. 1-6; the expressions are
those of :mod:`optctl.models.hydraulics`, the one model source): state
:math:`x = [x_L, \dot x_L, P_1, P_2]`, input the normalised valve command
:math:`u = x_v` (static valve, as in the seed's design model),

.. math::

    m \ddot x_L &= A_1 P_1 - A_2 P_2 - F_d - b\,\dot x_L \\
    V_1(x_L)\,\dot P_1 &= \beta_e\big(-A_1 \dot x_L + Q_1(u, P_1) - C_t (P_1 - P_2)\big) \\
    V_2(x_L)\,\dot P_2 &= \beta_e\big( A_2 \dot x_L - Q_2(u, P_2) + C_t (P_1 - P_2)\big)

with both sign branches of the orifice law and the signed regularised root
(:func:`optctl.models.hydraulics.orifice_flows`); :math:`F_d` (load, gravity,
coupling) is a measured disturbance (e.g. the seed-001 DOB estimate) held over the
horizon. No cascade: the optimiser sees pressures and flows and outputs the valve
command.

Optimal control problem (multiple shooting, RK4 with ``n_rk4`` sub-steps per
interval, scaled nodes :math:`s_k = S^{-1} x_k`):

.. math::

    \min_{s, u}\ \tfrac12\sum_{k=0}^{N-1} \big[ q_x (x_{L,k} - r_k)^2 + q_v (\dot x_{L,k} - \dot r_k)^2
      + r_u u_k^2 + r_{\Delta}(u_k - u_{k-1})^2 \big]
      + \tfrac12\big[q_{xN}(x_{L,N} - r_N)^2 + q_{vN} (\dot x_{L,N} - \dot r_N)^2\big] \\
    \text{s.t.}\ s_0 = S^{-1}\hat x,\quad s_{k+1} = S^{-1}\Phi(S s_k, u_k; F_d),\quad
      |u_k| \le u_{max},\quad x_{L,min} \le x_{L,k} \le x_{L,max}.

The cost is a sum of squares :math:`\tfrac12\|\rho(w)\|^2`, so the Gauss–Newton
Hessian :math:`J_\rho^\top J_\rho` is used.

``solver="rti"`` — real-time iteration (Diehl, Bock & Schlöder, *A real-time iteration
scheme for nonlinear optimization in optimal feedback control*, SIAM J. Control Optim.
43 (2005); Gros et al., *From linear to nonlinear MPC: bridging the gap via the
real-time iteration*, Int. J. Control 93 (2020)): at every control step the previous
plan is shifted, the problem is linearised once around it (initial-value embedding:
the measured state enters as the constraint :math:`\Delta s_0 = S^{-1}\hat x - \bar s_0`)
and **one** sparse QP in :math:`\Delta w` is solved by OSQP (fixed sparsity from CasADi's
structural patterns, set up once, ``Px``/``Ax`` updated each step, warm-started
duals); the full step :math:`w^+ = \bar w + \Delta w` gives the command
:math:`u_0^+`. The QP data (Gauss–Newton Hessian, gradient, constraint Jacobian,
bounds) come from one ``casadi.Function`` built once.

``solver="ipopt"`` — the same NLP with the exact Hessian solved to convergence by IPOPT
at every step (warm-started from the shifted plan): the reference that measures the
RTI's suboptimality.

A QP or NLP failure applies the previous plan shifted (status ``FALLBACK``) or, with
no plan, the centred valve :math:`u = 0` (holds the piston; ``FALLBACK``); never an
exception.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from optctl.exceptions import ConfigError
from optctl.models.hydraulics import CylinderParams, fluid_force, friction_force, pressure_rates
from optctl.mpc.qp import DEFAULT_OSQP_SETTINGS
from optctl.protocol import Controller, Status, StepInfo

__all__ = ["NMPCWeights", "cylinder_ode", "rk4_map", "HydraulicNMPC"]


@dataclass(frozen=True)
class NMPCWeights:
    """Least-squares weights of the NMPC cost (physical units).

    Attributes
    ----------
    q_x : float   # [1/m^2] position error
    q_v : float   # [1/(m/s)^2] velocity error
    r_u : float   # [-] valve command
    r_du : float  # [-] valve command increment per sample
    q_xN, q_vN : float  # terminal position/velocity weights (same units)
    """

    q_x: float = 1e7
    q_v: float = 1e2
    r_u: float = 1.0
    r_du: float = 10.0
    q_xN: float = 1e7
    q_vN: float = 1e3


def cylinder_ode(cyl: CylinderParams, m_kg: float, *, friction: str = "viscous",
                 air_release: bool = False) -> ca.Function:
    r"""Continuous model ``f(x, u, Fd) -> dx/dt`` of the valve-controlled cylinder.

    Parameters
    ----------
    cyl : CylinderParams
        Cylinder, valve and fluid (``models/hydraulics.py``).
    m_kg : float
        Moving mass on the piston [kg].
    friction : {"none", "viscous", "full"}
        Seal friction in the model: none, :math:`b\dot x_L`, or Coulomb (tanh) + viscous
        (:func:`optctl.models.hydraulics.friction_force`; stiff: needs small steps).
    air_release : bool
        Pressure-dependent bulk modulus (plant side) instead of the constant :math:`\beta_e`.
    """
    if not m_kg > 0:
        raise ConfigError(f"cylinder_ode: m_kg must be > 0, got {m_kg}")
    if friction not in ("none", "viscous", "full"):
        raise ConfigError(f"cylinder_ode: friction must be none/viscous/full, got {friction!r}")
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u")
    Fd = ca.SX.sym("Fd")
    xL, v, P1, P2 = x[0], x[1], x[2], x[3]
    dP1, dP2 = pressure_rates(xL, v, P1, P2, u, cyl, air_release=air_release)
    if friction == "none":
        Ff = 0.0
    elif friction == "viscous":
        Ff = cyl.b_viscous_Ns_per_m * v
    else:
        Ff = friction_force(v, cyl)
    a = (fluid_force(P1, P2, cyl) - Fd - Ff) / m_kg
    return ca.Function("cylinder_ode", [x, u, Fd], [ca.vertcat(v, a, dP1, dP2)], ["x", "u", "Fd"], ["xdot"])


def rk4_map(f: ca.Function, dt_s: float, n_sub: int) -> ca.Function:
    """Explicit RK4 over ``dt_s`` with ``n_sub`` equal sub-steps: ``(x, u, Fd) -> x+``."""
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    d = ca.SX.sym("d", f.size1_in(2))
    h = dt_s / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = f(xk, u, d)
        k2 = f(xk + h / 2 * k1, u, d)
        k3 = f(xk + h / 2 * k2, u, d)
        k4 = f(xk + h * k3, u, d)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [x, u, d], [xk], ["x", "u", "Fd"], ["x_next"])


def _csc(sparsity: ca.Sparsity) -> sp.csc_matrix:
    colind, row = sparsity.get_ccs()
    data = np.zeros(len(row))
    return sp.csc_matrix((data, np.asarray(row), np.asarray(colind)), shape=sparsity.shape)


class HydraulicNMPC(Controller):
    r"""Multiple-shooting NMPC of one valve-controlled cylinder (module docstring).

    Step protocol: ``y = [x_L (m), v (m/s), P1 (Pa), P2 (Pa), F_d (N)]``;
    ``ref`` = ``x_L`` reference (one sample held, or ``N + 1`` samples with
    ``preview=True``; the velocity reference is their finite difference);
    ``u`` = valve command (normalised, ``|u| <= u_max``).

    Parameters
    ----------
    cyl : CylinderParams
    m_kg : float
        Moving mass [kg].
    dt_s : float
        Control and shooting interval [s].
    N : int
        Horizon (shooting intervals).
    weights : NMPCWeights
    solver : {"rti", "ipopt"}
    n_rk4 : int
        RK4 sub-steps per interval.
    friction : str
        Friction in the design model (:func:`cylinder_ode`).
    stroke_margin_m : float
        Stroke bounds ``[margin, L - margin]`` on the predicted piston position [m].
    u_max : float, optional
        Valve command bound (default ``cyl.u_max``).
    preview : bool
    settings : dict, optional
        OSQP settings (RTI) or IPOPT options (``solver="ipopt"``).
    warm_start : bool
        IPOPT: start from the shifted previous plan (``False``: from the centred-valve
        simulation of the measured state). RTI: carry OSQP's step size ``rho`` between
        steps (``False``: default ``rho``); the RTI's primal guess is always the
        shifted plan (:math:`\Delta w = 0`).
    dual_warm_start : bool
        RTI: start OSQP from the shifted QP multipliers instead of zero. Measured on
        the 0.6 Hz heave (N = 20, 100 steps): 2357 OSQP iterations shifted vs 2201 from
        zero, so it is off by default: the linearisation point already carries the
        warm start.
    compiled : bool
        RTI only: run the QP-data function and the shift integrator as generated C
        (:func:`optctl.codegen.build.compile_function`, cached build) instead of the
        CasADi virtual machine.

    Notes
    -----
    ``diag`` = ``[qp_iter, nlp_cost, qp_status, fallback_count, defect]`` where, for the
    RTI, ``nlp_cost`` and ``defect`` (max shooting-gap) are those of the linearisation
    point (the shifted plan, before the QP step) — available without extra
    evaluations; for IPOPT they are evaluated at the solution.
    """

    def __init__(
        self,
        cyl: CylinderParams,
        *,
        m_kg: float,
        dt_s: float,
        N: int,
        weights: NMPCWeights = NMPCWeights(),
        solver: str = "rti",
        n_rk4: int = 2,
        friction: str = "viscous",
        stroke_margin_m: float = 0.005,
        u_max: float | None = None,
        preview: bool = False,
        settings: dict | None = None,
        compiled: bool = False,
        warm_start: bool = True,
        dual_warm_start: bool = False,
        name: str | None = None,
    ) -> None:
        if solver not in ("rti", "ipopt"):
            raise ConfigError(f"HydraulicNMPC: solver must be 'rti' or 'ipopt', got {solver!r}")
        if not dt_s > 0 or int(N) < 2 or int(n_rk4) < 1:
            raise ConfigError(f"HydraulicNMPC: need dt_s > 0, N >= 2, n_rk4 >= 1; got {dt_s}, {N}, {n_rk4}")
        self.name = name or f"nmpc-{solver}"
        self.cyl = cyl
        self.m_kg = float(m_kg)
        self.dt_s = float(dt_s)
        self.N = N = int(N)
        self.W = weights
        self.solver = solver
        self.preview = bool(preview)
        self.warm = bool(warm_start)
        self.dual_warm = bool(dual_warm_start)
        self.u_max = float(cyl.u_max if u_max is None else u_max)
        self.sx = np.array([0.01, 0.1, 1e6, 1e6])  # [m, m/s, Pa, Pa] node scaling
        self.ode = cylinder_ode(cyl, m_kg, friction=friction)
        self.Phi = rk4_map(self.ode, dt_s, int(n_rk4))
        nxs, nu = 4, 1
        self.nw = N * (nxs + nu) + nxs
        self._ix = [k * (nxs + nu) for k in range(N + 1)]  # start of s_k in w
        self._iu = [k * (nxs + nu) + nxs for k in range(N)]  # index of u_k in w
        self.nr = N + 1 if self.preview else 1
        self.ny = 5
        self.nu = 1
        self.np_ = 0
        self.y_names = ("xL", "vL", "P1", "P2", "Fd")
        self.u_names = ("u_valve",)
        self.diag_names = ("qp_iter", "nlp_cost", "qp_status", "fallback_count", "defect")
        # ---- symbolic NLP
        w = ca.SX.sym("w", self.nw)
        npar = 4 + (N + 1) + 1 + 1
        par = ca.SX.sym("p", npar)
        x0, refs, Fd, u_prev = par[:4], par[4 : 5 + N], par[5 + N], par[6 + N]
        S = ca.DM(self.sx)
        Wt = self.W
        vref = ca.vertcat((refs[1:] - refs[:-1]) / dt_s, (refs[-1] - refs[-2]) / dt_s)
        res, g = [], [w[self._ix[0] : self._ix[0] + 4] - x0 / S]
        for k in range(N):
            s_k = w[self._ix[k] : self._ix[k] + 4]
            u_k = w[self._iu[k]]
            x_k = S * s_k
            u_km1 = u_prev if k == 0 else w[self._iu[k - 1]]
            res += [
                np.sqrt(Wt.q_x) * (x_k[0] - refs[k]),
                np.sqrt(Wt.q_v) * (x_k[1] - vref[k]),
                np.sqrt(Wt.r_u) * u_k,
                np.sqrt(Wt.r_du) * (u_k - u_km1),
            ]
            s_n = w[self._ix[k + 1] : self._ix[k + 1] + 4]
            g.append(s_n - self.Phi(x_k, u_k, Fd) / S)
        x_N = S * w[self._ix[N] : self._ix[N] + 4]
        res += [np.sqrt(Wt.q_xN) * (x_N[0] - refs[N]), np.sqrt(Wt.q_vN) * (x_N[1] - vref[N])]
        rho = ca.vertcat(*res)
        gg = ca.vertcat(*g)
        self.n_g = gg.shape[0]
        # bounds on w: u_k, and x_L at nodes 1..N
        lbw = np.full(self.nw, -np.inf)
        ubw = np.full(self.nw, np.inf)
        lo_x = (stroke_margin_m) / self.sx[0]
        hi_x = (cyl.stroke_m - stroke_margin_m) / self.sx[0]
        for k in range(N):
            lbw[self._iu[k]], ubw[self._iu[k]] = -self.u_max, self.u_max
        for k in range(1, N + 1):
            lbw[self._ix[k]], ubw[self._ix[k]] = lo_x, hi_x
        self.lbw, self.ubw = lbw, ubw
        self._bidx = np.array([self._iu[k] for k in range(N)] + [self._ix[k] for k in range(1, N + 1)])
        self.cost_fn = ca.Function("nmpc_cost", [w, par], [0.5 * ca.dot(rho, rho)])
        self.defect_fn = ca.Function("nmpc_defect", [w, par], [gg])
        if solver == "rti":
            Jr = ca.jacobian(rho, w)
            H = ca.triu(ca.mtimes(Jr.T, Jr)) + 1e-9 * ca.DM.eye(self.nw)  # GN + tiny reg.
            grad = ca.mtimes(Jr.T, rho)
            Jg = ca.jacobian(gg, w)
            Sel = ca.DM(sp.csr_matrix((np.ones(len(self._bidx)), (np.arange(len(self._bidx)), self._bidx)),
                                      shape=(len(self._bidx), self.nw)).toarray())
            Sel = ca.sparsify(Sel)
            A = ca.vertcat(Jg, Sel)
            wb = w[self._bidx.tolist()]
            lo = ca.vertcat(-gg, ca.DM(lbw[self._bidx]) - wb)
            hi = ca.vertcat(-gg, ca.DM(ubw[self._bidx]) - wb)
            self.qp_fn = ca.Function("nmpc_rti_qp", [w, par], [H, grad, A, lo, hi, 0.5 * ca.dot(rho, rho)],
                                     ["w", "p"], ["H", "g", "A", "l", "u", "cost"])
            self._Hsp = self.qp_fn.sparsity_out(0)
            self._Asp = self.qp_fn.sparsity_out(2)
            # the same data as flat vectors (nonzeros), the form OSQP's update takes
            Hn = ca.vertcat(*H.nonzeros()) if H.nnz() else ca.SX(0, 1)
            An = ca.vertcat(*A.nonzeros())
            self.qp_nz_fn = ca.Function("nmpc_rti_qp_nz", [w, par], [Hn, grad, An, lo, hi, 0.5 * ca.dot(rho, rho)],
                                        ["w", "p"], ["Hx", "g", "Ax", "l", "u", "cost"])
            self._qp_call = self.qp_nz_fn
            self._phi_call = self.Phi
            if compiled:
                from optctl.codegen.build import compile_function

                self._qp_call = compile_function(self.qp_nz_fn)
                self._phi_call = compile_function(self.Phi)
            self.m_qp = self._Asp.shape[0]
            self._osqp = None
            self._settings = dict(DEFAULT_OSQP_SETTINGS)
            self._settings.update(settings or {})
        else:
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-9,
                    "ipopt.max_iter": 100, "ipopt.sb": "yes"}
            opts.update(settings or {})
            self.nlp = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": w, "p": par, "f": 0.5 * ca.dot(rho, rho), "g": gg},
                                 opts)
            self.m_qp = self.n_g + len(self._bidx)
        self._sl = {
            "w": slice(0, self.nw),
            "lam": slice(self.nw, self.nw + self.m_qp),
            "u_prev": self.nw + self.m_qp,
            "valid": self.nw + self.m_qp + 1,
            "fails": self.nw + self.m_qp + 2,
            "k": self.nw + self.m_qp + 3,
            "rho": self.nw + self.m_qp + 4,
        }
        self.nx = self.nw + self.m_qp + 5

    # ------------------------------------------------------------------ protocol
    def initial_state(self, y0: np.ndarray | None = None) -> np.ndarray:
        s = np.zeros(self.nx)
        s[self._sl["rho"]] = self._settings.get("rho", 0.1) if self.solver == "rti" else np.nan
        return s

    def default_params(self) -> np.ndarray:
        return np.zeros(0)

    def _par(self, y: np.ndarray, ref: np.ndarray, u_prev: float) -> np.ndarray:
        r = np.asarray(ref, float).reshape(-1)
        refs = r if self.preview else np.full(self.N + 1, r[0])
        return np.concatenate([y[:4], refs, [y[4], u_prev]])

    def _init_plan(self, y: np.ndarray) -> np.ndarray:
        """Plan from the measured state with the valve centred (simulated forward)."""
        w = np.zeros(self.nw)
        x = np.asarray(y[:4], float)
        for k in range(self.N):
            w[self._ix[k] : self._ix[k] + 4] = x / self.sx
            x = np.asarray(self.Phi(x, 0.0, y[4])).reshape(-1)
        w[self._ix[self.N] : self._ix[self.N] + 4] = x / self.sx
        return w

    def shift(self, w: np.ndarray, lam: np.ndarray, Fd: float) -> tuple[np.ndarray, np.ndarray]:
        """Plan and multipliers moved one interval ahead; the last node simulated."""
        N, st = self.N, 5
        ws = w.copy()
        ws[: N * st - st] = w[st : N * st]  # (s_1,u_1..s_{N-1},u_{N-1}) -> slots 0..N-2
        ws[(N - 1) * st : (N - 1) * st + 4] = w[N * st : N * st + 4]  # s_N -> s_{N-1}
        ws[self._iu[N - 1]] = w[self._iu[N - 1]]  # repeat the last input
        phi = getattr(self, "_phi_call", self.Phi)
        xN = np.asarray(phi(w[N * st : N * st + 4] * self.sx, w[self._iu[N - 1]], Fd), float).reshape(-1)
        ws[N * st : N * st + 4] = xN / self.sx
        ls = lam.copy()
        ng = self.n_g
        ls[: ng - 4] = lam[4:ng]
        nb = N
        ls[ng : ng + nb - 1] = lam[ng + 1 : ng + nb]
        ls[ng + nb : ng + 2 * nb - 1] = lam[ng + nb + 1 : ng + 2 * nb]
        return ws, ls

    def step(self, state, y, ref, params=None):
        sl = self._sl
        state = np.asarray(state, float)
        y = np.asarray(y, float).reshape(-1)
        new = state.copy()
        new[sl["k"]] += 1
        u_prev = float(state[sl["u_prev"]])
        valid = state[sl["valid"]] > 0.5
        fails = state[sl["fails"]]
        r = np.asarray(ref, float).reshape(-1)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r))):
            return self._fallback(new, state, valid, fails, y, Status.E_NONFINITE)
        if valid:
            wbar, lam = self.shift(state[sl["w"]], state[sl["lam"]], y[4])
        else:
            wbar, lam = self._init_plan(y), np.zeros(self.m_qp)
        par = self._par(y, r, u_prev)
        if self.solver == "rti":
            if not self.dual_warm:
                lam = np.zeros(self.m_qp)
            rho0 = state[sl["rho"]] if self.warm else np.nan
            w_new, lam_new, code, iters, rho, cost, defect = self._rti(wbar, lam, par, rho0)
        else:
            w_new, lam_new, code, iters, rho = self._ipopt(wbar if self.warm else self._init_plan(y), lam, par)
            cost = defect = np.nan
        if code < 0 or not np.all(np.isfinite(w_new)):
            return self._fallback(new, state, valid, fails, y, Status.FALLBACK, wbar, lam, code, iters)
        u = float(np.clip(w_new[self._iu[0]], -self.u_max, self.u_max))
        new[sl["w"]] = w_new
        new[sl["lam"]] = lam_new
        new[sl["u_prev"]] = u
        new[sl["valid"]] = 1.0
        new[sl["fails"]] = 0.0
        if np.isfinite(rho):
            new[sl["rho"]] = rho
        if self.solver == "ipopt":
            cost = float(self.cost_fn(w_new, par))
            defect = float(np.linalg.norm(np.asarray(self.defect_fn(w_new, par)).ravel(), np.inf))
        st = Status.OK if code == 0 else Status.MAX_ITER
        return np.array([u]), new, StepInfo(int(st), np.array([iters, cost, code, 0.0, defect]))

    def _fallback(self, new, state, valid, fails, y, status, wbar=None, lam=None, code=-2, iters=0):
        sl = self._sl
        fails = fails + 1
        if wbar is not None and valid and fails < self.N:
            u = float(np.clip(wbar[self._iu[0]], -self.u_max, self.u_max))
            new[sl["w"]] = wbar
            new[sl["lam"]] = lam
        else:
            u = 0.0  # centred valve: no flow, the piston holds
            new[sl["valid"]] = 0.0
        new[sl["u_prev"]] = u
        new[sl["fails"]] = fails
        return np.array([u]), new, StepInfo(int(status), np.array([iters, np.nan, code, fails, np.nan]))

    # ------------------------------------------------------------------ solvers
    def _rti(self, wbar, lam, par, rho):
        import osqp

        out = self._qp_call(wbar, par)
        Hx, q, Ax, lo, hi, cost = (np.asarray(o, float).ravel() for o in out)
        cost = float(cost[0])
        defect = float(np.max(np.abs(lo[: self.n_g]))) if self.n_g else 0.0
        if not (np.all(np.isfinite(Hx)) and np.all(np.isfinite(Ax)) and np.all(np.isfinite(q))):
            return wbar, lam, -2, 0, np.nan, cost, defect
        try:
            if self._osqp is None:
                Pm = _csc(self._Hsp)
                Pm.data[:] = Hx
                Am = _csc(self._Asp)
                Am.data[:] = Ax
                s = osqp.OSQP()
                s.setup(Pm, q, Am, lo, hi, **self._settings)
                self._osqp = s
            else:
                self._osqp.update(q=q, l=lo, u=hi, Px=Hx, Ax=Ax)
            s = self._osqp
            if not np.isfinite(rho):
                rho = self._settings.get("rho", 0.1)
            if s._solver.get_settings().rho != rho:
                s.update_settings(rho=float(rho))
            s.warm_start(x=np.zeros(self.nw), y=lam)
            r = s.solve(raise_error=False)
        except Exception:  # noqa: BLE001 - a solver failure is data
            return wbar, lam, -2, 0, np.nan, cost, defect
        S = osqp.SolverStatus
        st = r.info.status_val
        code = {S.OSQP_SOLVED: 0, S.OSQP_SOLVED_INACCURATE: 1, S.OSQP_MAX_ITER_REACHED: 2}.get(st, -1)
        dw = np.array(r.x, float)
        rho_now = float(s._solver.get_settings().rho)
        return wbar + dw, np.array(r.y, float), code, int(r.info.iter), rho_now, cost, defect

    def _ipopt(self, wbar, lam, par):
        ng = self.n_g
        try:
            sol = self.nlp(x0=wbar, p=par, lbx=self.lbw, ubx=self.ubw, lbg=0.0, ubg=0.0)
        except Exception:  # noqa: BLE001
            return wbar, lam, -2, 0, np.nan
        stats = self.nlp.stats()
        w = np.asarray(sol["x"], float).ravel()
        lam_new = np.zeros(self.m_qp)
        lam_new[:ng] = np.asarray(sol["lam_g"], float).ravel()
        rs = stats.get("return_status", "")
        if stats.get("success", False) and rs == "Solve_Succeeded":
            code = 0
        elif rs in ("Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded") and np.all(np.isfinite(w)):
            code = 1 if rs.startswith("Solved") else 2
        else:
            code = -1
        return w, lam_new, code, int(stats.get("iter_count", -1)), np.nan

    # ------------------------------------------------------------------ helpers
    def plan(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted states (N+1, 4) [SI] and valve commands (N,) in a controller state."""
        w = np.asarray(state, float)[self._sl["w"]]
        X = np.array([w[i : i + 4] * self.sx for i in self._ix])
        return X, w[self._iu]

    def stage_cost(self, x: np.ndarray, u: float, u_prev: float, r: float, vr: float) -> float:
        """The NMPC stage cost of a (closed-loop) sample, for comparing controllers."""
        W = self.W
        return 0.5 * (W.q_x * (x[0] - r) ** 2 + W.q_v * (x[1] - vr) ** 2 + W.r_u * u**2
                      + W.r_du * (u - u_prev) ** 2)
