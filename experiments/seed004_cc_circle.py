r"""Seed 004: task-space cross-coupled control (s_e1, s_e2) vs APD on the planar 3-RRR, circle.

Shang, Cong & Ge, WCICA 2011, Sec. V: circle centre (0.29, 0.25) m, radius 0.06 m,
start (0.29, 0.31) m, constant speed 0.5 m/s. The paper starts at full speed; here
the tangential speed ramps at 5 m/s^2 (the 003 acceleration limit) to 0.5 m/s, runs
one revolution and ramps down (a velocity step would ask for an infinite
acceleration), counter-clockwise (the direction is not stated).

Controllers: the paper-literal ``cc-se1`` (joint synchronisation error mapped to
the task space, 004 eq. 10, :math:`J^T S e_a`) and ``cc-se2`` (estimated contour
error, 004 eq. 14, integrated in the fixed frame), the labelled variants
``cc-se1-jpinv`` (unit-consistent :math:`J^{+} S e_a`) and ``cc-se2-path`` (the scalar
contour error integrated in the path frame) — derivations and Lyapunov arguments in
:mod:`optctl.laws.crosscoupled` — and ``apd`` (augmented PD with the same dynamics
and friction compensation). Metrics from the TRUE end-effector position:

* ``max_task_mm``: maximum |q_e - q_e^d| [mm],
* ``rmse_task_mm``: RMS of |q_e - q_e^d| [mm],
* ``rmse_contour_mm``: RMS of the true contour error | |q_e - c| - r | [mm]
  (the coordination the paper's Fig. 5 shows),
* ``max_contour_mm``, ``max_torque_Nm``, ``chatter_Nm``, ``roughness`` (the tuning
  policy's measure, full scale ``tau_max``).

Plant: the realistic planar plant of :mod:`optctl.sim.planar_plant` with every
imperfection of ``[imperfections]`` on (harmonic-drive compliance with motor-side
encoders, kinematic calibration error, torque ripple, Stribeck friction,
quantisation, current loop and torque limit, one-sample delay) and the
``[plant_mismatch]`` parameters; the same plant as seed 003. Calibration (once, on
APD only, stated in the parameter file): Coulomb friction x 2 and link inertia
x 1.5 against the design model, gear stiffness 2.5e4 N m/rad (the smallest of
{0.8, 1.6, 2.5, 4}e4 at which the paper's gains run smoothly), and the geometry /
encoder-offset block scaled once so the tuned APD's maximum per-axis error lies in
the paper's [0.5, 2] mm.

Tuning: every law by the shared policy :func:`optctl.tuning_policy.tune` (cost
``rmse_task + rmse_contour`` on the nominal plant, bounded peak error
:data:`ERROR_BOUND_MM` on every plant of :data:`optctl.tuning_policy.PLANAR_SET`, the
one roughness budget, ``scipy`` search from the paper's gains in :data:`GAIN_SPACE`),
tuning noise seed ``seed + 1000``; the paper-gain run of every law is reported beside
the tuned one (``extra["paper_gain_runs"]``).

Measured (default duration 0.95 s, default ``tune_budget=30``, noise seed 0, tuning
seed 1000; the same tuned gains on noise seeds 7 and 11 change the RMS metrics by at
most 0.002 mm, the maximum per-axis errors by at most 0.03 mm and the ranking not at
all), tuned: ``rmse_task`` / ``rmse_contour`` / maximum per-axis error; paper gains:
``rmse_task`` / ``rmse_contour`` / ``max_task_mm`` [mm]:

==============  ===========================  ==========================
law             tuned                        paper gains (R 30, P 100, K_d 210)
==============  ===========================  ==========================
cc-se1          0.498 / 0.323 / 0.69         diverges (128 mm)
cc-se1-jpinv    0.471 / 0.314 / 0.60         1.356 / 0.872 / 2.6 (torque-limited chatter)
cc-se2          0.516 / 0.299 / 0.69         1.024 / 0.286 / 1.8
cc-se2-path     0.510 / 0.314 / 0.70         0.565 / 0.318 / 0.96
apd             0.491 / 0.305 / 0.69         0.572 / 0.318 / 1.03
==============  ===========================  ==========================

Agreement and disagreement with the paper (stated, not enforced beyond the tests):

* APD's maximum per-axis error: 0.69 mm X / 0.49 mm Y tuned, 0.99 mm X / 0.59 mm Y
  at the paper's gains (seeds 0, 7, 11 within 0.01 mm): the paper's order (Fig. 4: about +-1 mm / +-0.8 mm). Most of it is the calibration
  error, which no law that trusts its nominal kinematics can remove: with a perfect
  servo on the encoders the true end effector is still off by about the same.
* ``cc-se1-jpinv`` tracks better than APD (0.471 vs 0.491 mm). The literal
  ``cc-se1`` diverges at the paper's R = 30 (units: :math:`J^TSJ` has eigenvalues of
  tens per m², law docstring) and is only usable with R cut to about 2.
* The contour-error law coordinates best (``cc-se2`` 0.299 mm contour, below
  ``cc-se1-jpinv`` 0.314) as in the paper, but neither contour form tracks better than
  the tuned APD (0.516 / 0.510 vs 0.491 mm): DISAGREEMENT. At the paper's own gains
  ``cc-se2-path`` is slightly better than APD (0.565 vs 0.572) and the fixed-frame
  ``cc-se2`` far worse (1.024: the rotating-frame lag of the literal integral). The
  policy tunes APD to K_p = 6.3e4 N/m, three times the paper's, which removes most of
  the friction/inertia lag the cross-coupled integrals were there to remove.
* Is the gap a search artefact (APD searches 3 gains, the cc laws 4, with the same
  30 candidates per round)? Measured (issue #18 follow-up; scripts in ``/tmp/hF``, not
  shipped): every law re-tuned by the same :meth:`CCCircleExperiment.tune` (duration
  0.95 s, noise seed 0, tuning seed 1000) with ``tune_budget`` 60, 120 and 240 for
  every law and, separately, 10 x dim (APD 30, cc laws 40); the tuned gains then run
  on noise seeds 0, 7 and 11. Seed 0 ``rmse_task`` / ``rmse_contour`` / maximum
  per-axis error [mm] (distinct candidates evaluated, all rounds and range extensions
  included); every result is ``robust_ok``; seeds 7 and 11 move ``rmse_task`` by
  <= 0.003 mm, ``rmse_contour`` by <= 0.004 mm, the maxima by <= 0.04 mm and no
  ranking:

  ============  ==========================  ==========================  ==========================  ==========================
  law           10 x dim (30 / 40)          60                          120                         240
  ============  ==========================  ==========================  ==========================  ==========================
  cc-se1        0.478 / 0.316 / 0.60 (39)   0.489 / 0.316 / 0.61 (59)   0.479 / 0.315 / 0.59 (119)  0.480 / 0.315 / 0.59 (239)
  cc-se1-jpinv  0.472 / 0.314 / 0.62 (78)   0.470 / 0.313 / 0.61 (118)  0.467 / 0.311 / 0.62 (238)  0.470 / 0.314 / 0.59 (478)
  cc-se2        0.503 / 0.297 / 0.66 (39)   0.497 / 0.298 / 0.65 (59)   0.495 / 0.297 / 0.64 (119)  0.495 / 0.297 / 0.63 (239)
  cc-se2-path   0.504 / 0.312 / 0.63 (39)   0.503 / 0.310 / 0.64 (59)   0.500 / 0.310 / 0.63 (119)  0.500 / 0.310 / 0.63 (239)
  apd           0.491 / 0.305 / 0.68 (29)   0.487 / 0.304 / 0.62 (118)  0.489 / 0.303 / 0.65 (238)  0.487 / 0.302 / 0.64 (478)
  ============  ==========================  ==========================  ==========================  ==========================

  Part of the 4 % was the search: with more candidates the contour forms gain
  0.010-0.021 mm and APD 0.002-0.004 mm, so the gap falls to 1.6 % (``cc-se2``,
  0.495 vs 0.487) and 2.6 % (``cc-se2-path``, 0.500 vs 0.487) at 240 per round. It
  does not flip or vanish on any of the three seeds at any budget tried. Both contour
  forms have converged: 240 changes their RMS numbers by <= 0.0002 mm against 120
  (although every round at every budget ends on its candidate budget: Nelder-Mead
  runs with ``fatol = 0``, distinct candidates = budget - 1 per round). APD moves by
  +-0.001 mm between 60, 120 and 240 (0.487 / 0.489 / 0.487) and ``cc-se1-jpinv``
  by +-0.002 mm (0.470 / 0.467 / 0.470), not monotone: their range-extension round
  starts from a different point. That is the search's own resolution, far below the
  remaining gap of 0.008-0.013 mm. So no budget rule, equal for every
  law, removes the disagreement, and the recorded procedure stays ``tune_budget=30``.
  Note what the policy minimises: ``rmse_task + rmse_contour``; on that cost
  ``cc-se2`` and APD are nearly equal at 240 (0.792 vs 0.790 mm) and ``cc-se1-jpinv``
  is best (0.778 at 120): ``cc-se2`` buys its lower contour error with tracking
  error, which the paper's claim (both cross-coupled laws below APD in tracking) does
  not allow. DISAGREEMENT kept.
* Is it the cost? The policy's rule 1 says "the experiment's tracking metric"; this
  experiment's cost adds the contour error. Measured (2026-12-24, scratch script, not
  shipped: the same :meth:`CCCircleExperiment.tune` with the cost ``rmse_task_mm``
  alone, everything else equal, ``tune_budget=30``, duration 0.95 s, tuning seed
  1000; every result ``robust_ok``), ``rmse_task`` / ``rmse_contour`` / ``max_task_mm``
  [mm] on noise seed 0 (seeds 7 and 11 within 0.008 mm in RMS): APD 0.489 / 0.304 /
  0.75, ``cc-se1-jpinv`` 0.474 / 0.316 / 0.74, ``cc-se2-path`` 0.509 / 0.323 / 0.91,
  ``cc-se2`` 0.512 / 0.304 / 0.73. Tuned for tracking alone, the contour forms still
  trail APD in tracking (by 4-5 %), so the cost is not what keeps the paper's ranking
  away, and the recorded cost stays ``rmse_task + rmse_contour``.
* The geometry/encoder-offset block of ``[imperfections]`` was scaled x 2 (the
  parameter file) after a full run had been seen. The ranking does not depend on that
  factor: with the block at x 1 (a copy of the file, same code, ``tune_budget=30``,
  seeds 0/7/11) ``rmse_task`` / ``rmse_contour`` / maximum per-axis error [mm] are
  ``cc-se1-jpinv`` 0.247 / 0.165 / 0.37, APD 0.266 / 0.158 / 0.50 (0.45-0.50 over the
  seeds: just below the [0.5, 2] mm band), ``cc-se2-path`` 0.293 / 0.169 / 0.51,
  ``cc-se2`` 0.306 / 0.162 / 0.50: the same order in tracking as at x 2
  (``cc-se1-jpinv`` < APD < ``cc-se2-path`` < ``cc-se2``), the contour forms 10-15 %
  behind APD instead of 4-5 %, i.e. the larger calibration error narrows the gap
  rather than creating it. (The file's note that x 1 gave tuned APD 0.43 mm is not
  reproduced by the current code: 0.50 mm on seed 0.)

The logged task forces of ``cc-se2-path`` are also re-allocated offline with
:class:`optctl.allocation.QPAllocator` (torque limits) and compared with the
pseudo-inverse used on line.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from optctl import tuning_policy as tp
from optctl.experiments.seed003_ajs_line import CHATTER_BUDGET_NM, chatter_Nm
from optctl.laws.crosscoupled import APD_PARAM_NAMES, CC_PARAM_NAMES, build_apd_law, build_crosscoupled_law
from optctl.models.planar3rrr import Planar3RRR, load_planar3rrr
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim.loop import simulate
from optctl.sim.planar_plant import PlanarPlant

__all__ = ["EXPERIMENT", "CCCircleExperiment", "circle_reference", "compare_allocation", "GAIN_SPACE", "ERROR_BOUND_MM"]

#: Search ranges of the tuning policy (log scale), around the paper's gains
#: (R = 30, P = 100, K_d = 210; APD K_p = K_d P).
GAIN_SPACE = {
    "cc": {"R_1_s": (0.3, 300.0), "P_1_s": (10.0, 1000.0), "K_d_Ns_m": (20.0, 2000.0),
           "wc_v_rad_s": (2 * math.pi * 10.0, 2 * math.pi * 200.0)},
    "apd": {"K_p_N_m": (2.0e3, 2.0e5), "K_d_Ns_m": (20.0, 2000.0), "wc_v_rad_s": (2 * math.pi * 10.0, 2 * math.pi * 200.0)},
}
#: Peak task error of a "bounded" run on every plant of the uncertainty set [mm]
#: (8 % of the radius: far above the 0.5-2 mm of a working controller).
ERROR_BOUND_MM = 5.0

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
    controllers = ("cc-se1", "cc-se1-jpinv", "cc-se2", "cc-se2-path", "apd")

    def __init__(
        self, params_file: str = "planar3rrr", chatter_budget_Nm: float = CHATTER_BUDGET_NM, velocity: str = "diff-lpf",
        tune_budget: int = 30, uncertainty: "tp.UncertaintySet" = tp.PLANAR_SET,
    ) -> None:
        """``velocity``: ``"diff-lpf"`` (the paper's estimation, default) or ``"kalman"``;
        ``tune_budget``: candidates per controller and search round of
        :func:`optctl.tuning_policy.tune`; ``uncertainty``: its plant variants."""
        self.params_file = params_file
        self.velocity = velocity
        self.chatter_budget_Nm = float(chatter_budget_Nm)  # reported (the policy's roughness budget decides)
        self.tune_budget = int(tune_budget)
        self.uncertainty = uncertainty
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
                    **{f"cc-{s_}": build_crosscoupled_law(m, s_, velocity=self.velocity).compiled()
                       for s_ in ("se1", "se1-jpinv", "se2", "se2-path")},
                    "apd": build_apd_law(m, velocity=self.velocity).compiled(),
                },
                variants={},
            )
        return self._cache

    def plant_of(self, variant: "tp.PlantVariant"):
        """The plant of one variant of the uncertainty set (built once)."""
        c = self.setup()
        if variant.name not in c["variants"]:
            c["variants"][variant.name] = variant.planar_plant(c["params"], (CENTRE_M[0], CENTRE_M[1] + RADIUS_M))
        return c["variants"][variant.name]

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

    def simulate_one(self, name: str, gains: dict, duration_s: float, seed: int, plant=None):
        c = self.setup()
        law = c["laws"][name]
        pvec = law.default_params()
        for i, n in enumerate(self.param_names(name)):
            if n in gains:
                pvec[i] = gains[n]
        ref, u_ff = self._ref(duration_s)
        tr = simulate(c["plant"] if plant is None else plant, law, ref, seed=seed, params=pvec)
        return tr, _metrics_004(tr, ref, u_ff), ref

    def tune(self, name: str, duration_s: float, seed: int) -> "tp.TuningResult":
        """The shared tuning policy (:func:`optctl.tuning_policy.tune`), same for every law:
        cost ``rmse_task_mm + rmse_contour_mm`` on the nominal plant, bounded peak error
        (:data:`ERROR_BOUND_MM`) on every plant of the planar uncertainty set, the one
        roughness budget (full scale ``tau_max``); ``seed`` is the reported seed."""
        law = self.setup()["laws"][name]
        space = dict(GAIN_SPACE["apd" if name == "apd" else "cc"])
        if self.velocity == "kalman":
            space.pop("wc_v_rad_s")
        x0 = dict(zip(self.param_names(name), law.default_params()))
        tmax = self.setup()["params"].tau_max_Nm

        def evaluate(g, variant, s):
            tr, met, _ = self.simulate_one(name, g, duration_s, s, plant=self.plant_of(variant))
            return tp.summarise(tr, metric=met["rmse_task_mm"] + met["rmse_contour_mm"], error=met["max_task_mm"],
                                u_full_scale=tmax)

        return tp.tune(evaluate, space, initial={n: x0[n] for n in space}, uncertainty=self.uncertainty,
                       budget=self.tune_budget, seed=seed, error_bound=ERROR_BOUND_MM,
                       description="seed004: rmse_task_mm + rmse_contour_mm, peak task error [mm]")

    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        c = self.setup()
        extra = {"tuning": {}, "params_file": self.params_file, "velocity_estimation": self.velocity,
                 "tuning_seed": seed + tp.TUNING_SEED_OFFSET, "tuning_policy": "optctl.tuning_policy.tune",
                 "uncertainty": self.uncertainty.to_dict(), "roughness_budget": tp.ROUGHNESS_BUDGET,
                 "error_bound_mm": ERROR_BOUND_MM, "chatter_budget_Nm": self.chatter_budget_Nm,
                 "tuning_cost": "rmse_task_mm + rmse_contour_mm",
                 "paper_gains": {"R_1_s": 30.0, "P_1_s": 100.0, "K_d_Ns_m": 210.0}, "paper_gain_runs": {}}
        runs = []
        tmax = c["params"].tau_max_Nm
        for name in self.controllers:
            progress.start(name)
            res = self.tune(name, duration_s, seed)
            law = c["laws"][name]
            gains = {**dict(zip(self.param_names(name), law.default_params())), **res.gains}
            tr, met, ref = self.simulate_one(name, gains, duration_s, seed)
            met["roughness"] = tp.roughness(tr.u, c["params"].dt_s, u_full_scale=tmax)
            tr_p, met_p, _ = self.simulate_one(name, {}, duration_s, seed)  # the paper's gains, beside
            met_p["roughness"] = tp.roughness(tr_p.u, c["params"].dt_s, u_full_scale=tmax)
            extra["paper_gain_runs"][name] = {**met_p, "diverged": bool(tr_p.diverged)}
            progress.done()
            feasible = bool(res.robust_ok)
            extra["tuning"][name] = {"gains": gains, "evaluations": len(res.log), "feasible": feasible,
                                     "policy": res.to_dict()}
            note = "" if feasible else "tuning found no gain set meeting the tuning policy; least-violating gains"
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
        r = runs[self.controllers.index("cc-se2-path")]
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
             ("cc-se1-jpinv", "cc-se2-path")),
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
