"""seed002b-shaking-table — internal-force suppression on the redundant HPM-2AR table.

Seed 002, Section III.C (Fig. 6), in simulation (plant, imperfections, reference,
tuning procedure and metrics: :mod:`experiments._seed002b_common`): a 60 mm, 2 Hz
heave sinusoid at 28 MPa supply with ``F_rd = 0``, three controllers:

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

from pathlib import Path

import numpy as np

from optctl.experiments._rig import check_rig, gains_for, reference_scale, rig_record
from optctl.experiments._seed002b_common import (
    CASCADE_START, DT, FORCE_START, HEAVE, MISMATCH, JOINT_ERROR_M, MPC_ALLOC_START, POSITION_START, ROBUST_PLANTS,
    STAGES, TUNE_S, cascade_params, hybrid_gains_params, internal_force_MPa, make_plant, plot_forces, reference,
    table_metrics, tune,
)
from optctl.laws.mpc_alloc import MPCAllocController
from optctl.laws.shaking_table import CascadeQPController, build_hybrid_law
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate

__all__ = ["EXPERIMENT", "ShakingTable", "CONTROLLERS"]

CONTROLLERS = ("position-only", "internal-force-pi", "cascade-qp", "mpc-alloc")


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
            robustness: bool = True) -> ExperimentResult:
        """Run every controller on ``rig`` (``None``: the built-in ``shaking_table``).

        ``retune``: re-run the tuning procedure even where a cached result exists;
        ``tune_budget``: at most that many distinct evaluations per search;
        ``controllers``: a subset of :data:`CONTROLLERS` (on a user's rig only the
        needed searches run); ``robustness``: also the rows on the other plant draws.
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
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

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


EXPERIMENT = ShakingTable()
