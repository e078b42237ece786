"""pid-sine — the foundation demo: a tuned joint-space PID tracking a heave sinusoid.

Plant: the realistic 6-DOF hydraulic platform (``zju6dof``: valve dynamics, friction,
sensor noise/quantisation/low-pass, 500 Hz sample-and-hold, plant parameters
mismatched against the design file; mismatch seed 0). Reference: heave
``z = 1.540 + 0.050 sin(2 pi 0.5 t)`` m with a 1 s fade-in, other pose coordinates
held; legs referenced by inverse kinematics.

Controllers:

- ``pid``: joint-space PID with anti-windup (:func:`optctl.laws.pid.joint_pid_law`).
- ``pid-ff``: the same plus velocity feed-forward ``Kv qd_d``.

Tuning procedure (recorded in ``settings.json``), the one the seed-001 baselines use
(:func:`optctl.tuning.grid_then_coordinate`): a coarse grid over Kp x Ki, then a
coarse-to-fine coordinate search over all gains (Kp, Ki, Kd, and Kv for ``pid-ff``), on
a 4 s tuning run with noise seed ``seed + 1000`` (never the reported seed). Cost = RMS
joint error x (1 + 10 x fraction of samples with the valve command saturated); a
diverged run costs infinity.

On a user's rig (``optctl run pid-sine --rig FILE``, 6 legs; :mod:`experiments._rig`):
the plant is ``rig.plant(mismatch=True, mismatch_seed=0)``, the heave amplitude is
``0.050 m x s`` about the rig's neutral pose with the rig scale ``s`` (stroke margin
and full-opening leg speed relative to ``zju6dof``; 1 there, exactly), frequency and
fade-in unchanged; both controllers are tuned by the same procedure on a
``min(4 s, duration)`` tuning run and the gains cached by rig content hash
(``retune=True`` re-tunes; ``tune_budget`` caps each search's evaluations). Tuning
budget: the full procedure (lab6: 50 + 65 evaluations of a 4 s run); measured on lab6
on this machine (2 cores shared with other jobs): 86 s of tuning, 138 s for the whole
20 s run; cached afterwards.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from optctl.laws.pid import joint_pid_law, pid_params
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
from optctl.sim.metrics import peak, rms, settle_mask, task_errors
from optctl.sim.reference import SineAxis, joint_reference, sine_pose_trajectory
from optctl.tuning import grid_then_coordinate

from optctl.experiments._rig import check_rig, gains_for, reference_scale, rig_record, scale_axes

__all__ = ["EXPERIMENT", "PidSine"]

DT = 0.002  # [s] control period (500 Hz)
HEAVE = SineAxis(axis=2, amplitude=0.050, freq_hz=0.5)
RAMP_S = 1.0
TUNE_S = 4.0
STAGES = (((1 / 16, 1 / 4, 4.0, 16.0), 2), ((0.5, 2.0), 2), ((0.7, 1.4), 1))  # coarse -> fine
GRID = {"Kp": (5.0, 15.0, 40.0, 100.0), "Ki": (10.0, 100.0, 1000.0)}
COST_TEXT = "rms(q_d - q_true) * (1 + 10 * saturated fraction), inf if diverged; 4 s run, noise seed+1000"


class PidSine(Experiment):
    name = "pid-sine"
    description = "joint-space PID (auto-tuned) tracking a 50 mm, 0.5 Hz heave sinusoid on the 6-DOF hydraulic platform"
    default_duration_s = 20.0
    ci_duration_s = 4.0

    rig_legs = 6
    min_duration_s = 1.2  # the 1 s fade-in plus a few samples

    def reference(self, design, dt_s: float, duration_s: float, scale=None):
        """``(t, X, joint reference)`` of the heave on ``design`` (its neutral pose; the
        amplitude scaled by the rig scale ``scale``)."""
        t = np.arange(int(round(duration_s / dt_s))) * dt_s
        axes = [HEAVE] if scale is None else list(scale_axes([HEAVE], scale))
        X, Xd, Xdd = sine_pose_trajectory(design.X0, axes, t, ramp_s=RAMP_S)
        return t, X, joint_reference(design, X, Xd, Xdd)

    def _reference(self, plant: HydraulicPlatformPlant, duration_s: float, scale=None):
        return self.reference(plant.design, plant.dt_s, duration_s, scale)

    @staticmethod
    def start(with_ff: bool) -> dict[str, float]:
        """Initial gains of the search (module docstring)."""
        x0 = {"Kp": 20.0, "Ki": 10.0, "Kd": 0.05}
        if with_ff:
            # Kv: the cylinder's velocity gain inverse, A1 / (kq sqrt(dp)) ~ 1 / 0.3 [s/m]
            x0["Kv"] = 3.0
        return x0

    def _tune(self, plant, law, seed: int, with_ff: bool, tune_s: float = TUNE_S, scale=None,
              max_evaluations: int | None = None, on_evaluation=None):
        _, _, ref = self._reference(plant, tune_s, scale)
        n = plant.n

        def cost(g: dict[str, float]) -> float:
            p = pid_params(n, g["Kp"], g["Ki"], g["Kd"], g.get("Kv", 0.0))
            tr = simulate(plant, law, ref, seed=seed + 1000, params=p)
            if tr.diverged:
                return float("inf")
            # valve saturation (bang-bang limit cycles) is penalised: it wears the
            # valve and hides instability behind the command limit
            sat = float(np.mean(tr.status == 1))
            return rms(tr.ref[:, :n] - tr.truth["q"]) * (1.0 + 10.0 * sat)

        text = COST_TEXT if tune_s == TUNE_S else COST_TEXT.replace("4 s run", f"{tune_s:g} s run")
        return grid_then_coordinate(cost, GRID, self.start(with_ff), stages=STAGES, description=text,
                                    max_evaluations=max_evaluations, on_evaluation=on_evaluation)

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False,
            tune_budget: int | None = None) -> ExperimentResult:
        """Tune and run both controllers on ``rig`` (``None``: the built-in ``zju6dof``).

        ``retune``: re-tune even if a cached result exists; ``tune_budget``: at most
        that many distinct evaluations per search (``None``: the full procedure).
        """
        check_rig(self.name, self.rig_legs, rig)
        if rig is None:
            plant = HydraulicPlatformPlant("zju6dof", dt_s=DT, mismatch=True, mismatch_seed=0)
        else:
            plant = rig.plant(mismatch=True, mismatch_seed=0)
        scale = reference_scale(rig, "zju6dof", plant.design)
        law = joint_pid_law(plant.n, plant.dt_s).compiled()
        t, X_ref, ref = self._reference(plant, duration_s, scale)
        legacy = rig is None and not retune and tune_budget is None
        tune_s = TUNE_S if legacy else min(TUNE_S, float(duration_s))
        runs, extra = [], {"mismatch": plant.mismatch_report, "tuning": {}, "rig": rig_record(rig, "zju6dof"),
                           "reference": {"z0_m": float(plant.design.X0[2]), "amplitude_m": HEAVE.A * scale.translation
                                         if not scale.identity else HEAVE.A, "freq_hz": HEAVE.f, "fade_in_s": RAMP_S,
                                         "rig_scale": scale.to_dict()}}
        for name, ff in (("pid", False), ("pid-ff", True)):
            if legacy:
                progress.start(f"{name} (tuning)")
                tuned = self._tune(plant, law, seed, ff, on_evaluation=lambda k, b: progress.update(min(k / b, 0.999)))
                gains = tuned.gains
                extra["tuning"][name] = {"gains": gains, "cost": tuned.cost, "evaluations": len(tuned.log),
                                         "procedure": tuned.procedure, "source": "tuned (every run)"}
            else:
                procedure = {"grid": GRID, "x0": self.start(ff), "stages": STAGES, "tune_s": tune_s,
                             "noise_seed": seed + 1000, "cost": COST_TEXT, "max_evaluations": tune_budget,
                             "mismatch_seed": 0, "heave": [HEAVE.A * scale.translation, HEAVE.f, RAMP_S]}
                cg = gains_for(self.name, name, rig if rig is not None else _builtin_rig(), "zju6dof",
                               retune=retune, package=None, procedure=procedure,
                               tune=lambda on_eval, ff=ff: self._tune(plant, law, seed, ff, tune_s, scale,
                                                                      tune_budget, on_eval),
                               expected=list(self.start(ff)), progress=progress)
                gains = cg.gains
                extra["tuning"][name] = cg.to_dict()
            progress.start(name)
            p = pid_params(plant.n, gains["Kp"], gains["Ki"], gains["Kd"], gains.get("Kv", 0.0))
            tr = simulate(plant, law, ref, seed=seed, params=p, progress=progress.update)
            progress.done()
            runs.append(self._metrics(name, plant, tr, X_ref))
        extra["gains"] = {k: v["gains"] for k, v in extra["tuning"].items()}
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def _metrics(self, name, plant, tr, X_ref) -> ControllerRun:
        n = plant.n
        m = settle_mask(tr.t_s, RAMP_S)
        e_joint = tr.ref[:, :n] - tr.truth["q"]
        pos, rot = task_errors(plant.design, tr.y[:, :n], X_ref[: tr.n], stride=5)
        m5 = m[::5]
        metrics = {
            "rmse_joint_mm": 1e3 * rms(e_joint[m]),
            "max_joint_mm": 1e3 * peak(e_joint[m]),
            "max_task_mm": 1e3 * peak(np.linalg.norm(pos[m5], axis=1)),
            "rmse_task_mm": 1e3 * rms(np.linalg.norm(pos[m5], axis=1)),
            "sat_fraction": float(np.mean(tr.status[m] == 1)),
        }
        series = {"t_s": tr.t_s, "q_ref_m": tr.ref[:, :n], "q_true_m": tr.truth["q"], "q_meas_m": tr.y[:, :n],
                  "u": tr.u, "X_true": tr.truth["X"], "X_ref": X_ref[: tr.n]}
        units = {"t_s": "s", "q_ref_m": "m", "q_true_m": "m", "q_meas_m": "m", "u": "1 (normalised valve)",
                 "X_true": "m, rad", "X_ref": "m, rad"}
        return ControllerRun(name, metrics, tr.diverged, tr.message, series, units)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for r in result.runs:
            s = r.series
            ax[0].plot(s["t_s"], s["X_true"][:, 2], label=f"{r.name} z")
            ax[1].plot(s["t_s"], 1e3 * (s["q_ref_m"][:, 0] - s["q_true_m"][:, 0]), label=f"{r.name} leg 1")
        s0 = result.runs[0].series
        ax[0].plot(s0["t_s"], s0["X_ref"][:, 2], "k--", label="reference")
        ax[0].set_ylabel("heave z [m]")
        ax[1].set_ylabel("leg 1 error [mm]")
        ax[1].set_xlabel("t [s]")
        for a in ax:
            a.grid(True)
            a.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        path = out_dir / "tracking.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return [path]


def _builtin_rig():
    from optctl.rig import Rig

    return Rig.builtin("zju6dof")


EXPERIMENT = PidSine()
