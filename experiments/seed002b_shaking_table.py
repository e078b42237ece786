r"""seed002b-shaking-table — internal-force suppression on the redundant HPM-2AR table.

Seed 002, Section III.C (Fig. 6), in simulation (plant, imperfections, reference,
tuning procedure and metrics: :mod:`experiments._seed002b_common`): a 60 mm, 2 Hz
heave sinusoid at 28 MPa supply with ``F_rd = 0``, four controllers:

- ``position-only``: the paper's task-space PI position loop with acceleration
  feedback (eqs. 9-10) and no internal-force loop
  (:func:`optctl.laws.shaking_table.build_hybrid_law` with ``k_fP = k_fI = 0``).
- ``internal-force-pi``: the paper's hybrid scheme, the same position loop plus the
  internal-force PI loop on :math:`E^T f` (eq. 11).
- ``cascade-qp``: the toolkit's force-based scheme: task-space computed-wrench PID ->
  QP allocation (DAQP, internal-force penalty, force bounds) -> seed-001 force
  inner loop per actuator (:class:`optctl.laws.shaking_table.CascadeQPController`).
  Under ``--backend c`` it runs instead as the same controller in one
  :class:`~optctl.protocol.CasadiLaw` step (:mod:`optctl.laws.cascade_qp_law`: the
  controller's CasADi parts around the exact closed-form allocation QP of
  :mod:`optctl.codegen.alloc_law`, codegen target ``cascade_qp8``), so the generated
  C closes the loop; :attr:`ShakingTable.cascade_qp_form` selects this (default
  ``"auto"``; the default-backend numbers are the Python controller's). The two forms
  solve the same QP (forces within 2e-10 N on the recorded loops of
  ``tests/test_cascade_qp_law.py``) except on unreachable demands (none here:
  ``qp_fallback_fraction = 0``), where the fallbacks differ; the law form reports no
  ``qp_solve_us_median`` (a graph cannot time itself: ``optctl bench codegen``).
- ``mpc-alloc``: the allocation-aware MPC (issue 8, formulation 5): one OSQP QP plans
  the motion and the 8 actuator forces (J^T f dynamics, internal force priced in the
  cost, force bounds hard) -> the same seed-001 force inner loop
  (:class:`optctl.laws.mpc_alloc.MPCAllocController`; analytic weights, the target
  bandwidth searched by the common procedure). Extra metrics ``qp_solve_us_median``
  and ``step_us_median`` (Python, this machine).

Robustness rows ``<controller> (plant k)``: the same tuned controllers (gains not
retuned) on other draws of the imperfections (mismatch seeds in ``ROBUST_PLANTS``),
metrics only.

Null-bias distribution rows ``<controller> (null bias, median of K)`` (issue 15, 002b:
the baseline's internal force over several null-bias draws, not one chosen draw;
:meth:`ShakingTable.null_bias_distribution`): the plant of draw ``k = 0 .. K-1``
(``K = null_bias_draws``, default 10) is the experiment plant with only its eight
valve null biases redrawn, :math:`b = 0.002\, z`, :math:`z \sim N(0, I_8)` from
``default_rng([0, NULL_BIAS_STREAM, k])``; the flow-gain, bandwidth and friction
spreads and the geometric error stay at the mismatch-seed-0 draw. Why this and not
the whole mismatch seed: the null bias is the imperfection whose level was chosen
(see below) and the one the issue questions; holding the others isolates its
effect, and the whole-mismatch draws are already the robustness rows (mismatch
seeds 1, 2). Every controller keeps its recorded tuned gains (not retuned per
draw), noise seed = the reported seed. Each row's metrics are the medians over the
draws plus ``peak_internal_cut_x`` / ``rms_internal_cut_x`` = position-only median /
this controller's median and ``draws_diverged`` (a diverged draw counts as +inf);
its note (in ``report.md``) gives min / 5 % / median / 95 % / max; ``settings.json``
``null_bias_distribution`` holds every draw (biases, metrics), the per-controller
distributions, the cut on the median and per draw, and where the experiment's own
draw sits. All four controllers are in these rows by default
(``distribution_controllers`` selects; ``mpc-alloc``'s OSQP step from Python now
measures 0.9 ms per control step here, not the ~25 ms quoted below for the lab8
tuning).

Measured (noise seed 0, 6 s, 10 draws, ~40 s for the 40 extra runs on this loaded
2-core machine; gains of the recorded procedure, seed 0, ``tune(0)``: position-only
kP 20, kI 7, k_af 0.0015; internal-force-pi + k_fP 0.7, k_fI 44.8; cascade-qp kp
8960, kd 112, ki 15.6, ki_force 336; mpc-alloc omega_c 210 rad/s, W_internal
1.87e-8 (19 evaluations, 54 s); none diverged; the whole ``optctl run
seed002b-shaking-table``, tuning included, took 2 min 22 s and gives these numbers):

- position-only: peak internal min 3.59 / p5 4.13 / median 9.19 / p95 32.3 / max
  35.1 MPa; RMS internal median 6.15 MPa (2.29 .. 23.8).
- internal-force-pi: peak 0.218 / 0.218 / 0.220 / 0.220 / 0.220 MPa; RMS median
  0.081 MPa; cut on the median x41.8 (peak), x76.0 (RMS).
- cascade-qp: peak 0.545 / 0.546 / 0.586 / 0.637 / 0.643 MPa; RMS median 0.253 MPa;
  cut on the median x15.7 (peak), x24.3 (RMS).
- mpc-alloc: peak 0.450 / 0.452 / 0.481 / 0.527 / 0.528 MPa; RMS median 0.197 MPa;
  cut on the median x19.1 (peak), x31.2 (RMS).

With 40 draws (139 s): position-only median 9.36 MPa (p5 4.21, p95 21.1, max 35.1),
internal-force-pi 0.220 (x42.6), cascade-qp 0.567 (x16.5), mpc-alloc 0.472 (x19.8).
The done-when "cut >= 8x on the median" holds for all three force-controlling laws.
Per draw the cut of cascade-qp ranges x6.6 .. x60 and of mpc-alloc x7.9 .. x73
(below 8x on the mildest draws, whose baseline is ~3.6 MPa: their residual ~0.5 MPa
does not depend on the bias); internal-force-pi x16.5 .. x160. The force laws'
internal force is almost independent of the draw (over 40 draws 0.216 - 0.223,
0.537 - 0.667, 0.449 - 0.550 MPa): what remains comes from the flow-gain /
bandwidth spread and the geometric error, not from the bias. At the CI length (3 s,
10 draws, ``tests/test_seed002b.py``): x41.4, x16.0 and x19.7 on the median peak.

Imperfection levels in effect (``shaking_table`` has no ``[imperfections]``
section, so none of issue 15 §1's hardware imperfections — DAC quantisation, spool
lap, hysteresis, Stribeck friction, supply dynamics, sensor offsets, computation
delay — is on): :data:`MISMATCH` (null bias sd 0.002 of full command, flow-gain
spread 5 %, valve-bandwidth spread 10 %, bulk modulus x0.85, friction x1.3 +- 20 %,
leakage x2, payload x1.1), geometric error 2 mm sd per joint coordinate, sensor
noise and quantisation of the rig file.

Calibration, and where the result still disagrees with the paper: the one
calibrated level is the null bias, 0.002 (0.2 % of full command; inside the < 2 %
servo-valve figure, below the 1 % that ``zju6dof.toml`` states as representative),
chosen so that position-only on mismatch seed 0 gives the paper's 3.5 MPa order
(3.81 MPa peak here). Measured now, that choice does not do what it was meant to:
with *no* null bias the seed-0 plant's position-only peak is already 3.78 MPa (the
geometric error and the actuator spreads; internal-force-pi 0.221, cascade-qp 0.537
MPa), so the seed-0 bias adds almost nothing (it projects weakly on the null space)
and the seed-0 draw is the second lowest of 10 and of 40 (only draw 3, 3.59 MPa, is
below). The median baseline over the draws is 9.2 - 9.4 MPa, ~2.7x the paper's 3.5
MPa; the worst draws pass the 28 MPa supply in this null-space measure (35 MPa: a
combination of 4 cylinders' pressures, each below 28 MPa). Median over the same 10
draws against the bias level (6 s, peak internal force, position-only /
internal-force-pi / cascade-qp, then their cuts; mpc-alloc not run for this; script
run outside the experiment with ``NullBiasPlant(..., null_bias_draw(k, 8, sd))``):
sd 0: 3.78 / 0.221 / 0.537 MPa (x17.1, x7.0); sd
0.00076: 4.82 / 0.220 / 0.557 (x21.9, x8.7); sd 0.001: 5.66 / 0.219 / 0.563 (x25.8,
x10.1); sd 0.002: 9.19 / 0.220 / 0.586 (x41.8, x15.7). So the median cut grows with
the bias level (the force loops' residual does not): cascade-qp's >= 8x holds at sd
0.00076 (x8.7) and above, not without bias (x7.0); the paper's 3.5 MPa baseline is
not reached on the median at any bias level on this plant (its floor is ~3.8 MPa
without bias). The paper's cut (3.5 -> < 0.4 MPa, >= 8.75x) is matched by
internal-force-pi at every level; the residual of cascade-qp (0.54 - 0.67 MPa) and
of mpc-alloc (0.45 - 0.55 MPa) stays above the paper's 0.4 MPa. Peak thrust /
tension of the vertical actuators (seed-0 plant): position-only 7.79 / 2.23 MPa, internal-force-pi
6.45 / 1.27 MPa (paper 5.5 -> 4.4 and 0.8 -> 0.4 MPa): the direction agrees, the
levels are higher.

The null-bias draw cannot be expressed as an ``optctl sweep --vary`` of the rig: the
bias is a :class:`~optctl.sim.hydraulic_platform.MismatchSpec` draw in the code, not
a rig-file key (``shaking_table`` has no ``[imperfections]`` section), and a campaign
varies one scalar per key, not a per-valve draw. A bigger distribution is
``run(..., null_bias_draws=N)`` (or :meth:`ShakingTable.null_bias_distribution`).
A campaign does vary the rig's own values for this experiment (e.g.
``optctl sweep seed002b-shaking-table --vary body.m_payload_kg=+0..400 --gains
FILE``): :func:`~experiments._seed002b_common.make_plant` builds ``rig.plant(...)``,
so a sample's values reach the main and robustness rows (before 2026-12-24 it built
the plant from ``rig.platform()``, the nominal values, and such a campaign varied
only the noise seed); the null-bias distribution rows of each sample stay on the
nominal rig's values (their plant is built from ``rig.platform()``). Checked: 2
samples, 1.5 s, payload 908 / 1023 kg: position-only peak thrust 8.17 / 8.60 MPa,
the distribution rows identical in both.

Paper (hardware): redundant-DOF force 3.5 MPa -> below 0.4 MPa; vertical actuators'
peak thrust 5.5 -> 4.4 MPa, tension 0.8 -> 0.4 MPa; null-bias offsets removed.

On a user's 8-leg rig (``optctl run seed002b-shaking-table --rig FILE``): plant,
rig-relative heave and per-rig tuning (cached by rig content hash) as documented in
:mod:`experiments._seed002b_common`; ``settings.json`` records the gains, their source
(``tuned`` / ``cache``) and the rig. Tuning budget: the full procedure is four
coordinate searches of up to ~50 evaluations, each two closed loops of ``TUNE_S``
(nominal and gain-margin run); ``mpc-alloc`` runs in Python at ~25 ms per step here,
so on a new rig it dominates (lab8, this machine with its 2 cores shared by other
jobs: 379 s for 4 evaluations). Measured on lab8 with ``tune_budget=4`` (6 s, seed 0):
21 min in all, internal force 3.2 MPa (position-only) -> 0.64 (internal-force-pi) ->
0.50 MPa (mpc-alloc), none diverged; ``cascade-qp`` kept a gain set whose gain-margin
run diverges (4 evaluations do not find a robust one) and tracks poorly there.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from optctl.experiments._rig import check_rig, gains_for, reference_scale, rig_record
from optctl.experiments._seed002b_common import (
    CASCADE_START, DT, FORCE_START, HEAVE, MISMATCH, JOINT_ERROR_M, MPC_ALLOC_START, NULL_BIAS_DRAWS, NULL_BIAS_STREAM,
    POSITION_START, ROBUST_PLANTS, STAGES, TUNE_S, cascade_params, distribution, hybrid_gains_params,
    internal_force_MPa, make_plant, null_bias_draw, null_bias_plant, plot_forces, reference, table_metrics, tune,
)
from optctl.laws.mpc_alloc import MPCAllocController
from optctl.laws.shaking_table import CascadeQPController, build_hybrid_law
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate

__all__ = ["EXPERIMENT", "ShakingTable", "CONTROLLERS", "DISTRIBUTION_CONTROLLERS", "BASELINE"]

CONTROLLERS = ("position-only", "internal-force-pi", "cascade-qp", "mpc-alloc")
#: Controllers of the null-bias distribution rows by default: all four (``mpc-alloc``
#: runs its OSQP step from Python, measured 0.9 ms per control step on this machine,
#: 2026-12-24: its 10 draws x 6 s take ~30 s).
DISTRIBUTION_CONTROLLERS = CONTROLLERS
BASELINE = "position-only"
DIST_METRICS = ("peak_internal_MPa", "rms_internal_MPa", "peak_thrust_MPa", "peak_tension_MPa", "max_task_mm",
                "rmse_task_mm")


class ShakingTable(Experiment):
    name = "seed002b-shaking-table"
    description = ("HPM-2AR 8-actuator shaking table, 60 mm 2 Hz heave: position-only vs the paper's "
                   "internal-force PI loop vs cascade + QP allocation vs allocation-aware MPC (seed 002 b, Fig. 6)")
    default_duration_s = 6.0
    ci_duration_s = 3.0
    #: How ``cascade-qp`` runs: ``"auto"`` = the one-step CasadiLaw form
    #: (:func:`optctl.laws.cascade_qp_law.cascade_qp_law_from_controller`) under the
    #: ``c`` backend (the generated C package closes the loop) and
    #: :class:`CascadeQPController` (DAQP from Python) otherwise; ``"law"`` = always the
    #: CasadiLaw form; ``"controller"`` = always the Python controller.
    cascade_qp_form: str = "auto"
    rig_legs = 8
    min_duration_s = 1.2  # the 1 s fade-in plus a few samples
    #: Null-bias draws of the distribution rows (:meth:`null_bias_distribution`); a
    #: ``module:factory`` returning ``ShakingTable`` with a larger value, or
    #: ``run(..., null_bias_draws=N)``, gives a bigger distribution.
    null_bias_draws: int = NULL_BIAS_DRAWS

    def tuned_on_rig(self, rig, seed: int, progress: Progress, scale, retune: bool = False,
                     tune_budget: int | None = None, tune_s: float = TUNE_S,
                     which: tuple[str, ...] = CONTROLLERS) -> dict:
        """``{controller: {"gains", "source", ...}}`` on ``rig`` by the recorded procedure,
        each cached by rig content hash (:func:`experiments._rig.gains_for`)."""
        starts = {"position-only": POSITION_START, "internal-force-pi": FORCE_START, "cascade-qp": CASCADE_START,
                  "mpc-alloc": MPC_ALLOC_START}
        out: dict = {}
        pos = None
        order = [c for c in CONTROLLERS if c in which or (c == "position-only" and "internal-force-pi" in which)]
        for name in order:
            procedure = {"x0": starts[name], "stages": STAGES, "tune_s": tune_s, "noise_seed": seed + 1000,
                         "max_evaluations": tune_budget, "mismatch": MISMATCH.__dict__, "joint_error_m": JOINT_ERROR_M,
                         "heave": [HEAVE.A * scale.translation, HEAVE.f]}
            fixed = None
            if name == "internal-force-pi":
                procedure["position_gains"] = pos
                fixed = pos
            expected = list(starts[name]) + (list(pos) if name == "internal-force-pi" else [])
            cg = gains_for(
                self.name, name, rig, "shaking_table", retune=retune, package=None, procedure=procedure,
                tune=lambda on_eval, name=name, fixed=fixed: tune(
                    seed, which=(name,), rig=rig, scale=scale, tune_s=tune_s, max_evaluations=tune_budget,
                    on_evaluation=on_eval, position_gains=fixed)[name],
                expected=expected, progress=progress)
            if name == "position-only":
                pos = dict(cg.gains)
            out[name] = cg.to_dict()
        return out

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False,
            tune_budget: int | None = None, controllers: tuple[str, ...] | None = None,
            robustness: bool = True, null_bias_draws: int | None = None,
            distribution_controllers: tuple[str, ...] = DISTRIBUTION_CONTROLLERS) -> ExperimentResult:
        """Run every controller on ``rig`` (``None``: the built-in ``shaking_table``).

        ``retune``: re-run the tuning procedure even where a cached result exists;
        ``tune_budget``: at most that many distinct evaluations per search;
        ``controllers``: a subset of :data:`CONTROLLERS` (on a user's rig only the
        needed searches run); ``robustness``: also the rows on the other plant draws
        (the other mismatch seeds and, by default, the null-bias draws);
        ``null_bias_draws``: number of null-bias draws of the distribution rows
        (``None``: :attr:`null_bias_draws` with ``robustness``, none without; 0: none),
        run for the chosen controllers among ``distribution_controllers``
        (:meth:`null_bias_distribution`).
        """
        chosen = tuple(CONTROLLERS if controllers is None else controllers)
        unknown = [c for c in chosen if c not in CONTROLLERS]
        if unknown:
            from optctl.exceptions import ExperimentError

            raise ExperimentError(f"{self.name}: unknown controllers {unknown}; choose from {list(CONTROLLERS)}")
        check_rig(self.name, self.rig_legs, rig)
        plant = make_plant(rig=rig)
        design = plant.design
        dt = plant.dt_s
        scale = reference_scale(rig, "shaking_table", design)
        if rig is None and not retune and tune_budget is None:
            progress.start("tuning (recorded coordinate search)")
            tuned = tune(seed, say=progress.start)
            progress.done()
        else:
            from optctl.rig import Rig

            tuned = self.tuned_on_rig(rig if rig is not None else Rig.builtin("shaking_table"), seed, progress,
                                      scale, retune, tune_budget, min(TUNE_S, float(duration_s)), which=chosen)
        law = build_hybrid_law(design, dt).compiled()
        E_ref = law.E_ref
        cqp_law = self._cascade_qp_law(design)
        runs = []
        # the experiment's plant (mismatch seed 0), then the same tuned controllers on other
        # imperfection draws (robustness check; the gains are not retuned for them)
        for ms in (0,) + (tuple(ROBUST_PLANTS) if robustness else ()):
            pl = plant if ms == 0 else make_plant(mismatch_seed=ms, rig=rig)
            _, X_ref, r = reference(pl, duration_s, scale=scale)
            for name in chosen:
                g = tuned[name]["gains"]
                label = name if ms == 0 else f"{name} (plant {ms})"
                progress.start(label)
                if name == "mpc-alloc":
                    ctrl = MPCAllocController(design, dt, weights=g)
                    tr = simulate(pl, ctrl, r, seed=seed, fused=False, progress=progress.update)
                elif name == "cascade-qp":
                    ctrl = CascadeQPController(design, dt)
                    tr = simulate(pl, ctrl if cqp_law is None else cqp_law, r, seed=seed,
                                  params=cascade_params(ctrl, g), fused=False, progress=progress.update)
                else:
                    tr = simulate(pl, law, r, seed=seed, params=hybrid_gains_params(design.n, g),
                                  progress=progress.update)
                progress.done()
                runs.append(self._run(label, design, E_ref, tr, X_ref, series=ms == 0))
        K = (self.null_bias_draws if robustness else 0) if null_bias_draws is None else int(null_bias_draws)
        dist_names = tuple(c for c in chosen if c in distribution_controllers)
        dist = None
        if K > 0 and dist_names:
            dist = self.null_bias_distribution(K, tuned, dist_names, duration_s, seed, progress, rig=rig,
                                               scale=scale, chosen_draw=runs)
            runs += dist.pop("rows")
        extra = {
            "tuning": tuned,
            "gains": {k: tuned[k]["gains"] for k in chosen},
            "mismatch": plant.mismatch_report,
            "imperfections": {"MismatchSpec": MISMATCH.__dict__, "joint_error_m": JOINT_ERROR_M,
                              "mismatch_seed": 0},
            "reference": {"axis": "z", "amplitude_m": HEAVE.A if scale.identity else HEAVE.A * scale.translation,
                          "freq_hz": HEAVE.f, "F_rd_N": [0.0] * (design.n - 6), "rig_scale": scale.to_dict()},
            "rig": rig_record(rig, "shaking_table"),
            "paper": {"peak_internal_MPa": [3.5, 0.4], "peak_thrust_MPa": [5.5, 4.4], "peak_tension_MPa": [0.8, 0.4]},
            "cascade_qp_form": "python controller (DAQP)" if cqp_law is None
            else "CasadiLaw cascade_qp8 (closed-form QP)",
        }
        if dist is not None:
            extra["null_bias_distribution"] = dist
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def null_bias_distribution(self, draws: int, tuned: dict, names: tuple[str, ...], duration_s: float, seed: int,
                               progress: Progress, rig=None, scale=None, chosen_draw=None) -> dict:
        r"""The controllers over ``draws`` null-bias draws, gains not retuned.

        Draw ``k`` (``k = 0 .. draws-1``) is the experiment plant with its eight valve
        null biases replaced by :func:`experiments._seed002b_common.null_bias_draw`
        ``k`` (:math:`b = 0.002\, z`, :math:`z \sim N(0, I_8)`, stream
        ``[0, NULL_BIAS_STREAM, k]``); every other imperfection stays at the
        mismatch-seed-0 draw (:class:`~experiments._seed002b_common.NullBiasPlant`).
        Each controller runs with its recorded tuned gains (``tuned``), the reported
        noise seed, the experiment's reference and duration.

        Returns
        -------
        dict
            ``"draws"``: per draw ``{"draw", "u_bias", "controllers": {name: metrics +
            diverged}}``; ``"summary"``: per controller ``{metric: distribution}``
            (:func:`~experiments._seed002b_common.distribution`: median, min, max, 5/95 %
            percentiles, mean over the draws; a diverged draw counts as +inf, so it
            moves the median the wrong way, and ``draws_diverged`` counts it);
            ``"cut_on_median"``: per controller ``baseline median / controller median``
            of the peak and RMS internal force; ``"chosen_draw"``: where the experiment
            plant's own draw (mismatch seed 0) sits among the baseline's draws; ``"rows"``:
            one :class:`ControllerRun` per controller, ``"<name> (null bias, median of
            K)"``, for the table (removed by :meth:`run`).
        """
        plant0 = make_plant(rig=rig)
        design = plant0.design
        dt = plant0.dt_s
        law = build_hybrid_law(design, dt).compiled()
        E_ref = law.E_ref
        per_draw = []
        for k in range(int(draws)):
            pl = null_bias_plant(k, rig=rig)
            _, X_ref, r = reference(pl, duration_s, scale=scale)
            row = {"draw": k, "u_bias": pl.u_bias.tolist(), "controllers": {}}
            for name in names:
                g = tuned[name]["gains"]
                progress.start(f"{name} (null-bias draw {k})")
                if name == "mpc-alloc":
                    tr = simulate(pl, MPCAllocController(design, dt, weights=g), r, seed=seed, fused=False,
                                  progress=progress.update)
                elif name == "cascade-qp":
                    ctrl = CascadeQPController(design, dt)
                    tr = simulate(pl, ctrl, r, seed=seed, params=cascade_params(ctrl, g), fused=False,
                                  progress=progress.update)
                else:
                    tr = simulate(pl, law, r, seed=seed, params=hybrid_gains_params(design.n, g),
                                  progress=progress.update)
                progress.done()
                m = table_metrics(design, E_ref, tr, X_ref)
                row["controllers"][name] = {**m, "diverged": bool(tr.diverged),
                                            "message": tr.message if tr.diverged else ""}
            per_draw.append(row)

        def values(name, key):
            return [math.inf if d["controllers"][name]["diverged"] else d["controllers"][name].get(key, math.nan)
                    for d in per_draw]

        summary = {}
        for name in names:
            summary[name] = {key: distribution(values(name, key)) for key in DIST_METRICS}
            summary[name]["draws_diverged"] = int(sum(d["controllers"][name]["diverged"] for d in per_draw))
        cut = {}
        base = BASELINE if BASELINE in names else None
        if base is not None:
            for name in names:
                cut[name] = {}
                for key in ("peak_internal_MPa", "rms_internal_MPa"):
                    b, c = summary[base][key]["median"], summary[name][key]["median"]
                    per = [bv / cv for bv, cv in zip(values(base, key), values(name, key))
                           if np.isfinite(bv) and np.isfinite(cv) and cv > 0]
                    cut[name][key] = {"on_median": float(b / c) if np.isfinite(c) and c > 0 else 0.0,
                                      "per_draw": distribution(per)}
        chosen = None
        if base is not None and chosen_draw:
            own = [r for r in chosen_draw if r.name == base]
            if own:
                v = own[0].metrics["peak_internal_MPa"]
                bv = np.asarray(values(base, "peak_internal_MPa"))
                chosen = {"peak_internal_MPa": v, "draws_below": int(np.sum(bv < v)), "draws": int(bv.size)}
        rows = []
        K = len(per_draw)
        for name in names:
            sm = summary[name]
            met = {key: sm[key]["median"] for key in DIST_METRICS}
            met["draws_diverged"] = float(sm["draws_diverged"])
            if name in cut:
                met["peak_internal_cut_x"] = cut[name]["peak_internal_MPa"]["on_median"]
                met["rms_internal_cut_x"] = cut[name]["rms_internal_MPa"]["on_median"]
            pk, rm = sm["peak_internal_MPa"], sm["rms_internal_MPa"]
            note = (f"{K} null-bias draws (sd {MISMATCH.null_bias_sd:g}, other imperfections at mismatch seed 0, "
                    f"gains not retuned): peak internal min {pk['min']:.3g} / p5 {pk['p5']:.3g} / median "
                    f"{pk['median']:.3g} / p95 {pk['p95']:.3g} / max {pk['max']:.3g} MPa; RMS internal min "
                    f"{rm['min']:.3g} / median {rm['median']:.3g} / max {rm['max']:.3g} MPa")
            if name in cut and name != base:
                note += (f"; {base}/{name} on the median: peak x{met['peak_internal_cut_x']:.3g}, RMS "
                         f"x{met['rms_internal_cut_x']:.3g} (per draw peak x{cut[name]['peak_internal_MPa']['per_draw'].get('min', math.nan):.3g}"
                         f" .. x{cut[name]['peak_internal_MPa']['per_draw'].get('max', math.nan):.3g})")
            rows.append(ControllerRun(f"{name} (null bias, median of {K})", met, False, note))
        out = _json_safe({"draws": per_draw, "summary": summary, "cut_on_median": cut, "chosen_draw": chosen,
                          "null_bias_sd": MISMATCH.null_bias_sd, "stream": [0, NULL_BIAS_STREAM, "k"],
                          "controllers": list(names), "not_in_distribution": [c for c in CONTROLLERS if c not in names],
                          "gains": {n: tuned[n]["gains"] for n in names}})
        out["rows"] = rows
        return out

    def _cascade_qp_law(self, design):
        """The CasadiLaw form of ``cascade-qp`` when :attr:`cascade_qp_form` asks for it, else None."""
        from optctl.sim.loop import CONTROLLER_BACKEND

        form = self.cascade_qp_form
        if form not in ("auto", "law", "controller"):
            raise ValueError(f"cascade_qp_form must be 'auto', 'law' or 'controller', got {form!r}")
        if form == "controller" or (form == "auto" and CONTROLLER_BACKEND.get() != "c"):
            return None
        from optctl.laws.cascade_qp_law import cascade_qp_law_from_controller

        # named as the registry target: the C package (and its test trajectory) is shared
        return cascade_qp_law_from_controller(CascadeQPController(design, DT, compiled=False), "cascade_qp8")

    @staticmethod
    def _run(name, design, E_ref, tr, X_ref, series: bool = True) -> ControllerRun:
        metrics = table_metrics(design, E_ref, tr, X_ref)
        if name.startswith("cascade-qp") and np.any(tr.diag[:, -2] != 0):  # the law form does not time its QP
            metrics["qp_solve_us_median"] = float(np.median(tr.diag[:, -2]))
        if name.startswith("cascade-qp"):
            metrics["qp_fallback_fraction"] = float(np.mean(tr.diag[:, -3] != 0))
        if name.startswith("mpc-alloc"):  # diag [f_star, F_r, qp_status, qp_iter, qp_us, step_us, fk_res]
            metrics["qp_solve_us_median"] = float(np.median(tr.diag[:, -3]))
            metrics["step_us_median"] = float(np.median(tr.diag[:, -2]))
            metrics["qp_iters_median"] = float(np.median(tr.diag[:, -4]))
            metrics["qp_not_solved_fraction"] = float(np.mean(tr.diag[:, -5] != 0))
            metrics["f_star_max_abs_N"] = float(np.abs(tr.diag[:, :design.n]).max())
        Fr = internal_force_MPa(design, E_ref, tr.truth["X"], tr.truth["Fp"])
        data = {"t_s": tr.t_s, "X_true": tr.truth["X"], "X_ref": X_ref[: tr.n],
                "Fp_MPa": tr.truth["Fp"] / design.cylinder.A1_m2 / 1e6,
                  "Fr_MPa": Fr, "u": tr.u}
        A = design.cylinder.A1_m2
        units = {"t_s": "s", "X_true": "m, rad", "X_ref": "m, rad", "Fp_MPa": f"MPa (net fluid force / {A:g} m^2)",
                 "Fr_MPa": f"MPa (E^T f / {A:g} m^2)", "u": "1 (normalised valve)"}
        if not series:  # robustness rows: metrics only
            return ControllerRun(name, metrics, tr.diverged, tr.message)
        return ControllerRun(name, metrics, tr.diverged, tr.message, data, units)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        paths = [plot_forces(result, out_dir, "fig6_forces.png",
                             "Vertical actuator forces and redundant-DOF (internal) forces (cf. paper Fig. 6)",
                             names=CONTROLLERS)]
        fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        for r in result.runs:
            if r.name not in CONTROLLERS:
                continue
            s = r.series
            ax[0].plot(s["t_s"], 1e3 * (s["X_true"][:, 2] - s["X_ref"][:, 2]), lw=0.8, label=r.name)
            ax[1].plot(s["t_s"], 1e3 * np.linalg.norm(s["X_true"][:, :2] - s["X_ref"][:, :2], axis=1), lw=0.8, label=r.name)
        ax[0].set_ylabel("z error [mm]")
        ax[1].set_ylabel("|xy error| [mm]")
        ax[1].set_xlabel("t [s]")
        for a in ax:
            a.grid(True)
            a.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        p = out_dir / "tracking.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        return paths + [p]


def _json_safe(v):
    """``v`` with every non-finite float replaced by ``None`` (``settings.json`` is strict JSON)."""
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)) and not np.isfinite(v):
        return None
    return v


EXPERIMENT = ShakingTable()
