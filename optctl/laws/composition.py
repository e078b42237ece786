r"""Compose step-protocol laws -- estimator, outer loop, inner loop -- into one law.

:func:`compose` chains any number of :class:`~optctl.protocol.CasadiLaw` stages into
one :class:`~optctl.protocol.CasadiLaw` whose step is *one* ``casadi.Function`` (so
the simulator fuses it and ``optctl codegen`` emits it like any hand-built law),
without touching any stage's private attributes.

Signal flow (stage :math:`k = 1..K`, measurement :math:`y`, reference :math:`r`):

.. math::

    y_1 = y, \qquad y_k = [\,y,\ u_1,\ \dots,\ u_{k-1}\,], \qquad u = u_K ,

i.e. every stage sees the measurement followed by the outputs of all earlier stages
(an estimator's estimates, an outer loop's desired forces, ...). A stage with a
reference input receives the composed law's reference :math:`r` (all such stages
must take the same length); a stage with ``nr = 0`` gets none.

* **State**: the stages' states, concatenated in stage order.
* **Parameters**: merged *by name* (:attr:`~optctl.protocol.CasadiLaw.p_names`):
  a name used by several stages is one parameter of the composed law (e.g. the
  design mass ``m_kg`` of a disturbance observer and of the outer loop), so
  ``compose(...).with_params(m_kg=...)`` sets it everywhere; defaults must agree.
  A stage without real parameter names (generic ``p0, p1, ...``) gets its names
  prefixed with the stage name, so nothing is shared by accident.
* **Status**: the worst stage status (largest positive value, or the most negative).
  If any stage reports a negative status (error) the composed law outputs ``u = 0``
  and holds *every* stage's state -- the bad-input policy of the hand-built laws of
  :mod:`optctl.laws` (e.g. :func:`~optctl.laws.cascade.build_cascade_law_n`).
* **Diagnostics**: the stages' diagnostics, concatenated (names prefixed with the
  stage name where two stages use the same one).
* **Initial state** from a first measurement :math:`y_0`: each stage's ``init`` gets
  :math:`[y_0, \text{NaN}, \dots]` -- the earlier stages' outputs are not known before
  the first step (the laws' ``init`` rules read the measurement only).

Example -- the seed-001 cascade from its three parts (equal to
:func:`~optctl.laws.cascade.build_cascade_law_n` to rounding, ``tests/test_compose.py``)::

    est, outer, inner = cascade_stages(6, cylinder, q0_m, dt_s=0.002)
    law = compose(est, outer, inner, name="my_cascade")
    law = law.with_params(ki_per_s=40.0, m_kg=60.0)

:func:`cascade_stages` builds those three parts as stand-alone laws: a velocity +
disturbance estimator, the sliding (or any :class:`~optctl.laws.cascade.OuterLoop`)
outer loop, the feedback-linearising force inner loop. Replace any one by your own
law with the same signals.
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from optctl.estimators.differentiator import diff_lpf_expr, lowpass_expr
from optctl.estimators.dob import dob_expr
from optctl.exceptions import ConfigError
from optctl.laws.cascade import OuterLoop, force_limits, inner_loop_expr, sliding_outer
from optctl.models.hydraulics import CylinderParams, fluid_force
from optctl.protocol import CasadiLaw, Status

__all__ = ["compose", "cascade_stages"]


def _generic(law: CasadiLaw) -> bool:
    return tuple(law.p_names) == tuple(f"p{i}" for i in range(law.np_))


def compose(*stages: CasadiLaw, name: str | None = None) -> CasadiLaw:
    """Chain step-protocol laws into one law with one ``casadi.Function`` (module docstring).

    Parameters
    ----------
    *stages : CasadiLaw
        In signal order, e.g. ``estimator, outer, inner``. Each must run as its
        ``function`` (``fusable``), share one ``dt_s``, and take
        ``ny_k = ny_1 + nu_1 + ... + nu_{k-1}`` measurements.
    name : str, optional
        Name of the composed law (default: the stage names joined by ``"+"``).

    Returns
    -------
    CasadiLaw
        ``y`` = the first stage's, ``r`` = the common reference, ``u`` = the last
        stage's output; ``p_names`` merged by name.

    Raises
    ------
    ConfigError
        No stage; a stage that is not a fusable :class:`CasadiLaw`; different
        periods; a measurement length that does not match the chain; different
        reference lengths; a shared parameter name with different defaults.
    """
    if not stages:
        raise ConfigError("compose: give at least one stage (e.g. estimator, outer, inner)")
    for s in stages:
        if not isinstance(s, CasadiLaw) or not getattr(s, "fusable", True):
            raise ConfigError(
                f"compose: stage {getattr(s, 'name', s)!r} is not a CasadiLaw whose step is its casadi.Function "
                "(a law that runs an external solver in its step cannot be fused into one function)"
            )
    dt = stages[0].dt_s
    for s in stages:
        if abs(s.dt_s - dt) > 1e-15 * max(1.0, dt):
            raise ConfigError(f"compose: stage {s.name!r} has dt_s = {s.dt_s}, stage {stages[0].name!r} {dt}")
    ny0 = stages[0].ny
    need = ny0
    for s in stages:
        if s.ny != need:
            raise ConfigError(
                f"compose: stage {s.name!r} takes {s.ny} measurements; the chain gives it {need} "
                f"(the measurement {ny0} + the outputs of the stages before it)"
            )
        need += s.nu
    nrs = {s.nr for s in stages if s.nr}
    if len(nrs) > 1:
        raise ConfigError(f"compose: stages take references of different lengths {sorted(nrs)}")
    nr = nrs.pop() if nrs else 0

    # ---- parameters merged by name
    p_names: list[str] = []
    p0: list[float] = []
    owner: dict[str, str] = {}
    index: list[list[int]] = []
    for s in stages:
        names = [f"{s.name}_{n}".replace("-", "_") for n in s.p_names] if _generic(s) else list(s.p_names)
        if len(set(names)) != len(names):
            raise ConfigError(f"compose: stage {s.name!r} repeats a parameter name in {names}")
        d = s.default_params()
        idx = []
        for nm, v in zip(names, d):
            if nm in owner:
                j = p_names.index(nm)
                if not (p0[j] == v or (np.isnan(p0[j]) and np.isnan(v))):
                    raise ConfigError(
                        f"compose: parameter {nm!r} is shared by stages {owner[nm]!r} and {s.name!r} with "
                        f"different defaults ({p0[j]} vs {v}); build them with the same value"
                    )
                idx.append(j)
            else:
                owner[nm] = s.name
                p_names.append(nm)
                p0.append(float(v))
                idx.append(len(p_names) - 1)
        index.append(idx)

    # ---- the step as one function
    sx = all(s.function.is_a("SXFunction") for s in stages)
    Sym = ca.SX if sx else ca.MX
    nxs = [s.nx for s in stages]
    x = Sym.sym("x", sum(nxs))
    y = Sym.sym("y", ny0)
    r = Sym.sym("r", nr)
    p = Sym.sym("p", len(p_names))
    sig = [y]
    us, xns, sts, diags = [], [], [], []
    off = 0
    for s, idx in zip(stages, index):
        xs = x[off : off + s.nx]
        off += s.nx
        ps = ca.vertcat(*[p[j] for j in idx]) if idx else Sym(0, 1)
        u, xn, st, dg = s.function(xs, ca.vertcat(*sig), r if s.nr else Sym(0, 1), ps)
        sig.append(u)
        us.append(u)
        xns.append(xn)
        sts.append(st)
        diags.append(dg)
    worst_neg = sts[0]
    worst_pos = sts[0]
    for st in sts[1:]:
        worst_neg = ca.fmin(worst_neg, st)
        worst_pos = ca.fmax(worst_pos, st)
    bad = worst_neg < 0
    status = ca.if_else(bad, worst_neg, worst_pos)
    nu = stages[-1].nu
    u_out = ca.if_else(bad, ca.DM.zeros(nu), us[-1])
    x_next = ca.if_else(bad, x, ca.vertcat(*xns)) if sum(nxs) else Sym(0, 1)
    diag = ca.vertcat(*diags) if diags else Sym(0, 1)
    law_name = name or "+".join(s.name for s in stages)
    fn = ca.Function(law_name.replace("-", "_").replace("+", "_"), [x, y, r, p], [u_out, x_next, status, diag],
                     ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    # ---- names and initial state
    diag_names: list[str] = []
    seen: dict[str, int] = {}
    for s in stages:
        for dn in s.diag_names:
            seen[dn] = seen.get(dn, 0) + 1
    for s in stages:
        dn = list(s.diag_names) or [f"d{i}" for i in range(s.function.size1_out(3))]
        diag_names += [f"{s.name}_{d}" if seen.get(d, 0) > 1 else d for d in dn]
    x_names = [f"{s.name}_{xn}" for s in stages for xn in s.x_names]
    r_names = next((s.r_names for s in stages if s.nr), ())

    def init(y0: np.ndarray) -> np.ndarray:
        y0 = np.asarray(y0, dtype=float).reshape(-1)
        parts, extra = [], 0
        for s in stages:
            yk = np.concatenate([y0, np.full(extra, np.nan)])
            parts.append(s.initial_state(yk))
            extra += s.nu
        return np.concatenate(parts) if parts else np.zeros(0)

    x0 = np.concatenate([s.initial_state() for s in stages]) if stages else np.zeros(0)
    law = CasadiLaw(
        law_name, fn, dt, x0, np.asarray(p0), init=init,
        y_names=stages[0].y_names, r_names=r_names, u_names=stages[-1].u_names,
        diag_names=diag_names if len(diag_names) == fn.size1_out(3) else (),
        p_names=p_names, x_names=x_names,
    )
    law.stages = tuple(stages)
    return law


# ---------------------------------------------------------------- cascade stages
def _ok(*vecs):
    ok = ca.SX(1)
    for v in vecs:
        for e in ca.vertsplit(ca.vec(v)) if v.numel() else []:
            ok = ok * (ca.fabs(e) < ca.inf)
    return ok


def _step(name, x, y, r, p, u, xn, st, diag):
    ok = _ok(x, y, r, p)
    return ca.Function(
        name, [x, y, r, p],
        [ca.if_else(ok, u, ca.DM.zeros(u.numel())), ca.if_else(ok, xn, x) if x.numel() else xn,
         ca.if_else(ok, st, float(Status.E_NONFINITE)), ca.if_else(ok, diag, ca.DM.zeros(diag.numel()))],
        ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"],
    )


def cascade_stages(
    n: int,
    cylinder: CylinderParams,
    q0_m: float | Sequence[float],
    dt_s: float = 0.002,
    *,
    outer: OuterLoop | str = "sliding",
    ki_per_s: float = 30.0,
    ko_per_s: float = 60.0,
    m_kg: float = 12.0,
    wc_v_rad_s: float = 2 * np.pi * 20,
    wc_a_rad_s: float = 2 * np.pi * 10,
    wc_F_rad_s: float = 2 * np.pi * 20,
    kff: float = 1.0,
    name: str = "cascade",
) -> tuple[CasadiLaw, CasadiLaw, CasadiLaw]:
    r"""The seed-001 cascade of :func:`~optctl.laws.cascade.build_cascade_law_n` (``dob=True``,
    ``velocity="diff"``) as three stand-alone laws for :func:`compose`.

    1. **estimator** ``<name>_est``: ``y = [q, P1, P2]`` (3n) -> ``u = [v_hat, Fd_hat]``
       (2n; m/s, N), state ``[q_prev, v, a, lambda]`` (4n), parameters
       ``wc_v_rad_s, wc_a_rad_s, ko_per_s, m_kg``;
    2. **outer loop** ``<name>_outer``: ``y = [q, P1, P2, v_hat, Fd_hat]``, ``r = [q_d,
       qd_d, qdd_d]`` (3n) -> desired force ``Fpd`` (n, N, clamped to the supply's
       range; ``SATURATED`` when clamped), no state, parameters ``m_kg`` + the outer
       loop's (sliding: ``lam_per_s, phi_m_s, k_m_s2``);
    3. **inner loop** ``<name>_inner``: ``y = [q, P1, P2, v_hat, Fd_hat, Fpd]`` -> valve
       commands (n), state ``[Fpd_prev, dFpd_f]`` (2n), parameters ``ki_per_s,
       wc_F_rad_s, kff``.

    Keywords are the parameters' names (and :func:`build_cascade_law_n`'s defaults);
    ``compose(*cascade_stages(...))`` equals the monolithic law in ``u``, ``x_next``
    and ``status`` (its fixed-prior ``Fd_prior*`` parameters are not part of this
    DOB form).
    """
    if n < 1 or not dt_s > 0:
        raise ConfigError(f"cascade_stages: need n >= 1 and dt_s > 0, got {n}, {dt_s}")
    if isinstance(outer, str):
        if outer != "sliding":
            raise ConfigError(f"cascade_stages: unknown outer loop {outer!r} (use 'sliding' or an OuterLoop)")
        outer = sliding_outer()
    q0 = np.broadcast_to(np.asarray(q0_m, dtype=float), (n,)).copy()
    A1, A2 = cylinder.A1_m2, cylinder.A2_m2
    base = name.replace("-", "_")
    ynames = [f"q{i}" for i in range(n)] + [f"P1_{i}" for i in range(n)] + [f"P2_{i}" for i in range(n)]
    est_out = [f"v_hat{i}" for i in range(n)] + [f"Fd_hat{i}" for i in range(n)]

    # 1. estimator: difference + low-pass velocity, disturbance observer
    x = ca.SX.sym("x", 4 * n)
    y = ca.SX.sym("y", 3 * n)
    p = ca.SX.sym("p", 4)
    wcv, wca, ko, m = p[0], p[1], p[2], p[3]
    v_hat, _, xn_vel = diff_lpf_expr(x[: 3 * n], y[:n], wcv, wca, dt_s)
    Fp = fluid_force(y[n : 2 * n], y[2 * n :], cylinder)
    Fd_hat, lam_next = dob_expr(x[3 * n :], Fp, v_hat, ko, m, dt_s)
    u = ca.vertcat(v_hat, Fd_hat)
    fe = _step(f"{base}_est", x, y, ca.SX(0, 1), p, u, ca.vertcat(xn_vel, lam_next), ca.SX(float(Status.OK)), u)

    def init_est(y0):
        y0 = np.asarray(y0, dtype=float).reshape(-1)
        q_0 = np.where(np.isfinite(y0[:n]), y0[:n], q0)
        Fp0 = A1 * y0[n : 2 * n] - A2 * y0[2 * n : 3 * n]
        Fp0 = np.where(np.isfinite(Fp0), Fp0, 0.0)
        return np.concatenate([q_0, np.zeros(2 * n), Fp0])  # Fd_hat(0) = Fp(0)

    est = CasadiLaw(f"{name}_est", fe, dt_s, init_est(np.concatenate([q0, np.zeros(2 * n)])),
                    [wc_v_rad_s, wc_a_rad_s, ko_per_s, m_kg], init=init_est, y_names=ynames, u_names=est_out,
                    diag_names=est_out, p_names=["wc_v_rad_s", "wc_a_rad_s", "ko_per_s", "m_kg"])

    # 2. outer loop
    n_out = len(outer.param_names)
    x = ca.SX(0, 1)
    y = ca.SX.sym("y", 5 * n)
    r = ca.SX.sym("r", 3 * n)
    p = ca.SX.sym("p", 1 + n_out)
    e = y[:n] - r[:n]
    ed = y[3 * n : 4 * n] - r[n : 2 * n]
    Fpd_raw, s = outer.expr(e, ed, r[2 * n :], y[4 * n :], p[0], p[1:])
    Fmin, Fmax = force_limits(cylinder)
    Fpd = ca.fmin(ca.fmax(Fpd_raw, Fmin), Fmax)
    clamped = ca.SX(0)
    for i in range(n):
        clamped = ca.fmax(clamped, ca.fabs(Fpd_raw[i] - Fpd[i]) > 0)
    st = ca.if_else(clamped, float(Status.SATURATED), float(Status.OK))
    fo = _step(f"{base}_outer", x, y, r, p, Fpd, ca.SX(0, 1), st, ca.vertcat(Fpd, s))
    outer_law = CasadiLaw(
        f"{name}_outer", fo, dt_s, np.zeros(0), [m_kg, *outer.defaults],
        y_names=ynames + est_out,
        r_names=[f"q_d{i}" for i in range(n)] + [f"qd_d{i}" for i in range(n)] + [f"qdd_d{i}" for i in range(n)],
        u_names=[f"Fpd{i}" for i in range(n)], diag_names=[f"Fpd{i}" for i in range(n)] + [f"s{i}" for i in range(n)],
        p_names=["m_kg", *outer.param_names],
    )

    # 3. inner loop
    x = ca.SX.sym("x", 2 * n)
    y = ca.SX.sym("y", 6 * n)
    p = ca.SX.sym("p", 3)
    ki, wcF, kff_ = p[0], p[1], p[2]
    Fpd_prev, dF_prev = x[:n], x[n:]
    Fpd_in = y[5 * n :]
    dF = lowpass_expr(dF_prev, (Fpd_in - Fpd_prev) / dt_s, wcF, dt_s)
    il = inner_loop_expr(cylinder, y[:n] - ca.DM(q0), y[3 * n : 4 * n], y[n : 2 * n], y[2 * n : 3 * n], Fpd_in,
                         kff_ * dF, ki)
    sat = ca.SX(0)
    for i in range(n):
        sat = ca.fmax(sat, il["sat"][i])
    st = ca.if_else(sat, float(Status.SATURATED), float(Status.OK))
    fi = _step(f"{base}_inner", x, y, ca.SX(0, 1), p, il["u"], ca.vertcat(Fpd_in, dF), st, il["Fp"])

    def init_inner(y0):
        y0 = np.asarray(y0, dtype=float).reshape(-1)
        Fp0 = A1 * y0[n : 2 * n] - A2 * y0[2 * n : 3 * n]
        Fp0 = np.where(np.isfinite(Fp0), Fp0, 0.0)
        return np.concatenate([Fp0, np.zeros(n)])  # Fpd(-1) = Fp(0): no first-step jump

    inner = CasadiLaw(f"{name}_inner", fi, dt_s, init_inner(np.concatenate([q0, np.zeros(2 * n)])),
                      [ki_per_s, wc_F_rad_s, kff], init=init_inner,
                      y_names=ynames + est_out + [f"Fpd{i}" for i in range(n)], u_names=[f"u{i}" for i in range(n)],
                      diag_names=[f"Fp{i}" for i in range(n)], p_names=["ki_per_s", "wc_F_rad_s", "kff"])
    return est, outer_law, inner
