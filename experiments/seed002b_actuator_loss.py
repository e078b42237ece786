r"""seed002b-actuator-loss — one horizontal actuator fails; cascade-qp with vs without reallocation.

The plant, imperfections, reference and tuned ``cascade-qp`` gains of
``seed002b-shaking-table`` (:mod:`experiments._seed002b_common`; the gains come from
the same recorded tuning procedure, on the healthy plant). At t = 2 s actuator 5 (the
first of the x pair, horizontal) fails: its valve sticks closed and a bypass
cross-connects its chambers, so it carries ~zero force
(:class:`~experiments._seed002b_common.FailingPlant`). 10 ms later the health mask in
the reference (a supervisor's valve-monitor signal) marks it failed.

- ``cascade-qp-realloc``: the allocator drops actuator 5 (its bounds go to zero) and
  redistributes the wrench over the seven healthy actuators (J restricted to them
  keeps rank 6).
- ``cascade-qp-norealloc``: the same controller ignoring the health mask: the QP keeps
  assigning part of the x force and yaw moment to the dead actuator.

Metrics: true position / orientation tracking error before (1 s <= t < 2 s) and after
(2 s <= t) the failure, the failed actuator's force, QP time. ``peak_internal_after_MPa``
is measured in the *eight*-actuator null-space basis like the other experiment; with
an actuator out, a wrench-exact seven-actuator allocation necessarily has a component
there (the seven-actuator system has one redundant DOF left), so a larger value with
reallocation is expected and not a defect.

On a user's 8-leg rig (``optctl run seed002b-actuator-loss --rig FILE``): the rig's
plant with the same failure of actuator 5 (taken as horizontal, as on
``shaking_table``), the rig-relative heave, and the ``cascade-qp`` gains of
``seed002b-shaking-table``'s procedure on that rig (tuned once, cached by rig content
hash and shared with that experiment's cache entry when the procedure is the same).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from optctl.experiments._rig import check_rig, reference_scale, rig_record
from optctl.experiments._seed002b_common import (
    DETECT_DELAY_S, FAIL_LEG, FAIL_T_S, RAMP_S, TUNE_S, cascade_params, make_plant, reference,
    table_metrics, tune,
)
from optctl.laws.shaking_table import CascadeQPController, home_null_basis
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate
from optctl.sim.loop import CONTROLLER_BACKEND

__all__ = ["EXPERIMENT", "ActuatorLoss", "CONTROLLERS"]


def _c_form(ctrl, plant, r, w, params, seed):
    """Under ``--backend c``: the controller as one CasadiLaw (closed-form QP,
    :func:`optctl.laws.cascade_qp_law.cascade_qp_law_from_controller`) loaded as its
    generated C package, whose replay data are the law's own first 0.2 s here."""
    from optctl.codegen.package import sanitize_prefix
    from optctl.codegen.sil import sil_controller
    from optctl.laws.cascade_qp_law import cascade_qp_law_from_controller
    law = cascade_qp_law_from_controller(ctrl, sanitize_prefix(f"cascade_qp8_{ctrl.name}"))
    k = min(len(r), int(round(0.2 / plant.dt_s)))
    tok = CONTROLLER_BACKEND.set("casadi")
    try:
        tr = simulate(plant, law, r[:k], w=w[:k], seed=seed, params=params, fused=False)
    finally:
        CONTROLLER_BACKEND.reset(tok)
    return sil_controller(law, trajectory=(tr.y, r[:k]))

CONTROLLERS = {"cascade-qp-realloc": True, "cascade-qp-norealloc": False}


class ActuatorLoss(Experiment):
    name = "seed002b-actuator-loss"
    description = ("HPM-2AR shaking table, 60 mm 2 Hz heave; horizontal actuator 5 fails at t = 2 s: "
                   "cascade-qp with vs without QP reallocation")
    default_duration_s = 6.0
    ci_duration_s = 4.0
    min_duration_s = FAIL_T_S + 0.3  # the after-failure metrics start 0.1 s after the failure

    rig_legs = 8

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False,
            tune_budget: int | None = None) -> ExperimentResult:
        """Run both variants on ``rig`` (``None``: ``shaking_table``); ``retune`` and
        ``tune_budget`` as in ``seed002b-shaking-table``."""
        check_rig(self.name, self.rig_legs, rig)
        plant = make_plant(failing=True, rig=rig)
        design = plant.design
        dt = plant.dt_s
        scale = reference_scale(rig, "shaking_table", design)
        if rig is None and not retune and tune_budget is None:
            progress.start("tuning (recorded coordinate search, healthy plant)")
            tuned = tune(seed, say=progress.start, which=("cascade-qp",))
            progress.done()
        else:
            from optctl.experiments.seed002b_shaking_table import EXPERIMENT as TABLE
            from optctl.rig import Rig

            rec = TABLE.tuned_on_rig(rig if rig is not None else Rig.builtin("shaking_table"), seed, progress, scale,
                                     retune, tune_budget, min(TUNE_S, float(duration_s)), which=("cascade-qp",))
            tuned = {**rec, "procedure": rec["cascade-qp"].get("tuning", {}).get("procedure", "")}
        g = tuned["cascade-qp"]["gains"]
        E_ref = home_null_basis(design)
        t, X_ref, r = reference(plant, duration_s, fail_at_s=FAIL_T_S, scale=scale)
        w = np.zeros((len(t), 7))
        w[t >= FAIL_T_S, 6] = 1.0  # failure schedule (exogenous)
        runs = []
        for name, realloc in CONTROLLERS.items():
            progress.start(name)
            ctrl = CascadeQPController(design, dt, reallocate=realloc, name=name)
            params = cascade_params(ctrl, g)
            if CONTROLLER_BACKEND.get() == "c":
                ctrl = _c_form(ctrl, plant, r, w, params, seed)
            tr = simulate(plant, ctrl, r, w=w, seed=seed, params=params, fused=False,
                          progress=progress.update)
            progress.done()
            before = table_metrics(design, E_ref, tr, X_ref, RAMP_S, FAIL_T_S)
            after = table_metrics(design, E_ref, tr, X_ref, FAIL_T_S)
            metrics = {
                "rmse_task_before_mm": before.get("rmse_task_mm", float("nan")),
                "max_task_before_mm": before.get("max_task_mm", float("nan")),
                "rmse_task_after_mm": after.get("rmse_task_mm", float("nan")),
                "max_task_after_mm": after.get("max_task_mm", float("nan")),
                "max_rot_before_mrad": before.get("max_rot_mrad", float("nan")),
                "max_rot_after_mrad": after.get("max_rot_mrad", float("nan")),
                "peak_internal_after_MPa": after.get("peak_internal_MPa", float("nan")),
                "peak_failed_force_after_N": float(np.abs(tr.truth["Fp"][tr.t_s >= FAIL_T_S + 0.1, FAIL_LEG]).max())
                if tr.n * dt > FAIL_T_S + 0.1 else float("nan"),
                "qp_solve_us_median": float(np.median(tr.diag[:, -2])) if np.any(tr.diag[:, -2] != 0) else float("nan"),
                "qp_fallback_fraction": float(np.mean(tr.diag[:, -3] != 0)),
            }
            series = {"t_s": tr.t_s, "X_true": tr.truth["X"], "X_ref": X_ref[: tr.n],
                      "Fp_MPa": tr.truth["Fp"] / design.cylinder.A1_m2 / 1e6, "f_d_N": tr.diag[:, 6 : 6 + design.n],
                      "u": tr.u}
            units = {"t_s": "s", "X_true": "m, rad", "X_ref": "m, rad",
                     "Fp_MPa": f"MPa (force / {design.cylinder.A1_m2:g} m^2)",
                     "f_d_N": "N (allocated actuator forces)", "u": "1 (normalised valve)"}
            runs.append(ControllerRun(name, metrics, tr.diverged, tr.message, series, units))
        extra = {
            "gains": g,
            "tuning": tuned["cascade-qp"],
            "tuning_procedure": tuned["procedure"],
            "failure": {"actuator": FAIL_LEG + 1, "t_s": FAIL_T_S, "mode": "valve stuck closed + chamber bypass (zero force)",
                        "detection_delay_s": DETECT_DELAY_S},
            "mismatch": plant.mismatch_report,
            "rig": rig_record(rig, "shaking_table"),
            "rig_scale": scale.to_dict(),
        }
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for r in result.runs:
            s = r.series
            e = s["X_true"] - s["X_ref"]
            ax[0].plot(s["t_s"], 1e3 * np.linalg.norm(e[:, :3], axis=1), lw=0.8, label=r.name)
            ax[1].plot(s["t_s"], 1e3 * np.linalg.norm(e[:, 3:], axis=1), lw=0.8, label=r.name)
            ax[2].plot(s["t_s"], s["Fp_MPa"][:, 4:], lw=0.7, label=[f"{r.name} act {j + 5}" for j in range(4)])
        for a in ax:
            a.axvline(FAIL_T_S, color="k", ls="--", lw=0.8)
            a.grid(True)
            a.legend(loc="upper left", fontsize=6)
        ax[0].set_ylabel("|position error| [mm]")
        ax[1].set_ylabel("|orientation error| [mrad]")
        ax[2].set_ylabel("horizontal actuators [MPa]")
        ax[2].set_xlabel("t [s]")
        fig.tight_layout()
        p = out_dir / "actuator_loss.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        return [p]


EXPERIMENT = ActuatorLoss()
