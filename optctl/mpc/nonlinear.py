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

from optctl.allocation.backends import OSQPWorkspace
from optctl.exceptions import ConfigError
from optctl.models.hydraulics import CylinderParams, fluid_force, friction_force, pressure_rates
from optctl.mpc.qp import DEFAULT_OSQP_SETTINGS
from optctl.protocol import Controller, Status, StepInfo

__all__ = ["NMPCWeights", "cylinder_ode", "rk4_map", "HydraulicNMPC", "CODEGEN_TARGETS", "nmpc_rti_target",
           "nmpc_cylinder_trajectory", "nmpc_rti_design",
           "nmpc_stress_trajectory"]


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


#: qrqp iteration bound of the RTI law (see :func:`_rti_casadi_law`, ``max_iter``).
RTI_QRQP_MAX_ITER = 50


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
                self._osqp = OSQPWorkspace(Pm, q, Am, lo, hi, **self._settings)
            else:
                self._osqp.update(q=q, l=lo, u=hi, Px=Hx, Ax=Ax)
        except Exception:  # noqa: BLE001 - a solver failure is data
            return wbar, lam, -2, 0, np.nan, cost, defect
        if not np.isfinite(rho):
            rho = self._settings.get("rho", 0.1)
        r = self._osqp.solve(np.zeros(self.nw), lam, float(rho))
        if r.status == "error" and r.message.startswith("osqp raised"):
            return wbar, lam, -2, 0, np.nan, cost, defect
        code = {"solved": 0, "inaccurate": 1, "max_iter": 2}.get(r.status, -1)
        dw = np.full(self.nw, np.nan) if r.x is None else r.x
        return wbar + dw, (lam * np.nan if r.y is None else r.y), code, r.iterations, r.rho, cost, defect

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

    # ------------------------------------------------------------------ C law
    def casadi_law(self, *, max_iter: int = RTI_QRQP_MAX_ITER, viol_tol: float = 1e-6,
                   dual_warm: bool = True, restarts: int = 2, on_nonfinite: str = "centre",
                   name: str | None = None):
        """This RTI as one ``casadi.Function`` law (see :func:`_rti_casadi_law`)."""
        return _rti_casadi_law(self, max_iter=max_iter, viol_tol=viol_tol, dual_warm=dual_warm, restarts=restarts,
                               on_nonfinite=on_nonfinite, name=name)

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


def _finite(v: ca.SX) -> ca.SX:
    """1 if every element of ``v`` is finite (a NaN fails the comparison), else 0."""
    out = ca.SX(1)
    for e in ca.vertsplit(ca.vec(v)):
        out = out * (ca.fabs(e) < ca.inf)
    return out


def _sanitise(v: ca.SX) -> ca.SX:
    """Non-finite elements replaced by 0 so that the rest of the graph stays well posed."""
    return ca.vertcat(*[ca.if_else(ca.fabs(e) < ca.inf, e, 0) for e in ca.vertsplit(v)])


def _rti_casadi_law(nmpc: HydraulicNMPC, *, max_iter: int = RTI_QRQP_MAX_ITER, viol_tol: float = 1e-6,
                    dual_warm: bool = True, restarts: int = 2, on_nonfinite: str = "centre", name: str | None = None):
    r"""The RTI step of a :class:`HydraulicNMPC` as one ``casadi.Function`` law.

    The whole real-time iteration (Diehl, Bock & Schlöder, SIAM J. Control Optim. 43
    (2005), Sec. 4; Gros et al., Int. J. Control 93 (2020), Alg. 1) is one graph
    ``(x, y, r, p) -> (u, x_next, status, diag)`` with the state layout of
    :class:`HydraulicNMPC` (``[w, lam, u_prev, valid, fails, k, rho]``):

    1. *preparation* — the stored plan :math:`w` is shifted exactly as
       :meth:`HydraulicNMPC.shift` (last node :math:`s_N^+ = S^{-1}\Phi(S s_N, u_{N-1}; F_d)`),
       or, without a valid plan, the centred-valve simulation of the measured state
       (:meth:`HydraulicNMPC._init_plan`); this is :math:`\bar w`;
    2. *QP data* — the Gauss–Newton QP of ``nmpc.qp_fn`` (the same expressions, called
       symbolically) at :math:`(\bar w, p)`, with the upper-triangular Hessian
       completed to the symmetric :math:`H = H_u + H_u^\top - \mathrm{diag}(H_u)` and the
       selection rows of :math:`A` passed as simple bounds,

       .. math::

           \min_{\Delta w}\ \tfrac12 \Delta w^\top H \Delta w + g^\top \Delta w
           \quad\text{s.t.}\quad J_g \Delta w = -g(\bar w),\quad
           w_{lb} - \bar w \le \Delta w \le w_{ub} - \bar w \ \text{(on } u_k, x_{L,k}),

       solved by CasADi's active-set ``qrqp`` (``h``/``a`` values are graph inputs:
       they change every step; the *sparsity* is the structural one of ``qp_fn``);
       the initial guess is :math:`\Delta w = 0` and, with ``dual_warm``, the shifted
       multipliers, which give qrqp the previous active set;
    3. *feedback* — full step :math:`w^+ = \bar w + \Delta w`, multipliers replaced by
       the QP's; accepted iff :math:`\Delta w`, :math:`H`, :math:`g`, :math:`A` are
       finite and :math:`\max(\text{constraint violation}) \le` ``viol_tol`` (scaled
       units: the nodes are :math:`S^{-1}x`); :math:`u = \mathrm{clip}(u_0^+, \pm u_{max})`.

    Otherwise the fallback of :meth:`HydraulicNMPC._fallback` (status ``FALLBACK``):
    the shifted plan's :math:`u_0` while a plan is valid and fewer than :math:`N`
    consecutive failures occurred, else the centred valve :math:`u = 0` (holds the
    piston) and the plan is dropped. A non-finite measurement or reference gives
    status ``E_NONFINITE`` and, with ``on_nonfinite="centre"`` (default, the Python
    class's policy), :math:`u = 0` with the plan dropped; with ``"hold"`` the previous
    command :math:`u_{k-1}` is kept together with the plan.

    ``fallback_function`` is the same graph with "no QP solution" (NaN), i.e. the
    fallback branch: generated ``qrqp`` returns non-zero on failure (infeasible QP,
    singular KKT, iteration bound) before the rest of the graph runs, and the C
    package (or :meth:`optctl.mpc.linear.QPCasadiLaw.compiled`) then calls it.

    Parameters
    ----------
    nmpc : HydraulicNMPC
        ``solver="rti"``.
    max_iter : int
        qrqp iteration bound per call. A qrqp iteration adds or drops one constraint of
        the active set (plus occasional regularity flips). The QP has :math:`2N` boxed
        inequalities (:math:`u_k`, :math:`x_{L,k}`); measured at N = 20
        (:func:`nmpc_cylinder_trajectory`): a cold start that saturates the whole plan
        takes 21 iterations, the warm start from the shifted active set median 1 and p99
        9 on the valve-saturating 3 Hz sine, at most 28 when a 20 mm reference step
        enters the preview. The default 50 leaves margin above all of these (so the VM
        and generated C agree, see Notes) and bounds the time of one call (about
        45 us per iteration in C on this machine); a QP that needs more is a failure
        (fallback).
    restarts : int
        Re-solves allowed after a qrqp "success" that fails the acceptance test (qrqp
        can stop after a partial step, measured on 1.6 % of the 3 Hz steps); each one
        is a real branch (``casadi.Function.conditional``) from qrqp's own point and
        active set, so it costs nothing when not needed.
    viol_tol : float
        Acceptance bound on the QP constraint violation (scaled units).
    dual_warm : bool
        Start qrqp from the shifted multipliers (previous active set); ``False``:
        from zero (the Python class's default for OSQP).
    on_nonfinite : {"centre", "hold"}
        Command on a non-finite input (see above).
    name : str, optional
        Law name (default ``"<nmpc.name>-casadi"``; also the C prefix).

    Returns
    -------
    optctl.mpc.linear.QPCasadiLaw
        With ``diag = [qp_iter (-1: not known inside the graph), nlp_cost, qp_status
        (0 ok, -1 QP failed, -2 non-finite input), fallback_count, defect]``
        (``nlp_cost`` and ``defect`` at the linearisation point, as in the Python
        class) and the extra attributes ``qp_solver`` (the conic) and
        ``qp_data_function`` (``(x, y, r, p) -> `` the conic's inputs, for diagnostics).

    Notes
    -----
    In the CasADi VM a failing qrqp call is data (``error_on_fail=False``) and the
    acceptance test decides; in generated C it returns non-zero and the whole step is
    the fallback. The two agree whenever no call hits ``max_iter`` or "no search
    direction" (bit-identical on the recorded trajectories, see
    ``tests/test_nmpc_casadi_law.py``); an infeasible QP fails the acceptance test in
    the VM too. The graph is MX (``codegen_expand = False``) so that the restart and the
    initial-plan simulation stay branches; the preparation, QP data and feedback are
    SX functions inside it.
    """
    from optctl.mpc.linear import QPCasadiLaw

    if nmpc.solver != "rti":
        raise ConfigError(f"{nmpc.name}: casadi_law needs solver='rti', got {nmpc.solver!r}")
    if on_nonfinite not in ("centre", "hold"):
        raise ConfigError(f"{nmpc.name}: on_nonfinite must be 'centre' or 'hold', got {on_nonfinite!r}")
    if int(max_iter) < 1:
        raise ConfigError(f"{nmpc.name}: max_iter must be >= 1, got {max_iter}")
    N, nw, ng, m, st = nmpc.N, nmpc.nw, nmpc.n_g, nmpc.m_qp, 5
    nb = len(nmpc._bidx)
    bidx = [int(i) for i in nmpc._bidx]
    iu0 = nmpc._iu[0]
    S = ca.DM(nmpc.sx)
    sl = nmpc._sl
    X = ca.SX.sym("x", nmpc.nx)
    Y = ca.SX.sym("y", nmpc.ny)
    R = ca.SX.sym("r", nmpc.nr)
    Pp = ca.SX.sym("p", 0)
    w_prev, lam_prev = X[sl["w"]], X[sl["lam"]]
    u_prev, valid, fails, kk, rho = (X[sl[k]] for k in ("u_prev", "valid", "fails", "k", "rho"))
    is_valid = valid > 0.5
    finite_in = _finite(ca.vertcat(Y, R))
    Ys, Rs = _sanitise(Y), _sanitise(R)
    Fd = Ys[4]
    # 1. preparation: shift (HydraulicNMPC.shift as a fixed permutation + the last node)
    iw = np.arange(nw)
    iws = iw.copy()
    iws[: N * st - st] = iw[st : N * st]
    iws[(N - 1) * st : (N - 1) * st + 4] = iw[N * st : N * st + 4]
    iws[nmpc._iu[N - 1]] = iw[nmpc._iu[N - 1]]
    xN = nmpc.Phi(w_prev[N * st : N * st + 4] * S, w_prev[nmpc._iu[N - 1]], Fd) / S
    w_sh = ca.vertcat(w_prev[[int(i) for i in iws[: N * st]]], xN)
    il = np.arange(m)
    ils = il.copy()
    ils[: ng - 4] = il[4:ng]
    ils[ng : ng + nb // 2 - 1] = il[ng + 1 : ng + nb // 2]
    ils[ng + nb // 2 : ng + nb - 1] = il[ng + nb // 2 + 1 : ng + nb]
    lam_sh = lam_prev[[int(i) for i in ils]]
    #    no plan: the centred-valve simulation of the measured state (_init_plan)
    xk, parts = Ys[:4], []
    for k in range(N):
        parts += [xk / S, ca.SX(0)]
        xk = nmpc.Phi(xk, 0.0, Fd)
    w_init = ca.vertcat(*parts, xk / S)
    fname = (name or f"{nmpc.name}-casadi").replace("-", "_")
    #    a real branch (MX conditional): the N-interval simulation only runs without a plan
    prep_init = ca.Function(f"{fname}_prep_init", [X, Y], [w_init, ca.DM.zeros(m)])
    prep_shift = ca.Function(f"{fname}_prep_shift", [X, Y], [w_sh, lam_sh if dual_warm else ca.DM.zeros(m)])
    prep = ca.Function.conditional(f"{fname}_prep", [prep_init], prep_shift)
    wbar, lam0 = ca.SX.sym("wbar", nw), ca.SX.sym("lam0", m)
    refs = Rs if nmpc.preview else ca.repmat(Rs[0], N + 1, 1)
    par = ca.vertcat(Ys[:4], refs, Fd, u_prev)
    # 2. QP data: the expressions of qp_fn
    Hu, g, A, lo, hi, cost = nmpc.qp_fn(wbar, par)
    H = Hu + Hu.T - ca.diag(ca.diag(Hu))
    Ag, lba, uba = A[:ng, :], lo[:ng], hi[:ng]
    lbx_l, ubx_l = [ca.SX(-ca.inf)] * nw, [ca.SX(ca.inf)] * nw
    lamx_l = [ca.SX(0)] * nw
    for j, i in enumerate(bidx):
        lbx_l[i], ubx_l[i], lamx_l[i] = lo[ng + j], hi[ng + j], lam0[ng + j]
    lbx, ubx, lam_x0 = ca.vertcat(*lbx_l), ca.vertcat(*ubx_l), ca.vertcat(*lamx_l)
    defect = ca.mmax(ca.fabs(lba))
    qp_names = ["h", "g", "a", "lba", "uba", "lbx", "ubx"]
    qp_data = [H, g, Ag, lba, uba, lbx, ubx]
    pre = ca.Function(f"{fname}_pre", [X, Y, R, Pp, wbar, lam0], qp_data + [lam0[:ng], lam_x0, cost, defect])
    # acceptance: finite data and solution, bounded constraint violation (scaled units)
    d_s = [ca.SX.sym(nm, e.sparsity()) for nm, e in zip(qp_names, qp_data)]
    z_s, la_s, lx_s = ca.SX.sym("dw", nw), ca.SX.sym("lam_a", ng), ca.SX.sym("lam_x", nw)
    Hs_, gs_, As_, lbas_, ubas_, lbxs_, ubxs_ = d_s
    Az = ca.mtimes(As_, z_s)
    viol = ca.fmax(ca.fmax(ca.fmax(ca.mmax(lbas_ - Az), ca.mmax(Az - ubas_)),
                           ca.fmax(ca.mmax(lbxs_ - z_s), ca.mmax(z_s - ubxs_))), 0)
    ok = (_finite(ca.vertcat(*Hs_.nonzeros(), gs_, *As_.nonzeros(), lbas_, ubas_))
          * _finite(ca.vertcat(z_s, la_s, lx_s)) * (viol <= viol_tol))
    accept = ca.Function(f"{fname}_accept", d_s + [z_s, la_s, lx_s], [ok, viol])
    opts = {"error_on_fail": False, "print_iter": False, "print_header": False, "print_info": False,
            "max_iter": int(max_iter)}
    qps = ca.conic(f"{fname}_qp", "qrqp", {"h": H.sparsity(), "a": Ag.sparsity()}, opts)
    # qrqp can stop after a partial step ("Converged" with the most violated constraint
    # already active): re-solve from its own point and active set, *only* when the
    # acceptance test fails (a real branch: a restart from a converged point may cycle)
    d_m = [ca.MX.sym(nm, e.sparsity()) for nm, e in zip(qp_names, qp_data)]
    z_m, la_m, lx_m = ca.MX.sym("z", nw), ca.MX.sym("lam_a", ng), ca.MX.sym("lam_x", nw)
    ins = d_m + [z_m, la_m, lx_m]
    keep = ca.Function(f"{fname}_keep", ins, [z_m, la_m, lx_m])
    s2 = qps(**dict(zip(qp_names, d_m)), x0=z_m, lam_a0=la_m, lam_x0=lx_m)
    again = ca.Function(f"{fname}_resolve", ins, [s2["x"], s2["lam_a"], s2["lam_x"]])
    restart = ca.Function.conditional(f"{fname}_restart", [keep], again)
    # 3. feedback (SX): the pre-computed data and the QP solution enter through symbols
    wb_s, l0_s, cost_s, def_s = ca.SX.sym("wbar", nw), ca.SX.sym("lam0", m), ca.SX.sym("cost"), ca.SX.sym("defect")
    ok, _ = accept(*d_s, z_s, la_s, lx_s)
    w_new = wb_s + z_s
    lam_new = ca.vertcat(la_s, lx_s[bidx])
    u_max = nmpc.u_max
    u_opt = ca.fmin(ca.fmax(w_new[iu0], -u_max), u_max)
    fails1 = fails + 1
    use_plan = is_valid * (fails1 < N)
    u_fb = ca.if_else(use_plan, ca.fmin(ca.fmax(wb_s[iu0], -u_max), u_max), 0.0)
    x_ok = ca.vertcat(w_new, lam_new, u_opt, 1, 0, kk + 1, rho)
    x_fb = ca.vertcat(ca.if_else(use_plan, wb_s, w_prev), ca.if_else(use_plan, l0_s, lam_prev), u_fb,
                      use_plan, fails1, kk + 1, rho)
    if on_nonfinite == "centre":
        u_nf = ca.SX(0.0)
        x_nf = ca.vertcat(w_prev, lam_prev, 0.0, 0.0, fails1, kk + 1, rho)
    else:
        u_nf = ca.fmin(ca.fmax(u_prev, -u_max), u_max)
        x_nf = ca.vertcat(w_prev, lam_prev, u_nf, valid, fails1, kk + 1, rho)
    u = ca.if_else(finite_in, ca.if_else(ok, u_opt, u_fb), u_nf)
    x_next = ca.if_else(finite_in, ca.if_else(ok, x_ok, x_fb), x_nf)
    status = ca.if_else(finite_in, ca.if_else(ok, float(Status.OK), float(Status.FALLBACK)),
                        float(Status.E_NONFINITE))
    diag = ca.if_else(finite_in,
                      ca.vertcat(-1, cost_s, ca.if_else(ok, 0, -1), ca.if_else(ok, 0, fails1), def_s),
                      ca.vertcat(-1, 0, -2, fails1, 0))
    post = ca.Function(f"{fname}_post", [X, Y, R, Pp] + d_s + [wb_s, l0_s, cost_s, def_s, z_s, la_s, lx_s],
                       [u, x_next, status, diag])
    # the step graph (MX: the restart is a real branch, generated C runs it only when needed)
    io = (["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    Xm, Ym, Rm, Pm = (ca.MX.sym(nm, k) for nm, k in zip(io[0], (nmpc.nx, nmpc.ny, nmpc.nr, 0)))
    wb_m, l0_m = prep(Xm[sl["valid"]] > 0.5, Xm, Ym)
    po = pre(Xm, Ym, Rm, Pm, wb_m, l0_m)
    dm, (la0_m, lx0_m, cost_m, def_m) = list(po[:7]), po[7:]
    sol = qps(**dict(zip(qp_names, dm)), x0=ca.DM.zeros(nw), lam_a0=la0_m, lam_x0=lx0_m)
    zq, laq, lxq = sol["x"], sol["lam_a"], sol["lam_x"]
    for _ in range(int(restarts)):
        ok_q = accept(*dm, zq, laq, lxq)[0]
        zq, laq, lxq = restart(1 - ok_q, *dm, zq, laq, lxq)
    f = ca.Function(fname, [Xm, Ym, Rm, Pm], post(Xm, Ym, Rm, Pm, *dm, wb_m, l0_m, cost_m, def_m, zq, laq, lxq),
                    *io)
    # fallback graph: the same preparation and data functions (shared in the generated
    # C, so the second core adds little code), no QP solve
    nan = ca.DM.nan
    f_fb = ca.Function(f"{fname}_fallback", [Xm, Ym, Rm, Pm],
                       post(Xm, Ym, Rm, Pm, *dm, wb_m, l0_m, cost_m, def_m, nan(nw, 1), nan(ng, 1), nan(nw, 1)),
                       *io)
    data_fn = ca.Function(f"{fname}_qp_data", [Xm, Ym, Rm, Pm], dm + [ca.DM.zeros(nw), la0_m, lx0_m],
                          io[0], qp_names + ["x0", "lam_a0", "lam_x0"])

    def init(y0_: np.ndarray) -> np.ndarray:
        return nmpc.initial_state(y0_)

    x_names = ([f"w{i}" for i in range(nw)] + [f"lam{i}" for i in range(m)]
               + ["u_prev", "valid", "fails", "k", "rho"])
    law = QPCasadiLaw(name or f"{nmpc.name}-casadi", f, nmpc.dt_s, nmpc.initial_state(), np.zeros(0), init=init,
                      fallback_function=f_fb, y_names=nmpc.y_names,
                      r_names=tuple(f"xL_ref{k}" for k in range(nmpc.nr)), u_names=nmpc.u_names,
                      diag_names=nmpc.diag_names, x_names=x_names)
    law.codegen_expand = False  # keep the MX graph: the restart branch must stay a branch
    law.qp_solver = qps
    law.qp_data_function = data_fn
    law.N = N
    law.nmpc = nmpc
    return law


def _rig_leg(rig, leg: int = 0) -> dict[str, float]:
    r"""Operating point of leg ``leg`` of ``rig`` for the one-cylinder NMPC.

    The one public recipe of the linear MPC targets
    (:func:`optctl.mpc.builders.linear_mpc_for_rig` with ``leg``): design mass the leg's
    diagonal of the joint-space mass matrix :math:`M_q = J^{-\top} M J^{-1}` at the
    neutral pose [kg], load its static force :math:`J^{-\top} G` there [N]; piston
    position at the neutral pose :math:`x_0 = q_i(X_0) - q_{min}` [m] and the room to
    the nearer stroke end ``room_m``.
    """
    from optctl.mpc.builders import linear_mpc_for_rig

    design = linear_mpc_for_rig(rig, leg=leg, N=2)
    pf = rig.platform()
    x0 = float(design.q_neutral_m[0] - pf.params.q_min_m)
    return {"m_kg": float(design.info["Mq_diag_kg"][leg]), "Fd_N": float(design.info["F_static_N"][leg]),
            "x0_m": x0, "room_m": float(min(x0, pf.params.stroke_m - x0)), "dt_s": float(rig.dt_s)}


def nmpc_rti_target(rig=None, *, N: int = 20, dt_s: float | None = None, m_kg: float | None = None):
    """The former ``nmpc_rti`` law (named ``nmpc_rti_qrqp``): the RTI of one cylinder with its
    QP solved by qrqp inside the graph (``N = 20``, preview reference, the bench's settings in
    :mod:`optctl.bench.mpc`), the design of :func:`nmpc_rti_design`. No longer a codegen
    target (see :data:`CODEGEN_TARGETS`); the reference of the dense split RTI's equivalence
    tests and a labelled row of ``optctl bench peers``. The ``nmpc_rti`` target is the split
    RTI on the condensed dense QP (:mod:`optctl.codegen.nmpc_dense`).
    """
    return nmpc_rti_design(rig, N=N, dt_s=dt_s, m_kg=m_kg).casadi_law(name="nmpc_rti_qrqp")


def nmpc_rti_design(rig=None, *, N: int = 20, dt_s: float | None = None, m_kg: float | None = None):
    """The :class:`HydraulicNMPC` (RTI) of the ``nmpc_rti`` targets: one cylinder
    (``N = 20``, preview reference, the bench's settings in :mod:`optctl.bench.mpc`).

    Parameters
    ----------
    rig : optctl.rig.Rig, optional
        ``None``: one zju6dof cylinder at 500 Hz with the bench's 120 kg (the package as
        it always was). A rig: its cylinder (leg 0's; every leg has the same), its
        control period and leg 0's design mass :math:`M_q[0, 0]` at the neutral pose
        (:func:`_rig_leg`, the recipe of the linear MPC rig targets).
    N : int
        Horizon.
    dt_s, m_kg : float, optional
        Override the period [s] and the design mass [kg].
    """
    if rig is None:
        from optctl.models.hydraulics import load_cylinder

        cyl, dt, m = load_cylinder("zju6dof"), 0.002, 120.0
    else:
        op = _rig_leg(rig)
        cyl, dt, m = rig.cylinder, op["dt_s"], op["m_kg"]
    dt = dt if dt_s is None else float(dt_s)
    m = m if m_kg is None else float(m_kg)
    return HydraulicNMPC(cyl, m_kg=m, dt_s=dt, N=N, solver="rti", preview=True)


def nmpc_cylinder_trajectory(law, rig=None, *, steps: int = 200, seed: int = 0, amp_m: float | None = None,
                             f_Hz: float = 3.0, step_m: float = 0.0,
                             Fd_N: float | None = None, square: bool = False,
                             Fd_step_N: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    r"""Inputs ``(Y, R)`` an NMPC law (or :class:`HydraulicNMPC`) saw on the cylinder plant.

    Plant (richer than the design model): the same cylinder with the pressure-dependent
    bulk modulus (air release), RK4 with 10 sub-steps per sample, load ``Fd_N`` [N],
    start at rest at the centre ``c`` with the equilibrium pressures (as
    :func:`optctl.bench.mpc._cyl_loop`). Without ``rig``: ``c`` = mid-stroke 0.25 m,
    ``Fd_N`` = 1250 N, ``amp_m`` = 0.1 m (the zju6dof cylinder). With ``rig`` (the
    ``optctl codegen nmpc_rti --rig`` replay, the law built by :func:`nmpc_rti_target`
    for it): the plant is that rig's leg-0 cylinder at the law's design mass, ``c`` its
    piston position at the neutral pose, ``Fd_N`` its static leg force there
    (:func:`_rig_leg`) and ``amp_m`` the built-in 0.1 m scaled by the room to the nearer
    stroke end over the built-in's 0.25 m (never above 0.1 m). Measured ``y = [x_L, v, P1, P2, F_d]`` with seeded
    Gaussian noise (``seed``): 1 um, 1 mm/s, 20 kPa, 20 kPa, 5 N (1 sigma). Reference:
    ``N + 1`` preview samples of
    :math:`r(t) = 0.25 + a \sin(2\pi f t) + s\,[t \ge 0.2\,\mathrm{s}]`. Default: the
    valve-saturating 100 mm / 3 Hz sine of :mod:`optctl.bench.mpc` (the plan saturates
    and unsaturates, so qrqp's active set changes: median 1, p99 9, max 21 iterations
    over the 200 steps); ``a = 0.05, f = 0.6`` is the seed-001 heave (never saturates,
    one qrqp iteration per step). A step ``s`` entering the preview horizon is the
    hardest case (up to 28 iterations). ``square=True``: the sine replaced by its sign (a
    square wave of half period :math:`1/(2f)`, every edge saturates the valve) and, with
    ``Fd_step_N``, the load (plant and measurement) stepped by that much from the middle
    of the run: the stress run of :func:`nmpc_stress_trajectory`.

    Returns
    -------
    Y : (steps, 5) ndarray
    R : (steps, N + 1) ndarray
    """
    from optctl.models.hydraulics import equilibrium_pressures

    nmpc = law if isinstance(law, HydraulicNMPC) else law.nmpc
    dt = float(law.dt_s)
    if rig is None:
        centre, Fd0, amp0 = 0.25, 1250.0, 0.1
    else:
        op = _rig_leg(rig)
        centre, Fd0, amp0 = op["x0_m"], op["Fd_N"], 0.1 * min(1.0, op["room_m"] / 0.25)
    Fd_N = Fd0 if Fd_N is None else float(Fd_N)
    amp_m = amp0 if amp_m is None else float(amp_m)
    plant = rk4_map(cylinder_ode(nmpc.cyl, nmpc.m_kg, friction="viscous", air_release=True), dt, 10)
    P1, P2 = equilibrium_pressures(Fd_N, nmpc.cyl)
    x = np.array([centre, 0.0, P1, P2])
    rng = np.random.default_rng(seed)
    sig = np.array([1e-6, 1e-3, 2e4, 2e4, 5.0])  # [m, m/s, Pa, Pa, N]
    s = law.initial_state()
    Y, R = np.empty((steps, 5)), np.empty((steps, nmpc.N + 1))
    for k in range(steps):
        t = (k + np.arange(nmpc.N + 1)) * dt
        wave = np.sin(2 * np.pi * f_Hz * t)
        R[k] = centre + amp_m * (np.where(wave >= 0.0, 1.0, -1.0) if square else wave) + step_m * (t >= 0.2)
        Fk = Fd_N + (Fd_step_N if k >= steps // 2 else 0.0)
        Y[k] = np.r_[x, Fk] + sig * rng.standard_normal(5)
        u, s, _ = law.step(s, Y[k], R[k] if nmpc.preview else R[k, :1])
        x = np.asarray(plant(x, float(u[0]), Fk)).ravel()
    return Y, (R if nmpc.preview else R[:, :1])


def nmpc_stress_trajectory(law, *, steps: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    r"""Saturating stress run of the cylinder NMPC (zju6dof cylinder, 0.5 m stroke, bounds
    5 mm from the ends): a 2 Hz square wave of :math:`\pm 0.23` m about mid-stroke (each
    edge saturates the valve for tens of samples and drives the plan into the stroke
    bounds, 5 mm beyond the reference) and a +4 kN load step at mid-run (the design model
    has no supply pressure; the step takes the force margin a supply drop would take), on
    the air-release plant with seeded sensor noise (:func:`nmpc_cylinder_trajectory`)."""
    return nmpc_cylinder_trajectory(law, steps=steps, seed=seed, amp_m=0.26, f_Hz=0.75, square=True,
                                    Fd_step_N=4000.0)


#: Discovered by :mod:`optctl.codegen.targets` (``optctl codegen --list``). Empty: the
#: ``nmpc_rti`` target is the split RTI on the condensed dense QP
#: (:mod:`optctl.codegen.nmpc_dense`, registered there). The former qrqp form
#: (:func:`nmpc_rti_target`, qrqp on the sparse KKT inside the graph) is no target any more:
#: measured side by side (``optctl bench peers``, 2000 steps, 2026-12-24, load 5-6) it was
#: slower on every statistic (median 133 vs 30 us, p99 4.2 ms vs 69 us, p99 without
#: preempted steps 546 vs 56 us). It stays the reference of the equivalence tests and a
#: labelled row of the peers bench.
CODEGEN_TARGETS: dict = {}
