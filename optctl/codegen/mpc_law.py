r"""Complete MPC laws in embedded C: CasADi pre/post graph around an embedded OSQP solve.

A :class:`optctl.mpc.linear.LinearMPC` step is three pieces (see
:func:`optctl.mpc.linear._casadi_law`, which builds them from the same expressions
as the Python MPC):

.. math::

    (q, l, u, z_0, y_0) = \mathrm{pre}(x_k, y_k, r_k, p), \qquad
    (z, \lambda) = \arg\min_{l \le A z \le u} \tfrac12 z^\top P z + q^\top z
    \;\text{(warm start } z_0, y_0), \\
    (u_k, x_{k+1}, s_k, d_k) = \mathrm{post}(x_k, y_k, r_k, p, z, \lambda),

``pre`` = input sanitising, steady-state targets, bounds (incl. the rate bound
around the previous input) and the shifted warm start; ``post`` = acceptance test
(here: any finite iterate of a non-error OSQP status, as
:meth:`optctl.mpc.linear.LinearMPC.step`; the qrqp form also bounds the violation),
the LQR fallback otherwise, the new plan and status. :class:`OSQPMPCLaw` runs this with the
Python OSQP solver set up exactly as the embedded one (same ``P``, ``A``, the same
setup QP, a nominal operating point, for OSQP's data scaling, :data:`optctl.codegen.mpc_osqp.EMBEDDED_SETTINGS`,
fixed ``rho``), so it *is* the Python law the C is compared with;
:meth:`OSQPMPCLaw.codegen_core` gives :mod:`optctl.codegen.package` a C core
``<prefix>_core`` that calls the generated ``pre``, the OSQP embedded solver
(:func:`optctl.codegen.mpc_osqp.generate_mpc_qp`, ``parameters='vectors'``: P and A
are constant, so the KKT factor is computed at generation time) and ``post``. The
package is then an ordinary optctl C package (same header/API/status enum, replay
test, fuzz, bench, Makefile/CMake) with OSQP vendored in ``osqp/`` (own flags, every
symbol prefixed).

When OSQP returns an error status (< 0: non-finite data, infeasible, ...) ``post``
is fed NaN, i.e. its "no QP solution" branch -- the fallback, the same as in
the Python law. OSQP's iteration count replaces ``diag[0]`` (-1 in the CasADi graph).

Re-entrant like the CasADi-core packages: the vendored OSQP's workspace is rewritten
(:func:`optctl.codegen.mpc_osqp._reentrant_workspace`) so that every mutable value of
the solver is a slice of the package workspace's work array ``w`` (after ``pre``'s and
``post``'s arguments); ``P``, ``A``, the KKT factor, scaling and settings are static
const. No writable static data remains (``nm``: no ``b/B/d/D`` symbol in the library):
two workspaces in two threads are independent, checked by the threaded replay of every
package's ``make test``.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from optctl.exceptions import CodegenError, ConfigError
from optctl.protocol import CasadiLaw, Status, StepInfo

__all__ = ["OSQPMPCLaw", "osqp_mpc_law", "cascade_mpc_law", "mpc_targets", "RIG_AWARE", "DEFAULT_RHO"]

#: Embedded step size when none is given: the median of the adaptive rule's values
#: along the recorded loop of the masked MPC (rho sweep in :mod:`optctl.codegen.mpc_osqp`).
DEFAULT_RHO = 0.1
#: OSQP status strings -> the embedded wrapper's codes (optctl.codegen.mpc_osqp.STATUS)
_OSQP_CODE = {"solved": 0, "solved inaccurate": 2, "maximum iterations reached": 3}
_BIG = 1e20  # the wrapper's input magnitude limit (E_RANGE above it)
_INF = 1e30  # OSQP's "no bound"


def _osqp_bounds(l: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The graph writes "no bound" as :math:`\\mp 10^{20}`; OSQP's is :math:`\\mp 10^{30}`
    (rows without bounds get OSQP's minimum step size, not a 1e20 "bound")."""
    l = np.where(l <= -_BIG, -_INF, np.clip(l, -_INF, _INF))
    u = np.where(u >= _BIG, _INF, np.clip(u, -_INF, _INF))
    return l, u


class OSQPMPCLaw(CasadiLaw):
    r"""A step split at its QP, ``post(.., OSQP(pre(..)))`` (module docstring): a linear
    MPC (:func:`osqp_mpc_law`) or a whole MPC force cascade (:func:`cascade_mpc_law`).

    ``function`` is the same step with CasADi's ``qrqp`` in place of OSQP (used for
    dimensions, names and hashing; within solver tolerance of this law); :meth:`step`
    is the OSQP law that the generated C reproduces to rounding.

    Parameters
    ----------
    base : QPCasadiLaw
        From :meth:`optctl.mpc.linear.LinearMPC.casadi_law` (carries ``qp_pre``,
        ``qp_post``, ``qp_P`` (upper triangle), ``qp_A``).
    rho : float
        OSQP's fixed step size (embedded mode has no adaptive rho).
    settings : dict, optional
        Overrides of :data:`optctl.codegen.mpc_osqp.EMBEDDED_SETTINGS`.
    setup : (y, r) or (y, r, x), optional
        Nominal measurement, reference (and law state, default ``initial_state(y)``)
        whose QP sets OSQP's data scaling (default zeros; give the typical load -- the
        cost scaling depends on ``|q|``).
    """

    #: its step runs OSQP between ``pre`` and ``post``: the simulator calls :meth:`step`
    #: and never fuses ``function`` (the qrqp stand-in) in its place
    fusable = False

    def __init__(self, base: CasadiLaw, rho: float = DEFAULT_RHO, settings: dict | None = None,
                 setup: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        from optctl.codegen.mpc_osqp import EMBEDDED_SETTINGS

        for a in ("qp_pre", "qp_post", "qp_P", "qp_A"):
            if not hasattr(base, a):
                raise ConfigError(f"{base.name}: not a QP law split at the QP (missing {a}); "
                                  "build it with LinearMPC.casadi_law()")
        self.__dict__.update(base.__dict__)
        self.pre, self.post = base.qp_pre, base.qp_post
        self.P, self.A = base.qp_P, base.qp_A
        self.n, self.m = int(self.P.shape[0]), int(self.A.shape[0])
        self.rho = float(rho)
        self.settings = dict(EMBEDDED_SETTINGS)
        self.settings.update(settings or {})
        self.settings["rho"] = self.rho
        # OSQP scales the cost by q at setup and keeps that on updates: set up once (the C
        # workspace too) with the QP of a nominal operating point ``setup = (y, r)`` from
        # the reset state. It matters: the masked one-leg QP of a 1 kN load needs 105
        # cold iterations when set up with its own q, 2210 when set up with q = 0.
        setup = (np.zeros(self.ny), np.zeros(self.nr)) if setup is None else setup
        y_s, r_s = np.asarray(setup[0], float).ravel(), np.asarray(setup[1], float).ravel()
        x_s = self.initial_state(y_s) if len(setup) < 3 else np.asarray(setup[2], float).ravel()
        q0, l0, u0, _, _ = (np.asarray(v, float).ravel() for v in self.pre(x_s, y_s, r_s, self._p0))
        self.setup_qp = (q0, *_osqp_bounds(l0, u0))
        self._solver = None
        self._pre_c = self._post_c = None
        # C replay tolerance (rtol x channel scale + atol): the same ADMM iterations in
        # C and Python agree to ~1e-15 relative in u; the constraint-violation diagnostic
        # is a cancellation (l - Az) and agrees to ~1e-13 absolute only
        self.codegen_tolerance = (1e-9, 1e-10)

    # -- the Python law ---------------------------------------------------------------
    def _osqp(self):
        if self._solver is None:
            import osqp

            s = osqp.OSQP()
            q0, l0, u0 = self.setup_qp
            s.setup(self.P, q0, self.A, l0, u0, **self.settings)
            self._solver = s
        return self._solver

    def solve_qp(self, q, l, u, z0, y0) -> tuple[np.ndarray, np.ndarray, int, int]:
        """``(z, y, status, iters)`` as the embedded wrapper returns them (status codes of
        :data:`optctl.codegen.mpc_osqp.STATUS`; NaN ``z, y`` on an error status)."""
        nan = (np.full(self.n, np.nan), np.full(self.m, np.nan))
        vecs = (q, l, u, z0, y0)
        if any(np.isnan(v).any() for v in vecs) or not all(np.isfinite(v).all() for v in (q, z0, y0)):
            return (*nan, -1, 0)
        if (np.abs(q).max(initial=0) > _BIG or np.abs(z0).max(initial=0) > _BIG or np.abs(y0).max(initial=0) > _BIG
                or (l > _BIG).any() or (u < -_BIG).any()
                or ((np.abs(l) > _BIG) & (np.abs(l) < _INF)).any() or ((np.abs(u) > _BIG) & (np.abs(u) < _INF)).any()):
            return (*nan, -2, 0)
        l, u = _osqp_bounds(l, u)
        if (l > u).any():
            return (*nan, -5, 0)
        s = self._osqp()
        s.update(q=q, l=l, u=u)
        s.warm_start(x=z0, y=y0)
        r = s.solve(raise_error=False)
        code = _OSQP_CODE.get(r.info.status, -3)
        if code < 0 or not (np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.y))):
            return (*nan, -3 if code >= -3 else code, int(r.info.iter))
        return np.array(r.x, float), np.array(r.y, float), code, int(r.info.iter)

    # The step is CasadiLaw.step (its bad-input policy: hold on non-finite input or result,
    # recover on sane input -- the policy of the generated C wrapper) around this OSQP
    # period instead of ``function``. A property, not an instance attribute: the law is
    # built by copying a QPCasadiLaw's __dict__ (whose ``_call`` is the qrqp stand-in),
    # and copies (with_params) must run their own object's pre/post and solver.
    @property
    def _call(self):
        return self._osqp_period

    @_call.setter
    def _call(self, _f) -> None:  # CasadiLaw.compiled() would install ``function``: never
        pass

    def _osqp_period(self, x, yy, rr, p):
        """``(u, x_next, status, diag)`` of one period: ``post(.., OSQP(pre(..)))``."""
        pre = self._pre_c or self.pre
        post = self._post_c or self.post
        q, l, u, z0, y0 = (np.asarray(v, float).ravel() for v in pre(x, yy, rr, p))
        z, lam, code, iters = self.solve_qp(q, l, u, z0, y0)
        uk, xn, st, dg = (np.asarray(v, float).ravel() for v in post(x, yy, rr, p, z, lam))
        dg = dg.copy()
        dg[0] = iters
        status = float(st[0])
        if status == Status.OK and code > 0:  # accepted, but OSQP stopped short of eps
            status = float(Status.MAX_ITER)
        return uk, xn, np.array([status]), dg

    def compiled(self) -> "OSQPMPCLaw":
        """The same law with ``pre`` and ``post`` as generated C (OSQP from Python)."""
        from optctl.codegen.build import compile_function

        law = OSQPMPCLaw.__new__(OSQPMPCLaw)
        law.__dict__.update(self.__dict__)
        law._pre_c = compile_function(self.pre)
        law._post_c = compile_function(self.post)
        return law

    # -- code generation --------------------------------------------------------------
    def codegen_hash_parts(self) -> list[bytes]:
        """What the C depends on beyond ``function``: pre/post, P, A, setup QP, settings."""
        parts = [self.pre.serialize().encode(), self.post.serialize().encode(), repr(sorted(self.settings.items())).encode()]
        for M in (self.P, self.A):
            parts += [M.indptr.tobytes(), M.indices.tobytes(), np.asarray(M.data, float).tobytes()]
        parts += [np.ascontiguousarray(v).tobytes() for v in self.setup_qp]
        return parts

    def codegen_core(self, P: str, note: str) -> dict:
        """C sources of the core for :func:`optctl.codegen.package.package_files`.

        Returns ``{"core_c", "core_h", "sizes": (sz_arg, sz_res, sz_iw, sz_w),
        "files": {relative path: text}, "vendor": {...}}``.
        """
        from optctl.codegen.mpc_osqp import generate_mpc_qp

        n, m = self.n, self.m
        with tempfile.TemporaryDirectory() as tmp:
            from optctl.codegen.csource import pre_post_core_c

            pre, post, gen_c, gen_h = pre_post_core_c(P, self.name, self.pre, self.post, tmp)
            # the OSQP solver of this QP: generated into a scratch folder, osqp/ and the
            # wrapper <P>_qp.[ch] are taken over (its own Makefile/tests are not)
            q0, l0, u0 = self.setup_qp
            seq = {"q": q0[None], "l": l0[None], "u": u0[None], "x0": np.zeros((1, n)), "y0": np.zeros((1, m))}
            shim = _MPCShim(self)
            qdir = Path(tmp) / "qp"
            generate_mpc_qp(shim, qdir, P, self.rho, seq, settings={k: v for k, v in self.settings.items() if k != "rho"})
            files = {}
            for f in sorted(qdir.rglob("*")):
                rel = f.relative_to(qdir).as_posix()
                if f.is_file() and (rel.startswith("osqp/") or rel in (f"{P}_qp.c", f"{P}_qp.h")):
                    files[rel] = f.read_text()
        vendor_srcs = sorted(r for r in files if r.startswith("osqp/") and r.endswith(".c"))
        U = P.upper()
        sz_qp = re.search(rf"#define {U}_QP_SZ_W (\d+)", files[f"{P}_qp.h"])
        if sz_qp is None:
            raise CodegenError(f"{self.name}: the OSQP wrapper header has no {U}_QP_SZ_W")
        sz_qp = int(sz_qp.group(1))
        sz_arg = 4 + max(int(pre.sz_arg()), int(post.sz_arg()))
        sz_res = 4 + max(int(pre.sz_res()), int(post.sz_res()))
        sz_iw = max(int(pre.sz_iw()), int(post.sz_iw()))
        w_fix = 3 * n + 4 * m  # q, l, u (n + 2m), z0, y0 (n + m), z, y (n + m)
        # then the OSQP solver's memory (<P>_qp_ws: iterates, scaled data, KKT scratch), then
        # pre's/post's work: everything mutable of the step is in the caller's workspace
        sz_w = w_fix + sz_qp + max(int(pre.sz_w()), int(post.sz_w()))
        composite = (_CORE_C.replace("@P@", P).replace("@U@", U).replace("@N@", str(n)).replace("@M@", str(m))
                     .replace("@OK@", f"{float(Status.OK)!r}").replace("@MAXIT@", f"{float(Status.MAX_ITER)!r}"))
        core_c = note + gen_c + composite
        core_h = note + gen_h + _CORE_H.replace("@P@", P)
        return {"core_c": core_c, "core_h": core_h, "sizes": (sz_arg, sz_res, sz_iw, sz_w), "files": files,
                "vendor_srcs": vendor_srcs, "vendor_wrapper": f"{P}_qp.c"}


class _MPCShim:
    """What :func:`optctl.codegen.mpc_osqp.generate_mpc_qp` reads of an MPC."""

    def __init__(self, law: OSQPMPCLaw) -> None:
        self.name = law.name
        self.linearise = None
        self.qp = _QPShim(law)


class _QPShim:
    def __init__(self, law: OSQPMPCLaw) -> None:
        self._P_csc, self._A_csc = law.P, law.A
        self.q, self.l, self.u = law.setup_qp
        self.n, self.m = law.n, law.m

    def _sync_mats(self) -> None:
        return None


_CORE_H = """
/* optctl: the complete step = pre -> OSQP embedded solve -> post (optctl.codegen.mpc_law) */
int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
"""

_CORE_C = r"""
/* ---- optctl composite core: pre -> OSQP embedded solve -> post ------------------------
 * arg[0..3] = x, y, r, p; res[0..3] = u, x_next, status, diag (as every optctl core).
 * arg/res entries from 4 on and w hold the sub-calls' arguments and work (sizes in the
 * package header), w also the OSQP solver's memory (@P@_qp_ws, @U@_QP_SZ_W doubles): no
 * state outside the caller's workspace. OSQP error status (< 0) -> post gets NaN: its
 * fallback branch.
 * diag[0] = OSQP iterations. No heap, no stdio; every loop bounded. */
#include <math.h>
#include "@P@_qp.h"

int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  const casadi_real** a = arg + 4;
  casadi_real** r = res + 4;
  casadi_real *q = w, *l = q + @N@, *u = l + @M@, *z0 = u + @M@, *y0 = z0 + @N@;
  casadi_real *z = y0 + @M@, *y = z + @N@, *qpw = y + @M@, *wk = qpw + @U@_QP_SZ_W;
  int st, iters = 0, i;
  (void)mem;
  a[0] = arg[0]; a[1] = arg[1]; a[2] = arg[2]; a[3] = arg[3];
  r[0] = q; r[1] = l; r[2] = u; r[3] = z0; r[4] = y0;
  if (@P@_pre(a, r, iw, wk, 0)) return 1;
  for (i = 0; i < @M@; ++i) {  /* the graph's "no bound" (1e20) -> OSQP's (1e30) */
    if (l[i] <= -1e20) l[i] = -1e30;
    if (u[i] >= 1e20) u[i] = 1e30;
  }
  st = @P@_qp_solve_w(qpw, q, l, u, z0, y0, z, y, &iters);  /* OSQP's memory: in w too */
  if (st < 0) {
    for (i = 0; i < @N@; ++i) z[i] = NAN;
    for (i = 0; i < @M@; ++i) y[i] = NAN;
  }
  a[4] = z; a[5] = y;
  r[0] = res[0]; r[1] = res[1]; r[2] = res[2]; r[3] = res[3];
  if (@P@_post(a, r, iw, wk, 0)) return 1;
  if (res[3]) res[3][0] = (casadi_real)iters;
  /* accepted, but OSQP stopped short of eps (inaccurate / iteration bound) */
  if (st > 0 && res[2] && res[2][0] == @OK@) res[2][0] = @MAXIT@;
  return 0;
}
"""


def osqp_mpc_law(mpc, rho: float = DEFAULT_RHO, name: str | None = None, settings: dict | None = None,
                 setup: tuple[np.ndarray, np.ndarray] | None = None) -> OSQPMPCLaw:
    """The OSQP-embedded form of ``mpc``'s step.

    Acceptance as :meth:`optctl.mpc.linear.LinearMPC.step`: any finite OSQP iterate of
    a non-error status (solved, inaccurate, iteration bound), no separate violation
    test (``viol_tol = inf``; OSQP's own residual test decides); ``MAX_ITER`` status
    when OSQP stopped short of its tolerance."""
    return OSQPMPCLaw(mpc.casadi_law(name=name, viol_tol=np.inf), rho, settings, setup)


# ---------------------------------------------------------------------------------
# registered targets (optctl codegen --list)


#: The MPC targets that accept any 6-leg rig (:func:`mpc_targets`).
RIG_AWARE = ("mpc20_leg", "mpc20_leg_osqp", "mpc20", "ccmpc20", "ofmpc20_leg", "ofmpc20_leg_osqp")


def _leg_setup(n: int, nr: int):
    """Nominal operating point for OSQP's scaling: 2 kN load per leg, zero reference."""
    return np.r_[np.zeros(3 * n), np.full(n, 2000.0)], np.zeros(nr)


def _rig_design(rig, leg):
    """The public MPC recipe for ``rig`` (:func:`optctl.mpc.builders.linear_mpc_for_rig`,
    ``N = 20``, the rig's control period) and the model dict ``A, B, E, C`` its replay
    trajectory closes the loop on."""
    from optctl.mpc.builders import linear_mpc_for_rig

    design = linear_mpc_for_rig(rig, leg=leg, N=20)
    model = {"A": design.A, "B": design.B, "E": design.kwargs["E"], "C": design.kwargs["C"]}
    return design, model


def _rig_amp_scale(rig) -> float:
    """Reference amplitude scale for ``rig``: the multi-sine's largest amplitude (0.15 m)
    stays within half the stroke room left at the neutral pose (less the 10 mm margin of
    :func:`~optctl.mpc.builders.linear_mpc_for_rig`); never above 1."""
    d = rig.platform()
    qn = np.asarray(d.lengths(d.X0), float)
    room = float(np.min(np.minimum(qn - d.params.q_min_m, d.params.q_min_m + d.params.stroke_m - qn))) - 0.010
    return float(min(1.0, max(room, 1e-3) * 0.5 / 0.15))


def mpc_targets() -> list[tuple]:
    """``(name, description, factory, trajectory)`` of the complete MPC laws.

    ``mpc20_leg``, ``mpc20_leg_osqp``, ``mpc20``, ``ccmpc20``, ``ofmpc20_leg`` and ``ofmpc20_leg_osqp`` accept
    a 6-leg rig (:data:`RIG_AWARE`): ``factory(rig=None)`` is the generic masked leg
    (500 kg, 30 /s, +-0.22 m) as always; with a rig the law is the public recipe
    :func:`optctl.mpc.builders.linear_mpc_for_rig` (leg 0 alone for the one-leg laws,
    all legs coupled through :math:`M_q` otherwise) and ``trajectory(law, rig)``
    closes the loop on that design's model (the law's inputs are the masked model's
    state, not the plant's raw sensors), reference amplitude scaled to the rig's
    stroke (:func:`_rig_amp_scale`)."""
    from optctl.codegen import trajectories as tj

    def platform(n):
        from optctl.codegen.mpc_osqp import platform_mpc

        return platform_mpc(N=20, n=n)

    def leg_of(n):
        return 0 if n == 1 else None

    def linear_qrqp(rig=None):
        if rig is None:
            mpc, _ = platform(1)
        else:
            mpc = _rig_design(rig, 0)[0].build("linear", name="mpc20_leg_qrqp")
        return mpc.casadi_law(name="mpc20_leg_qrqp")

    def linear_dense(n, name):
        def make(rig=None):
            from optctl.codegen.mpc_dense import dense_mpc_law

            if rig is None:
                mpc, _ = platform(n)
            else:
                mpc = _rig_design(rig, leg_of(n))[0].build("linear", name=name)
            return dense_mpc_law(mpc, name=name)

        return make

    def stress(n):
        """The built-in leg's replay/bench run: the saturating stress run
        (:func:`optctl.codegen.mpc_dense.stress_closed_loop`: square wave at 0.9x the
        0.22 m stroke bound, so force, rate and stroke bounds all become active; 4 kN load
        step); for a rig the in-stroke multi-sine of ``masked`` (a rig package replays
        inside the rig's stroke room)."""
        def traj(law, rig=None):
            from optctl.codegen.mpc_dense import stress_closed_loop

            if rig is None:
                return stress_closed_loop(law, platform(n)[1], stroke_m=0.22)
            return masked(n)(law, rig)

        return traj

    def stress_of(n, internal_d=False):
        """The dense targets' replay/bench run on the built-in design: the saturating stress
        run as :func:`stress`; a law that measures ``y = x`` only (internal disturbance
        estimator) gets the run's ``[x, d]`` without ``d``. For a rig: :func:`masked`."""
        def traj(law, rig=None):
            from optctl.codegen.mpc_dense import stress_closed_loop

            if rig is not None:
                return masked(n, **({"internal_d": True} if internal_d else {}))(law, rig)
            mdl = platform(n)[1]
            if not internal_d:
                return stress_closed_loop(law, mdl, stroke_m=0.22)
            nx = np.asarray(mdl["A"]).shape[0]
            Y, R = stress_closed_loop(_MeasuresX(law, nx), mdl, stroke_m=0.22)
            return Y[:, :nx], R

        return traj

    def linear_osqp(n, name):
        def make(rig=None):
            if rig is None:
                mpc, _ = platform(n)
            else:
                mpc = _rig_design(rig, leg_of(n))[0].build("linear", name=name)
            return osqp_mpc_law(mpc, name=name, setup=_leg_setup(n, mpc.nr))

        return make

    def masked(n, **kw):
        def traj(law, rig=None):
            if rig is None:
                return tj.masked_mpc_closed_loop(law, platform(n)[1], steps=150, **kw)
            return tj.masked_mpc_closed_loop(law, _rig_design(rig, leg_of(n))[1], steps=150,
                                             amp_scale=_rig_amp_scale(rig), **kw)

        return traj

    def crosscoupled_mpc(rig=None, name="ccmpc20"):
        if rig is not None:
            return _rig_design(rig, None)[0].build("crosscoupled", name=name)
        from optctl.mpc.crosscoupled import CrossCoupledMPC

        from optctl.codegen.mpc_osqp import platform_mpc_kwargs
        from optctl.models.stewart import load_platform

        pf = load_platform("zju6dof")
        q0 = np.asarray(pf.ik(pf.X0), float).ravel()  # [m] neutral leg lengths
        mdl, kw = platform_mpc_kwargs(20, 6)
        # W_sync = q_p q_n^2 / 4, the rule of experiments/compare_analytic_mpc.py (q_p = 1e6 /m^2)
        return CrossCoupledMPC(mdl["A"], mdl["B"], W_sync=1e6 * float(np.mean(q0)) ** 2 / 4.0, q0_m=q0,
                               T_update="nominal", name=name, **kw)

    def crosscoupled(rig=None):
        # one coupled 120-input block: the stress run needs up to 351 iterations (at the
        # default cap 70 every stress step capped), so cap = budget = CC_CAP
        from optctl.codegen.mpc_dense import dense_mpc_law

        return dense_mpc_law(crosscoupled_mpc(rig), name="ccmpc20", cap=CC_CAP, budget=CC_CAP)

    def crosscoupled_osqp(rig=None):
        cc = crosscoupled_mpc(rig, "ccmpc20_osqp")
        return osqp_mpc_law(cc, name="ccmpc20_osqp", setup=_leg_setup(6, cc.nr))

    def offset_free_mpc(rig=None, name="ofmpc20_leg"):
        if rig is not None:
            return _rig_design(rig, 0)[0].build("offset-free", name=name, estimator="internal", ell=0.2)
        from optctl.mpc.offset_free import OffsetFreeMPC

        from optctl.codegen.mpc_osqp import platform_mpc_kwargs

        mdl, kw = platform_mpc_kwargs(20, 1)
        return OffsetFreeMPC(mdl["A"], mdl["B"], estimator="internal", ell=0.2, name=name, **kw)

    def offset_free(rig=None):
        # one block; its stress run needs at most 61 iterations (optctl.bench.mpc_dense_vs_osqp)
        from optctl.codegen.mpc_dense import dense_mpc_law

        return dense_mpc_law(offset_free_mpc(rig), name="ofmpc20_leg")

    def offset_free_osqp(rig=None):
        of = offset_free_mpc(rig, "ofmpc20_leg_osqp")
        x_s = of.initial_state(np.zeros(3))
        x_s[of._sl_d] = 2000.0  # nominal estimate [N]: the QP scaling of a loaded leg
        return osqp_mpc_law(of, name="ofmpc20_leg_osqp", setup=(np.zeros(3), np.zeros(of.nr), x_s))

    def alloc_aware():
        # two blocks of 60 inputs; the stress run needs up to 203 iterations over both
        from optctl.codegen.mpc_dense import dense_mpc_law

        return dense_mpc_law(_alloc_mpc()[0], name="mpc_alloc8", cap=ALLOC_CAP, budget=2 * ALLOC_CAP)

    def alloc_aware_osqp():
        mpc, _ = _alloc_mpc()
        wg = np.array([0, 0, 700 * 9.81, 0, 0, 0])  # [N, N m] gravity wrench of the 700 kg table
        return osqp_mpc_law(mpc, name="mpc_alloc8_osqp", setup=(np.r_[np.zeros(20), wg], np.zeros(mpc.nr)))

    def alloc_traj(law):
        return tj.masked_mpc_closed_loop(law, _alloc_mpc()[1], steps=150, d_max=2000.0)

    def alloc_stress(law):
        # square wave of 0.9 x 0.05 m pose amplitude (no stroke bound in the table's model:
        # force and rate bounds become active), 2 kN loads and a 2 kN step half way
        from optctl.codegen.mpc_dense import stress_closed_loop

        return stress_closed_loop(law, _alloc_mpc()[1], stroke_m=0.05, d_max_N=2000.0, d_step_N=2000.0)

    return [
        ("mpc20_leg", "complete linear MPC law of one leg (masked model, N = 20): targets, bounds, warm start, "
         "condensed QP by a warm-started dense dual active set with LDL updates and an iteration cap "
         "(optctl.codegen.mpc_dense), LQR fallback; replay/bench on the saturating stress run",
         linear_dense(1, "mpc20_leg"), stress(1)),
        ("mpc20_leg_qrqp", "the same one-leg MPC law with the sparse QP by CasADi qrqp (the previous mpc20_leg), "
         "on the same stress run", linear_qrqp, stress(1)),
        ("mpc20_leg_osqp", "the same one-leg MPC law with the QP by embedded OSQP (vectors mode, fixed rho)",
         linear_osqp(1, "mpc20_leg_osqp"), masked(1)),
        ("mpc20", "complete linear MPC law, 6 legs (masked model, N = 20), condensed QP by the dense dual "
         "active set of optctl.codegen.mpc_dense, one block per decoupled leg; replay/bench on the stress run",
         linear_dense(6, "mpc20"), stress(6)),
        ("mpc20_osqp_law", "the same 6-leg MPC law with the sparse QP by embedded OSQP (the previous mpc20)",
         linear_osqp(6, "mpc20_osqp_law"), stress(6)),
        ("ccmpc20", "cross-coupled (seed-000 synchronisation error in the cost, nominal T) linear MPC law, "
         "6 legs, N = 20, condensed QP (one coupled 120-input block) by the dense dual active set of "
         "optctl.codegen.mpc_dense, cap = budget = 400; replay/bench on the stress run", crosscoupled, stress_of(6)),
        ("ccmpc20_osqp", "the same cross-coupled MPC law with the sparse QP by embedded OSQP (the previous "
         "ccmpc20)", crosscoupled_osqp, masked(6)),
        ("ofmpc20_leg", "offset-free linear MPC law of one leg with its internal disturbance estimator, "
         "N = 20, condensed QP by the dense dual active set of optctl.codegen.mpc_dense; replay/bench on the "
         "stress run", offset_free, stress_of(1, internal_d=True)),
        ("ofmpc20_leg_osqp", "the same offset-free MPC law with the sparse QP by embedded OSQP (the previous "
         "ofmpc20_leg)", offset_free_osqp, masked(1, internal_d=True)),
        ("mpc_alloc8", "allocation-aware linear MPC law, 8-actuator table (4 vertical, 2 x, 2 y legs), forces "
         "and internal-force penalty in one QP, N = 15, condensed QP (two 60-input blocks) by the dense dual "
         "active set of optctl.codegen.mpc_dense, cap 200 per block, budget 400; replay/bench on a stress run",
         alloc_aware, alloc_stress),
        ("mpc_alloc8_osqp", "the same allocation-aware MPC law with the sparse QP by embedded OSQP (the previous "
         "mpc_alloc8)", alloc_aware_osqp, alloc_traj),
    ]


class _MeasuresX:
    """``law`` seen with ``y = [x, d]`` (the stress run's inputs) for a law that measures
    ``y = x`` only (its internal estimator estimates ``d``)."""

    def __init__(self, law, nx: int) -> None:
        self.law, self.nx, self.nr, self.dt_s = law, nx, law.nr, law.dt_s

    def initial_state(self, y):
        return self.law.initial_state(np.asarray(y)[: self.nx])

    def step(self, s, y, r):
        return self.law.step(s, np.asarray(y)[: self.nx], r)


#: Dense-QP iteration cap (= step budget) of ``ccmpc20``'s one coupled block: its stress run
#: (optctl.bench.mpc_dense_vs_osqp, seed 0) needs at most 351 iterations.
CC_CAP = 400
#: Dense-QP iteration cap per block of ``mpc_alloc8`` (two blocks, step budget 2 x this): its
#: replay run needs up to 136 iterations in a block, its stress run 203 over both.
ALLOC_CAP = 200


def _alloc_mpc():
    """The allocation-aware MPC of ``optctl bench mpc`` (8 legs: 4 vertical at the corners,
    2 along x, 2 along y; 700 kg / 100 kg m^2; inner gain 30 /s; N = 15, preview):
    ``(mpc, model)`` with ``model`` = A, B, E (wrench), C (pose)."""
    from optctl.mpc.linear import AllocationAwareMPC

    a = 0.8  # [m] joint radius
    Rj = np.array([[a, a, 0], [-a, a, 0], [-a, -a, 0], [a, -a, 0], [0, a, 0], [0, -a, 0], [a, 0, 0], [-a, 0, 0]])
    Uj = np.array([[0, 0, 1]] * 4 + [[1, 0, 0]] * 2 + [[0, 1, 0]] * 2, float)
    J8 = np.hstack([Uj, np.cross(Rj, Uj)])
    mpc = AllocationAwareMPC([700.0] * 3 + [100.0] * 3, J8, 30.0, dt_s=0.002, N=15, q_X=[1e6] * 3 + [1e5] * 3,
                             q_Xdot=1e2, W_internal=1e-4, r_force=1e-8, f_lb=-2e4, f_ub=2e4, df_max=2e6,
                             x_scale=[0.01] * 6 + [0.1] * 6 + [1e3] * 8, u_scale=[1e3] * 8, preview=True,
                             name="mpc_alloc8")
    return mpc, mpc.model


def cascade_mpc_law(cascade, rho: float = DEFAULT_RHO, settings: dict | None = None,
                    setup_y: np.ndarray | None = None, name: str | None = None) -> OSQPMPCLaw:
    r"""An :class:`optctl.laws.mpc_cascade.MPCForceCascade` as one embedded-C law.

    The cascade's estimators (Kalman velocity, DOB), the linear MPC and the seed-001
    inner force loop, split at the QP:

    .. math::

        \mathrm{pre}(x, y, r) = \mathrm{pre}_{MPC}\big(x_{MPC},\,[x_{mpc}(y), d],\, r - q_n\big),
        \qquad
        (u, \dots) = \mathrm{inner}\big(y, \hat v, F^\star = \mathrm{post}_{MPC}(\dots, z, \lambda)\big),

    with state ``[estimators (4n), MPC state]``, ``d`` the DOB estimate or the nominal
    load, ``diag = [qp_iter, qp_ok, u_request (n), F* (n), Fd_hat (n)]`` and status the
    MPC's, raised to ``SATURATED`` when a valve request exceeds ``u_max`` (as the
    Python cascade). The Python form of the same step (:meth:`OSQPMPCLaw.step`) runs
    OSQP with the embedded settings; it equals :class:`MPCForceCascade` (adaptive-rho
    OSQP) within solver tolerance. ``setup_y``: the plant measurement whose QP sets
    OSQP's scaling (default: the neutral pose with the nominal loads balanced).
    """
    from optctl.mpc.linear import QPCasadiLaw

    mpc_law = cascade.mpc.casadi_law(name=f"{name or cascade.name}_mpc", viol_tol=np.inf)
    n, ne, N = cascade.n, cascade._ne, cascade.N
    nx = cascade.nx
    X = ca.MX.sym("x", nx)
    Y = ca.MX.sym("y", 3 * n)
    R = ca.MX.sym("r", n * (N + 1))
    Pp = ca.MX.sym("p", 0)
    finite = 1
    for v in (Y, R):
        for i in range(v.numel()):
            finite = finite * (ca.fabs(v[i]) < ca.inf)
    x_mpc, Fd, v_hat, est_next = cascade.est(X[:ne], Y)
    d = Fd if cascade.d_source == "dob" else ca.DM(cascade.d_nom)
    qn = ca.DM(np.tile(cascade.qn, N + 1))
    ym = ca.vertcat(x_mpc, d)
    rr = R - qn
    pre = ca.Function("cascade_pre", [X, Y, R, Pp], mpc_law.qp_pre(X[ne:], ym, rr, Pp), ["x", "y", "r", "p"],
                      mpc_law.qp_pre.name_out())
    z = ca.MX.sym("z_qp", mpc_law.qp_P.shape[0])
    lam = ca.MX.sym("lam_qp", mpc_law.qp_A.shape[0])

    def outputs(Fs, mpc_next, st, dg):
        u, u_raw = cascade.inner(Y, v_hat, Fs)
        sat = 0
        for i in range(n):
            sat = ca.fmax(sat, ca.fabs(u_raw[i]) > cascade.cyl.u_max)
        st2 = ca.if_else(st < 0, st, ca.if_else(sat, ca.fmax(st, float(Status.SATURATED)), st))
        u_hold = ca.DM.zeros(n)
        ok = finite
        return [ca.if_else(ok, u, u_hold), ca.if_else(ok, ca.vertcat(est_next, mpc_next), X),
                ca.if_else(ok, st2, float(Status.E_NONFINITE)),
                ca.if_else(ok, ca.vertcat(dg[0], dg[2], u_raw, Fs, Fd), ca.DM.zeros(2 + 3 * n))]

    post = ca.Function("cascade_post", [X, Y, R, Pp, z, lam], outputs(*mpc_law.qp_post(X[ne:], ym, rr, Pp, z, lam)))
    io_in, io_out = ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"]
    f = ca.Function(f"{(name or cascade.name).replace('-', '_')}", [X, Y, R, Pp],
                    outputs(*mpc_law.function(X[ne:], ym, rr, Pp)), io_in, io_out)
    f_fb = ca.Function(f"{(name or cascade.name).replace('-', '_')}_fb", [X, Y, R, Pp],
                       outputs(*mpc_law.fallback_function(X[ne:], ym, rr, Pp)), io_in, io_out)
    base = QPCasadiLaw(name or cascade.name, f, cascade.dt_s, cascade.initial_state(None), np.zeros(0),
                       init=cascade.initial_state, fallback_function=f_fb, u_names=cascade.u_names,
                       diag_names=cascade.diag_names)
    base.qp_pre, base.qp_post, base.qp_P, base.qp_A = pre, post, mpc_law.qp_P, mpc_law.qp_A
    if setup_y is None:
        cyl = cascade.cyl
        F = cascade.d_nom  # [N] balanced static load: P1 A1 - P2 A2 = F with P2 = p_return
        P2 = np.full(n, cyl.p_return_Pa)
        P1 = (F + cyl.A2_m2 * P2) / cyl.A1_m2
        setup_y = np.r_[cascade.qn, P1, P2]
    setup_y = np.asarray(setup_y, float)
    r0 = np.tile(setup_y[:n], N + 1)
    if settings is None:  # the MPC's own tolerances and iteration budget
        own = getattr(cascade.mpc.qp, "_settings", {})
        settings = {k: own[k] for k in ("eps_abs", "eps_rel", "max_iter") if k in own}
    return OSQPMPCLaw(base, rho, settings, setup=(setup_y, r0))
