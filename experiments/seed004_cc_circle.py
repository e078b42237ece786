r"""Seed 004: task-space cross-coupled control (s_e1, s_e2) vs APD on the planar 3-RRR, circle.

Shang, Cong & Ge, WCICA 2011, Sec. V: circle centre (0.29, 0.25) m, radius 0.06 m,
start (0.29, 0.31) m, constant speed 0.5 m/s. The paper starts at full speed; here
the tangential speed ramps at 5 m/s^2 (the 003 acceleration limit) to 0.5 m/s, runs
one revolution and ramps down (a velocity step would ask for an infinite
acceleration), counter-clockwise (the direction is not stated).

Controllers: ``cc-se1`` (joint synchronisation error mapped to the task space,
004 eq. 10), ``cc-se2`` (estimated contour error, 004 eq. 14), ``apd`` (augmented PD
with the same dynamics and friction compensation). Metrics from the TRUE
end-effector position:

* ``max_task_mm``: maximum |q_e - q_e^d| [mm],
* ``rmse_task_mm``: RMS of |q_e - q_e^d| [mm],
* ``rmse_contour_mm``: RMS of the true contour error | |q_e - c| - r | [mm]
  (the coordination the paper's Fig. 5 shows),
* ``max_contour_mm``, ``max_torque_Nm``, ``chatter_Nm``.

Paper: both cross-coupled versions track better than APD; ``cc-se2`` coordinates
better than ``cc-se1``. All three start from the paper's gains (R = 30, P = 100,
K_d = 210; APD K_p = K_d P, K_d) and are tuned by the same coordinate search
(:func:`optctl.experiments.seed003_ajs_line.coordinate_search`) on
``rmse_task + rmse_contour`` under the same torque-chatter budget, with tuning seed
``seed + 1000``. Finding (stated, not enforced): in this simulation APD tracks best under the common
chatter budget, with either velocity estimator and with a doubled budget, i.e. the
paper's ranking is NOT reproduced. The error is dominated by loop delay (velocity
estimation, drive lag, ZOH) rather than model mismatch, and the cross-coupled law's
Slotine-Li-type reference velocity adds velocity-noise gain ``M_e (P + R ds_e/de')``
and fixed-frame integration of an error whose direction rotates along the circle.
Between the two cross-coupled versions the contour-error one (``cc-se2``) tracks and
(with the paper's differentiation) coordinates better; the coordination order is not
robust to the estimator or the budget. The logged task forces are also re-allocated offline with
:class:`optctl.allocation.QPAllocator` (torque limits) and compared with the
pseudo-inverse used on line.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from optctl.experiments.seed003_ajs_line import CHATTER_BUDGET_NM, chatter_Nm, coordinate_search
from optctl.laws.crosscoupled import APD_PARAM_NAMES, CC_PARAM_NAMES, build_apd_law, build_crosscoupled_law
from optctl.models.planar3rrr import Planar3RRR, load_planar3rrr
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim.loop import simulate
from optctl.sim.planar_plant import PlanarPlant

__all__ = ["EXPERIMENT", "CCCircleExperiment", "circle_reference", "compare_allocation"]

CENTRE_M = (0.29, 0.25)  # [m] (004 Sec. V)
RADIUS_M = 0.06  # [m]
SPEED_M_S = 0.5  # [m/s]
A_T_M_S2 = 5.0  # [m/s^2] tangential ramp (assumption, see module doc)


def circle_reference(dt_s: float, n: int, centre=CENTRE_M, radius: float = RADIUS_M,
                     speed: float = SPEED_M_S, a_t: float = A_T_M_S2) -> np.ndarray:
    """Reference samples (n, 8): ``[x, y, x', y', x'', y'', theta, theta']`` (SI).

    Starts at the top of the circle, counter-clockwise, one revolution with a
    trapezoidal tangential speed (``a_t`` ramps), then rests.
    """
    c = np.asarray(centre, float)
    L = 2 * math.pi * radius
    ta = speed / a_t
    tc = (L - a_t * ta**2) / speed
    T = 2 * ta + tc
    out = np.empty((n, 8))
    for k in range(n):
        t = k * dt_s
        if t < ta:
            s, sd, sdd = 0.5 * a_t * t**2, a_t * t, a_t
        elif t < ta + tc:
            s, sd, sdd = 0.5 * a_t * ta**2 + speed * (t - ta), speed, 0.0
        elif t < T:
            tr = T - t
            s, sd, sdd = L - 0.5 * a_t * tr**2, a_t * tr, -a_t
        else:
            s, sd, sdd = L, 0.0, 0.0
        phi = math.pi / 2 + s / radius
        er = np.array([math.cos(phi), math.sin(phi)])
        et = np.array([-math.sin(phi), math.cos(phi)])
        p = c + radius * er
        v = sd * et
        a = sdd * et - sd**2 / radius * er
        out[k] = np.r_[p, v, a, phi + math.pi / 2, sd / radius]
    return out


def _feedforward(model: Planar3RRR, ref: np.ndarray) -> np.ndarray:
    out = np.empty((len(ref), 3))
    for k, r in enumerate(ref):
        Me, Ce, J, _ = (np.asarray(z) for z in model.f_task(r[0:2], r[2:4]))
        F = Me @ r[4:6] + Ce @ r[2:4] + J.T @ np.asarray(model.f_friction(J @ r[2:4])).ravel()
        out[k] = J @ np.linalg.solve(J.T @ J, F)
    return out


def compare_allocation(model: Planar3RRR, q_e: np.ndarray, F: np.ndarray, tau_max_Nm: float) -> dict:
    """Re-allocate logged task forces: pseudo-inverse vs :class:`QPAllocator` with limits.

    Returns the largest torque of each, the largest difference and the largest
    equality residual ``|J^T tau - F|`` of the QP and of the clipped pseudo-inverse.
    """
    from optctl.allocation import QPAllocator

    alloc = QPAllocator(3, -tau_max_Nm, tau_max_Nm, k=2)
    d_max = res_qp = res_clip = 0.0
    peak_pinv = peak_qp = 0.0
    n_fallback = 0
    for qe, Fk in zip(q_e, F):
        J = np.asarray(model.f_jac(qe)[0])
        t_pinv = J @ np.linalg.solve(J.T @ J, Fk)
        out = alloc.solve(J, Fk)
        n_fallback += int(out.status != 0)
        t_clip = np.clip(t_pinv, -tau_max_Nm, tau_max_Nm)
        d_max = max(d_max, float(np.max(np.abs(out.f_N - t_pinv))))
        res_qp = max(res_qp, float(np.max(np.abs(J.T @ out.f_N - Fk))))
        res_clip = max(res_clip, float(np.max(np.abs(J.T @ t_clip - Fk))))
        peak_pinv = max(peak_pinv, float(np.max(np.abs(t_pinv))))
        peak_qp = max(peak_qp, float(np.max(np.abs(out.f_N))))
    return {
        "tau_max_Nm": tau_max_Nm,
        "peak_pinv_Nm": peak_pinv,
        "peak_qp_Nm": peak_qp,
        "max_diff_Nm": d_max,
        "max_residual_qp_N": res_qp,
        "max_residual_clipped_pinv_N": res_clip,
        "qp_fallbacks": n_fallback,
    }


def _metrics_004(tr, ref: np.ndarray, u_ff: np.ndarray) -> dict:
    q = tr.truth["q_e_m"]
    et = q - ref[: len(q), 0:2]
    en = np.linalg.norm(et, axis=1)
    ec = np.abs(np.linalg.norm(q - np.asarray(CENTRE_M), axis=1) - RADIUS_M)
    return {
        "max_task_mm": 1e3 * float(en.max()),
        "rmse_task_mm": 1e3 * float(np.sqrt(np.mean(en**2))),
        "rmse_contour_mm": 1e3 * float(np.sqrt(np.mean(ec**2))),
        "max_contour_mm": 1e3 * float(ec.max()),
        "max_torque_Nm": float(np.max(np.abs(tr.u))),
        "chatter_Nm": chatter_Nm(tr.u, u_ff),
    }


class CCCircleExperiment(Experiment):
    name = "seed004-cc-circle"
    description = (
        "Seed 004 (Shang, Cong & Ge WCICA 2011): task-space cross-coupled control with the "
        "joint synchronisation error (cc-se1) and the estimated contour error (cc-se2) vs "
        "augmented PD (apd) on the planar 3-RRR; circle centre (0.29,0.25) m, r 0.06 m, "
        "0.5 m/s; mismatched plant with servo lag, saturation and encoder quantisation; all "
        "three tuned by the same coordinate search."
    )
    default_duration_s = 0.95  # one revolution (0.854 s) + settling
    ci_duration_s = 0.4
    min_duration_s = 0.2  # metrics cover the whole run: >= 100 samples at 2 ms
    controllers = ("cc-se1", "cc-se2", "apd")

    def __init__(
        self, params_file: str = "planar3rrr", chatter_budget_Nm: float = CHATTER_BUDGET_NM, velocity: str = "diff-lpf"
    ) -> None:
        """``velocity``: ``"diff-lpf"`` (the paper's estimation, default) or ``"kalman"``."""
        self.params_file = params_file
        self.velocity = velocity
        self.chatter_budget_Nm = float(chatter_budget_Nm)
        self._cache: dict = {}

    def setup(self):
        if "model" not in self._cache:
            p = load_planar3rrr(self.params_file)
            m = Planar3RRR(p)
            self._cache.update(
                params=p,
                model=m,
                plant=PlanarPlant(p, (CENTRE_M[0], CENTRE_M[1] + RADIUS_M)),
                laws={
                    "cc-se1": build_crosscoupled_law(m, "se1", velocity=self.velocity).compiled(),
                    "cc-se2": build_crosscoupled_law(m, "se2", velocity=self.velocity).compiled(),
                    "apd": build_apd_law(m, velocity=self.velocity).compiled(),
                },
            )
        return self._cache

    def _ref(self, duration_s: float):
        c = self.setup()
        key = ("ref", round(duration_s, 6))
        if key not in self._cache:
            n = int(round(duration_s / c["params"].dt_s))
            ref = circle_reference(c["params"].dt_s, n)
            self._cache[key] = (ref, _feedforward(c["model"], ref))
        return self._cache[key]

    @staticmethod
    def param_names(name: str) -> tuple[str, ...]:
        return APD_PARAM_NAMES if name == "apd" else CC_PARAM_NAMES

    def simulate_one(self, name: str, gains: dict, duration_s: float, seed: int):
        c = self.setup()
        law = c["laws"][name]
        pvec = law.default_params()
        for i, n in enumerate(self.param_names(name)):
            if n in gains:
                pvec[i] = gains[n]
        ref, u_ff = self._ref(duration_s)
        tr = simulate(c["plant"], law, ref, seed=seed, params=pvec)
        return tr, _metrics_004(tr, ref, u_ff), ref

    def tune(self, name: str, duration_s: float, seed: int):
        law = self.setup()["laws"][name]
        names = list(self.param_names(name))
        x0 = dict(zip(names, law.default_params()))
        # gains + velocity filter cut-off (the Kalman front-end has no cut-off to tune)
        tuned = [n for n in names if n != "wc_a_rad_s" and not (self.velocity == "kalman" and n == "wc_v_rad_s")]

        def cost(g: dict) -> float:
            tr, met, _ = self.simulate_one(name, g, duration_s, seed)
            if tr.diverged or met["chatter_Nm"] > self.chatter_budget_Nm or np.any(tr.status > 0):
                return math.inf
            return met["rmse_task_mm"] + met["rmse_contour_mm"]

        best, _, hist = coordinate_search(cost, x0, tuned, max_evals=80)
        return best, hist

    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        c = self.setup()
        extra = {"tuning": {}, "params_file": self.params_file, "velocity_estimation": self.velocity, "tuning_seed": seed + 1000,
                 "chatter_budget_Nm": self.chatter_budget_Nm, "tuning_cost": "rmse_task_mm + rmse_contour_mm",
                 "paper_gains": {"R_1_s": 30.0, "P_1_s": 100.0, "K_d_Ns_m": 210.0}}
        runs = []
        for name in self.controllers:
            progress.start(name)
            gains, hist = self.tune(name, duration_s, seed + 1000)
            tr, met, ref = self.simulate_one(name, gains, duration_s, seed)
            progress.done()
            feasible = bool(np.isfinite(min(c for _, c in hist)))
            extra["tuning"][name] = {"gains": gains, "evaluations": len(hist), "feasible": feasible, "history": hist}
            note = "" if feasible else "tuning found no gain set within the chatter budget; gains are the last restoration step"
            q = tr.truth["q_e_m"]
            et = q - ref[: tr.n, 0:2]
            th = ref[: tr.n, 6]
            nrm = np.c_[-np.sin(th), np.cos(th)]
            se2 = nrm * np.sum(nrm * et, axis=1, keepdims=True)  # estimated contour error vector
            runs.append(
                ControllerRun(
                    name,
                    met,
                    diverged=tr.diverged,
                    message=" ".join(m for m in (tr.message, note) if m),
                    series={"t_s": tr.t_s, "e_task_m": et, "se2_m": se2, "q_e_m": q,
                            "q_e_ref_m": ref[: tr.n, 0:2], "tau_Nm": tr.u, "F_N": tr.diag[:, 8:10],
                            "status": tr.status},
                    units={"t_s": "s", "e_task_m": "m", "se2_m": "m", "q_e_m": "m", "q_e_ref_m": "m",
                           "tau_Nm": "N m", "F_N": "N", "status": "-"},
                )
            )
        # redundancy resolution: pseudo-inverse (on line) vs torque-limited QP (offline)
        r = runs[1]
        F = r.series["F_N"]
        peak = float(np.max(np.abs(r.series["tau_Nm"])))
        extra["allocation"] = {
            "controller": r.name,
            "nominal_limits": compare_allocation(c["model"], r.series["q_e_m"], F, c["params"].tau_max_Nm),
            "tight_limits": compare_allocation(c["model"], r.series["q_e_m"], F, 0.8 * peak),
        }
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out = []
        for key, fname, title, which in (
            ("e_task_m", "fig4_tracking_errors.png", "End-effector tracking error (004 Fig. 4)", None),
            ("se2_m", "fig5_sync_errors.png", "End-effector synchronisation (contour) error (004 Fig. 5)",
             ("cc-se1", "cc-se2")),
        ):
            fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
            for r in result.runs:
                if which is not None and r.name not in which:
                    continue
                for i in range(2):
                    axs[i].plot(r.series["t_s"], 1e3 * r.series[key][:, i], label=r.name)
            for i, ax in enumerate(axs):
                ax.set_ylabel(f"{'XY'[i]} [mm]")
                ax.grid(True, alpha=0.3)
            axs[0].legend()
            axs[0].set_title(title)
            axs[-1].set_xlabel("time [s]")
            fig.tight_layout()
            path = out_dir / fname
            fig.savefig(path, dpi=110)
            plt.close(fig)
            out.append(path)
        fig, ax = plt.subplots(figsize=(5, 5))
        r0 = result.runs[0]
        ax.plot(1e3 * r0.series["q_e_ref_m"][:, 0], 1e3 * r0.series["q_e_ref_m"][:, 1], "k--", label="desired")
        for r in result.runs:
            ax.plot(1e3 * r.series["q_e_m"][:, 0], 1e3 * r.series["q_e_m"][:, 1], label=r.name)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.legend()
        fig.tight_layout()
        path = out_dir / "path_xy.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
        return out


EXPERIMENT = CCCircleExperiment()
