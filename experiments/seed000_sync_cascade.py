"""seed000-sync-cascade — synchronous cross-coupled cascade control vs PID (seed 000).

Pi, Wang & Gu, J. Cent. South Univ. Technol. 18 (2011): the proposed synchronous
cascade controller cut the maximum task-space error from 6.6 mm (well-tuned PID) to
2.2 mm on their rig (a 3x reduction). This experiment reproduces the comparison in
simulation.

Plant: the realistic 6-DOF hydraulic platform ``zju6dof``
(:class:`optctl.sim.hydraulic_platform.HydraulicPlatformPlant`: valve spool dynamics,
friction, air-release bulk modulus, sensor noise/quantisation/low-pass, 500 Hz
sample-and-hold, plant parameters mismatched against the design file with mismatch
seed 0), with the **payload offset** to ``PAYLOAD_COM_M`` in the platform frame (the
design file, which the model-based controllers use, has it centred): the legs are
unevenly loaded and the controllers do not know by how much — the situation where
synchronisation matters.

Reference (the paper's Eq. 39 was lost): simultaneous sinusoids on all six pose
coordinates, distinct frequencies, amplitudes and phases (``AXES``), faded in over
``RAMP_S`` with a smooth sin^2 ramp; the legs stay inside their stroke (checked).

Controllers:

- ``sync-cascade``: :func:`optctl.laws.synchronous.build_sync_cascade_law` — the
  synchronous outer loop (coupled error ``E = e + beta T^T int(eps)``, sliding variable,
  model-based desired leg forces with ``F_ip`` along the desired motion) composed with
  the seed-001 force inner loop (:func:`optctl.laws.cascade.inner_loop_expr`).
- ``cascade-nosync``: the same law with ``beta = 0``, tuned by the same policy (so
  synchronisation is judged against a cascade tuned for beta = 0, not against the sync
  gains with beta switched off).
- ``pid``: joint-space PID with anti-windup (:func:`optctl.laws.baselines.pid_law`),
  no feed-forward (the paper's baseline).

Tuning (issue 15 section 3; :meth:`SyncCascadeExperiment.tune`, one call of
:func:`optctl.tuning_policy.tune` per controller; package results in
``seed000_sync_cascade_gains.json`` next to this file, regenerated with
``python -m optctl.experiments.seed000_sync_cascade --tune``):

- cost: ``max_task_mm`` (after the fade-in, FK every ``TUNE_STRIDE``-th sample) of a
  ``TUNE_S`` run on the nominal plant (mismatch seed 0, the payload offset), noise seed
  ``POLICY_SEED + 1000`` = 1000: one tuning for every reported seed (never a reported
  seed; a reported seed 1000 is tuned for reported seed 1 instead);
- subject to: stable with ``max_task_mm <= ERROR_BOUND_MM`` (20 mm) on every plant of
  ``tp.HYDRAULIC_SET`` (payload +50 %, bulk modulus x 0.6, flow gain +-15 %, loop gain
  x 2), each variant run ``VARIANT_RUN_FACTOR`` x the tuning run (20 s: with 8 s
  variant runs the first policy-tuned package gains passed the set on the tuning seed
  but failed it on the 20 s reported runs — PID at loop gain x 2 89-95 mm, cascades at
  bulk modulus x 0.6 20-25 mm: slowly growing oscillations), and valve-command roughness
  ``<= tp.ROUGHNESS_BUDGET`` (0.02 above 100 Hz, the one budget of every controller);
- search: the policy's ``qmc-nm`` (scipy Sobol design + bounded Nelder-Mead) in log
  gain coordinates over :func:`gain_space` (fixed factors around a rig-relative design
  start: PID crossover 30 rad/s on the valve velocity gain; cascades' inner loop at a
  quarter of the valve bandwidth, outer loop 5 x slower, critically damped on the mean
  effective leg mass), ``TUNE_BUDGET`` candidates per round, ranges extended where the
  optimum reaches an edge; ``sync-cascade`` searches beta (0.01-10 m^2/s, start the
  paper's 0.2) with its other gains;
- every tuned controller's metrics carry :meth:`~optctl.tuning_policy.TuningResult.metrics`
  (``robust_ok``, ``roughness`` and budget, ``tune_<variant>_metric``; a non-finite one,
  e.g. a diverged variant of a non-robust result, only in ``extra["gain_sources"]``) and
  ``roughness_run`` (the reported run's roughness) and ``robust_ok_reported_seed``
  (:func:`optctl.tuning_policy.assess` of the gains on the reported seed and run length;
  the record in ``extra["assessment_reported_seed"]``); ``extra["paper_gain_runs"]`` has
  each law at the paper's gains (``PAPER_GAINS``, printed without units: taken as SI,
  no rescaling — K1 and K2 are then 3-6 orders of magnitude below the tuned ones; PID: the paper prints none, so the design start), each with its ``assess``
  ``robust_ok`` and failures;
- ``extra["beta_sweep"]``: the tuned sync-cascade gains with beta over ``BETA_SWEEP`` (0
  up), ``min(SWEEP_S, duration)`` = 4 s runs on the reported seed, until the first run
  diverges or leaves the 20 mm bound; part of every run, CI duration included (10 runs of
  4 s on the package plant and with the section on; the whole 8 s CI run, with the
  ``assess`` runs, took 44 s wall at load 4.6).

Metrics (after the ``RAMP_S`` fade-in): ``max_task_mm`` / ``rmse_task_mm`` (norm of the
position part of the task-space error, pose from forward kinematics of the *measured*
leg lengths, as on the rig; ``max_task_true_mm`` the same from the plant's true pose —
they differ by the sensor chain, ~0.1 mm), ``max_task_mrad`` (norm of the Euler-angle
error), ``max_joint_mm``,
``rmse_sync_mm`` (RMS over legs and time of ``eps_i q_id``, from the true leg lengths,
for every controller), ``rmse_force_N`` (true net fluid force minus demanded force,
cascade controllers only).

Plant imperfections and calibration (issue 15; ``[imperfections]`` of
``models/params/zju6dof.toml``, ``docs/plant.md``): the levels stated in that file, one
set for every experiment and controller — one-sample computation delay, 16-bit DAC,
valve null bias 1 % (sd) + drift 0.5 %, hysteresis 3 %, lap 3 %, flow-gain asymmetry 5 %
(sd) and nonlinearity 10 %, Stribeck breakaway 2 x Coulomb, 0.5 m hose per chamber,
96 L/min pump + 10 L accumulator with 1 % ripple, leg/pressure sensor offsets and span
errors, joint-centre kinematic error 0.3 mm (sd per coordinate) — ship with
``enabled = false``: the package run (and its gains file) is on the ideal servo plant.
Calibration target: PID ``max_task_mm`` in 0.5-2 x the paper's 6.6 mm.

Measured on the package plant (section off; package gains of this policy, tuning noise
seed 1000, mismatch seed 0, 20 s, noise seeds 0 / 7 / 11): ``max_task_mm`` sync-cascade
0.302 / 0.224 / 0.311, cascade-nosync 0.118 / 0.137 / 0.122, pid 1.554 / 1.571 / 1.553;
PID/sync 5.0-7.0; sync is 1.6-2.6 x *worse* than nosync (on the tuning seed 0.109 vs
0.090 mm: the sync gains, wc_v 27.5 rad/s, K1 2354, beta 1.65, have seed-dependent
peaks); ``rmse_sync_mm`` sync 0.066-0.088, nosync 0.078. ``robust_ok_reported_seed``
(the set on the reported seed, 20 s): pid on every seed; sync-cascade on seed 0 only
and nosync on 7 and 11 only — each fails only bulk modulus x 0.6, at 20.6-22.3 mm
against the 20 mm bound (17.4 / 17.9 mm on the tuning seed): the optimum sits on that
constraint, so another seed can cross it. The robustness set detunes the PID (Kp 12.8,
Ki 1295, Kd 0.030; the coordinate-search gains 23.8 / 2037 / 0.017 reach 80 mm at bulk
modulus x 0.6 and 66 mm at loop gain x 2, 8 s, noise seed 1000) from 0.97 to 1.55 mm.

With the section on (a copy of the file with ``enabled = true`` as ``--rig``; every
controller tuned once by the policy on that plant, reported seed 0 -> noise seed 1000,
8 s runs, 20 s variant runs; gains: pid Kp 18.26, Ki 852.8, Kd 0.00337 (Kd range
extended down once); sync-cascade k 330.8, K2 4.30e6, K1 4796, Lam 47.6, wc_v 35.2,
beta 1.007; cascade-nosync k 393.0, K2 4.83e6, K1 14820, Lam 21.3, wc_v 123.5), 20 s
runs on noise seeds 0 / 7 / 11:

============  ========================  ====================  ==========  ==================
noise seed    max_task_mm sync/nosync   max_task_mm pid       PID/sync    sync below nosync
============  ========================  ====================  ==========  ==================
0             0.543 / 0.627             4.413                 8.12        13.4 %
7             0.590 / 0.594             4.453                 7.54        0.6 %
11            0.608 / 0.671             4.418                 7.27        9.4 %
============  ========================  ====================  ==========  ==================

Every controller ``robust_ok`` on the tuning seed (worst plant bulk modulus x 0.6: 16.5
/ 15.7 / 5.1 mm) and on the reported seeds except cascade-nosync on seed 7; no
saturation; roughness 0.0041 / 0.0053 / 0.0001. Issue 15's done-when: PID in [3.3,
13.2] mm holds on all three seeds (the policy detuned it: the coordinate-search PID was
3.15-3.27 mm and limit-cycled at loop gain x 2); PID/sync >= 2.5 holds; **sync >= 15 %
below nosync fails on every seed** (13.4 / 0.6 / 9.4 %): with cascade-nosync tuned by
the same policy (not the sync gains with beta = 0) synchronisation buys little. The
sync search ends above nosync on its own tuning seed (0.500 vs 0.424 mm) although beta
-> 0.01 nearly contains nosync: its six-gain search ends in a local optimum. Budget
study (with the earlier 8 s variant runs, same plant, ``tune_budget=300``, same Sobol
design, Nelder-Mead continued; 249 s wall, load 4.5-6): best tuning cost after 50 / 100
/ 150 / 250 candidates 0.615 / 0.448 / 0.418 / 0.410 mm, still above nosync's 0.403;
on seeds 0 / 7 / 11 sync 5.4 / 13.3 / -2.0 % below nosync: more budget does not rescue
the 15 % criterion (the default stays 150). Within the tuned sync gains the beta sweep
(4 s, seed 0) gives 0.630 mm at beta 0, 0.477 at the tuned 1.007, 0.473 at 2, 0.888 at 5
and 38.0 mm (unbounded: the sweep stops) at 10 m^2/s — synchronisation does help a
cascade whose other gains were tuned with it. Paper gains (``PAPER_GAINS`` as SI) on
this plant: 78.7 / 78.7 mm (cascades), the PID design start 38.2 mm, none robust; on
the ideal plant the cascades diverge at those gains. Remaining disagreements: PID/sync
7.3-8.1 is 2.4-2.7 x the paper's 3.0 (the model-based cascades profit more from the
policy's free gains than the PID, which bulk modulus x 0.6 holds back); cascade-nosync
has the lower ``rmse_task_mm`` (0.248-0.251 vs 0.285) and ``rmse_sync_mm`` (0.315-0.321
vs 0.357-0.358) on every seed; the joint-centre error is invisible to ``max_task_mm``
(forward kinematics of measured lengths with the design geometry) and on the true pose
(``max_task_true_mm``) sync 1.72-1.73, nosync 1.55-1.60, pid 4.02-4.05 mm: PID/sync
2.32-2.35 (< 2.5), synchronisation 8-12 % *worse* than no-sync.

On a user's rig (``optctl run seed000-sync-cascade --rig FILE``, 6 legs;
:mod:`experiments._rig`): plant ``rig.plant(mismatch=True, mismatch_seed=0,
payload_com_m=PAYLOAD_COM_M`` with x, y x ``r / r_b``), design models from ``rig.platform()`` (the rodless
one by ``rig.with_(body__m_rod_kg=0)``), reference ``AXES`` about the rig's neutral
pose with translations x ``s`` and rotations x ``s r_b / r`` (rig scale; 1 on
``zju6dof``, exactly), same frequencies, phases, fade-in and the same stroke check;
the payload offset scales with the platform-joint radius. The gains file above is for
``zju6dof`` only: on any other rig (or with ``retune`` / ``tune_budget``)
:meth:`SyncCascadeExperiment.tune` runs per controller (``sync-cascade``,
``cascade-nosync``, ``pid``) on a ``min(TUNE_S, duration)`` run and the gains are
cached by rig content hash and procedure (:func:`optctl.tuning.tuned_gains`; one tuning
per rig for every reported seed); ``tune_budget`` sets the candidates per round (at
least 2). Tuning cost measured (2026-12-24, 2 shared cores, load 4-7): one 8 s
closed-loop evaluation 0.25-0.29 s (0.08 s simulation, the rest forward kinematics
every 5th sample), a variant plant's first build 1.3-1.8 s; the package file
(``TUNE_BUDGET`` 150 / 120 / 80 candidates, one round each, 374 / 299 / 204
simulations, 20 s variant runs) took 1061 s wall at load 4.5-6.3 (712 s with 8 s variant
runs); on the imperfect plant 481 / 301 / 266 s (pid two rounds, 158 candidates). The result is cached, so the cost is paid once per rig.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from optctl import tuning_policy as tp
from optctl.exceptions import ConfigError, ExperimentError
from optctl.laws.baselines import pid_baseline_params, pid_law
from optctl.laws.synchronous import SYNC_CASCADE_PARAMS, PAPER_GAINS, build_sync_cascade_law, sync_matrices
from optctl.models.stewart import load_platform
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress, extras_wanted
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
from optctl.sim.metrics import peak, rms, settle_mask, task_errors
from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory

from optctl.experiments._rig import check_rig, gains_for, is_package_rig, reference_scale, rig_record, scale_axes

__all__ = ["EXPERIMENT", "SyncCascadeExperiment", "AXES", "PAYLOAD_COM_M", "tune_package", "gain_space",
           "policy_metrics", "GAINS_FILE", "TUNED", "ERROR_BOUND_MM", "TUNE_BUDGET", "BETA_SWEEP"]

DT = 0.002  # [s] control period (500 Hz, as the paper)
RAMP_S = 1.0  # [s] sin^2 fade-in of the reference; metrics start after it
#: Multi-axis reference: axis (x y z phi theta psi), amplitude [m or rad], frequency [Hz], phase [rad].
AXES = (
    SineAxis(0, 0.040, 0.40, 0.0),  # surge 40 mm
    SineAxis(1, 0.030, 0.30, 1.0),  # sway 30 mm
    SineAxis(2, 0.050, 0.50, 0.5),  # heave 50 mm
    SineAxis(3, 0.030, 0.35, 2.0),  # roll 30 mrad (1.7 deg)
    SineAxis(4, 0.030, 0.45, 0.3),  # pitch 30 mrad
    SineAxis(5, 0.040, 0.25, 1.5),  # yaw 40 mrad
)
#: True payload COM in the platform frame [m]; the design file has (0, 0, 0.25).
PAYLOAD_COM_M = (0.25, 0.15, 0.25)
MISMATCH_SEED = 0
TUNE_S = 8.0  # [s] tuning run length (min(TUNE_S, duration) on a run)
#: Reported seed the gains are tuned for (one tuning for every reported seed): the tuning
#: runs use noise seed ``POLICY_SEED + tp.TUNING_SEED_OFFSET`` = 1000. For a reported
#: seed equal to that noise seed, the experiment tunes for ``POLICY_SEED + 1`` instead.
POLICY_SEED = 0
GAINS_FILE = Path(__file__).with_name("seed000_sync_cascade_gains.json")
#: [mm] "bounded" of the tuning policy: peak task-position error (``max_task_mm``) on
#: every plant of ``tp.HYDRAULIC_SET``. 40 % of the largest translation amplitude (heave
#: 50 mm) and 1.5 x the upper end of the calibration band (13.2 mm): a limit cycle or a
#: saturating run (41.3 mm measured for the old PID at loop gain x 2) fails it.
ERROR_BOUND_MM = 20.0
#: Candidates per search round of :func:`optctl.tuning_policy.tune` (a range extension
#: starts a new round); ``tune_budget`` overrides it (at least 2).
TUNE_BUDGET = {"pid": 80, "sync-cascade": 150, "cascade-nosync": 120}
#: The tuned controllers (all by the one policy).
TUNED = ("sync-cascade", "cascade-nosync", "pid")
#: Task-error sample stride of the tuning runs' forward kinematics (cost and bound).
TUNE_STRIDE = 5
#: Sync-gain sweep (``extra["beta_sweep"]``): the tuned sync-cascade gains with these
#: beta [m^2/s] (and the tuned one), on ``min(SWEEP_S, duration)`` runs of the
#: reported seed, in increasing order until a run diverges or leaves ERROR_BOUND_MM.
BETA_SWEEP = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0,
              5000.0, 1e4)
SWEEP_S = 4.0  # [s]
#: Variant runs of the tuning are this many times the tuning run (8 s -> 20 s, the
#: default reported length): measured, the coordinate-search-era 8 s window missed
#: slowly growing oscillations (package PID at loop gain x 2: 6.2 mm at 8 s, 89.6 mm at
#: 20 s; cascades at bulk modulus x 0.6: 17-18 mm at 8 s, 23-25 mm at 20 s).
VARIANT_RUN_FACTOR = 2.5
LEGS = 6
SYNC_GAINS = ("k_inner_per_s", "K2_N_per_m", "K1_Ns_per_m", "Lam_per_s", "wc_v_rad_s")


def _sat_fraction(status: np.ndarray) -> float:
    return float(np.mean(status == 1)) if status.size else 0.0


def gain_space(name: str, rig=None) -> tuple[dict[str, tp.GainRange], dict[str, float]]:
    """``(space, start)`` of the policy search of controller ``name`` on ``rig``.

    The start is the design start (rig-relative, see :func:`_design_numbers`), every
    range a fixed factor around it (log scale); the policy extends a range whose edge
    the optimum reaches. ``pid``: Kp, Ki, Kd each x/÷ 30 around a 30 rad/s crossover
    on the valve's velocity gain (integral corner at a quarter of it). Cascades: the
    inner loop at a quarter of the valve bandwidth (k x 1/10 .. 4), the outer loop five
    times slower, critically damped on the mean effective leg mass (K2 x/÷ 100, K1
    x/÷ 30, Lam x/÷ 10), the velocity filter 4 x the outer bandwidth (x 1/10 .. 4, hard
    limit 0.75 x Nyquist); ``sync-cascade`` adds beta 0.01-10 m^2/s from the paper's 0.2
    (``cascade-nosync``: beta = 0, not searched).
    """
    b = EXPERIMENT.setup(rig)
    k_v, m_eff = _design_numbers(rig)
    if name == "pid":
        w_c = 30.0
        start = {"Kp": w_c / k_v, "Ki": w_c**2 / (4 * k_v), "Kd": 1e-3 * w_c / k_v}
        space = {k: tp.GainRange(v / 30.0, v * 30.0) for k, v in start.items()}
        return space, start
    if name not in ("sync-cascade", "cascade-nosync"):
        raise ConfigError(f"seed000-sync-cascade tunes {list(TUNED)}, not {name!r}")
    cyl = b["design"].cylinder
    k0 = cyl.omega_v_rad_s / 4
    w_o = k0 / 5
    start = {"k_inner_per_s": k0, "K2_N_per_m": 0.25 * m_eff * w_o**2, "K1_Ns_per_m": 1.5 * m_eff * w_o,
             "Lam_per_s": w_o / 2, "wc_v_rad_s": 4 * w_o}
    nyq = math.pi / b["dt"]
    space = {"k_inner_per_s": tp.GainRange(k0 / 10, 4 * k0),
             "K2_N_per_m": tp.GainRange(start["K2_N_per_m"] / 100, start["K2_N_per_m"] * 100),
             "K1_Ns_per_m": tp.GainRange(start["K1_Ns_per_m"] / 30, start["K1_Ns_per_m"] * 30),
             "Lam_per_s": tp.GainRange(start["Lam_per_s"] / 10, start["Lam_per_s"] * 10),
             "wc_v_rad_s": tp.GainRange(start["wc_v_rad_s"] / 10, min(4 * start["wc_v_rad_s"], 0.7 * nyq),
                                        hard_hi=0.75 * nyq)}
    if name == "sync-cascade":
        start["beta_m2_s"] = PAPER_GAINS.beta
        space["beta_m2_s"] = tp.GainRange(0.01, 10.0)
    return space, start


def _evaluate(gains: dict, variant: "tp.PlantVariant", seed: int, *, name: str, duration_s: float, rig=None,
              variant_s: float | None = None) -> dict:
    """The policy's ``evaluate`` (:func:`optctl.tuning_policy.tune`): controller ``name``
    with ``gains`` on ``variant``'s plant (built from the rig, the experiment's mismatch
    draw and payload offset), noise ``seed``; metric and bounded error both
    ``max_task_mm`` (FK every ``TUNE_STRIDE``-th sample). The nominal run is
    ``duration_s`` long, every other variant's ``variant_s`` (default
    ``VARIANT_RUN_FACTOR * duration_s``): slowly growing oscillations need the time to
    show. Module level and keyword-bound by :func:`functools.partial`: picklable with a
    picklable rig."""
    ex = EXPERIMENT
    b = ex.setup(rig)
    r = _builtin_rig() if rig is None else rig
    plant = variant.cached_hydraulic_plant(r, mismatch=True, mismatch_seed=MISMATCH_SEED,
                                           payload_com_m=tuple(b["payload_com_m"]))
    run_s = float(duration_s) if variant.is_nominal else (
        VARIANT_RUN_FACTOR * float(duration_s) if variant_s is None else float(variant_s))
    tr, X, jref = ex.simulate_one(name, ex.params_of(name, gains, rig=rig), run_s, seed, rig=rig, plant=plant)
    if tr.diverged:
        return tp.summarise(tr, metric=math.inf, error=math.inf)
    if variant.is_nominal:
        m = ex.metrics(name, tr, X, jref, stride=TUNE_STRIDE, rig=rig).metrics
        return tp.summarise(tr, metric=m["max_task_mm"], error=m["max_task_mm"], sat_fraction=m["sat_fraction"],
                            rmse_sync_mm=m["rmse_sync_mm"], rmse_task_mm=m["rmse_task_mm"])
    # a variant needs its peak only (the same definition as metrics(): FK of the measured legs)
    mask = settle_mask(tr.t_s, RAMP_S)
    pos, _ = task_errors(b["design"], tr.y[:, :LEGS], X[: tr.n], stride=TUNE_STRIDE)
    e_mm = 1e3 * peak(np.linalg.norm(pos, axis=1)[mask[::TUNE_STRIDE]])
    return tp.summarise(tr, metric=e_mm, error=e_mm, sat_fraction=_sat_fraction(tr.status[mask]), run_s=run_s)


def policy_metrics(record: dict) -> dict:
    """:meth:`optctl.tuning_policy.TuningResult.metrics` of a saved
    :meth:`~optctl.tuning_policy.TuningResult.to_dict` record (package file or cache):
    ``robust_ok``, ``roughness`` (tuning run), the budget, each variant's metric."""
    res = tp.TuningResult(gains=dict(record["gains"]), cost=math.inf if record.get("cost") is None
                          else float(record["cost"]), robust_ok=bool(record.get("robust_ok", False)),
                          variants=dict(record.get("variants") or {}),
                          roughness=math.nan if record.get("roughness") is None else float(record["roughness"]),
                          policy=dict(record.get("policy") or {}))
    return res.metrics()


class SyncCascadeExperiment(Experiment):
    name = "seed000-sync-cascade"
    description = (
        "seed 000: synchronous cross-coupled cascade control vs cascade without sync vs tuned PID, "
        "multi-axis 6-DOF sinusoids with an off-centre payload"
    )
    default_duration_s = 20.0
    ci_duration_s = 8.0

    # -- set-up ------------------------------------------------------------------------
    rig_legs = 6
    min_duration_s = 1.2  # the 1 s fade-in plus a few samples

    def __init__(self) -> None:
        self._builds: dict = {}
        self._built = None

    @staticmethod
    def _key(rig) -> str:
        return "zju6dof-package" if rig is None else str(rig.content_hash)

    def setup(self, rig=None):
        """Plant, design models and the three laws on ``rig`` (``None``: ``zju6dof``),
        built and compiled once per process and rig content."""
        key = self._key(rig)
        if key not in self._builds:
            if rig is None:
                design = load_platform("zju6dof")
                # paper structure: platform dynamics without the rods + piston mass per leg
                rodless = load_platform("zju6dof", body__m_rod_kg=0.0)
                scale = reference_scale(None, "zju6dof")
                com = PAYLOAD_COM_M
                plant = HydraulicPlatformPlant(
                    design, dt_s=DT, mismatch=True, mismatch_seed=MISMATCH_SEED, payload_com_m=PAYLOAD_COM_M
                )
            else:
                design = rig.platform()
                rodless = rig.with_(body__m_rod_kg=0.0).platform()
                scale = reference_scale(rig, "zju6dof", design)
                # the offset scales with the platform (joint radius); its height is kept
                k = scale.radius_m / scale.radius_builtin_m
                com = PAYLOAD_COM_M if scale.identity else (k * PAYLOAD_COM_M[0], k * PAYLOAD_COM_M[1], PAYLOAD_COM_M[2])
                plant = rig.plant(mismatch=True, mismatch_seed=MISMATCH_SEED, payload_com_m=com)
            dt = plant.dt_s
            sync = build_sync_cascade_law(
                rodless, design.cylinder, dt, m_piston_kg=design.params.m_rod_kg, gains=PAPER_GAINS, fip="desired"
            ).compiled()
            pid = pid_law(LEGS, dt).compiled()
            self._builds[key] = {"design": design, "rodless": rodless, "plant": plant, "sync": sync, "pid": pid,
                                 "scale": scale, "axes": scale_axes(AXES, scale), "dt": dt,
                                 "payload_com_m": tuple(com)}
        self._built = self._builds[key]
        return self._builds[key]

    def reference(self, duration_s: float, rig=None):
        """``t, X (N,6), Xd, Xdd, joint reference (N, 18), q_d (N, 6)`` of the multi-axis trajectory."""
        b = self.setup(rig)
        design = b["design"]
        dt = b["dt"]
        t = np.arange(int(round(duration_s / dt))) * dt
        X, Xd, Xdd = sine_pose_trajectory(design.X0, b["axes"], t, ramp_s=RAMP_S)
        Q = np.array([design.lengths(x) for x in X[:: max(1, len(X) // 400)]])
        lo, hi = design.params.q_min_m, design.params.q_min_m + design.params.stroke_m
        if Q.min() < lo + 0.02 or Q.max() > hi - 0.02:
            raise ExperimentError(
                f"{self.name}: the reference needs leg lengths {Q.min():.3f}..{Q.max():.3f} m, "
                f"outside the stroke [{lo:.3f}, {hi:.3f}] m less 20 mm margins: reduce AXES amplitudes"
            )
        jref = joint_reference(design, X, Xd, Xdd)
        return t, X, Xd, Xdd, jref

    @staticmethod
    def axes_for(rig=None) -> tuple[SineAxis, ...]:
        """:data:`AXES` on ``rig`` (rig-relative amplitudes; the very objects on ``zju6dof``)."""
        return scale_axes(AXES, reference_scale(rig, "zju6dof"))

    # -- parameters ------------------------------------------------------------------------
    def sync_params(self, g: dict[str, float], beta: float | None = None, rig=None) -> np.ndarray:
        p = self.setup(rig)["sync"].default_params()
        for k, v in g.items():
            p[SYNC_CASCADE_PARAMS.index(k)] = v
        if beta is not None:
            p[SYNC_CASCADE_PARAMS.index("beta_m2_s")] = beta
        return p

    @staticmethod
    def pid_params(g: dict[str, float]) -> np.ndarray:
        return pid_baseline_params(LEGS, g["Kp"], g["Ki"], g["Kd"])

    def params_of(self, name: str, gains: dict[str, float], rig=None) -> np.ndarray:
        """Parameter vector of controller ``name`` (``pid``, ``sync-cascade``,
        ``cascade-nosync``: beta forced to 0) with ``gains``."""
        if name == "pid":
            return self.pid_params(gains)
        if name == "sync-cascade":
            return self.sync_params(gains, rig=rig)
        if name == "cascade-nosync":
            return self.sync_params({k: v for k, v in gains.items() if k != "beta_m2_s"}, beta=0.0, rig=rig)
        raise ConfigError(f"{self.name}: no controller {name!r}; controllers: {list(TUNED)}")

    # -- one run and its metrics -----------------------------------------------------------
    def simulate_one(self, name: str, params: np.ndarray, duration_s: float, seed: int, progress=None, rig=None,
                     plant=None):
        """One closed-loop run of ``name`` with ``params`` (on ``plant``; default the rig's
        nominal plant)."""
        b = self.setup(rig)
        t, X, Xd, Xdd, jref = self.reference(duration_s, rig)
        if name == "pid":
            law, ref = b["pid"], jref
        else:
            law, ref = b["sync"], np.hstack([X, Xd, Xdd])
        tr = simulate(b["plant"] if plant is None else plant, law, ref, seed=seed, params=params, progress=progress)
        return tr, X, jref

    def metrics(self, name: str, tr, X_ref: np.ndarray, jref: np.ndarray, stride: int = 1, rig=None) -> ControllerRun:
        design = self.setup(rig)["design"]
        n = LEGS
        N = tr.n
        m = settle_mask(tr.t_s, RAMP_S)
        q_d = jref[:N, :n]
        q_true = tr.truth["q"]
        e = q_true - q_d
        eps = np.empty_like(e)
        for k in range(N):
            T, _, _ = sync_matrices(q_d[k], np.zeros(n), np.zeros(n))
            eps[k] = T @ e[k]
        eps_len = eps * q_d
        pos, rot = task_errors(design, tr.y[:, :n], X_ref[:N], stride=stride)
        ms = m[::stride]
        pos_n = np.linalg.norm(pos, axis=1)
        rot_n = np.linalg.norm(rot, axis=1)
        sat = _sat_fraction(tr.status[m])
        pos_true = np.linalg.norm(tr.truth["X"][:, :3] - X_ref[:N, :3], axis=1)
        metrics = {
            "max_task_mm": 1e3 * peak(pos_n[ms]),
            "max_task_true_mm": 1e3 * peak(pos_true[m]),
            "rmse_task_mm": 1e3 * rms(pos_n[ms]),
            "max_task_mrad": 1e3 * peak(rot_n[ms]),
            "max_joint_mm": 1e3 * peak(e[m]),
            "rmse_joint_mm": 1e3 * rms(e[m]),
            "rmse_sync_mm": 1e3 * rms(eps_len[m]),
            "sat_fraction": sat,
            "rms_du": rms(np.diff(tr.u[m], axis=0)),
        }
        series = {
            "t_s": tr.t_s, "e_joint_m": e, "eps_len_m": eps_len, "X_ref": X_ref[:N], "X_true": tr.truth["X"],
            "task_pos_err_m": pos, "task_rot_err_rad": rot, "u": tr.u,
        }
        units = {"t_s": "s", "e_joint_m": "m", "eps_len_m": "m", "X_ref": "m, rad", "X_true": "m, rad",
                 "task_pos_err_m": "m", "task_rot_err_rad": "rad", "u": "1 (normalised valve)"}
        if name != "pid":
            Fd = tr.diag[:, n : 2 * n]
            eF = tr.truth["Fp"] - Fd
            metrics["rmse_force_N"] = rms(eF[m])
            series["force_err_N"] = eF
            series["Fd_N"] = Fd
            units["force_err_N"] = "N"
            units["Fd_N"] = "N"
        if tr.diverged:
            metrics["max_task_mm"] = float("inf")
        return ControllerRun(name, metrics, tr.diverged, tr.message, series, units)

    # -- tuning (optctl.tuning_policy) ---------------------------------------------------------
    @staticmethod
    def policy_seed(seed: int) -> int:
        """The reported seed the gains are tuned for: :data:`POLICY_SEED` (noise seed
        1000), or ``POLICY_SEED + 1`` when ``seed`` is that noise seed itself."""
        return POLICY_SEED if int(seed) != POLICY_SEED + tp.TUNING_SEED_OFFSET else POLICY_SEED + 1

    def tune(self, name: str, duration_s: float, seed: int, **kw) -> "tp.TuningResult":
        """Tune controller ``name`` by the one policy (:func:`optctl.tuning_policy.tune`).

        Cost: ``max_task_mm`` on the nominal plant, ``duration_s`` run, noise seed
        ``seed + tp.TUNING_SEED_OFFSET``; every candidate stable with ``max_task_mm <=``
        :data:`ERROR_BOUND_MM` on every plant of ``tp.HYDRAULIC_SET`` and within the one
        roughness budget ``tp.ROUGHNESS_BUDGET``; search ``qmc-nm`` in
        :func:`gain_space` from its design start. ``sync-cascade`` searches beta with
        the other gains; ``cascade-nosync`` the same gains at beta = 0.

        Parameters
        ----------
        name : {"sync-cascade", "cascade-nosync", "pid"}
        duration_s : float
            Tuning run length [s] (> the 1 s fade-in).
        seed : int
            The reported seed (the tuning runs use ``seed + 1000``).
        **kw
            ``rig`` (:class:`optctl.rig.Rig`, default the built-in ``zju6dof``),
            ``tune_budget`` (candidates per round, default ``TUNE_BUDGET[name]``, at
            least 2).

        Returns
        -------
        optctl.tuning_policy.TuningResult
        """
        rig = kw.pop("rig", None)
        budget = kw.pop("tune_budget", None)
        if kw:
            raise ConfigError(f"{self.name}.tune: unknown keywords {sorted(kw)} (rig=, tune_budget=)")
        if name not in TUNED:
            raise ConfigError(f"{self.name}: no controller {name!r}; controllers: {list(TUNED)}")
        if not float(duration_s) > RAMP_S:
            raise ConfigError(f"{self.name}.tune: duration_s must exceed the {RAMP_S} s fade-in, got {duration_s!r}")
        budget = TUNE_BUDGET[name] if budget is None else max(2, int(budget))
        space, start = gain_space(name, rig)
        return tp.tune(self._evaluator(name, duration_s, rig), space, initial=start, uncertainty=tp.HYDRAULIC_SET, budget=budget, seed=int(seed),
                       error_bound=ERROR_BOUND_MM,
                       description=f"seed000 {name}: max_task_mm after the {RAMP_S} s fade-in, {duration_s} s run "
                                   f"(variants {VARIANT_RUN_FACTOR * float(duration_s):g} s), mismatch seed "
                                   f"{MISMATCH_SEED}; bounded: max_task_mm [mm]")

    @staticmethod
    def _evaluator(name: str, duration_s: float, rig=None, variant_s: float | None = None):
        """The policy's ``evaluate`` of ``name``: ``duration_s`` nominal runs, ``variant_s``
        (default ``VARIANT_RUN_FACTOR * duration_s``) variant runs (picklable partial)."""
        return functools.partial(_evaluate, name=name, duration_s=float(duration_s), rig=rig,
                                 variant_s=None if variant_s is None else float(variant_s))

    def procedure(self, name: str, tune_s: float, seed: int, budget: int | None, rig=None) -> dict:
        """What defines ``name``'s tuning on ``rig`` (hashed into its cache entry)."""
        space, start = gain_space(name, rig)
        b = self.setup(rig)
        return {"policy": "optctl.tuning_policy.tune", "method": tp.DEFAULT_METHOD, "tune_s": float(tune_s),
                "reported_seed": int(seed), "tuning_seed": int(seed) + tp.TUNING_SEED_OFFSET,
                "budget": TUNE_BUDGET[name] if budget is None else max(2, int(budget)),
                "error_bound_mm": ERROR_BOUND_MM, "roughness_budget": tp.ROUGHNESS_BUDGET,
                "uncertainty_set": tp.HYDRAULIC_SET.to_dict(), "space": {k: v.to_dict() for k, v in space.items()},
                "start": start, "mismatch_seed": MISMATCH_SEED, "stride": TUNE_STRIDE,
                "variant_run_factor": VARIANT_RUN_FACTOR,
                "axes": [[a.axis, a.A, a.f, a.phase] for a in b["axes"]], "payload_com_m": list(b["payload_com_m"])}

    def load_gains(self) -> dict:
        if not GAINS_FILE.is_file():
            raise ExperimentError(
                f"{self.name}: tuned gains {GAINS_FILE} missing: run "
                "`python -m optctl.experiments.seed000_sync_cascade --tune` to produce them"
            )
        return json.loads(GAINS_FILE.read_text())

    def resolve_gains(self, rig=None, retune: bool = False, tune_budget: int | None = None,
                      tune_s: float = TUNE_S, progress=None, seed: int = 0, names=TUNED) -> dict:
        """``{controller: CachedGains}`` for ``names`` (default :data:`TUNED`) on ``rig``:
        the package's gains file on ``zju6dof`` (no ``retune``, no ``tune_budget``), else
        :meth:`tune`, cached by rig content hash (:func:`optctl.tuning.tuned_gains`); each
        ``CachedGains.tuning`` is the :class:`~optctl.tuning_policy.TuningResult` record.
        ``seed``: the reported seed (:meth:`policy_seed` decides the tuning's)."""
        from optctl.tuning import CachedGains

        unknown = [n for n in names if n not in TUNED]
        if unknown:
            raise ConfigError(f"{self.name}: no controller {unknown}; controllers: {list(TUNED)}")
        pseed = self.policy_seed(seed)
        if is_package_rig(rig, "zju6dof") and not retune and tune_budget is None and pseed == POLICY_SEED:
            saved = self.load_gains()
            return {k: CachedGains({g: float(v) for g, v in saved[k]["gains"].items()}, "package",
                                   tuning=saved[k]) for k in names}
        out = {}
        for name in names:
            space, _ = gain_space(name, rig)
            out[name] = gains_for(
                self.name, name, rig if rig is not None else _builtin_rig(), "zju6dof", retune=retune, package=None,
                procedure=self.procedure(name, tune_s, pseed, tune_budget, rig),
                tune=lambda on_eval, name=name: self.tune(name, tune_s, pseed, rig=rig, tune_budget=tune_budget),
                expected=list(space), progress=progress)
        return out

    def paper_gains(self, name: str) -> dict[str, float]:
        """The paper's gains of ``name`` (:data:`optctl.laws.synchronous.PAPER_GAINS`,
        printed without units: taken as SI, no rescaling; the law's default velocity
        filter; ``cascade-nosync`` at beta = 0). ``pid``: the paper prints no PID gains,
        so its design start (:func:`gain_space`)."""
        if name == "pid":
            return gain_space("pid")[1]
        g = {"k_inner_per_s": PAPER_GAINS.k_inner, "K2_N_per_m": PAPER_GAINS.K2, "K1_Ns_per_m": PAPER_GAINS.K1,
             "Lam_per_s": PAPER_GAINS.Lam}
        if name == "sync-cascade":
            g["beta_m2_s"] = PAPER_GAINS.beta
        return g

    def beta_sweep(self, gains: dict[str, float], duration_s: float, seed: int, rig=None) -> list[dict]:
        """The tuned sync-cascade ``gains`` with beta over :data:`BETA_SWEEP` (and the tuned
        beta) in increasing order, stopping after the first run that diverges or whose
        ``max_task_mm`` exceeds :data:`ERROR_BOUND_MM`; one row per beta."""
        b = self.setup(rig)
        betas = sorted(set(BETA_SWEEP) | {float(gains["beta_m2_s"])})
        rows = []
        for beta in betas:
            p = self.sync_params({k: v for k, v in gains.items() if k != "beta_m2_s"}, beta=beta, rig=rig)
            tr, X, jref = self.simulate_one("sync-cascade", p, duration_s, seed, rig=rig)
            row = {"beta_m2_s": float(beta), "diverged": bool(tr.diverged),
                   "roughness": tp.roughness(tr.u, b["dt"])}
            if not tr.diverged:
                m = self.metrics("sync-cascade", tr, X, jref, stride=TUNE_STRIDE, rig=rig).metrics
                row.update({k: float(m[k]) for k in ("max_task_mm", "rmse_task_mm", "rmse_sync_mm", "max_joint_mm",
                                                     "sat_fraction")})
            rows.append(row)
            if tr.diverged or not row.get("max_task_mm", math.inf) <= ERROR_BOUND_MM:
                break
        return rows

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False,
            tune_budget: int | None = None) -> ExperimentResult:
        """Run the three controllers on ``rig`` (``None``: ``zju6dof`` with the package gains).

        ``retune``: run the tuning policy even where saved or cached gains exist;
        ``tune_budget``: candidates per search round (a quick look; cached apart).
        Beside the tuned runs: each law at the paper's gains (``extra["paper_gain_runs"]``)
        and the sync-gain sweep (``extra["beta_sweep"]``, ``min(SWEEP_S, duration)`` runs).
        """
        check_rig(self.name, self.rig_legs, rig)
        b = self.setup(rig)
        tune_s = min(TUNE_S, float(duration_s))
        cg = self.resolve_gains(rig, retune, tune_budget, tune_s, progress, seed=seed)
        if all(v.source == "package" for v in cg.values()):
            tune_s = float(self.load_gains().get("tune_s", TUNE_S))
        G = {k: v.gains for k, v in cg.items()}
        records = {k: v.to_dict() for k, v in cg.items()}
        runs, assessed = [], {}
        for name in TUNED:
            progress.start(name)
            tr, Xr, jr = self.simulate_one(name, self.params_of(name, G[name], rig=rig), duration_s, seed,
                                           progress=progress.update, rig=rig)
            progress.done()
            r = self.metrics(name, tr, Xr, jr, rig=rig)
            r.metrics["roughness_run"] = tp.roughness(tr.u, b["dt"])
            # non-finite entries (a variant that diverged: None in the record) stay in
            # extra["gain_sources"] only: run metrics are numbers
            r.metrics.update({k: v for k, v in policy_metrics(cg[name].tuning).items() if v is not None})
            # the same checks on the reported seed and run length (docs/tuning.md)
            a = tp.assess(self._evaluator(name, duration_s, rig, duration_s), G[name], tp.HYDRAULIC_SET, seed=seed,
                          error_bound=ERROR_BOUND_MM)
            r.metrics["robust_ok_reported_seed"] = bool(a.robust_ok)
            assessed[name] = a.to_dict()
            if not r.metrics["robust_ok"]:
                r.message = " ".join(x for x in (r.message, "tuning found no gain set meeting the policy: "
                                                 "least-violating gains") if x)
            runs.append(r)
        paper = {}
        # paper-gain runs and the beta sweep feed only extra: skipped in a campaign sample
        for name in TUNED if extras_wanted() else ():
            g = self.paper_gains(name)
            tr, Xr, jr = self.simulate_one(name, self.params_of(name, g, rig=rig), duration_s, seed, rig=rig)
            m = self.metrics(name, tr, Xr, jr, rig=rig).metrics
            pa = tp.assess(self._evaluator(name, duration_s, rig, duration_s), g, tp.HYDRAULIC_SET, seed=seed,
                           error_bound=ERROR_BOUND_MM)
            paper[name] = {"gains": g, "diverged": bool(tr.diverged), "roughness": tp.roughness(tr.u, b["dt"]),
                           **{k: float(m[k]) for k in ("max_task_mm", "rmse_task_mm", "rmse_sync_mm", "sat_fraction")},
                           "robust_ok": bool(pa.robust_ok), "failures": dict(pa.failures)}
        sweep_s = min(SWEEP_S, float(duration_s))
        sweep = (self.beta_sweep(G["sync-cascade"], sweep_s, seed, rig=rig) if sweep_s > RAMP_S and extras_wanted()
                 else [])
        extra = {
            "mismatch": b["plant"].mismatch_report,
            "payload_com_m": list(b["payload_com_m"]),
            "axes": [{"axis": a.axis, "amplitude": a.A, "freq_hz": a.f, "phase_rad": a.phase} for a in b["axes"]],
            "gains": G,
            "gain_sources": records,
            "tuning_policy": "optctl.tuning_policy.tune",
            "tuning_reported_seed": self.policy_seed(seed),
            "tuning_seed": self.policy_seed(seed) + tp.TUNING_SEED_OFFSET,
            "tune_s": tune_s,
            "uncertainty": tp.HYDRAULIC_SET.to_dict(),
            "roughness_budget": tp.ROUGHNESS_BUDGET,
            "error_bound_mm": ERROR_BOUND_MM,
            "paper_gain_runs": paper,
            "assessment_reported_seed": assessed,
            "paper_gains_note": "PAPER_GAINS printed without units, taken as SI (no rescaling); pid: the design "
                                "start (the paper prints no PID gains)",
            "beta_sweep": sweep,
            "beta_sweep_s": sweep_s,
            "sync_param_names": list(SYNC_CASCADE_PARAMS),
            "rig": rig_record(rig, "zju6dof"),
            "rig_scale": b["scale"].to_dict(),
        }
        by = {r.name: r.metrics for r in runs}
        pid_max, sync_max, nosync_max = (by[k]["max_task_mm"] for k in ("pid", "sync-cascade", "cascade-nosync"))
        extra["ratio_pid_over_sync_max_task"] = pid_max / sync_max if sync_max > 0 else float("nan")
        extra["sync_below_nosync_percent"] = 100.0 * (1.0 - sync_max / nosync_max) if nosync_max > 0 else float("nan")
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    # -- plots (paper Figs. 5-10) -----------------------------------------------------------
    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out_dir = Path(out_dir)
        paths: list[Path] = []

        def legs_figure(key: str, scale: float, ylabel: str, fname: str, title: str, names=None):
            fig, ax = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
            for r in result.runs:
                if names is not None and r.name not in names:
                    continue
                if key not in r.series:
                    continue
                s = r.series
                for i in range(LEGS):
                    ax.flat[i].plot(s["t_s"], scale * s[key][:, i], lw=0.8, label=r.name)
            for i in range(LEGS):
                ax.flat[i].set_title(f"leg {i + 1}", fontsize=9)
                ax.flat[i].grid(True)
                ax.flat[i].set_ylabel(ylabel, fontsize=8)
            ax.flat[0].legend(fontsize=7, loc="upper right")
            ax.flat[-1].set_xlabel("t [s]")
            ax.flat[-2].set_xlabel("t [s]")
            fig.suptitle(title, fontsize=10)
            fig.tight_layout()
            p = out_dir / fname
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)

        legs_figure("e_joint_m", 1e3, "e [mm]", "fig5_6_joint_errors.png",
                    "Joint tracking errors e = q - q_d (paper Figs. 5-6)")
        legs_figure("eps_len_m", 1e3, "eps q_d [mm]", "fig9_sync_errors.png",
                    "Synchronisation errors scaled to length (paper Fig. 9)")
        legs_figure("force_err_N", 1.0, "F_p - F_d [N]", "fig10_force_errors.png",
                    "Inner-loop force errors (paper Fig. 10)", names=("sync-cascade", "cascade-nosync"))

        fig, ax = plt.subplots(len(result.runs), 2, figsize=(10, 2.6 * len(result.runs)), sharex=True, squeeze=False)
        for j, r in enumerate(result.runs):
            s = r.series
            for c, lab in enumerate("xyz"):
                ax[j, 0].plot(s["t_s"][: len(s["task_pos_err_m"])], 1e3 * s["task_pos_err_m"][:, c], lw=0.8, label=lab)
            for c, lab in enumerate(("phi", "theta", "psi")):
                ax[j, 1].plot(s["t_s"][: len(s["task_rot_err_rad"])], 1e3 * s["task_rot_err_rad"][:, c], lw=0.8, label=lab)
            ax[j, 0].set_ylabel(f"{r.name}\nposition [mm]", fontsize=8)
            ax[j, 1].set_ylabel("orientation [mrad]", fontsize=8)
            for a in ax[j]:
                a.grid(True)
                a.legend(fontsize=7, loc="upper right", ncol=3)
        ax[-1, 0].set_xlabel("t [s]")
        ax[-1, 1].set_xlabel("t [s]")
        fig.suptitle("Task-space errors from forward kinematics of measured legs (paper Figs. 7-8)", fontsize=10)
        fig.tight_layout()
        p = out_dir / "fig7_8_task_errors.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
        if result.extra.get("beta_sweep"):
            paths.append(self.plot_beta_sweep(result, out_dir / "beta_sweep.png"))
        return paths

    @staticmethod
    def plot_beta_sweep(result: ExperimentResult, path: Path) -> Path:
        """The sync-gain ablation (``extra["beta_sweep"]``): ``max_task_mm``, RMS task and
        sync errors of the tuned sync-cascade gains over beta (beta = 0 is the
        synchronisation switched off, drawn at the left edge), the tuned beta and
        ``cascade-nosync`` (tuned separately by the same policy) marked, the first run
        that diverges or leaves the error bound crossed."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = result.extra["beta_sweep"]
        pos = [r["beta_m2_s"] for r in rows if r["beta_m2_s"] > 0]
        x0 = min(pos) / 3.0 if pos else 1e-2  # where beta = 0 is drawn on the log axis
        xs = [r["beta_m2_s"] if r["beta_m2_s"] > 0 else x0 for r in rows]
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for key, lab, mk in (("max_task_mm", "max task error", "o-"), ("rmse_task_mm", "RMS task error", "s-"),
                             ("rmse_sync_mm", "RMS sync error", "^-")):
            ax.plot(xs, [r.get(key, math.nan) for r in rows], mk, ms=4, label=f"sync-cascade, {lab}")
        bad = [(x, r) for x, r in zip(xs, rows) if r["diverged"] or not r.get("max_task_mm", math.inf) <= ERROR_BOUND_MM]
        top = max([r.get("max_task_mm", 0.0) for r in rows if not r["diverged"]] + [1e-3])
        for x, r in bad:
            ax.plot([x], [min(r.get("max_task_mm", math.inf), 2 * top)], "rx", ms=10,
                    label="diverged" if r["diverged"] else f"max task > {ERROR_BOUND_MM:g} mm")
        gains = (result.extra.get("gains") or {}).get("sync-cascade") or {}
        if "beta_m2_s" in gains:
            ax.axvline(float(gains["beta_m2_s"]), color="k", ls=":", lw=1, label="tuned beta")
        nosync = next((r for r in result.runs if r.name == "cascade-nosync"), None)
        if nosync is not None and "max_task_mm" in nosync.metrics:
            ax.axhline(float(nosync.metrics["max_task_mm"]), color="C3", ls="--", lw=1,
                       label=f"cascade-nosync (own tuning), max task, {result.duration_s:g} s run")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"beta [m^2/s] (leftmost point: beta = 0, drawn at {x0:.3g})")
        ax.set_ylabel("[mm]")
        ax.grid(True, which="both")
        ax.legend(fontsize=7)
        ax.set_title(f"Sync-gain sweep, tuned sync-cascade gains, {result.extra.get('beta_sweep_s', float('nan')):g} s "
                     f"runs, noise seed {result.seed}", fontsize=10)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path


EXPERIMENT = SyncCascadeExperiment()


# -- the recorded tuning procedure ----------------------------------------------------------

def _builtin_rig():
    from optctl.rig import Rig

    return Rig.builtin("zju6dof")


def _design_numbers(rig=None) -> tuple[float, float]:
    """``(k_v, m_eff)``: a leg's valve velocity gain [m/s per unit command] at half the
    supply drop per land, and the mean effective platform mass per leg [kg] (rodless)."""
    b = EXPERIMENT.setup(rig)
    cyl = b["design"].cylinder
    k_v = cyl.kq * np.sqrt(0.5 * (cyl.p_supply_Pa - cyl.p_return_Pa)) / cyl.A1_m2
    rodless = b["rodless"]
    Ji = np.linalg.inv(rodless.jacobian_num(rodless.X0))
    M_q = Ji.T @ np.asarray(rodless.dynamics(rodless.X0, np.zeros(6))[0]) @ Ji
    return float(k_v), float(np.mean(np.diag(M_q)))


def tune_package(write: bool = True, verbose: bool = True, budget: int | None = None) -> dict:
    """Tune every controller of :data:`TUNED` on the built-in ``zju6dof`` by
    :meth:`SyncCascadeExperiment.tune` (``TUNE_S`` runs, reported seed ``POLICY_SEED``)
    and write :data:`GAINS_FILE` (the package gains) with the procedure record: each
    controller's :meth:`~optctl.tuning_policy.TuningResult.to_dict`, wall time and load."""
    ex = EXPERIMENT
    t0 = time.perf_counter()
    out: dict = {
        "procedure": (f"optctl.tuning_policy.tune per controller (SyncCascadeExperiment.tune): cost max_task_mm, "
                      f"{TUNE_S} s run (variants {VARIANT_RUN_FACTOR * TUNE_S} s), reported seed {POLICY_SEED} -> noise seed "
                      f"{POLICY_SEED + tp.TUNING_SEED_OFFSET}, mismatch seed {MISMATCH_SEED}, bounded max_task_mm <= "
                      f"{ERROR_BOUND_MM} mm on {[v.name for v in tp.HYDRAULIC_SET.variants]}, roughness <= "
                      f"{tp.ROUGHNESS_BUDGET}; see experiments/seed000_sync_cascade.py"),
        "rig": "zju6dof (built-in, [imperfections] enabled = false)",
        "tune_s": TUNE_S, "variant_run_s": VARIANT_RUN_FACTOR * TUNE_S, "reported_seed": POLICY_SEED,
        "error_bound_mm": ERROR_BOUND_MM,
    }

    def say(msg):
        if verbose:
            print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    for name in TUNED:
        res = ex.tune(name, TUNE_S, POLICY_SEED, tune_budget=budget)
        out[name] = res.to_dict()
        say(f"{name}: {res.gains} cost {res.cost:.4g} robust_ok {res.robust_ok} ({len(res.log)} candidates, "
            f"{res.simulations} simulations, {res.seconds:.0f} s)")
    out["elapsed_s"] = time.perf_counter() - t0
    out["load_average"] = list(os.getloadavg())
    if write:
        from optctl.fsutil import atomic_write_text

        atomic_write_text(GAINS_FILE, json.dumps(out, indent=1, default=float) + "\n")
        say(f"wrote {GAINS_FILE}")
    return out


if __name__ == "__main__":
    if "--tune" in sys.argv:
        tune_package()
    else:
        print(__doc__)
