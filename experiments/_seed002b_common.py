r"""Shared body of the seed-002 (b) experiments (HPM-2AR shaking table, internal forces).

Seed 002, Section III (restated in ``shared/docs/seed-equations.md`` 002 (b)),
reproduced in simulation:

- **Plant**: :class:`optctl.sim.hydraulic_platform.HydraulicPlatformPlant` on
  ``shaking_table`` (8 symmetric cylinders, A = 0.0013 m², 28 MPa supply, one fused
  accelerometer signal), with the three imperfections the paper names as the causes
  of internal force, all on (:data:`MISMATCH`, mismatch seed 0): valve null bias
  (``null_bias_sd = 0.002`` of full command), valve flow-gain spread (5 %) and
  bandwidth spread (10 %) between actuators, and geometric model error (true joint
  positions off the design file by N(0, 2 mm²) per coordinate). The null-bias level
  is a choice: it was meant to give the position-only controller a redundant-DOF
  force of the paper's order (3.5 MPa) — measured later, the seed-0 plant gives 3.78
  MPa without any bias (geometry and spreads) and 3.81 MPa with it, and over other
  null-bias draws at this level the median is ~9.2 MPa (:class:`NullBiasPlant`,
  :func:`null_bias_draw`, the distribution rows of ``seed002b-shaking-table``); the
  plant's other defaults (bulk modulus
  x0.85, friction x1.3 +-20 %, leakage x2, payload x1.1) stay on as in every
  experiment.
- **Reference**: heave ``z = h0 + 0.060 sin(2 pi 2 t)`` m with a 1 s sin² fade-in
  (other pose coordinates held), desired internal force ``F_rd = 0``.
- **Tuning** (:func:`tune`; the same recorded procedure for every controller):
  :func:`optctl.tuning.coordinate_search` with stages :data:`STAGES` on a
  :data:`TUNE_S` s run of the same plant and trajectory with noise seed
  ``seed + 1000`` (never the reported seed); run cost = (RMS true position error [mm]
  + RMS internal force [MPa]) x (1 + 10 x fraction of saturated steps), after the
  fade-in, +inf if diverged; tuning cost = max(run cost, 0.5 x run cost with the
  controller's valve command scaled by :data:`GAIN_MARGIN` = 1.5; a diverged margin
  run costs 1000 (2 - fraction survived), see :func:`margin_cost`) — a soft
  gain-margin requirement (valve flow gain +50 %): without it the search parks the
  position loop at the hydraulic-resonance stability limit (acceleration feedback
  -> 0), and the internal-force loop then destabilises other imperfection draws. ``internal-force-pi`` keeps the position gains chosen
  for ``position-only`` (the paper: "with the same position loop settings") and
  searches only ``k_fP, k_fI`` from the paper's ``2, 0.5``.
- **Metrics** (:func:`table_metrics`): internal force :math:`F_r = E^T f` with
  :math:`f = A (P_1 - P_2)` the true differential pressure x area and :math:`E` the
  design model's home-anchored null-space basis at the true pose, expressed as a
  pressure over A (as the paper's Fig. 6); peak thrust / tension of the four
  vertical actuators (force / A); true-pose position error. ``A`` is the rig's
  cylinder area (``shaking_table``: :data:`A_EFF_M2` = 0.0013 m², the paper's).

On a user's 8-leg rig (``optctl run seed002b-shaking-table --rig FILE``;
:mod:`experiments._rig`): the plant is the rig's (same imperfections, same
:data:`MISMATCH` draws), the heave amplitude is ``0.060 m x s`` (rig scale ``s``:
stroke margin and full-opening leg speed relative to ``shaking_table``; 1 there,
exactly), 2 Hz and the fade-in kept, about the rig's rest pose as above; every
controller is tuned by the procedure above (``internal-force-pi`` on the rig's
``position-only`` gains) on a ``min(TUNE_S, duration)`` run and cached by rig content
hash (:func:`optctl.tuning.tuned_gains`; ``retune`` re-tunes, ``tune_budget`` caps the
distinct evaluations of each search). The first four actuators are taken as the
vertical ones (thrust / tension metrics), as on ``shaking_table``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np

from optctl.allocation import null_basis_function
from optctl.codegen.build import compile_function
from optctl.laws.shaking_table import CascadeQPController, build_hybrid_law, hybrid_params
from optctl.models.stewart import Platform
from optctl.protocol import Controller
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant, MismatchSpec, build_plant_functions
from optctl.sim.metrics import peak, rms
from optctl.sim.reference import SineAxis, sine_pose_trajectory
from optctl.tuning import coordinate_search

from optctl.experiments._rig import scale_axes

__all__ = [
    "DT", "RAMP_S", "HEAVE", "MISMATCH", "JOINT_ERROR_M", "TUNE_S", "STAGES", "A_EFF_M2",
    "ROBUST_PLANTS", "FAIL_LEG", "FAIL_T_S", "DETECT_DELAY_S", "BYPASS_CT",
    "NULL_BIAS_DRAWS", "NULL_BIAS_STREAM", "null_bias_draw", "NullBiasPlant", "null_bias_plant", "distribution",
    "FailingPlant", "make_plant", "reference", "internal_force_MPa", "table_metrics",
    "GAIN_MARGIN", "ScaledCommand", "margin_cost", "tune", "hybrid_gains_params", "cascade_params", "tracking_cost", "plot_forces",
]

DT = 0.002  # [s] 500 Hz control
RAMP_S = 1.0  # [s] sin^2 fade-in
HEAVE = SineAxis(axis=2, amplitude=0.060, freq_hz=2.0)  # seed 002 (b): 60 mm at 2 Hz in z
MISMATCH = MismatchSpec(null_bias_sd=0.002, kq_sd=0.05, omega_v_sd=0.10)
JOINT_ERROR_M = 0.002  # [m] geometric model error (sd per joint coordinate)
MISMATCH_SEED = 0
TUNE_S = 3.0  # [s] tuning run (fade-in + 2 s = 4 periods)
TUNE_SEED_OFFSET = 1000
STAGES = (((0.25, 4.0), 2), ((0.5, 2.0), 2), ((0.7, 1.4), 1))
GAIN_MARGIN = 1.5  # valve-command scale of the tuning's robustness run [-]
A_EFF_M2 = 0.0013  # [m^2] seed 002 (b): force = differential pressure x 0.0013 m^2
ROBUST_PLANTS = (1, 2)  # other imperfection draws the tuned controllers are also run on
NULL_BIAS_DRAWS = 10  # null-bias draws of the distribution rows (the other imperfections at mismatch seed 0)
NULL_BIAS_STREAM = 23  # numpy seed-sequence tag of the null-bias draws: default_rng([MISMATCH_SEED, 23, k])
FAIL_LEG = 4  # 0-based: actuator 5, the first of the x pair (horizontal)
FAIL_T_S = 2.0  # [s] failure time
DETECT_DELAY_S = 0.010  # [s] valve-monitor latency before the health mask shows the failure
BYPASS_CT = 1.0e-9  # [m^3/(s Pa)] cross-port bypass of a failed actuator (zero force)

POSITION_START = {"kP": 20.0, "kI": 40.0, "k_af": 0.003}
FORCE_START = {"k_fP": 2.0, "k_fI": 0.5}  # the paper's internal-force gains
CASCADE_START = {"kp_per_s2": 400.0, "kd_per_s": 40.0, "ki_per_s3": 1000.0, "ki_force_per_s": 30.0}


def _mpca_w_rule() -> float:
    from optctl.laws.mpc_alloc import MPC_ALLOC_WEIGHTS, internal_force_weight

    return internal_force_weight(150.0, DT, MPC_ALLOC_WEIGHTS["r_force"])


# mpc-alloc: [rad/s] half the MPC's 150 /s inner force loop; [1/N^2] null-space pole exp(-2 ki T)
MPC_ALLOC_START = {"omega_c_rad_s": 75.0, "W_internal": _mpca_w_rule()}


class FailingPlant(HydraulicPlatformPlant):
    r"""The shaking-table plant with one actuator that can fail mid-run.

    The disturbance input gets a 7th channel: ``w[6] > 0.5`` means actuator
    ``fail_leg`` has failed (an exogenous, logged schedule — no hidden clock). A
    failed actuator's valve is stuck closed (flow gain 0) and its chambers are
    cross-connected by a bypass (leakage ``BYPASS_CT``), so it carries almost no
    force (|F| = A^2 v / C_bypass, ~170 N at 0.1 m/s). The failed period map is a
    second compiled function with the same state layout.
    """

    def __init__(self, *args, fail_leg: int = FAIL_LEG, **kw) -> None:
        super().__init__(*args, **kw)
        self.fail_leg = int(fail_leg)
        cyls = list(self.cylinders)
        cyls[self.fail_leg] = cyls[self.fail_leg].with_(kq=0.0, Ct_m3_per_s_Pa=BYPASS_CT)
        step_f, _ = build_plant_functions(self.true_platform, cyls, self.u_bias, self.dt_s, self.n_sub, name="hpp_fail")
        self._step_fail = compile_function(step_f)
        self.nw = 7

    def advance(self, x, u, w):
        w = np.asarray(w, dtype=float).reshape(-1)
        self._u_last = np.asarray(u, dtype=float)
        self._w_last = w[:6].copy()
        step = self._step_fail if (w.size > 6 and w[6] > 0.5) else self._step
        return np.asarray(step(x, self._u_last, self._w_last)).reshape(-1)

    @property
    def fused_period(self):
        """Not available: the failure switches the period map, so this plant runs in the
        Python loop (``hasattr(plant, "fused_period")`` is false, so ``simulate`` never fuses)."""
        raise AttributeError("FailingPlant runs in the Python loop (the failure switches the period map)")


def null_bias_draw(k: int, n: int = 8, sd: float | None = None) -> np.ndarray:
    r"""Null-bias draw ``k`` of the distribution rows: :math:`b_i = \sigma_b\, z_i`, :math:`z \sim N(0, I_n)`.

    ``z`` comes from ``numpy.random.default_rng([MISMATCH_SEED, NULL_BIAS_STREAM, k])``
    (a stream of its own, so draw ``k`` is the same whatever else is drawn);
    :math:`\sigma_b` = ``sd`` (default ``MISMATCH.null_bias_sd`` = 0.002 of full
    valve command). Returns the ``n`` per-valve biases [normalised command].
    """
    sd = MISMATCH.null_bias_sd if sd is None else float(sd)
    return sd * np.random.default_rng([MISMATCH_SEED, NULL_BIAS_STREAM, int(k)]).standard_normal(int(n))


class NullBiasPlant(HydraulicPlatformPlant):
    r"""The experiment plant (mismatch seed 0) with its valve null biases replaced.

    Every other imperfection — valve flow-gain and bandwidth spread, friction
    spread, geometric model error, the bulk-modulus / leakage / payload biases — is
    the mismatch-seed-0 draw of :func:`make_plant`; only the per-valve null bias
    ``u_bias`` [normalised command] (added to each valve's command inside the plant,
    :func:`optctl.sim.hydraulic_platform.platform_rates`) is ``u_bias_override``
    (``HydraulicPlatformPlant(u_bias=...)``).

    Built as a *parametric* plant (``parametric=True``): the bias is part of
    :attr:`fused_theta`, an input of the compiled period map, so all draws share one
    compiled plant and one compiled fused loop per law (no compile per draw).
    """

    def __init__(self, design, u_bias_override, *, dt_s: float = DT) -> None:
        super().__init__(design, dt_s=dt_s, accelerometers=True, joint_error_m=JOINT_ERROR_M, mismatch=MISMATCH,
                         mismatch_seed=MISMATCH_SEED, parametric=True, u_bias=u_bias_override)
        self.mismatch_report["u_bias_source"] = "override (null-bias draw)"


def null_bias_plant(k: int, rig=None) -> NullBiasPlant:
    """:class:`NullBiasPlant` on ``rig`` (``None``: ``shaking_table``) with the biases of
    :func:`null_bias_draw` ``k``."""
    design, dt = ("shaking_table", DT) if rig is None else (rig.platform(), rig.dt_s)
    n = 8 if rig is None else int(rig.platform().n)
    return NullBiasPlant(design, null_bias_draw(k, n), dt_s=dt)


def distribution(values) -> dict[str, float]:
    """``{median, min, max, p5, p95, mean, n}`` of ``values`` over draws.

    NaN entries are dropped; ``+inf`` (a diverged draw) is kept, so it counts as worse
    than every finite draw. Percentiles by linear interpolation (``numpy.percentile``),
    by the nearest rank when an ``inf`` is present (interpolating to it is undefined).
    """
    v = np.asarray([x for x in values if not np.isnan(x)], dtype=float)
    if v.size == 0:
        return {"n": 0}
    method = "linear" if np.all(np.isfinite(v)) else "nearest"
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "p5": float(np.percentile(v, 5, method=method)), "p95": float(np.percentile(v, 95, method=method)),
            "mean": float(v.mean()), "n": int(v.size)}


_PLANTS: dict[tuple, HydraulicPlatformPlant] = {}


def make_plant(failing: bool = False, mismatch_seed: int = MISMATCH_SEED, rig=None) -> HydraulicPlatformPlant:
    """The experiment plant on ``rig`` (``None``: ``shaking_table``), cached per process
    and rig content (the compiled maps are reused).

    ``mismatch_seed`` draws the imperfections (0 = the experiment's plant; others are
    the robustness check's other plant draws, same :data:`MISMATCH` spread). On a rig
    the plant is ``rig.plant(...)`` (the same plant as
    ``HydraulicPlatformPlant(rig.platform(), dt_s=rig.dt_s, ...)`` on a
    :class:`~optctl.rig.Rig`), so a campaign sample's rig
    (:class:`optctl.campaign.engine.SampledRig`: its sampled values, the nominal design
    shown) reaches the plant; its ``overrides`` are part of the cache key (a sampled
    rig has the nominal rig's content hash). The failing plant is built from
    ``rig.platform()`` (the nominal values).
    """
    over = tuple(sorted((str(k), float(v) if np.isscalar(v) else str(v))
                        for k, v in dict(getattr(rig, "overrides", None) or {}).items()))
    key = ("shaking_table" if rig is None else str(rig.content_hash), over, bool(failing), int(mismatch_seed))
    if key not in _PLANTS:
        kw = dict(accelerometers=True, joint_error_m=JOINT_ERROR_M, mismatch=MISMATCH, mismatch_seed=int(mismatch_seed))
        if rig is None:
            _PLANTS[key] = (FailingPlant if failing else HydraulicPlatformPlant)("shaking_table", dt_s=DT, **kw)
        elif failing:
            _PLANTS[key] = FailingPlant(rig.platform(), dt_s=rig.dt_s, **kw)
        else:
            _PLANTS[key] = rig.plant(**kw)
    return _PLANTS[key]


def reference(plant: HydraulicPlatformPlant, duration_s: float,
              fail_at_s: float | None = None, scale=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, X_true_ref, r)``: time, pose reference in the true frame, the laws' reference rows.

    The sinusoid is centred where the table sits at rest, as a rig operator starts a
    test: in the laws' reference on the pose the controller's (design-model) forward
    kinematics gives for the initial measured lengths, in the metrics' reference on
    the true initial pose — so the geometric model error does not become a start-up
    step (it still makes the legs' kinematics inconsistent, which is what creates the
    internal forces). ``r = [X_d, Xd_d, Xdd_d, F_rd = 0, healthy]``; with
    ``fail_at_s`` the health flag of :data:`FAIL_LEG` drops :data:`DETECT_DELAY_S`
    after the failure. ``scale`` (:class:`experiments._rig.RigScale`) scales the
    heave amplitude on a user's rig.
    """
    design = plant.design
    n = design.n
    dt = plant.dt_s
    t = np.arange(int(round(duration_s / dt))) * dt
    q_home = plant.true_platform.lengths(plant.X_init)
    X_home, status, _ = design.fk(q_home, design.X0, tol_m=1e-12, max_iter=30)
    if status < 0:
        X_home = design.X0.copy()
    axes = [HEAVE] if scale is None else list(scale_axes([HEAVE], scale))
    X, Xd, Xdd = sine_pose_trajectory(X_home, axes, t, ramp_s=RAMP_S)
    healthy = np.ones((len(t), n))
    if fail_at_s is not None:
        healthy[t >= fail_at_s + DETECT_DELAY_S, FAIL_LEG] = 0.0
    r = np.hstack([X, Xd, Xdd, np.zeros((len(t), n - 6)), healthy])
    X_true_ref = X - X_home + plant.X_init
    return t, X_true_ref, r


_BASIS_CACHE: dict[tuple, ca.Function] = {}


def internal_force_MPa(design: Platform, E_ref: np.ndarray, X: np.ndarray, Fp_N: np.ndarray) -> np.ndarray:
    r"""Internal force :math:`E(X)^T f / A` [MPa] along a trajectory (N, m).

    :math:`E(X)` is the design null-space basis anchored on the fixed home basis
    ``E_ref`` (a pure function of the pose, so every controller is measured with
    the same basis).
    """
    N, n = Fp_N.shape
    # content key (never id(): a freed design's address is reused): the geometry's
    # Jacobian graph, the anchor basis and the length
    key = (design.jacobian.serialize(), np.asarray(E_ref, dtype=float).tobytes(), E_ref.shape, N)
    if key not in _BASIS_CACHE:
        Xs = ca.MX.sym("X", 6)
        J = design.jacobian(Xs)[0]
        E, _ = null_basis_function(n, 6)(ca.DM(E_ref), J)
        f = ca.MX.sym("f", n)
        g = ca.Function("fr", [Xs, f], [E.T @ f])
        _BASIS_CACHE.clear()
        _BASIS_CACHE[key] = g.map(N)
    Fr = np.asarray(_BASIS_CACHE[key](X.T, Fp_N.T)).T
    return Fr / design.cylinder.A1_m2 / 1e6


def table_metrics(design: Platform, E_ref: np.ndarray, tr, X_ref: np.ndarray, t_from_s: float = RAMP_S,
                  t_to_s: float | None = None) -> dict[str, float]:
    """The experiment's metrics over ``t_from_s <= t < t_to_s`` (see module docstring)."""
    t = tr.t_s
    msk = t >= t_from_s
    if t_to_s is not None:
        msk &= t < t_to_s
    if not msk.any():
        return {}
    Xt = tr.truth["X"]
    Fp = tr.truth["Fp"]
    Fr = internal_force_MPa(design, E_ref, Xt, Fp)[msk]
    e_pos = np.linalg.norm(Xt[msk, :3] - X_ref[: tr.n][msk, :3], axis=1)
    e_rot = np.linalg.norm(Xt[msk, 3:] - X_ref[: tr.n][msk, 3:], axis=1)
    Pv = Fp[msk, :4] / design.cylinder.A1_m2 / 1e6
    return {
        "peak_internal_MPa": peak(Fr),
        "rms_internal_MPa": rms(Fr),
        "peak_thrust_MPa": float(max(Pv.max(), 0.0)),
        "peak_tension_MPa": float(max((-Pv).max(), 0.0)),
        "max_task_mm": 1e3 * float(e_pos.max()),
        "rmse_task_mm": 1e3 * rms(e_pos),
        "max_rot_mrad": 1e3 * float(e_rot.max()),
        "sat_fraction": float(np.mean(tr.status[msk] == 1)),
    }


def tracking_cost(design, E_ref, tr, X_ref) -> float:
    """Tuning cost: (RMS position error [mm] + RMS internal force [MPa]) x (1 + 10 sat)."""
    if tr.diverged:
        return float("inf")
    m = table_metrics(design, E_ref, tr, X_ref)
    c = (m["rmse_task_mm"] + m["rms_internal_MPa"]) * (1.0 + 10.0 * m["sat_fraction"])
    return c if np.isfinite(c) else float("inf")


def hybrid_gains_params(n: int, g: dict[str, float]) -> np.ndarray:
    """Parameter vector of the hybrid law from a gain dict (missing force gains = 0)."""
    return hybrid_params(n, kP=g["kP"], kI=g["kI"], k_af=g["k_af"], k_vff=1.0,
                         k_fP=g.get("k_fP", 0.0), k_fI=g.get("k_fI", 0.0))


def cascade_params(ctrl: CascadeQPController, g: dict[str, float]) -> np.ndarray:
    """Parameter vector of :class:`CascadeQPController` with the gains of ``g`` replaced."""
    from optctl.laws.shaking_table import CASCADE_QP_PARAMS

    p = ctrl.default_params()
    for k, v in g.items():
        p[CASCADE_QP_PARAMS.index(k)] = v
    return p


class ScaledCommand(Controller):
    """``controller`` with its command multiplied by ``scale`` (the gain-margin run)."""

    def __init__(self, controller: Controller, scale: float) -> None:
        self.inner = controller
        self.scale = float(scale)
        for k in ("name", "dt_s", "nx", "ny", "nr", "nu", "np_", "y_names", "r_names", "u_names", "diag_names"):
            setattr(self, k, getattr(controller, k))

    def initial_state(self, y0=None):
        return self.inner.initial_state(y0)

    def default_params(self):
        return self.inner.default_params()

    def step(self, state, y, ref, params=None):
        u, s, info = self.inner.step(state, y, ref, params)
        return self.scale * u, s, info


_TUNED: dict[tuple, dict[str, Any]] = {}


def margin_cost(design, E_ref, tr, X_ref) -> float:
    """Cost of the gain-margin run: :func:`tracking_cost`, or, when it diverged, a large
    finite penalty ``1000 (2 - t_div / T)`` that shrinks the longer the run survives (so
    the search can climb out of a region where the margin run fails)."""
    if tr.diverged:
        return 1e3 * (2.0 - tr.n / max(len(X_ref), 1))
    return tracking_cost(design, E_ref, tr, X_ref)


def tune(seed: int, say: Callable[[str], None] = lambda s: None, which: tuple[str, ...] = ("position-only",
         "internal-force-pi", "cascade-qp", "mpc-alloc"), *, rig=None, scale=None, tune_s: float = TUNE_S,
         max_evaluations: int | None = None, on_evaluation: Callable[[int, int], None] | None = None,
         position_gains: dict[str, float] | None = None) -> dict[str, Any]:
    """Run the recorded tuning procedure (memoised per process).

    Parameters
    ----------
    seed : int
        The experiment seed; tuning runs use noise seed ``seed + 1000``.
    which : tuple of str
        Controllers to tune (``internal-force-pi`` needs ``position-only``).
    rig, scale : optional
        The rig (``None``: ``shaking_table``) and its reference scale.
    tune_s : float
        Tuning-run length [s].
    max_evaluations : int, optional
        Budget of distinct evaluations of each search (``None``: the full procedure).
    on_evaluation : callable, optional
        Progress, ``on_evaluation(count, bound)`` of the running search.
    position_gains : dict, optional
        The ``position-only`` gains ``internal-force-pi`` keeps (else tuned here first).

    Returns
    -------
    dict
        ``{controller: TuningResult.to_dict()}`` (gains under ``"gains"``) and ``"procedure"``.
    """
    key = (seed, tuple(which), "shaking_table" if rig is None else str(rig.content_hash), float(tune_s),
           max_evaluations, None if position_gains is None else tuple(sorted(position_gains.items())))
    if key in _TUNED:
        return _TUNED[key]
    plant = make_plant(rig=rig)
    design = plant.design
    dt = plant.dt_s
    law = build_hybrid_law(design, dt).compiled()
    E_ref = law.E_ref
    _, X_ref, r = reference(plant, tune_s, scale=scale)
    budget = {"max_evaluations": max_evaluations, "on_evaluation": on_evaluation}
    tseed = seed + TUNE_SEED_OFFSET
    out: dict[str, Any] = {}
    desc = (f"max(J, 0.5 J at {GAIN_MARGIN} x valve command), J = (rms pos mm + rms internal MPa) x "
            f"(1 + 10 sat), {tune_s} s run, noise seed seed+{TUNE_SEED_OFFSET}")

    def hyb_cost(g):
        # the hybrid command is linear in all its gains: gains x 1.5 = command x 1.5
        p = hybrid_gains_params(design.n, g)
        c0 = tracking_cost(design, E_ref, simulate(plant, law, r, seed=tseed, params=p), X_ref)
        if not np.isfinite(c0):
            return c0
        c1 = margin_cost(design, E_ref, simulate(plant, law, r, seed=tseed, params=p * GAIN_MARGIN), X_ref)
        return max(c0, 0.5 * c1)

    if "position-only" in which or ("internal-force-pi" in which and position_gains is None):
        say("tuning position-only")
        res = coordinate_search(hyb_cost, POSITION_START, stages=STAGES, description=desc, **budget)
        out["position-only"] = res.to_dict()
        pos = dict(res.gains)
    if position_gains is not None:
        pos = dict(position_gains)
    if "internal-force-pi" in which:
        say("tuning internal-force-pi")
        res = coordinate_search(lambda g: hyb_cost({**pos, **g}), FORCE_START, stages=STAGES,
                                description=desc + f"; position gains fixed at {pos}", **budget)
        out["internal-force-pi"] = res.to_dict()
        out["internal-force-pi"]["gains"] = {**pos, **res.gains}
    if "cascade-qp" in which:
        say("tuning cascade-qp")
        ctrl = CascadeQPController(design, dt)
        scaled = ScaledCommand(ctrl, GAIN_MARGIN)

        def cqp_cost(g):
            p = cascade_params(ctrl, g)
            c0 = tracking_cost(design, E_ref, simulate(plant, ctrl, r, seed=tseed, params=p, fused=False), X_ref)
            if not np.isfinite(c0):
                return c0
            c1 = margin_cost(design, E_ref, simulate(plant, scaled, r, seed=tseed, params=p, fused=False), X_ref)
            return max(c0, 0.5 * c1)

        res = coordinate_search(cqp_cost, CASCADE_START, stages=STAGES, description=desc, **budget)
        out["cascade-qp"] = res.to_dict()
    if "mpc-alloc" in which:
        # the allocation-aware MPC's weights are analytic (optctl.laws.mpc_alloc: Bryson's rule for
        # the force regulariser, per-axis position weights from one target LQR bandwidth omega_c,
        # the internal-force weight from a null-space pole); omega_c and W_internal are searched
        # from those analytic starts with the same cost
        from optctl.laws.mpc_alloc import MPCAllocController

        say("tuning mpc-alloc")

        def mpca_cost(g):
            ctrl = MPCAllocController(design, dt, weights=g)
            c0 = tracking_cost(design, E_ref, simulate(plant, ctrl, r, seed=tseed, fused=False), X_ref)
            if not np.isfinite(c0):
                return c0
            scaled = ScaledCommand(MPCAllocController(design, dt, weights=g), GAIN_MARGIN)
            c1 = margin_cost(design, E_ref, simulate(plant, scaled, r, seed=tseed, fused=False), X_ref)
            return max(c0, 0.5 * c1)

        res = coordinate_search(mpca_cost, MPC_ALLOC_START, stages=STAGES, bounds={"omega_c_rad_s": (10.0, 400.0)},
                                description=desc, **budget)
        out["mpc-alloc"] = res.to_dict()
    out["procedure"] = (
        "optctl.tuning.coordinate_search, stages " + str(STAGES) + f"; cost {desc}; starts: position-only "
        f"{POSITION_START}, internal-force-pi {FORCE_START} (paper) with the position-only gains fixed, "
        f"cascade-qp {CASCADE_START} (ki_force = the seed-001 paper's 30), mpc-alloc {MPC_ALLOC_START} "
        "(target LQR bandwidth = ki/2 of its 150 /s inner loop, internal weight for the null-space pole "
        "exp(-2 ki T); other weights analytic)"
    )
    _TUNED[key] = out
    return out


def plot_forces(result, out_dir: Path, fname: str, title: str, names=None) -> Path:
    """Fig. 6 style: vertical actuator forces and redundant-DOF forces per controller [MPa]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in result.runs if names is None or r.name in names]
    fig, ax = plt.subplots(len(runs), 2, figsize=(11, 2.8 * len(runs)), squeeze=False, sharex=True)
    for i, r in enumerate(runs):
        s = r.series
        for j in range(4):
            ax[i, 0].plot(s["t_s"], s["Fp_MPa"][:, j], lw=0.8, label=f"actuator {j + 1}")
        ax[i, 0].set_ylabel(f"{r.name}\nvertical [MPa]")
        for j in range(s["Fr_MPa"].shape[1]):
            ax[i, 1].plot(s["t_s"], s["Fr_MPa"][:, j], lw=0.8, label=f"redundant DOF {j + 1}")
        ax[i, 1].set_ylabel("internal force [MPa]")
        for a in ax[i]:
            a.grid(True)
            a.legend(loc="upper right", fontsize=7)
    ax[-1, 0].set_xlabel("t [s]")
    ax[-1, 1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path = out_dir / fname
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
