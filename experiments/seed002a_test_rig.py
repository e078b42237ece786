"""seed002a-test-rig — parallel position/force control on the carriage-end test rig (seed 002 §II).

Plant (:class:`optctl.sim.contact_plant.TestRigPlant`): the realistic 6-DOF hydraulic
platform (``zju6dof``, mismatched against the design file, mismatch seed 0) carrying
simulated carriage end A; the articulated equipment (a two-force link with revolute
joints, 1e7 N/m axial) to carriage end B on slide guides along y, pushed by a 7th
valve-controlled cylinder. Sensors: leg lengths, per-leg axial load cells, the 7th
actuator's length and load cell, chamber pressures (no 6-axis force sensor, as the
paper). 500 Hz control, 5 kHz RK4, the link integrated inside the RK4 stages.

Reference (paper §II-C, scaled): start ``X_s = X_0 + (0, 0, 0.23 s)``; after a 1 s
hold, ``y = 0.51 s sin(2 pi 0.025 t)``, ``z = 0.15 s (1 - cos(2 pi 0.05 t))`` (the
paper's z sinusoid lagging pi/2, offset so it starts at the start pose), x and the
attitude held; the 7th actuator's reference follows from the link geometry so the
swing angle reaches 35 deg when |y| is largest. **Workspace scale** ``s = 0.3``
(``environment.toml [test_rig] workspace_scale``): the paper's test-rig motion needs
±0.51 m lateral travel, which the zju6dof legs (0.5 m stroke) cannot reach from
z = +0.23 m; 0.3 is the largest round scale keeping every leg 40 mm from its end
stops. Lengths (motion and link) scale, frequencies and the 35 deg swing do not, so
speeds and contact forces are smaller than the paper's.

Controllers (one law, :func:`optctl.laws.compliant.parallel_force_law`):

- ``position-only``: ``k_f = 0`` — the paper's "pure position controller".
- ``parallel-force``: the same position settings plus ``k_f = 2e-5 1/N`` on every leg:
  the paper's ``k_f = 0.2`` read as 0.2 V/kN on a ±10 V servo-valve input (our
  command is normalised to ±1). Desired force changes zero (load cells tared at the
  start pose).

Tuning (position loop and 7th actuator, shared by both; recorded in
``settings.json``): coordinate search (:func:`optctl.tuning.coordinate_search`)
over ``k_l, kP7, kI7, k_fp`` (multiples 0.5, 0.7, 1.4, 2; two sweeps; start 40, 40,
10, 2e-5) on the *position-only* controller, 8 s runs with noise seed 1000; cost =
peak link force [kN] + max task error [mm], times (1 + 10 x saturated fraction). The
baseline is therefore tuned for the very metric it is compared on. Rerun with
:func:`tune_position_gains`; the result is stored in :data:`TUNED`.

Metrics: ``peak_contact_y_kN`` / ``peak_contact_z_kN`` (true link force on the
platform after the hold), ``max_task_mm`` (max position error of the true platform
pose from the reference), ``max_swing_deg`` (true swing angle), ``max_e7_mm``.
Paper: contact force y 6.5 -> 2.5 kN, z 9.6 -> 5.0 kN; 35 deg reached.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from optctl.laws.compliant import ParallelForceGains, parallel_force_law
from optctl.models.environment import load_environment_params
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate
from optctl.sim.contact_plant import TestRigPlant

__all__ = ["EXPERIMENT", "TestRig002a", "rig_reference", "tune_position_gains", "TUNED", "K_F_PER_N"]

DT = 0.002  # [s] control period (500 Hz)
HOLD_S = 1.0  # [s] hold at the start pose before the motion
K_F_PER_N = 2e-5  # [1/N] paper k_f = 0.2 V/kN on a +-10 V valve input
# Output of tune_position_gains() (mismatch seed 0, noise seed 1000, 24 evaluations,
# cost 4.18 = 2.21 kN peak link force + 1.98 mm max task error, no saturation).
TUNED: dict[str, float] = {"k_l": 28.0, "kP7": 78.4, "kI7": 2.5, "k_fp": 5.6e-5}
TUNE_PROCEDURE = ("coordinate search over k_l, kP7, kI7, k_fp; multiples 0.5, 0.7, 1.4, 2; 2 sweeps; "
                  "start 40, 40, 10, 2e-5; position-only; 8 s run; noise seed 1000; "
                  "cost = peak |F_link| [kN] + max task error [mm], x (1 + 10 sat)")


def rig_reference(plant: TestRigPlant, duration_s: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Law references ``[X_d (6), f_d (6), l7_d]`` (N, 13) and the desired swing [rad].

    The 7th actuator follows from the link geometry: with joint A at
    :math:`A_d = p_d + r_A` and B at height :math:`z_B = z_{A,0} + L`, the swing is
    :math:`\theta_d = \operatorname{sign}(y_d)\arccos((z_B - z_{A,d})/L)` and
    :math:`y_{B,d} = y_{A,d} - L \sin\theta_d`.
    """
    env = plant.env
    t = np.arange(int(round(duration_s / DT))) * DT
    tm = np.maximum(t - HOLD_S, 0.0)
    X = np.tile(plant.X_init, (len(t), 1))
    X[:, 1] += 0.51 * scale * np.sin(2 * np.pi * 0.025 * tm)
    X[:, 2] += 0.15 * scale * (1.0 - np.cos(2 * np.pi * 0.05 * tm))
    rA = np.asarray(env.p["r_A_m"])
    yA, zA = X[:, 1] + rA[1], X[:, 2] + rA[2]
    theta = np.sign(X[:, 1] - plant.X_init[1]) * np.arccos(np.clip((env.B0[2] - zA) / env.L, -1.0, 1.0))
    yB = yA - env.L * np.sin(theta)
    l7 = env.x7_of_yB(yB)
    return np.hstack([X, np.zeros((len(t), 6)), l7[:, None]]), theta


def _gains(g: dict[str, float], k_f: float) -> ParallelForceGains:
    return ParallelForceGains(k_l_per_m=g["k_l"], k_f_per_N=k_f, kP7_per_m=g["kP7"], kI7_per_m_s=g["kI7"],
                              k_fp_per_N=g["k_fp"], Tp_s=0.05)


def _plant() -> tuple[TestRigPlant, float]:
    ep = load_environment_params()
    s = float(ep["test_rig"]["workspace_scale"])
    X0 = np.array([0.0, 0.0, 1.540, 0.0, 0.0, 0.0])
    plant = TestRigPlant(env_params=ep, X_init=X0 + np.array([0, 0, 0.23 * s, 0, 0, 0]), dt_s=DT,
                         mismatch=True, mismatch_seed=0)
    return plant, s


def tune_position_gains(duration_s: float = 8.0, seed: int = 1000):
    """Rerun the recorded tuning procedure; returns ``(best, cost, log)``."""
    from optctl.tuning import coordinate_search

    plant, s = _plant()
    law = parallel_force_law(plant.design, DT).compiled()
    ref, _ = rig_reference(plant, duration_s, s)

    def cost(g: dict[str, float]) -> float:
        tr = simulate(plant, law, ref, seed=seed, params=_gains(g, 0.0).vector())
        if tr.diverged:
            return float("inf")
        m = tr.t_s > HOLD_S
        F = np.hypot(tr.truth["fA_y_N"], tr.truth["fA_z_N"])[m]
        e = np.linalg.norm(tr.truth["X"][m, :3] - ref[: tr.n][m, :3], axis=1)
        sat = float(np.mean(tr.status == 1))
        return (F.max() / 1e3 + 1e3 * e.max()) * (1.0 + 10.0 * sat)

    x0 = {"k_l": 40.0, "kP7": 40.0, "kI7": 10.0, "k_fp": 2e-5}
    mult = np.array([0.5, 0.7, 1.4, 2.0])
    r = coordinate_search(cost, x0, factors=tuple(mult), sweeps=2)
    return r.gains, r.cost, r.log


class TestRig002a(Experiment):
    __test__ = False
    name = "seed002a-test-rig"
    description = ("seed 002a: parallel position/force control vs pure position control on the train "
                   "carriage-end test rig (6-DOF HPM + 7th actuator + articulated link), workspace scaled x0.3")
    default_duration_s = 41.0  # 1 s hold + one full 40 s period of the y motion
    ci_duration_s = 21.0  # hold + half a y period: the 35 deg swing is reached at t = 11 s

    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        plant, s = _plant()
        law = parallel_force_law(plant.design, DT).compiled()
        ref, theta_d = rig_reference(plant, duration_s, s)
        runs = []
        extra: dict[str, Any] = {"workspace_scale": s, "mismatch": plant.mismatch_report,
                                 "tuning": {"gains": TUNED, "procedure": TUNE_PROCEDURE},
                                 "k_f_per_N": K_F_PER_N, "link_length_m": plant.env.L}
        for name, k_f in (("position-only", 0.0), ("parallel-force", K_F_PER_N)):
            progress.start(name)
            g = _gains(TUNED, k_f)
            tr = simulate(plant, law, ref, seed=seed, params=g.vector(), progress=progress.update)
            progress.done()
            runs.append(self._metrics(name, tr, ref, theta_d))
            extra[f"gains_{name}"] = g.as_dict()
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def _metrics(self, name: str, tr, ref: np.ndarray, theta_d: np.ndarray) -> ControllerRun:
        n = tr.n
        m = tr.t_s > HOLD_S
        fy, fz = tr.truth["fA_y_N"], tr.truth["fA_z_N"]
        e = tr.truth["X"][:, :3] - ref[:n, :3]
        swing = np.degrees(tr.truth["swing_rad"])
        metrics = {
            "peak_contact_y_kN": float(np.max(np.abs(fy[m]))) / 1e3 if m.any() else float("nan"),
            "peak_contact_z_kN": float(np.max(np.abs(fz[m]))) / 1e3 if m.any() else float("nan"),
            "max_task_mm": 1e3 * float(np.max(np.linalg.norm(e[m], axis=1))) if m.any() else float("nan"),
            "max_swing_deg": float(np.max(np.abs(swing))),
            "max_e7_mm": 1e3 * float(np.max(np.abs(ref[:n, 12] - tr.truth["x7_m"]))),
            "sat_fraction": float(np.mean(tr.status == 1)),
        }
        series = {"t_s": tr.t_s, "X_ref": ref[:n, :6], "X_true": tr.truth["X"], "l7_ref_m": ref[:n, 12],
                  "l7_true_m": tr.truth["x7_m"], "swing_deg": swing, "swing_ref_deg": np.degrees(theta_d[:n]),
                  "f_y_N": fy, "f_z_N": fz, "u": tr.u, "f_legs_meas_N": tr.y[:, 6:12]}
        units = {"t_s": "s", "X_ref": "m, rad", "X_true": "m, rad", "l7_ref_m": "m", "l7_true_m": "m",
                 "swing_deg": "deg", "swing_ref_deg": "deg", "f_y_N": "N", "f_z_N": "N",
                 "u": "1 (normalised valve)", "f_legs_meas_N": "N"}
        return ControllerRun(name, metrics, tr.diverged, tr.message, series, units)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(3, 2, figsize=(11, 9))
        ax = ax.ravel()
        r0 = result.runs[0].series
        ax[0].plot(r0["X_ref"][:, 1], r0["X_ref"][:, 2] - r0["X_ref"][0, 2], "k--", label="reference")
        for r in result.runs:
            s = r.series
            t = s["t_s"]
            ax[0].plot(s["X_true"][:, 1], s["X_true"][:, 2] - r0["X_ref"][0, 2], label=r.name)
            ax[1].plot(t, 1e3 * (s["l7_ref_m"] - s["l7_true_m"]), label=r.name)
            ax[2].plot(t, s["swing_deg"], label=r.name)
            ax[3].plot(t, 1e3 * np.linalg.norm(s["X_true"][:, :3] - s["X_ref"][:, :3], axis=1), label=r.name)
            ax[4].plot(t, s["f_y_N"] / 1e3, label=r.name)
            ax[5].plot(t, s["f_z_N"] / 1e3, label=r.name)
        ax[2].plot(r0["t_s"], r0["swing_ref_deg"], "k--", label="reference")
        labels = [("(a) platform path in yoz", "y [m]", "z - z_start [m]"),
                  ("(b) 7th actuator tracking error", "t [s]", "e7 [mm]"),
                  ("(c) swing angle", "t [s]", "swing [deg]"),
                  ("task position error", "t [s]", "|e| [mm]"),
                  ("(d) contact force y", "t [s]", "F_y [kN]"),
                  ("(e) contact force z", "t [s]", "F_z [kN]")]
        for a, (ti, xl, yl) in zip(ax, labels):
            a.set_title(ti, fontsize=9)
            a.set_xlabel(xl)
            a.set_ylabel(yl)
            a.grid(True)
            a.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / "test_rig.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return [path]


EXPERIMENT = TestRig002a()
