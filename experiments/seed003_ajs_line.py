r"""Seed 003: AJ-S vs Slotine–Li tracking on the planar 3-RRR, straight line.

Shang et al., IEEE TCST 17(2) 2009, Sec. V: the end-effector moves on the straight
line (0.22, 0.19) -> (0.35, 0.29) m (0.164 m) with a trapezoidal velocity profile,
v_max = 0.2 m/s, a_max = 5 m/s^2, 2 ms sampling; joint velocities by numerical
differentiation of the encoder angles, accelerations by differentiating the
low-pass-filtered velocities. Metrics (003 eqs. 48-49), over joints and samples,
computed from the TRUE joint angles:

* ``t_rsme_mrad``: RMS of the tracking errors e_i = q_ai - q_ai^d [mrad],
* ``s_rsme_mrad``: RMS of the synchronisation errors eps_i = e_i - e_{i+1} [mrad],
* ``max_task_mm``: maximum end-effector position error [mm].

Paper (Table I): AJ-S lowers T-RSME by 19.1 % and S-RSME by 34.2 %.

Gains: both controllers start from the same representative values (the paper's
values were lost in the extraction) and are tuned by the same recorded automatic
procedure, :func:`coordinate_search` on the cost ``t_rsme + s_rsme`` subject to the
same torque-chatter budget, on a tuning run whose seed differs from the reported
run (``seed + 1000``). The chosen gains and the search history are saved in the
result's ``extra``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from optctl.laws.ajs import AJS_PARAM_NAMES, build_ajs_law
from optctl.laws.slotine_li import TRACKING_PARAM_NAMES, build_tracking_law
from optctl.models.planar3rrr import S_RING, Planar3RRR, load_planar3rrr
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim.loop import simulate
from optctl.sim.planar_plant import PlanarPlant

__all__ = [
    "EXPERIMENT",
    "AJSLineExperiment",
    "trapezoid_line",
    "joint_reference",
    "coordinate_search",
    "chatter_Nm",
    "feedforward_torque",
    "CHATTER_BUDGET_NM",
]

P0_M = (0.22, 0.19)  # [m] start (003 Sec. V)
P1_M = (0.35, 0.29)  # [m] end
V_MAX_M_S = 0.2  # [m/s]
A_MAX_M_S2 = 5.0  # [m/s^2]
#: RMS of the sample-to-sample torque change allowed to any tuned controller [N m]
#: (encoder-noise amplification budget; equal for every controller).
CHATTER_BUDGET_NM = 0.10


def trapezoid_line(p0, p1, v_max: float, a_max: float, dt_s: float, n: int):
    """Samples of a rest-to-rest straight line with a trapezoidal speed profile.

    Returns ``(t, p, v, a, theta)``: time [s] (n), position [m] (n, 2), velocity
    [m/s], acceleration [m/s^2], tangent angle [rad] (constant).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    L = float(np.linalg.norm(d))
    u = d / L
    ta = v_max / a_max
    if a_max * ta**2 > L:  # triangular profile
        ta = math.sqrt(L / a_max)
        v_max = a_max * ta
    tc = (L - a_max * ta**2) / v_max
    T = 2 * ta + tc
    t = np.arange(n) * dt_s
    s = np.empty(n)
    sd = np.empty(n)
    sdd = np.empty(n)
    for k, tk in enumerate(t):
        if tk < ta:
            s[k], sd[k], sdd[k] = 0.5 * a_max * tk**2, a_max * tk, a_max
        elif tk < ta + tc:
            s[k], sd[k], sdd[k] = 0.5 * a_max * ta**2 + v_max * (tk - ta), v_max, 0.0
        elif tk < T:
            tr = T - tk
            s[k], sd[k], sdd[k] = L - 0.5 * a_max * tr**2, a_max * tr, -a_max
        else:
            s[k], sd[k], sdd[k] = L, 0.0, 0.0
    p = p0 + s[:, None] * u
    return t, p, sd[:, None] * u, sdd[:, None] * u, np.full(n, math.atan2(u[1], u[0]))


def joint_reference(model: Planar3RRR, p, v, a) -> np.ndarray:
    """Active-joint reference ``[q_d, q_d', q_d'']`` (n, 9): IK, ``J v``, ``J a + J' v``."""
    out = np.empty((len(p), 9))
    for k in range(len(p)):
        qa, _ = model.ik(p[k])
        Me, Ce, J, Jdv = model.f_task(p[k], v[k])
        J = np.asarray(J)
        out[k] = np.r_[qa, J @ v[k], J @ a[k] + np.asarray(Jdv).ravel()]
    return out


def feedforward_torque(model: Planar3RRR, p, v, a) -> np.ndarray:
    """Nominal minimum-norm torque along the reference (n, 3) [N m]:
    ``J (J^T J)^-1 (M_e a + C_e v + J^T f_a(J v))``."""
    out = np.empty((len(p), 3))
    for k in range(len(p)):
        Me, Ce, J, _ = (np.asarray(z) for z in model.f_task(p[k], v[k]))
        F = Me @ a[k] + Ce @ v[k] + J.T @ np.asarray(model.f_friction(J @ v[k])).ravel()
        out[k] = J @ np.linalg.solve(J.T @ J, F)
    return out


def chatter_Nm(u: np.ndarray, u_ff: np.ndarray | None = None) -> float:
    """RMS of the sample-to-sample change of the feedback torque ``u - u_ff`` [N m].

    Subtracting the reference feedforward keeps the planned acceleration steps of the
    trapezoidal profile out of the measure, so it measures noise amplification.
    """
    if len(u) < 2:
        return 0.0
    d = u - (0.0 if u_ff is None else u_ff[: len(u)])
    return float(np.sqrt(np.mean(np.diff(d, axis=0) ** 2)))


def coordinate_search(
    evaluate: Callable[[dict], float],
    x0: dict,
    names: list[str],
    *,
    factors=(2.0, 1.41, 1.19),
    bounds: dict | None = None,
    max_evals: int = 60,
    restore_steps: int = 8,
    restore_exclude: tuple[str, ...] = ("wc_v_rad_s",),
) -> tuple[dict, float, list]:
    """Derivative-free coordinate search over positive gains in log scale.

    If the start is infeasible (``evaluate`` returns ``inf``, e.g. a paper gain set
    that violates the chatter budget here), all gains in ``names`` except
    ``restore_exclude`` (filter cut-offs) are first halved together until a
    feasible point is found (at most ``restore_steps`` times). Then,
    for each step factor (coarse to fine), passes over the coordinates (each gain in
    ``names``, plus all of them scaled together) try ``gain * f`` and ``gain / f``,
    keep any improvement and keep stepping in that direction while it improves;
    passes repeat until one brings no improvement, then the factor is refined.
    Returns ``(best_gains, best_cost, history)``; ``history`` lists every
    ``(gains, cost)`` evaluated, so the procedure is recorded.
    """
    bounds = bounds or {}
    best = dict(x0)
    best_cost = evaluate(best)
    hist = [(dict(best), best_cost)]
    k = 0
    while math.isinf(best_cost) and k < restore_steps:
        best = {n: (v * 0.5 if n in names and n not in restore_exclude else v) for n, v in best.items()}
        best_cost = evaluate(best)
        hist.append((dict(best), best_cost))
        k += 1
    coords = [*names, "*"]  # "*" scales every gain in ``names`` together (pattern move)
    for f in factors:
        improved = True
        while improved and len(hist) < max_evals:
            improved = False
            for n in coords:
                for direction in (f, 1.0 / f):
                    while len(hist) < max_evals:
                        cand = dict(best)
                        for m in names if n == "*" else [n]:
                            if n == "*" and m in restore_exclude:
                                continue
                            cand[m] = best[m] * direction
                        if any(not bounds.get(m, (0.0, np.inf))[0] <= cand[m] <= bounds.get(m, (0.0, np.inf))[1]
                               for m in names):
                            break
                        c = evaluate(cand)
                        hist.append((dict(cand), c))
                        if c < best_cost:
                            best, best_cost = cand, c
                            improved = True
                        else:
                            break
    return best, best_cost, hist


def _metrics_003(tr, ref9: np.ndarray, p_ref: np.ndarray, u_ff: np.ndarray) -> dict:
    qa = tr.truth["q_a_rad"]
    e = qa - ref9[: len(qa), 0:3]
    eps = e @ S_RING.T
    et = tr.truth["q_e_m"] - p_ref[: len(qa)]
    return {
        "t_rsme_mrad": 1e3 * float(np.sqrt(np.mean(e**2))),
        "s_rsme_mrad": 1e3 * float(np.sqrt(np.mean(eps**2))),
        "max_task_mm": 1e3 * float(np.max(np.linalg.norm(et, axis=1))),
        "max_torque_Nm": float(np.max(np.abs(tr.u))),
        "chatter_Nm": chatter_Nm(tr.u, u_ff),
    }


class AJSLineExperiment(Experiment):
    name = "seed003-ajs-line"
    description = (
        "Seed 003 (Shang et al. TCST 2009): AJ-S vs Slotine-Li tracking controller on the "
        "planar 3-RRR, straight line (0.22,0.19)->(0.35,0.29) m, trapezoidal velocity "
        "0.2 m/s / 5 m/s^2, 2 ms sampling, mismatched plant with servo lag, saturation "
        "and encoder quantisation; both controllers tuned by the same coordinate search."
    )
    default_duration_s = 1.0  # motion 0.86 s + 0.14 s settling
    ci_duration_s = 0.5
    min_duration_s = 0.2  # metrics cover the whole run: >= 100 samples at 2 ms
    controllers = ("ajs", "tracking")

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
                plant=PlanarPlant(p, P0_M),
                laws={
                    "ajs": build_ajs_law(m, velocity=self.velocity).compiled(),
                    "tracking": build_tracking_law(m, velocity=self.velocity).compiled(),
                },
            )
        return self._cache

    def reference(self, duration_s: float):
        c = self.setup()
        dt = c["params"].dt_s
        n = int(round(duration_s / dt))
        t, p, v, a, th = trapezoid_line(P0_M, P1_M, V_MAX_M_S, A_MAX_M_S2, dt, n)
        return t, p, joint_reference(c["model"], p, v, a), feedforward_torque(c["model"], p, v, a)

    def simulate_one(self, name: str, gains: dict, duration_s: float, seed: int):
        c = self.setup()
        law = c["laws"][name]
        names = AJS_PARAM_NAMES if name == "ajs" else TRACKING_PARAM_NAMES
        pvec = law.default_params()
        for i, n in enumerate(names):
            if n in gains:
                pvec[i] = gains[n]
        t, p_ref, ref9, u_ff = self._ref_cached(duration_s)
        tr = simulate(c["plant"], law, ref9, seed=seed, params=pvec)
        return tr, _metrics_003(tr, ref9, p_ref, u_ff), p_ref, ref9

    def _ref_cached(self, duration_s: float):
        key = ("ref", round(duration_s, 6))
        if key not in self._cache:
            self._cache[key] = self.reference(duration_s)
        return self._cache[key]

    def tune(self, name: str, duration_s: float, seed: int) -> tuple[dict, list]:
        """The recorded tuning procedure (same for both controllers)."""
        law = self.setup()["laws"][name]
        names = list(AJS_PARAM_NAMES if name == "ajs" else TRACKING_PARAM_NAMES)
        x0 = dict(zip(names, law.default_params()))
        # gains + velocity filter cut-off (the Kalman front-end has no cut-off to tune)
        tuned = [n for n in names if n != "wc_a_rad_s" and not (self.velocity == "kalman" and n == "wc_v_rad_s")]

        def cost(g: dict) -> float:
            tr, met, _, _ = self.simulate_one(name, g, duration_s, seed)
            if tr.diverged or met["chatter_Nm"] > self.chatter_budget_Nm or np.any(tr.status > 0):
                return math.inf
            return met["t_rsme_mrad"] + met["s_rsme_mrad"]

        best, best_cost, hist = coordinate_search(cost, x0, tuned, max_evals=80)
        return best, hist

    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        c = self.setup()
        runs, extra = [], {"tuning": {}, "params_file": self.params_file, "velocity_estimation": self.velocity, "tuning_seed": seed + 1000,
                           "chatter_budget_Nm": self.chatter_budget_Nm, "tuning_cost": "t_rsme_mrad + s_rsme_mrad"}
        for name in self.controllers:
            progress.start(name)
            gains, hist = self.tune(name, duration_s, seed + 1000)
            tr, met, p_ref, ref9 = self.simulate_one(name, gains, duration_s, seed)
            progress.done()
            feasible = bool(np.isfinite(min(c for _, c in hist)))
            extra["tuning"][name] = {"gains": gains, "evaluations": len(hist), "feasible": feasible, "history": hist}
            note = "" if feasible else "tuning found no gain set within the chatter budget; gains are the last restoration step"
            e = tr.truth["q_a_rad"] - ref9[: tr.n, 0:3]
            runs.append(
                ControllerRun(
                    name,
                    met,
                    diverged=tr.diverged,
                    message=" ".join(m for m in (tr.message, note) if m),
                    series={
                        "t_s": tr.t_s,
                        "e_rad": e,
                        "eps_rad": e @ S_RING.T,
                        "q_e_m": tr.truth["q_e_m"],
                        "q_e_ref_m": p_ref[: tr.n],
                        "tau_Nm": tr.u,
                        "status": tr.status,
                    },
                    units={"t_s": "s", "e_rad": "rad", "eps_rad": "rad", "q_e_m": "m", "q_e_ref_m": "m",
                           "tau_Nm": "N m", "status": "-"},
                )
            )
        a, b = runs[0].metrics, runs[1].metrics
        extra["reduction_percent"] = {
            "t_rsme": 100 * (1 - a["t_rsme_mrad"] / b["t_rsme_mrad"]),
            "s_rsme": 100 * (1 - a["s_rsme_mrad"] / b["s_rsme_mrad"]),
            "paper_t_rsme": 19.1,
            "paper_s_rsme": 34.2,
        }
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out = []
        for key, fname, title in (
            ("e_rad", "fig3_tracking_errors.png", "Tracking errors of the active joints (003 Fig. 3)"),
            ("eps_rad", "fig4_sync_errors.png", "Synchronisation errors (003 Fig. 4)"),
        ):
            fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
            labels = ["joint 1", "joint 2", "joint 3"] if key == "e_rad" else ["e1-e2", "e2-e3", "e3-e1"]
            for r in result.runs:
                for i in range(3):
                    axs[i].plot(r.series["t_s"], 1e3 * r.series[key][:, i], label=r.name)
            for i in range(3):
                axs[i].set_ylabel(f"{labels[i]} [mrad]")
                axs[i].grid(True, alpha=0.3)
            axs[0].legend()
            axs[0].set_title(title)
            axs[-1].set_xlabel("time [s]")
            fig.tight_layout()
            path = out_dir / fname
            fig.savefig(path, dpi=110)
            plt.close(fig)
            out.append(path)
        return out


EXPERIMENT = AJSLineExperiment()
