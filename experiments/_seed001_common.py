r"""Shared body of the seed-001 experiments (observer-based cascade control, joint space).

Pi & Wang, Mechatronics 20 (2010) 648-655, Section 4, reproduced in simulation:

- **Plant**: :class:`optctl.sim.hydraulic_platform.HydraulicPlatformPlant` on
  ``zju6dof`` — rigid 6-DOF body, six valve-controlled asymmetric cylinders with
  second-order servo valves (rate and stroke limits), friction, air-release bulk
  modulus, sensor noise + quantisation + 200 Hz low-pass, 500 Hz sample-and-hold, and
  plant parameters mismatched against the design file (``mismatch_seed = 0``: valve
  flow gains +-5 %, bulk modulus x0.85, friction x1.3 +-20 %, leakage x2, payload x1.1).
- **Reference**: heave ``z = 1.540 + A sin(w t)`` m (other pose coordinates held) with
  a 1 s sin^2 fade-in so the run starts at rest; legs referenced by inverse
  kinematics (``q_d, qd_d, qdd_d``). Metrics skip the fade-in.
- **Controllers** (names in ``metrics.json``):

  - ``cascade-dob``: :func:`optctl.laws.cascade.build_cascade_law` (feedback-linearising
    force loop + nonlinear DOB + sliding outer loop), velocity from the steady-state
    Kalman filter.
  - ``cascade-prior-lo/mid/hi``: the same law and gains without the observer, with a
    fixed prior disturbance estimate of 0.96 / 1.00 / 1.04 x the mean true actuator
    load (the paper's 1200 / 1250 / 1300 N pattern, Fig. 12). The mean true load is
    the mean over legs and time of the true lumped disturbance
    :math:`F_d = F_p - m \ddot x_L` (eq. 11) in the ``cascade-dob`` run.
  - ``cascade-nofl``: ``cascade-dob``'s law (observer on) and gains without the
    feedback linearisation of the force loop, :math:`u = v/g_0` instead of eq. 34's
    :math:`u = (v - f)/g` (``feedback_linearisation=False``,
    :func:`optctl.laws.cascade.inner_loop_expr`): the "no feedback linearisation"
    per-term switch of issue 15 section 4, not tuned on its own.
  - ``p-ff``: P + velocity feed-forward, one gain (the paper's baseline, literal);
    ``p-ff-dir``: the same with a separate feed-forward gain for extending and
    retracting references (:mod:`optctl.laws.pff_directional`: the single-rod
    cylinder's area ratio 0.53 makes the velocity per command direction-dependent;
    issue 15 section 4, a labelled extra baseline); ``pid``: PID with anti-windup
    (:mod:`optctl.laws.baselines`).

- **Tuning** (issue 15 section 3: the one policy, :func:`optctl.tuning_policy.tune`,
  :meth:`Seed001Experiment.tune`, for ``cascade-dob``, ``p-ff``, ``p-ff-dir`` and ``pid``;
  the fixed-prior cascades keep ``cascade-dob``'s gains: they are the "no DOB"
  per-term switch). Cost ``rmse_joint_mm`` (RMS true joint error after the fade-in)
  on the nominal plant (mismatch seed 0) over a tuning run of ``tune_s`` seconds of
  the same heave on noise seed ``seed + 1000`` (never the reported seed), subject to:
  stable with peak joint error <= :data:`ERROR_BOUND_FRACTION` x the heave amplitude
  (10 mm at 50 mm: "bounded", not "good"; the reason is at the constant) on every plant of :data:`optctl.tuning_policy.HYDRAULIC_SET` (payload
  +50 %, bulk modulus x 0.6, valve flow gain +-15 %, loop gain x 2), and the one
  valve-command roughness budget :data:`optctl.tuning_policy.ROUGHNESS_BUDGET` (0.02 RMS
  above 100 Hz, full scale 1), which ``cascade-dob`` was not held to before. Search
  ``qmc-nm`` (scipy) in log-gain coordinates over :meth:`Seed001Experiment.search_space`
  from :meth:`Seed001Experiment.start_gains`, :data:`TUNE_BUDGET_PER_GAIN` x (number of
  gains) candidates per round,
  edges extended x 4 up to 3 times. Starts: cascade = the paper's gains
  (:data:`PAPER_GAINS`: ki = 30, lam = 1, phi = 0.3, ko = 60 /s; eta = k = 10 fixed)
  except the design mass, at the leg's share of the moving mass instead of the
  piston mass (with the 12 kg piston mass the law drifts to an end stop: see the
  closing note of issue 3); P-FF ``Kp = 20 /m, Kv = 3 s/m`` (Kv ~ A1 / (kq sqrt(dp)),
  the cylinder's inverse velocity gain; both directions for ``p-ff-dir``); PID
  ``Kp = 20, Ki = 10, Kd = 0.05``. ``robust_ok`` in the metrics is
  :func:`optctl.tuning_policy.assess` of the chosen gains on the *reported* seed
  (tuning-run length), ``robust_ok_tuning_seed`` the tuning result's; each variant's
  peak error and the failures are in ``settings.json`` ``robustness``. The runs at
  the start gains (the paper's for the cascade; the paper states no baseline gains)
  are in ``settings.json`` ``paper_gain_runs`` with the same checks. ``p-ff-dir`` is
  searched as ``Kp, Kv, Kv_ratio`` (:func:`pff_dir_gains`; its law gains
  ``Kv_ext, Kv_ret`` are in ``settings.json`` ``p_ff_dir_law_gains``). The chosen gains, the policy and the whole
  search log are in ``settings.json`` (``result.extra["tuning"]``). The pre-policy
  grid/coordinate procedure (:data:`GRIDS`, :data:`STAGES`, :data:`COST_TEXT`,
  :meth:`Seed001Experiment.cost_function`) is kept only because compare-analytic-mpc's
  built-in cascade tuning still runs it.

- **Fixed-prior sensitivity curve** (experiments built with ``prior_curve=True``:
  seed001-dob-cascade): :meth:`Seed001Experiment.prior_curve_rows`, the "no DOB" cascade
  with ``cascade-dob``'s gains and the prior :data:`PRIOR_CURVE_FACTORS` x the mean true
  load, on the noise seeds :data:`PRIOR_CURVE_SEEDS` (and the reported one), runs of
  ``min(PRIOR_CURVE_S, duration)``; ``rmse_joint_mm``, ``max_joint_mm``,
  ``mean_joint_mm``, ``sat_fraction``, ``valve_sat_fraction`` per (factor, seed), plus
  ``cascade-dob`` per seed, in ``settings.json`` ``prior_curve`` (settings in
  ``prior_curve_settings``) and the plot ``prior_sensitivity.png``. 30 runs: cheap enough
  for every run, CI included (cost in the seed001_dob_cascade docstring).

- **Metrics**: ``rmse_joint_mm``, ``max_joint_mm`` (true lengths vs reference),
  ``mean_joint_mm`` (signed mean of ``q_d - q``: the offset a wrong prior causes),
  ``max_task_mm`` (forward kinematics of the *measured* lengths vs the reference
  pose), ``rmse_force_N`` (true net fluid force vs the inner loop's demand, cascade
  laws), ``rmse_dob_N`` (``cascade-dob``: estimate vs the true lumped disturbance),
  ``sat_fraction``; for ``cascade-dob`` also ``rmse_vel_kalman_mm_s`` and
  ``rmse_vel_diff_mm_s``: the two velocity estimators run on that run's measured
  lengths, RMS error against the plant's true leg velocity.

- **On a user's rig** (``optctl run seed001-dob-cascade --rig FILE``, 6 legs;
  :mod:`experiments._rig`): plant ``rig.plant(mismatch=True, mismatch_seed=0)``; the
  heave is ``z = z0 + A s sin(w t)`` about the rig's neutral height ``z0`` with the
  rig scale ``s = min(stroke margin / 0.25 m, full-opening leg speed / zju6dof's)``
  (1 on ``zju6dof``, exactly: there the reference is today's bit for bit; lab6: 0.70,
  35 mm); the Kalman filter of the cascade uses the rig's leg-sensor variance
  (``[sensors] q_noise_m, q_quant_m``; on ``zju6dof`` the value it always had). The
  policy runs on the rig (its variants built from the rig file) and its results are
  cached by rig content hash and procedure hash on every rig, the built-in one
  included (:func:`optctl.tuning.tuned_gains`; the next run on the same rig uses them,
  ``retune=True`` / ``--retune`` forces a new search); ``settings.json`` records gains,
  source (``tuned`` / ``cache``), cache file and rig. ``tune_budget`` (a keyword of
  :meth:`Seed001Experiment.run`) sets the candidates per search round (at least 2),
  for quick checks and CI; the tuning budget measured is in the ``seed001_dob_cascade``
  docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError
from optctl.laws.baselines import p_ff_law, p_ff_params, pid_baseline_params, pid_law
from optctl.laws.cascade import build_cascade_law
from optctl.laws.pff_directional import p_ff_dir_law, p_ff_dir_params
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress, extras_wanted
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
from optctl.sim.metrics import peak, rms, settle_mask, task_errors
from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

from optctl.experiments._rig import RigScale, check_rig, gains_for, reference_scale, rig_record

__all__ = ["Seed001Experiment", "PRIOR_FACTORS", "CONTROLLERS", "TUNED", "TUNE_BUDGET_PER_GAIN", "ERROR_BOUND_FRACTION",
           "PAPER_GAINS", "evaluate_candidate", "EvalSpec", "pff_dir_gains", "controller_law", "controller_params",
           "PRIOR_CURVE_FACTORS", "PRIOR_CURVE_SEEDS", "PRIOR_CURVE_S"]

DT = 0.002  # [s] 500 Hz control (paper: xPC Target at 500 Hz)
RAMP_S = 1.0  # [s] fade-in of the sinusoid
VELOCITY = "kalman"  # velocity estimator inside the cascade law ("diff" = seeds' method)
PRIOR_FACTORS = {"cascade-prior-lo": 0.96, "cascade-prior-mid": 1.00, "cascade-prior-hi": 1.04}
#: The controllers tuned by :func:`optctl.tuning_policy.tune` (the priors keep ``cascade-dob``'s gains).
TUNED = ("cascade-dob", "p-ff", "p-ff-dir", "pid")
#: ``cascade-nofl``: cascade-dob's law and gains without the feedback linearisation of the
#: force loop (:func:`optctl.laws.cascade.inner_loop_expr`, ``feedback_linearisation=False``).
CONTROLLERS = ("cascade-dob", *PRIOR_FACTORS, "cascade-nofl", "p-ff", "p-ff-dir", "pid")
#: Fixed-prior sensitivity curve (``extra["prior_curve"]``): the "no DOB" cascade with
#: cascade-dob's gains and the prior ``f x`` the mean true load, for these factors ``f`` ...
PRIOR_CURVE_FACTORS = (0.25, 0.5, 0.75, 0.96, 1.0, 1.04, 1.25, 1.5, 2.0)
#: ... on these noise seeds (the reported seed is added when it is not among them) ...
PRIOR_CURVE_SEEDS = (0, 7, 11)
#: ... over runs of ``min(PRIOR_CURVE_S, duration)`` [s] (the fade-in plus one period of the
#: slow heave: both directions and both reversals).
PRIOR_CURVE_S = 17.0
#: Candidates per search round of :func:`optctl.tuning_policy.tune`, per searched gain (the
#: same rule for every controller: P+FF 50, P+FF-dir and PID 75, cascade 125; the measured
#: cost is in the seed001_dob_cascade docstring).
TUNE_BUDGET_PER_GAIN = 25
#: "Bounded" of the policy: peak joint error after the fade-in <= this fraction of the heave
#: amplitude on every plant of the uncertainty set (10 mm at the paper's 50 mm). An error of a
#: fifth of the motion is a limit cycle or a lost reference, not degraded tracking: measured on
#: the imperfect plant (6 s, seed 0), the pre-policy P+FF and PID gains reach 11-22 mm on the
#: bulk-modulus, flow-gain and loop-gain variants from 1 mm nominal (oscillation), the
#: pre-policy cascade stays <= 6.2 mm on every variant (14.5 mm on the 17 s tuning run: the
#: seed001_dob_cascade docstring).
ERROR_BOUND_FRACTION = 0.2
#: The policy's cost (the experiment's tracking metric, ``rmse_joint_mm``).
POLICY_COST_TEXT = "rmse_joint_mm: RMS of q_d - q_true after the 1 s fade-in [mm], nominal plant"
#: Version of the evaluation (part of the cache's procedure hash).
EVALUATION_VERSION = "seed001 policy evaluation v1"
#: Start gains of the P+FF / PID searches (the paper gives no baseline gains: these are the
#: starts, reported as the "paper" runs of the baselines; the cascade's are the paper's).
P_FF_START = {"Kp": 20.0, "Kv": 3.0}
P_FF_DIR_START = {"Kp": 20.0, "Kv": 3.0, "Kv_ratio": 1.0}  # searched as (Kp, Kv, Kv_ratio): see pff_dir_gains
PID_START = {"Kp": 20.0, "Ki": 10.0, "Kd": 0.05}
#: The paper's cascade gains (Pi & Wang 2010, Section 4; SI already): force-loop ki = 30 /s,
#: sliding lam = 1 /s, boundary layer phi = 0.3 m/s, observer ko = 60 /s. The design mass is
#: not the paper's (module docstring): see :meth:`Seed001Experiment.cascade_start`.
PAPER_GAINS = {"cascade-dob": {"lam_per_s": 1.0, "phi_m_s": 0.3, "ki_per_s": 30.0, "ko_per_s": 60.0}}

# -- the pre-policy procedure (kept: compare-analytic-mpc's built-in cascade tuning runs it) ----
STAGES = (((1 / 16, 1 / 4, 4.0, 16.0), 2), ((0.5, 2.0), 2), ((0.7, 1.4), 1))  # coarse -> fine
GRIDS = {
    "cascade-dob": {"lam_per_s": (1.0, 10.0, 100.0), "phi_m_s": (0.03, 0.3), "ki_per_s": (30.0, 300.0)},
    "p-ff": {"Kp": (5.0, 20.0, 80.0), "Kv": (1.0, 2.0, 4.0)},
    "pid": {"Kp": (5.0, 15.0, 40.0, 100.0), "Ki": (10.0, 100.0, 1000.0)},
}
COST_TEXT = "rms(q_d - q_true) after the fade-in * (1 + 10 * saturated fraction), inf if diverged"


def sensor_variance_m2(design) -> float:
    """Leg-length measurement variance of the design's sensors [m^2] (Kalman ``R``):
    noise^2 + quantisation^2 / 12 from ``[sensors] q_noise_m, q_quant_m`` (zju6dof:
    the value the laws default to)."""
    from optctl.estimators.kalman import measurement_variance

    s = design.params.sensors
    return measurement_variance(s["q_noise_m"], s["q_quant_m"])


def _builtin_rig():
    from optctl.rig import Rig

    return Rig.builtin("zju6dof")


@dataclass
class _Setup:
    plant: HydraulicPlatformPlant
    t: np.ndarray
    X_ref: np.ndarray
    ref: np.ndarray


# -- laws by controller name (shared by the reported runs and the policy's evaluations) -----

_LAWS: dict[tuple, Any] = {}


def controller_law(name: str, design, dt_s: float):
    """The compiled law of controller ``name`` on ``design`` (built once per process and
    design content): the cascade with DOB (``cascade-dob``), with fixed prior
    (``cascade-prior-*``) or with DOB but no feedback linearisation (``cascade-nofl``),
    ``p-ff``, ``p-ff-dir``, ``pid``."""
    if name not in CONTROLLERS:
        raise ConfigError(f"seed001: unknown controller {name!r}; controllers: {list(CONTROLLERS)}")
    n = design.n
    dob = name in ("cascade-dob", "cascade-nofl")
    kind = "cascade-prior" if name.startswith("cascade-prior") else name
    key = (kind, id(design), float(dt_s))
    law = _LAWS.get(key)
    if law is not None and law[0] is design:
        return law[1]
    if kind.startswith("cascade"):
        law = build_cascade_law(design, dob=dob, Fd_prior_N=0.0, velocity=VELOCITY, dt_s=dt_s,
                                kalman_R_m2=sensor_variance_m2(design),
                                feedback_linearisation=kind != "cascade-nofl",
                                name=kind.replace("-", "_")).compiled()
    elif kind == "p-ff":
        law = p_ff_law(n, dt_s).compiled()
    elif kind == "p-ff-dir":
        law = p_ff_dir_law(n, dt_s).compiled()
    else:
        law = pid_law(n, dt_s).compiled()
    _LAWS[key] = (design, law)  # the design kept alive with its law (id() stays unique)
    return law


def controller_params(name: str, law, gains: dict[str, float], prior_N: float = 0.0) -> np.ndarray:
    """Parameter vector of controller ``name``'s ``law`` with ``gains`` (by name; the
    fixed-prior cascades also get ``prior_N`` [N] on every leg)."""
    n = law.nu
    if name.startswith("cascade"):
        p = law.default_params()
        for k, v in gains.items():
            p[law.param_names.index(k)] = v
        if name.startswith("cascade-prior"):
            p[len(law.param_names) - n :] = prior_N
        return p
    if name == "p-ff":
        return p_ff_params(n, gains["Kp"], gains["Kv"])
    if name == "p-ff-dir":
        g = pff_dir_gains(gains)
        return p_ff_dir_params(n, g["Kp"], g["Kv_ext"], g["Kv_ret"])
    if name == "pid":
        return pid_baseline_params(n, gains["Kp"], gains["Ki"], gains["Kd"])
    raise ConfigError(f"seed001: unknown controller {name!r}; controllers: {list(CONTROLLERS)}")


def pff_dir_gains(gains: dict[str, float]) -> dict[str, float]:
    r"""``p-ff-dir``'s law gains ``{Kp, Kv_ext, Kv_ret}`` from its searched ones.

    The search runs over ``Kp``, the geometric-mean feed-forward gain ``Kv`` [s/m] and
    the ratio ``Kv_ratio`` :math:`= K_v^- / K_v^+` (:math:`K_v^+ = K_v/\sqrt{r}`,
    :math:`K_v^- = K_v\sqrt{r}`), so the paper-literal P+FF is the line ``Kv_ratio = 1``
    through the middle of the ratio range (measured: over ``Kv_ext, Kv_ret`` the search
    of seed001-fast, 74 candidates, found no robust candidate while the one-gain P+FF's
    search did). ``Kv_ext``/``Kv_ret`` given directly are passed through.
    """
    if "Kv_ext" in gains:
        return {"Kp": float(gains["Kp"]), "Kv_ext": float(gains["Kv_ext"]), "Kv_ret": float(gains["Kv_ret"])}
    r = math.sqrt(float(gains["Kv_ratio"]))
    return {"Kp": float(gains["Kp"]), "Kv_ext": float(gains["Kv"]) / r, "Kv_ret": float(gains["Kv"]) * r}


@dataclass(frozen=True)
class EvalSpec:
    """What one policy evaluation of a seed-001 controller needs (picklable: the
    evaluations are independent jobs, :func:`optctl.tuning_policy.run_job`).

    Attributes
    ----------
    experiment : Seed001Experiment
        Reference (heave amplitude and frequency).
    controller : str
        A name of :data:`CONTROLLERS`.
    rig : optctl.rig.Rig
        The nominal rig (every variant is built from it with mismatch seed 0).
    duration_s : float
        Length of the evaluation run [s] (the tuning run).
    scale : RigScale
        Reference scale on the rig.
    prior_N : float
        Fixed prior [N] of the ``cascade-prior-*`` controllers (0 otherwise).
    """

    experiment: Any
    controller: str
    rig: Any
    duration_s: float
    scale: Any
    prior_N: float = 0.0


_REFS: dict[tuple, np.ndarray] = {}


def evaluate_candidate(spec: EvalSpec, gains: dict[str, float], variant, seed: int) -> dict[str, Any]:
    r"""One policy evaluation: ``spec.controller`` with ``gains`` on plant ``variant``.

    The plant is ``variant.cached_hydraulic_plant(rig, mismatch=True, mismatch_seed=0)``
    (the controller keeps the nominal design); the run is the experiment's heave of
    ``spec.duration_s`` on noise seed ``seed``. Returns :func:`optctl.tuning_policy.summarise`
    with ``metric`` = ``rmse_joint_mm`` and ``error`` = peak joint error [mm], both over
    :math:`t \ge` the 1 s fade-in (``inf`` if diverged), plus ``sat_fraction``.
    """
    nominal = tp.NOMINAL.cached_hydraulic_plant(spec.rig, mismatch=True, mismatch_seed=0)
    design = nominal.design
    plant = variant.cached_hydraulic_plant(spec.rig, mismatch=True, mismatch_seed=0)
    law = controller_law(spec.controller, design, nominal.dt_s)
    p = controller_params(spec.controller, law, gains, spec.prior_N)
    ex = spec.experiment  # by content: an unpickled job carries its own copy
    key = (ex.name, ex.amplitude_m, ex.omega_rad_s, spec.rig.content_hash, round(spec.duration_s, 9), spec.scale)
    ref = _REFS.get(key)
    if ref is None:
        ref = _REFS[key] = spec.experiment.reference(design, nominal.dt_s, spec.duration_s, spec.scale)[2]
    tr = simulate(plant, law, ref, seed=seed, params=p)
    n = design.n
    m = settle_mask(tr.t_s, RAMP_S)
    if tr.diverged or not m.any():
        return tp.summarise(tr, metric=math.inf, error=math.inf, sat_fraction=1.0)
    e = tr.ref[m, :n] - tr.truth["q"][m]
    return tp.summarise(tr, metric=1e3 * rms(e), error=1e3 * peak(e), sat_fraction=float(np.mean(tr.status[m] == 1)))


class Seed001Experiment(Experiment):
    """Seed-001 comparison on a heave sinusoid ``z = 1.540 + amplitude sin(omega t)``."""

    def __init__(self, name: str, description: str, omega_rad_s: float, amplitude_m: float,
                 default_duration_s: float, ci_duration_s: float, tune_s: float,
                 valve_attribution: bool = False, prior_curve: bool = False) -> None:
        self.name = name
        self.description = description
        self.omega_rad_s = float(omega_rad_s)
        self.amplitude_m = float(amplitude_m)
        self.default_duration_s = float(default_duration_s)
        self.ci_duration_s = float(ci_duration_s)
        self.tune_s = float(tune_s)
        self.valve_attribution = valve_attribution
        self.prior_curve = prior_curve

    # -- set-up ----------------------------------------------------------------------
    rig_legs = 6
    min_duration_s = 1.2  # the 1 s fade-in plus a few samples to measure

    @staticmethod
    def _plant(rig=None, **kw) -> HydraulicPlatformPlant:
        if rig is None:
            return HydraulicPlatformPlant("zju6dof", dt_s=DT, mismatch=True, mismatch_seed=0, **kw)
        return rig.plant(mismatch=True, mismatch_seed=0, **kw)

    def amplitude_for(self, scale: RigScale | None) -> float:
        """Heave amplitude [m] on a rig: :attr:`amplitude_m` x the rig scale (exact on zju6dof)."""
        return self.amplitude_m if scale is None or scale.identity else self.amplitude_m * scale.translation

    def error_bound_mm(self, scale: RigScale | None = None) -> float:
        """The policy's error bound [mm]: :data:`ERROR_BOUND_FRACTION` x the heave amplitude."""
        return 1e3 * ERROR_BOUND_FRACTION * self.amplitude_for(scale)

    def reference(self, design, dt_s: float, duration_s: float, scale: RigScale | None = None):
        """``(t, X, joint reference)`` of the heave on ``design`` (its neutral pose; amplitude
        :meth:`amplitude_for` ``scale``)."""
        t = np.arange(int(round(duration_s / dt_s))) * dt_s
        axis = SineAxis(axis=2, amplitude=self.amplitude_for(scale), freq_hz=self.omega_rad_s / (2 * np.pi))
        X, Xd, Xdd = sine_pose_trajectory(design.X0, [axis], t, ramp_s=RAMP_S)
        return t, X, joint_reference(design, X, Xd, Xdd)

    def _setup(self, plant: HydraulicPlatformPlant, duration_s: float, scale: RigScale | None = None) -> _Setup:
        t, X, jref = self.reference(plant.design, plant.dt_s, duration_s, scale)
        return _Setup(plant, t, X, jref)

    # -- laws -----------------------------------------------------------------------
    @staticmethod
    def _cascade(plant, dob: bool, prior_N: float = 0.0):
        return build_cascade_law(plant.design, dob=dob, Fd_prior_N=prior_N, velocity=VELOCITY, dt_s=plant.dt_s,
                                 kalman_R_m2=sensor_variance_m2(plant.design),
                                 name="cascade_dob" if dob else "cascade_prior").compiled()

    @staticmethod
    def _cascade_params(law, g: dict[str, float]) -> np.ndarray:
        p = law.default_params()
        for k, v in g.items():
            p[law.param_names.index(k)] = v
        return p

    # -- public parts (for other experiments: the same calls this one makes) -----------
    def plant(self, rig=None, **kw) -> HydraulicPlatformPlant:
        """The experiment's plant on ``rig`` (``None``: the built-in ``zju6dof``): design-vs-plant
        mismatch on with mismatch seed 0, the rig's control period; ``kw`` go to the plant."""
        return self._plant(rig, **kw)

    def tuning_setup(self, plant, duration_s: float, scale: RigScale | None = None) -> _Setup:
        """The heave run of ``duration_s`` on ``plant`` (the experiment's reference,
        amplitude :meth:`amplitude_for` ``scale``): what the tuning evaluations run."""
        return self._setup(plant, duration_s, scale)

    def cascade_law(self, plant, dob: bool = True, prior_N: float = 0.0):
        """The compiled seed-001 cascade on ``plant``'s design (Kalman velocity, the design's
        sensor variance): with the DOB (``cascade-dob``) or the fixed prior ``prior_N`` [N]."""
        return self._cascade(plant, dob, prior_N)

    @staticmethod
    def cascade_params(law, gains: dict[str, float]) -> np.ndarray:
        """``law``'s default parameter vector with ``gains`` set by name (``law.param_names``)."""
        return Seed001Experiment._cascade_params(law, gains)

    def cost_function(self, setup: _Setup, law, seed: int):
        """The *pre-policy* tuning cost of ``law`` on ``setup`` (:data:`COST_TEXT`, noise seed
        ``seed + 1000``): ``params -> cost``. No longer seed 001's own cost (that is
        :meth:`tune`'s, :data:`POLICY_COST_TEXT` under :mod:`optctl.tuning_policy`); kept
        because compare-analytic-mpc's built-in cascade tuning still runs the old
        grid/coordinate procedure (:data:`GRIDS`, :data:`STAGES`) on it."""
        return self._cost(setup, law, seed)

    def _cost(self, S: _Setup, law, seed: int):
        n = S.plant.n

        def run(params: np.ndarray) -> float:
            tr = simulate(S.plant, law, S.ref, seed=seed + 1000, params=params)
            if tr.diverged:
                return float("inf")
            m = settle_mask(tr.t_s, RAMP_S)
            sat = float(np.mean(tr.status[m] == 1))
            return rms(tr.ref[m, :n] - tr.truth["q"][m]) * (1.0 + 10.0 * sat)

        return run

    @staticmethod
    def cascade_start(plant) -> dict[str, float]:
        """Start of the ``cascade-dob`` search and its "paper" run: the paper's gains
        (:data:`PAPER_GAINS`) with the design mass at the leg's share of the moving mass
        instead of the 12 kg piston mass (with which the law drifts to an end stop: the
        closing note of issue 3)."""
        n = plant.n
        g = PAPER_GAINS["cascade-dob"]
        return {"lam_per_s": g["lam_per_s"], "phi_m_s": g["phi_m_s"], "ki_per_s": g["ki_per_s"],  # the order of
                "m_kg": float(plant.design.params.m_rod_kg + plant.design.params.m_kg / n),  # the pre-policy
                "ko_per_s": g["ko_per_s"]}  # coordinate search (compare-analytic-mpc runs it)

    def start_gains(self, name: str, plant) -> dict[str, float]:
        """Start gains of controller ``name``'s search (also its paper-gain run)."""
        return {"cascade-dob": lambda: self.cascade_start(plant), "p-ff": lambda: dict(P_FF_START),
                "p-ff-dir": lambda: dict(P_FF_DIR_START), "pid": lambda: dict(PID_START)}[name]()

    def search_space(self, name: str, plant) -> dict[str, Any]:
        """The policy's search ranges of controller ``name`` (log ranges; the design mass
        within hard physical limits: the piston alone up to 4 x the leg's share)."""
        if name not in TUNED:
            raise ConfigError(f"{self.name}: {name!r} is not tuned (tuned: {list(TUNED)}); the fixed-prior "
                              "cascades keep cascade-dob's gains")
        if name == "cascade-dob":
            m0 = self.cascade_start(plant)["m_kg"]
            m_lo = float(plant.design.params.m_rod_kg)
            return {"lam_per_s": (0.3, 300.0), "phi_m_s": (0.003, 3.0), "ki_per_s": (3.0, 3000.0),
                    "ko_per_s": (6.0, 1200.0),
                    "m_kg": tp.GainRange(max(m_lo, 0.25 * m0), 4.0 * m0, hard_lo=m_lo, hard_hi=8.0 * m0)}
        if name == "p-ff":
            return {"Kp": (2.0, 400.0), "Kv": (0.3, 30.0)}
        if name == "p-ff-dir":
            return {"Kp": (2.0, 400.0), "Kv": (0.3, 30.0), "Kv_ratio": (0.25, 4.0)}
        return {"Kp": (2.0, 400.0), "Ki": (1.0, 3000.0), "Kd": (1e-4, 1.0)}

    def evaluation(self, name: str, rig, duration_s: float, prior_N: float = 0.0):
        """``evaluate(gains, variant, seed)`` of the policy for controller ``name`` on ``rig``
        (a :func:`functools.partial` of :func:`evaluate_candidate`: picklable)."""
        rig = _builtin_rig() if rig is None else rig
        scale = reference_scale(rig, "zju6dof", rig.platform())
        return partial(evaluate_candidate, EvalSpec(self, name, rig, float(duration_s), scale, float(prior_N)))

    def tune(self, name: str, duration_s: float, seed: int, **kw) -> tp.TuningResult:
        """Tune controller ``name`` by the one policy, :func:`optctl.tuning_policy.tune`.

        Cost ``rmse_joint_mm`` on the nominal plant (mismatch seed 0) over a tuning run of
        ``min(tune_s, duration_s)`` seconds of the experiment's heave on noise seed
        ``seed + 1000``; every candidate must stay stable with peak joint error <=
        :meth:`error_bound_mm` on every plant of :data:`optctl.tuning_policy.HYDRAULIC_SET`
        and keep the valve-command roughness within the one budget
        (:data:`optctl.tuning_policy.ROUGHNESS_BUDGET`); search ``qmc-nm`` from
        :meth:`start_gains` over :meth:`search_space`, :meth:`budget` candidates per
        round, edges extended.

        Parameters
        ----------
        name : str
            A controller of :data:`TUNED`.
        duration_s : float
            The experiment's duration [s] (the tuning run is the shorter of it and ``tune_s``).
        seed : int
            The reported noise seed.
        **kw
            ``rig`` (default the built-in ``zju6dof``), ``tune_budget`` (candidates per
            round, default :data:`TUNE_BUDGET_PER_GAIN` x the number of gains; at least 2).
        """
        unknown = sorted(set(kw) - {"rig", "tune_budget"})
        if unknown:
            raise ConfigError(f"{self.name}.tune: unknown keyword(s) {unknown}; takes rig=, tune_budget=")
        rig = kw.get("rig")
        rig = _builtin_rig() if rig is None else rig
        plant = tp.NOMINAL.cached_hydraulic_plant(rig, mismatch=True, mismatch_seed=0)
        space = self.search_space(name, plant)
        budget = self.budget(space, kw.get("tune_budget"))
        tune_len = min(self.tune_s, float(duration_s))
        scale = reference_scale(rig, "zju6dof", plant.design)
        return tp.tune(self.evaluation(name, rig, tune_len), space, initial=self.start_gains(name, plant),
                       uncertainty=tp.HYDRAULIC_SET, budget=budget, seed=int(seed),
                       error_bound=self.error_bound_mm(scale),
                       description=f"{self.name}: {POLICY_COST_TEXT}; {tune_len:g} s tuning run; error = peak "
                                   "joint error after the fade-in [mm]")

    @staticmethod
    def budget(space, tune_budget: int | None = None) -> int:
        """Candidates per round: ``tune_budget`` (at least 2) or :data:`TUNE_BUDGET_PER_GAIN`
        x the number of searched gains."""
        return TUNE_BUDGET_PER_GAIN * len(space) if tune_budget is None else max(2, int(tune_budget))

    def procedure(self, name: str, rig, seed: int, tune_len: float, tune_budget: int | None) -> dict[str, Any]:
        """Everything that defines :meth:`tune`'s result for the cache's procedure hash."""
        plant = tp.NOMINAL.cached_hydraulic_plant(rig, mismatch=True, mismatch_seed=0)
        scale = reference_scale(rig, "zju6dof", plant.design)
        space = {k: tp.GainRange.coerce(k, v).to_dict() for k, v in self.search_space(name, plant).items()}
        return {"policy": "optctl.tuning_policy.tune", "evaluation": EVALUATION_VERSION, "cost": POLICY_COST_TEXT,
                "space": space, "x0": self.start_gains(name, plant), "tune_s": tune_len,
                "reported_seed": int(seed), "tuning_seed": int(seed) + tp.TUNING_SEED_OFFSET,
                "budget": self.budget(space, tune_budget),
                "error_bound_mm": self.error_bound_mm(scale), "uncertainty": tp.HYDRAULIC_SET.to_dict(),
                "roughness_budget": tp.ROUGHNESS_BUDGET, "method": tp.DEFAULT_METHOD, "mismatch_seed": 0,
                "heave_amplitude_m": self.amplitude_for(scale), "omega_rad_s": self.omega_rad_s,
                "velocity": VELOCITY, "kalman_R_m2": sensor_variance_m2(plant.design)}

    def tuned_gains(self, plant, seed: int, progress: Progress, *, rig, scale: RigScale | None = None,
                    retune: bool = False, tune_budget: int | None = None, which: tuple[str, ...] | None = None,
                    tune_s: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """``({controller: gains}, {controller: settings record})`` of :meth:`tune` on ``rig``
        (``None``: the built-in ``zju6dof``), cached by rig content hash and procedure hash
        (:func:`optctl.tuning.tuned_gains`; ``retune`` forces a new search). ``tune_s``:
        tuning-run length [s] (default :attr:`tune_s`; at most :attr:`tune_s`); ``which``:
        the controllers to tune (default :data:`TUNED`); ``tune_budget``: candidates per
        round. ``plant`` and ``scale`` are accepted for the callers of the pre-policy
        signature; the policy builds its plants from ``rig`` (mismatch seed 0)."""
        return self._tune_all(seed, progress, rig, retune, tune_budget, which=which,
                              tune_s=self.tune_s if tune_s is None else float(tune_s))

    # -- tuning ---------------------------------------------------------------------
    def _tune_all(self, seed: int, progress: Progress, rig=None, retune: bool = False,
                  tune_budget: int | None = None, which: tuple[str, ...] | None = None,
                  tune_s: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        rig = _builtin_rig() if rig is None else rig
        tune_len = min(self.tune_s, self._duration if tune_s is None else float(tune_s))
        gains: dict[str, Any] = {}
        records: dict[str, Any] = {}
        for name in TUNED:
            if which is not None and name not in which:
                continue

            def run_tune(_on_eval, name=name):
                return self.tune(name, tune_len, seed, rig=rig, tune_budget=tune_budget)

            proc = self.procedure(name, rig, seed, tune_len, tune_budget)
            cg = gains_for(self.name, name, rig, "zju6dof", retune=retune, package=None, procedure=proc,
                           tune=run_tune, expected=list(proc["space"]), progress=progress)
            gains[name], records[name] = cg.gains, cg.to_dict()
        return gains, records

    # -- run ------------------------------------------------------------------------
    def _assess(self, name: str, gains: dict[str, float], rig, seed: int, tune_len: float, scale,
                prior_N: float = 0.0) -> tp.Assessment:
        """:func:`optctl.tuning_policy.assess` of ``gains`` on the reported seed (tuning-run length)."""
        return tp.assess(self.evaluation(name, rig, tune_len, prior_N), gains, tp.HYDRAULIC_SET, seed=seed,
                         error_bound=self.error_bound_mm(scale))

    @staticmethod
    def _policy_metrics(a: tp.Assessment, record: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(metrics, detail)``: ``robust_ok`` (reported seed), ``roughness_ok`` and the tuning
        record's ``robust_ok_tuning_seed`` (numbers and booleans, for ``metrics.json``); the
        failures and each variant's peak error [mm] (``settings.json`` ``robustness``)."""
        out: dict[str, Any] = {"robust_ok": bool(a.robust_ok), "roughness_ok": bool(a.roughness_ok)}
        t = (record or {}).get("tuning") or {}
        if "robust_ok" in t:
            out["robust_ok_tuning_seed"] = bool(t["robust_ok"])
        detail = {"robust_ok": bool(a.robust_ok), "failures": dict(a.failures), "seed": a.seed,
                  "error_bound_mm": a.error_bound,
                  "error_mm": {v: float(r.get("error", math.inf)) for v, r in a.variants.items()},
                  "rmse_joint_mm": {v: float(r.get("metric", math.inf)) for v, r in a.variants.items()}}
        return out, detail

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False,
            tune_budget: int | None = None) -> ExperimentResult:
        """Run every controller on ``rig`` (``None``: the built-in ``zju6dof``).

        The tuned controllers' gains come from :meth:`tuned_gains` (cached by rig content
        hash; ``retune`` re-runs the policy even when a cached result exists;
        ``tune_budget``: candidates per search round, default :meth:`budget`).
        """
        check_rig(self.name, self.rig_legs, rig)
        self._duration = float(duration_s)
        plant = self._plant(rig)
        n = plant.n
        scale = reference_scale(rig, "zju6dof", plant.design)
        rig_ = rig if rig is not None else _builtin_rig()
        tune_len = min(self.tune_s, float(duration_s))
        tuned, records = self._tune_all(seed, progress, rig_, retune, tune_budget)
        S = self._setup(plant, duration_s, scale)
        extra: dict[str, Any] = {
            "mismatch": plant.mismatch_report,
            "reference": {"z0_m": float(plant.design.X0[2]), "amplitude_m": self.amplitude_for(scale),
                          "omega_rad_s": self.omega_rad_s, "fade_in_s": RAMP_S, "rig_scale": scale.to_dict()},
            "velocity_estimator": VELOCITY,
            "tuning": records,
            "gains": tuned,
            "p_ff_dir_law_gains": pff_dir_gains(tuned["p-ff-dir"]),
            "tuning_policy": {"function": "optctl.tuning_policy.tune", "cost": POLICY_COST_TEXT,
                              "tuning_seed": seed + tp.TUNING_SEED_OFFSET, "tune_s": tune_len,
                              "error_bound_mm": self.error_bound_mm(scale),
                              "uncertainty": tp.HYDRAULIC_SET.to_dict(), "roughness_budget": tp.ROUGHNESS_BUDGET,
                              "budget_per_round": {k: self.budget(self.search_space(k, plant), tune_budget)
                                                   for k in TUNED},
                              "robust_ok": "tp.assess of the gains on the reported seed, tuning-run length; "
                                           "robust_ok_tuning_seed: the tuning result's"},
            "paper_gain_runs": {},
            "robustness": {},
            "rig": rig_record(rig, "zju6dof"),
        }
        runs: list[ControllerRun] = []

        def one(name: str, g: dict[str, float], prior_N: float = 0.0, label: str | None = None):
            law = controller_law(name, plant.design, plant.dt_s)
            p = controller_params(name, law, g, prior_N)
            progress.start(label or name)
            tr = simulate(plant, law, S.ref, seed=seed, params=p, progress=progress.update)
            progress.done()
            return law, p, tr

        # proposed
        g = tuned["cascade-dob"]
        law, p, tr = one("cascade-dob", g)
        m_design = g["m_kg"]
        run_dob = self._metrics("cascade-dob", S, tr, cascade=True, m_kg=m_design)
        runs.append(run_dob)
        mask = settle_mask(tr.t_s, RAMP_S)
        Fd_true = tr.truth["Fp"] - m_design * tr.truth["qdd"]
        mean_load = float(np.mean(Fd_true[mask])) if mask.any() else float("nan")
        extra["mean_true_load_N"] = mean_load
        extra["cascade_params"] = dict(zip(law.param_names, map(float, p)))
        extra["velocity_rms_error_m_s"] = vel = self._velocity_comparison(tr, n, plant.dt_s,
                                                                         sensor_variance_m2(plant.design))
        run_dob.metrics["rmse_vel_kalman_mm_s"] = 1e3 * vel["kalman"]
        run_dob.metrics["rmse_vel_diff_mm_s"] = 1e3 * vel["diff_lpf"]
        m_, extra["robustness"]["cascade-dob"] = self._policy_metrics(
            self._assess("cascade-dob", g, rig_, seed, tune_len, scale), records["cascade-dob"])
        run_dob.metrics.update(m_)

        # prior-estimate variants: same gains, no observer (the "no DOB" per-term switch)
        for name, fac in PRIOR_FACTORS.items():
            prior = fac * mean_load
            _, _, trp = one(name, g, prior)
            r = self._metrics(name, S, trp, cascade=True, m_kg=m_design)
            r.metrics["prior_N"] = prior
            m_, extra["robustness"][name] = self._policy_metrics(
                self._assess(name, g, rig_, seed, tune_len, scale, prior), None)
            r.metrics.update(m_)
            runs.append(r)

        # no feedback linearisation: cascade-dob's law (with the observer) and gains, the force
        # loop's f, g inversion (eq. 34) replaced by the constant gain g_0 (the per-term switch)
        _, _, trn = one("cascade-nofl", g)
        r = self._metrics("cascade-nofl", S, trn, cascade=True, m_kg=m_design)
        m_, extra["robustness"]["cascade-nofl"] = self._policy_metrics(
            self._assess("cascade-nofl", g, rig_, seed, tune_len, scale), None)
        r.metrics.update(m_)
        runs.append(r)

        # the fixed-prior sensitivity curve over the prior factor and several noise seeds
        # (this, the paper-gain runs and the valve attribution feed only extra: skipped in a
        # campaign sample, optctl.runner.metrics_only)
        if self.prior_curve and extras_wanted():
            curve_s = min(PRIOR_CURVE_S, float(duration_s))
            extra["prior_curve"] = self.prior_curve_rows(g, mean_load, curve_s, seed, rig, progress)
            extra["prior_curve_settings"] = {
                "duration_s": curve_s, "factors": list(PRIOR_CURVE_FACTORS),
                "seeds": sorted(set(PRIOR_CURVE_SEEDS) | {int(seed)}), "mean_true_load_N": mean_load,
                "gains": "cascade-dob's (tuned), no observer: prior_N = factor x mean_true_load_N on every leg",
                "mismatch_seed": 0}

        # baselines: the paper-literal P+FF, the direction-dependent one, PID
        for name in ("p-ff", "p-ff-dir", "pid"):
            _, _, trb = one(name, tuned[name])
            r = self._metrics(name, S, trb)
            m_, extra["robustness"][name] = self._policy_metrics(
                self._assess(name, tuned[name], rig_, seed, tune_len, scale), records[name])
            r.metrics.update(m_)
            runs.append(r)

        # the paper's gains (cascade) and the searches' starts (baselines: the paper gives none)
        nominal = tp.NOMINAL.cached_hydraulic_plant(rig_, mismatch=True, mismatch_seed=0)
        for name in TUNED if extras_wanted() else ():
            g0 = self.start_gains(name, nominal)
            _, _, tr0 = one(name, g0, label=f"{name} (paper gains)")
            r0 = self._metrics(name, S, tr0, cascade=name == "cascade-dob", m_kg=g0.get("m_kg", 0.0))
            a0 = self._assess(name, g0, rig_, seed, tune_len, scale)
            extra["paper_gain_runs"][name] = {
                "gains": g0, "source": "paper (Pi & Wang 2010, Section 4; design mass: leg share)"
                if name == "cascade-dob" else "search start (the paper states no baseline gains)",
                "diverged": bool(tr0.diverged), **r0.metrics, **self._policy_metrics(a0, None)[0],
                "robustness": self._policy_metrics(a0, None)[1]}

        if self.valve_attribution and extras_wanted():
            extra["valve_attribution"] = self._valve_attribution(duration_s, seed, p, progress, rig, scale)
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def prior_curve_rows(self, gains: dict[str, float], mean_load_N: float, duration_s: float, seed: int,
                         rig=None, progress: Progress | None = None) -> list[dict[str, Any]]:
        r"""The fixed-prior sensitivity curve: rows ``{factor, prior_N, seed, controller,
        rmse_joint_mm, max_joint_mm, mean_joint_mm, sat_fraction, valve_sat_fraction,
        roughness, diverged}``.

        The "no DOB" cascade (``cascade-prior-*``'s law) with ``gains`` (cascade-dob's) and
        the constant prior :math:`\hat F_d = f \bar F_d` on every leg, :math:`f` over
        :data:`PRIOR_CURVE_FACTORS`, :math:`\bar F_d` = ``mean_load_N`` (the mean true
        lumped disturbance of eq. 11 in the reported ``cascade-dob`` run: the load hardly
        depends on the noise seed), on the noise seeds :data:`PRIOR_CURVE_SEEDS` (plus
        ``seed``), runs of ``duration_s`` on ``rig``'s plant (mismatch seed 0). One row per
        seed with ``factor = None`` is ``cascade-dob`` itself on that seed (the observer's
        reference line). Metrics after the 1 s fade-in: ``sat_fraction`` is the fraction of
        samples with status ``SATURATED`` (valve command or force demand clamped: the
        experiment's ``sat_fraction``), ``valve_sat_fraction`` the fraction with some leg's
        valve command at :math:`\pm u_{max}`; a diverged run has ``nan`` metrics and both
        fractions 1.
        """
        plant = self._plant(rig)
        scale = reference_scale(rig, "zju6dof", plant.design)
        S = self._setup(plant, duration_s, scale)
        u_lim = (1.0 - 1e-9) * float(plant.design.cylinder.u_max)  # a valve command at its limit
        seeds = sorted(set(PRIOR_CURVE_SEEDS) | {int(seed)})
        rows: list[dict[str, Any]] = []
        cases = [("cascade-dob", None)] + [("cascade-prior-mid", f) for f in PRIOR_CURVE_FACTORS]
        for s_ in seeds:
            for name, fac in cases:
                prior = 0.0 if fac is None else float(fac) * float(mean_load_N)
                law = controller_law(name, plant.design, plant.dt_s)
                p = controller_params(name, law, gains, prior)
                if progress is not None:
                    progress.start(f"prior curve seed {s_} " + ("cascade-dob" if fac is None else f"f = {fac:g}"))
                tr = simulate(plant, law, S.ref, seed=s_, params=p,
                              progress=None if progress is None else progress.update)
                if progress is not None:
                    progress.done()
                row: dict[str, Any] = {"factor": None if fac is None else float(fac), "prior_N": prior,
                                       "seed": int(s_), "controller": name, "diverged": bool(tr.diverged)}
                m = settle_mask(tr.t_s, RAMP_S)
                if tr.diverged or not m.any():
                    row.update(rmse_joint_mm=math.nan, max_joint_mm=math.nan, mean_joint_mm=math.nan,
                               sat_fraction=1.0, valve_sat_fraction=1.0, roughness=math.nan)
                else:
                    e = tr.ref[m, : plant.n] - tr.truth["q"][m]
                    row.update(rmse_joint_mm=1e3 * rms(e), max_joint_mm=1e3 * peak(e),
                               mean_joint_mm=1e3 * float(np.mean(e)),
                               sat_fraction=float(np.mean(tr.status[m] == 1)),
                               valve_sat_fraction=float(np.mean(np.any(np.abs(tr.u[m]) >= u_lim, axis=1))),
                               roughness=tp.roughness(tr.u, plant.dt_s) if tr.n > 4 else math.nan)
                rows.append(row)
        return rows

    # -- diagnostics ------------------------------------------------------------------
    @staticmethod
    def _velocity_comparison(tr, n: int, dt: float = DT, R_m2: float | None = None) -> dict[str, float]:
        """RMS leg-velocity error of the Kalman filter and of difference + LPF on the run's lengths."""
        from optctl.estimators.differentiator import build_differentiator_law
        from optctl.estimators.kalman import build_kalman_law, measurement_variance

        Q = tr.y[:, :n]
        out = {}
        for label, est in (
            ("kalman", build_kalman_law(n, dt, q_jerk=10.0, R_m2=measurement_variance(1e-5, 5e-6) if R_m2 is None
                                        else R_m2, steady_state=True)),
            ("diff_lpf", build_differentiator_law(n, dt)),
        ):
            x = est.initial_state(Q[0])
            V = np.empty_like(Q)
            for k in range(len(Q)):
                u, x, _ = est.step(x, Q[k], np.zeros(0))
                V[k] = u[n : 2 * n]
            m = settle_mask(tr.t_s, RAMP_S)
            out[label] = rms(V[m] - tr.truth["qd"][m])
        return out

    def _valve_attribution(self, duration_s: float, seed: int, p: np.ndarray, progress: Progress, rig=None,
                           scale: RigScale | None = None) -> dict[str, Any]:
        """``cascade-dob`` with the same gains on the same plant but a 10x faster servo valve."""
        if rig is None:
            from optctl.models.stewart import load_platform

            omega_v = 6280.0
            fast = load_platform("zju6dof", valve__omega_v_rad_s=omega_v, valve__v_spool_max_per_s=600.0)
            plant = HydraulicPlatformPlant(fast, dt_s=DT, plant_rate_hz=20000.0, mismatch=True, mismatch_seed=0)
        else:
            cyl = rig.platform().cylinder
            omega_v = 10.0 * cyl.omega_v_rad_s
            fast = rig.with_(valve__omega_v_rad_s=omega_v, valve__v_spool_max_per_s=10.0 * cyl.v_spool_max_per_s)
            plant = fast.plant(plant_rate_hz=20000.0, mismatch=True, mismatch_seed=0)
        S = self._setup(plant, duration_s, scale)
        law = self._cascade(plant, True)
        progress.start("cascade-dob (10x valve)")
        tr = simulate(plant, law, S.ref, seed=seed, params=p, progress=progress.update)
        progress.done()
        r = self._metrics("cascade-dob-fast-valve", S, tr, cascade=True, m_kg=float(p[2]))
        return {"omega_v_rad_s": omega_v, "diverged": tr.diverged, **r.metrics}

    def _metrics(self, name: str, S: _Setup, tr, cascade: bool = False, m_kg: float = 0.0) -> ControllerRun:
        n = S.plant.n
        m = settle_mask(tr.t_s, RAMP_S)
        e = tr.ref[:, :n] - tr.truth["q"]
        pos, _ = task_errors(S.plant.design, tr.y[:, :n], S.X_ref[: tr.n], stride=5)
        m5 = m[::5]
        metrics = {
            "rmse_joint_mm": 1e3 * rms(e[m]),
            "max_joint_mm": 1e3 * peak(e[m]),
            "mean_joint_mm": 1e3 * float(np.mean(e[m])),
            "max_task_mm": 1e3 * peak(np.linalg.norm(pos[m5], axis=1)),
            "sat_fraction": float(np.mean(tr.status[m] == 1)),
            "roughness": tp.roughness(tr.u, S.plant.dt_s) if tr.n > 4 else math.inf,
        }
        series = {"t_s": tr.t_s, "q_ref_m": tr.ref[:, :n], "q_true_m": tr.truth["q"], "q_meas_m": tr.y[:, :n],
                  "u": tr.u, "X_true": tr.truth["X"], "X_ref": S.X_ref[: tr.n]}
        units = {"t_s": "s", "q_ref_m": "m", "q_true_m": "m", "q_meas_m": "m", "u": "1 (normalised valve)",
                 "X_true": "m, rad", "X_ref": "m, rad"}
        if cascade:
            Fpd = tr.diag[:, n : 2 * n]
            metrics["rmse_force_N"] = rms((tr.truth["Fp"] - Fpd)[m])
            series.update(Fp_N=tr.truth["Fp"], Fpd_N=Fpd, Fd_hat_N=tr.diag[:, 2 * n : 3 * n],
                          Fd_true_N=tr.truth["Fp"] - m_kg * tr.truth["qdd"])
            units.update(Fp_N="N", Fpd_N="N", Fd_hat_N="N", Fd_true_N="N")
            if name.startswith("cascade-dob"):
                metrics["rmse_dob_N"] = rms((series["Fd_hat_N"] - series["Fd_true_N"])[m])
        return ControllerRun(name, metrics, tr.diverged, tr.message, series, units)

    # -- plots ----------------------------------------------------------------------
    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out_dir = Path(out_dir)
        paths: list[Path] = []
        leg = 0
        # Fig. 5-6: joint tracking and error of one actuator
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        s0 = result.run("cascade-dob").series
        ax[0].plot(s0["t_s"], s0["q_ref_m"][:, leg], "k--", label="reference")
        for name in ("cascade-dob", "cascade-nofl", "p-ff", "p-ff-dir", "pid"):
            s = result.run(name).series
            ax[0].plot(s["t_s"], s["q_true_m"][:, leg], label=name)
            ax[1].plot(s["t_s"], 1e3 * (s["q_ref_m"][:, leg] - s["q_true_m"][:, leg]), label=name)
        ax[0].set_ylabel("leg 1 length [m]")
        ax[1].set_ylabel("leg 1 error q_d - q [mm]")
        ax[1].set_xlabel("t [s]")
        for a in ax:
            a.grid(True)
            a.legend(fontsize=8)
        fig.suptitle(f"{self.name}: joint tracking (paper Fig. 5-6)")
        paths.append(self._save(fig, out_dir / "tracking_leg1.png"))
        # Fig. 7-8: DOB estimate vs true lumped disturbance
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        ax[0].plot(s0["t_s"], s0["Fd_true_N"][:, leg], "k", lw=0.8, label="true F_d = F_p - m x''")
        ax[0].plot(s0["t_s"], s0["Fd_hat_N"][:, leg], "r", lw=0.8, label="DOB estimate")
        ax[1].plot(s0["t_s"], s0["Fd_hat_N"][:, leg] - s0["Fd_true_N"][:, leg], "r", lw=0.8)
        ax[0].set_ylabel("disturbance leg 1 [N]")
        ax[1].set_ylabel("estimate error [N]")
        ax[1].set_xlabel("t [s]")
        for a in ax:
            a.grid(True)
        ax[0].legend(fontsize=8)
        fig.suptitle(f"{self.name}: disturbance observer (paper Fig. 7-8)")
        paths.append(self._save(fig, out_dir / "dob_leg1.png"))
        # Fig. 9-10: inner-loop force tracking
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        ax[0].plot(s0["t_s"], s0["Fpd_N"][:, leg], "k--", lw=0.8, label="F_pd (demand)")
        ax[0].plot(s0["t_s"], s0["Fp_N"][:, leg], "b", lw=0.8, label="F_p (true)")
        ax[1].plot(s0["t_s"], s0["Fp_N"][:, leg] - s0["Fpd_N"][:, leg], "b", lw=0.8)
        ax[0].set_ylabel("net fluid force leg 1 [N]")
        ax[1].set_ylabel("F_p - F_pd [N]")
        ax[1].set_xlabel("t [s]")
        for a in ax:
            a.grid(True)
        ax[0].legend(fontsize=8)
        fig.suptitle(f"{self.name}: inner-loop force tracking (paper Fig. 9-10)")
        paths.append(self._save(fig, out_dir / "force_leg1.png"))
        # Fig. 12: prior estimates without the observer
        fig, ax = plt.subplots(1, 1, figsize=(8, 4))
        for name in ("cascade-dob", *PRIOR_FACTORS):
            r = result.run(name)
            s = r.series
            lab = name if name == "cascade-dob" else f"{name} ({r.metrics['prior_N']:.0f} N)"
            ax.plot(s["t_s"], 1e3 * (s["q_ref_m"][:, leg] - s["q_true_m"][:, leg]), lw=0.8, label=lab)
        ax.set_ylabel("leg 1 error [mm]")
        ax.set_xlabel("t [s]")
        ax.grid(True)
        ax.legend(fontsize=8)
        fig.suptitle(f"{self.name}: without observer, fixed prior estimates (paper Fig. 12)")
        paths.append(self._save(fig, out_dir / "priors_leg1.png"))
        if result.extra.get("prior_curve"):
            paths.append(self._plot_prior_curve(result, out_dir / "prior_sensitivity.png"))
        return paths

    def _plot_prior_curve(self, result: ExperimentResult, path: Path) -> Path:
        """The fixed-prior sensitivity curve (``extra["prior_curve"]``): RMS joint error and
        saturated fraction over the prior factor, one line per noise seed, cascade-dob on
        the same seed dashed."""
        import matplotlib.pyplot as plt

        rows = result.extra["prior_curve"]
        cs = result.extra.get("prior_curve_settings", {})
        finite = [r["rmse_joint_mm"] for r in rows if not r["diverged"] and math.isfinite(r["rmse_joint_mm"])]
        y_div = 2.0 * max(finite) if finite else 1.0  # where diverged runs are marked
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for i, s_ in enumerate(sorted({r["seed"] for r in rows})):
            col, mk = f"C{i}", "os^vD<>"[i % 7]
            pts = sorted((r["factor"], r["rmse_joint_mm"], r["sat_fraction"], r["diverged"]) for r in rows
                         if r["seed"] == s_ and r["factor"] is not None)
            f = [p[0] for p in pts]
            ax[0].plot(f, [math.nan if p[3] else p[1] for p in pts], mk + "-", color=col, ms=5, alpha=0.8,
                       label=f"no DOB, fixed prior, seed {s_}")
            div = [p[0] for p in pts if p[3]]
            if div:
                ax[0].plot(div, [y_div] * len(div), "x", color=col, ms=8, label=f"diverged, seed {s_}")
            ax[1].plot(f, [p[2] for p in pts], mk + "-", color=col, ms=5, alpha=0.8, label=f"status saturated, seed {s_}")
            vs = sorted((r["factor"], r.get("valve_sat_fraction", math.nan)) for r in rows if r["seed"] == s_ and r["factor"] is not None)
            ax[1].plot([p[0] for p in vs], [p[1] for p in vs], mk + ":", color=col, ms=3, alpha=0.8,
                       label=f"valve at limit, seed {s_}")
            for r in rows:
                if r["seed"] == s_ and r["factor"] is None:
                    ax[0].axhline(r["rmse_joint_mm"], color=col, ls="--", lw=0.8, label=f"cascade-dob, seed {s_}")
        ax[0].set_yscale("log")
        ax[0].set_ylabel("rmse_joint_mm [mm]")
        ax[1].set_ylabel("fraction of samples")
        ax[1].set_xlabel("prior factor f (prior = f x mean true load)")
        ax[1].set_ylim(-0.05, 1.05)
        for a in ax:
            a.grid(True, which="both")
            a.legend(fontsize=7)
        fig.suptitle(f"{self.name}: fixed-prior sensitivity ({cs.get('duration_s', float('nan')):g} s runs, "
                     f"mean true load {cs.get('mean_true_load_N', float('nan')):.0f} N)")
        return self._save(fig, path)

    @staticmethod
    def _save(fig, path: Path) -> Path:
        import matplotlib.pyplot as plt

        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path
