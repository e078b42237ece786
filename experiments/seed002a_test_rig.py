"""seed002a-test-rig — parallel position/force control on the carriage-end test rig (seed 002 §II).

Rig and plant (:class:`optctl.sim.contact_plant.TestRigPlant`): the 6-DOF hydraulic
platform ``testrig6dof`` (``models/params/testrig6dof.toml``, issue 15 item 002a), sized
for the paper's test-rig workspace: 1.0 m leg stroke, 80/56 mm cylinders, 40 L/min
valves, 1.88 t moving mass (platform + simulated carriage end A), base / platform joint
circles 1.6 / 1.2 m; every number in the file has its reason. It is mismatched against
its file (mismatch seed 0) and carries the articulated equipment (a two-force link with
revolute joints, 1e7 N/m axial, ``environment.toml [test_rig]``) to carriage end B on
slide guides along y, pushed by a 7th valve-controlled cylinder (a leg cylinder, at
mid-stroke at zero swing). Sensors: leg lengths, per-leg axial load cells, the 7th
actuator's length and load cell, chamber pressures (no 6-axis force sensor, as the
paper). 500 Hz control, 5 kHz RK4, the link integrated inside the RK4 stages.

Reference (paper §II-C), **no motion scaling** on testrig6dof (``workspace_scale =
1``): after a 1 s hold at the start pose ``X_s``, ``y = 0.51 sin(2 pi 0.025 t)``,
``z = 0.15 (1 - cos(2 pi 0.05 t))`` (the paper's z sinusoid lagging pi/2, offset so it
starts at the start pose), x and the attitude held; the 7th actuator's reference
follows from the link geometry (L = 1.659 m, so L (1 - cos 35 deg) = 0.30 m) and the
swing reaches 35 deg when |y| is largest (t = 11 s). The paper's start "z = 0.23 m" is
in a frame whose origin it does not give; here ``X_s = X_0 + (0, 0, -0.27 m)``, the
height (to 1 cm) that leaves the legs equal room to both end stops (:func:`fit_rig`):
over the whole 40 s period every leg keeps >= 204 mm to its end stops and the 7th
actuator 59 mm (travel +-0.441 m of its 1.0 m stroke). Peak speeds: platform
0.093 m/s, legs 0.074 m/s, 7th actuator 0.077 m/s (fully open valve: 0.18 m/s).

Another rig (``optctl run seed002a-test-rig --rig FILE``): the motion and the link
length are multiplied by the largest multiple of 0.05 (<= ``workspace_scale``) that
keeps every leg and the 7th actuator 40 mm from its end stops, the start height is
placed the same way, the 7th actuator sits at mid-stroke of the rig's cylinder
(:func:`rig_environment`), and the position loop is tuned by the procedure below on
that rig (cached by its content hash). ``zju6dof`` (0.5 m stroke, the rig of this
experiment before issue 15, then at a hand-chosen scale 0.3) gets scale 0.45 (the 7th
actuator's stroke limits it), start -0.12 m; measured there (21 s, seeds 0, tuned on it:
k_l 28, kP7 40, kI7 2.5, k_fp 5.6e-5): 1.69 / 3.59 kN -> 0.83 / 1.24 kN, cut 2.05 / 2.89.

Controllers (one law, :func:`optctl.laws.compliant.parallel_force_law`):

- ``position-only``: ``k_f = 0`` — the paper's "pure position controller".
- ``parallel-force``: the same position settings plus ``k_f = 2e-5 1/N`` on every leg:
  the paper's ``k_f = 0.2`` read as 0.2 V/kN on a ±10 V servo-valve input (our
  command is normalised to ±1). Desired force changes zero (load cells tared at the
  start pose).

Tuning (position loop and 7th actuator, shared by both; recorded in ``settings.json``):
coordinate search (:func:`optctl.tuning.coordinate_search`) over ``k_l, kP7, kI7,
k_fp`` (multiples 0.5, 0.7, 1.4, 2; two sweeps; start 40, 40, 10, 2e-5) on the
*position-only* controller, 8 s runs with noise seed 1000 (never the reported seed);
cost = peak link force [kN] + max task error [mm], times (1 + 10 x saturated
fraction). The baseline is therefore tuned for the very metric it is compared on.
Rerun with :func:`tune_position_gains`; the result on testrig6dof is :data:`TUNED`
(33 evaluations, cost 20.65 = 9.5 kN + 11.1 mm, no saturation; k_l stays at its start
40: 28 and 56 cost more, and at 56 the position-only loop limit-cycles). At k_l = 40
position-only is lightly damped: after the motion's velocity step at t = 1 s it rings at
10 Hz (the platform's lowest hydraulic modes, 9 Hz) with ±2.9 mm and up to ±7 kN of
contact-force ripple, decaying by t = 7 s; every contact peak of both controllers comes
later, at the 35 deg swing (t = 11.1 - 11.2 s), and is not raised by it (k_l = 36 / 32 /
28, ringing 0.7 / 0.3 / 0.2 mm: position-only y peak 8.37 / 8.57 / 8.82 kN, cut y 2.22 /
2.32 / 2.40), so the gain does not favour the comparison. The tuned k_fp = 8e-5 (the
search's last step; its 8 s runs end before this) makes the 7th actuator burst at 60 Hz
for ~2 s around t = 13 - 15 s in both controllers (u7 ripple ±0.7, contact ripple
±1.2 kN, below the peaks); with k_fp = 4e-5 it is gone and the cut is 2.18 / 2.18.

Link-stiffness sweep (``extra["link_stiffness_sweep"]``, the report's
``link_stiffness_sweep.png`` and the parallel-force note): the link stiffness is not
known (the paper gives none), so both controllers run, with the gains tuned at the
file's 1e7 N/m, at ``k_axial`` = :data:`LINK_STIFFNESS_SWEEP_N_PER_M` (damping scaled
by sqrt(k / 1e7), same damping ratio; joint stiffness unchanged), each run as long as
the main runs.

Metrics: ``peak_contact_y_kN`` / ``peak_contact_z_kN`` (true link force on the
platform after the hold), ``max_task_mm`` (max position error of the true platform
pose from the reference), ``max_swing_deg`` (true swing angle), ``max_e7_mm``,
``sat_fraction``; on ``parallel-force`` also ``contact_cut_y`` / ``contact_cut_z``
(position-only peak / parallel-force peak, also in ``extra``).

Measured (noise seed 0, mismatch seed 0; 41 s default and 21 s CI give the same peaks,
all before t = 21 s; the default run with its sweep takes 15 - 30 s wall here):

- peak contact force y / z: position-only 8.19 / 11.67 kN, parallel-force 3.83 / 5.46 kN;
- max task error: 12.3 / 13.3 mm (21 s: 11.7 / 13.0 mm);
- max swing 35.07 deg for both, max 7th-actuator error 10.8 mm for both, no saturation.

Contact force cut 2.14 in y and 2.14 in z (issue 15 asks >= 2; noise seeds 7 and 11:
2.13 / 2.13 each). Over the link stiffness (41 s; cut y / z, position-only peaks y / z):
1e6 N/m 3.71 / 4.10 (6.0 / 9.4 kN; position-only rings at the link mode, max task
error 23 mm), 3e6 1.43 / 2.03 (4.0 / 8.2 kN), 1e7 2.14 / 2.14 (8.2 / 11.7 kN),
3e7 4.11 / 4.03 (17.5 / 25.1 kN), 1e8 5.64 / 5.69 (27.4 / 45.7 kN): the parallel-force
peaks stay at 1.6 - 4.9 kN (y) and 2.3 - 8.0 kN (z) while the position-only peaks grow
with the stiffness; the cut is below 2 only at 3e6 N/m (and in y there).

How firm the 2x is (measured, same seeds unless stated): the cut depends on the
7th actuator's gain the tuning picks. On the same rig with 38 L/min valves (the first
sizing, 2.3 x flow margin, which left a warning in ``optctl rig check`` at 0.2 m/s) the
same procedure picked kP7 = 56 (k_l 40, kI7 2.5, k_fp 8e-5) and gave 5.28 / 11.13 kN
-> 3.31 / 4.85 kN, cut **1.59** / 2.30; on this rig with kP7 = 28 / 56 / 78.4 (the
others as tuned) the y cut is 2.70 / 1.54 / 1.52. With 100 L/min valves (5 x margin)
the procedure's result (k_l 40) let the position-only loop limit-cycle (yaw, 5 Hz,
±12 mrad): not a baseline. Other mismatch seeds with these gains: 1: 2.09 / 2.09,
2: 1.94 / 2.33, 3: 1.29 / 1.55. What caps the y cut is not the force gain: k_f x 2 /
x 5 gives y cut 2.38 / 2.46 only. It is the platform's weight: the load cells are
tared at the start pose, and as the pose changes (0.51 m sideways, 0.3 m up) the
static leg loads redistribute; the force loop treats that change as contact force and
pushes the platform against the link. With gravity 0.1 m/s^2 (a test, not a plant)
the parallel-force y peak falls from 3.83 to 1.42 kN (y cut 5.5).

Imperfections in effect: the default :class:`~optctl.sim.hydraulic_platform.MismatchSpec`
(per-leg valve flow gain ±5 % sd, bulk modulus x 0.85, friction x 1.3 ±20 % sd,
leakage x 2, payload x 1.1, valve bandwidth ±10 % sd, no null bias; the draws are in
``extra["mismatch"]``) and the sensors of the rig file (noise, quantisation, 200 Hz
anti-alias low-pass; load cells 25 N sd). The hardware imperfections of
:mod:`optctl.models.imperfections` (valve lap and hysteresis, Stribeck friction, supply
droop, DAC, computation delay, ...) are **not** in effect: the contact plant integrates
the ideal leg equations and testrig6dof has no ``[imperfections]`` section.
Calibration: none; the rig is not fitted to the paper (issue 15's calibration is of
zju6dof, for seeds 000/001/002c). Its position-only peaks land at 1.3 x (y) and
1.2 x (z) the paper's without any fitting.

Where it still disagrees with the paper (contact force y 6.5 -> 2.5 kN, z 9.6 ->
5.0 kN, cut 2.6 / 1.9; 35 deg reached; tracking "small"): the parallel-force y peak is
3.8 kN (paper 2.5), the y cut 2.1 (paper 2.6), the z cut 2.1 (paper 1.9); the
position-only peaks are 8.2 / 11.7 kN (paper 6.5 / 9.6). The parallel law tracks
worse than position-only (13.3 vs 12.3 mm), and both lag by ~12 mm at the paper's
0.08 m/s (a P loop: lag = speed / (k_l x flow gain)); the paper reports small tracking
errors without a number. The paper estimates the contact force from the six load
cells; here it is the true link force. The link stiffness, the masses, the start
height and the z reading of "phase lag pi/2" are reconstructions ([R]); the sweep
above shows the stiffness alone moves the cut between 1.4 and 5.6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optctl.exceptions import ExperimentError
from optctl.laws.compliant import ParallelForceGains, parallel_force_law
from optctl.models.environment import load_environment_params
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sim import simulate
from optctl.sim.contact_plant import TestRigPlant

__all__ = ["EXPERIMENT", "TestRig002a", "rig_reference", "tune_position_gains", "TUNED", "K_F_PER_N",
           "BUILTIN_RIG", "LINK_STIFFNESS_SWEEP_N_PER_M", "STOP_MARGIN_M", "RigFit", "fit_rig",
           "rig_environment", "RigSetup", "build_plant", "default_rig"]

DT = 0.002  # [s] control period (500 Hz)
HOLD_S = 1.0  # [s] hold at the start pose before the motion
K_F_PER_N = 2e-5  # [1/N] paper k_f = 0.2 V/kN on a +-10 V valve input
#: The rig the experiment runs on by default (``models/params/testrig6dof.toml``).
BUILTIN_RIG = "testrig6dof"
#: Every actuator keeps at least this distance [m] to its end stops over the whole reference.
STOP_MARGIN_M = 0.04
#: On another rig the motion scale is the largest multiple of this that fits.
SCALE_STEP = 0.05
#: Link stiffness sweep [N/m] (``extra["link_stiffness_sweep"]``); the file's 1e7 is the nominal.
LINK_STIFFNESS_SWEEP_N_PER_M = (1e6, 3e6, 1e7, 3e7, 1e8)
PERIOD_S = 40.0  # [s] one period of the y motion (the z motion repeats every 20 s)
# Output of tune_position_gains() on testrig6dof (mismatch seed 0, noise seed 1000, 33 evaluations,
# cost 20.65 = 9.53 kN peak link force + 11.12 mm max task error, no saturation; kP7 = 28 x 1.4):
TUNED: dict[str, float] = {"k_l": 40.0, "kP7": 39.2, "kI7": 2.5, "k_fp": 8e-5}
TUNE_START: dict[str, float] = {"k_l": 40.0, "kP7": 40.0, "kI7": 10.0, "k_fp": 2e-5}
TUNE_FACTORS = (0.5, 0.7, 1.4, 2.0)
TUNE_SWEEPS = 2
TUNE_S = 8.0
TUNE_SEED = 1000
TUNE_PROCEDURE = ("coordinate search over k_l, kP7, kI7, k_fp; multiples 0.5, 0.7, 1.4, 2; 2 sweeps; "
                  "start 40, 40, 10, 2e-5; position-only; 8 s run; noise seed 1000; "
                  "cost = peak |F_link| [kN] + max task error [mm], x (1 + 10 sat)")
GAIN_NAMES = ("k_l", "kP7", "kI7", "k_fp")


def default_rig():
    """The built-in :class:`optctl.Rig` ``testrig6dof`` (``models/params/testrig6dof.toml``)."""
    from optctl.rig import Rig

    return Rig.builtin(BUILTIN_RIG)


def _is_default(rig) -> bool:
    from optctl.experiments._rig import is_package_rig

    return is_package_rig(rig, BUILTIN_RIG)


def _motion(n: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``(dy, dz)`` [m] from the start pose of the paper's motion, ``n`` samples."""
    tm = np.maximum(np.arange(n) * DT - HOLD_S, 0.0)
    return (0.51 * scale * np.sin(2 * np.pi * 0.025 * tm),
            0.15 * scale * (1.0 - np.cos(2 * np.pi * 0.05 * tm)))


def _swing_and_yB(dy, dz, L):
    """Desired swing [rad] and offset of joint B along y from its start [m] (link geometry)."""
    theta = np.sign(dy) * np.arccos(np.clip((L - dz) / L, -1.0, 1.0))
    return theta, dy - L * np.sin(theta)


@dataclass
class RigFit:
    """How the paper's motion is placed on a rig (:func:`fit_rig`).

    ``scale``: motion and link lengths multiplied by it; ``z_start_m``: start height
    above the rig's neutral pose; margins [m]: smallest distance of any leg to its
    retracted / extended end stop and of the 7th actuator to either stop, over one
    full period of the reference (start included).
    """

    scale: float
    z_start_m: float
    leg_margin_retracted_m: float
    leg_margin_extended_m: float
    seventh_margin_m: float
    seventh_travel_m: float
    link_length_m: float
    stroke_m: float
    rule: str = field(default=(
        "scale: the largest multiple of 0.05 <= [test_rig] workspace_scale keeping every leg and the 7th "
        "actuator >= 40 mm from its end stops over one 40 s period; start height: the one (to 1 cm) that "
        "leaves the legs equal room to both end stops; 7th actuator at mid-stroke of the rig's cylinder"))

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _leg_margins(design, X: np.ndarray) -> tuple[float, float]:
    p = design.params
    q = np.asarray(design.ik.map(len(X))(X.T)).T
    return float(np.min(q - p.q_min_m)), float(np.min(p.q_min_m + p.stroke_m - q))


def fit_rig(design, link_length_m: float, scale_max: float = 1.0) -> RigFit:
    """Place the paper's motion on the design platform ``design`` (see :class:`RigFit`):
    the largest scale in multiples of :data:`SCALE_STEP`, at most ``min(1, scale_max)``.

    Raises :class:`~optctl.exceptions.ExperimentError` when not even ``SCALE_STEP`` fits.
    """
    n = int(round((HOLD_S + PERIOD_S) / DT))
    stroke = float(design.params.stroke_m)
    X0 = np.asarray(design.X0, float)
    s = math.floor(scale_max / SCALE_STEP + 1e-9) * SCALE_STEP if scale_max < 1.0 else 1.0
    last = None
    while s > SCALE_STEP / 2:
        dy, dz = (v[::5] for v in _motion(n, s))  # every 10 ms: the motion is slow
        X = np.tile(X0, (len(dy), 1))
        X[:, 1] += dy
        X[:, 2] += dz
        lo, hi = -stroke, stroke
        for _ in range(40):  # start height with equal room to both end stops (margins monotonic in z)
            mid = 0.5 * (lo + hi)
            Xm = X.copy()
            Xm[:, 2] += mid
            m_ret, m_ext = _leg_margins(design, Xm)
            lo, hi = (mid, hi) if m_ret < m_ext else (lo, mid)
        z_s = round(0.5 * (lo + hi), 2)
        X[:, 2] += z_s
        m_ret, m_ext = _leg_margins(design, X)
        _, yB = _swing_and_yB(dy, dz, link_length_m * s)
        travel = float(np.max(np.abs(yB)))
        m7 = 0.5 * stroke - travel
        last = RigFit(float(round(s, 4)), float(z_s), m_ret, m_ext, m7, travel, link_length_m * s, stroke)
        if min(m_ret, m_ext, m7) >= STOP_MARGIN_M:
            return last
        s = round(s - SCALE_STEP, 10)
    raise ExperimentError(
        f"seed002a-test-rig: the paper's test-rig motion does not fit this rig even at scale {SCALE_STEP} "
        f"(margins retracted {last.leg_margin_retracted_m:.3f} m, extended {last.leg_margin_extended_m:.3f} m, "
        f"7th actuator {last.seventh_margin_m:.3f} m; {STOP_MARGIN_M} m needed)")


def rig_environment(env_params: dict[str, Any], fit: RigFit, k_axial_N_per_m: float | None = None) -> dict:
    """``env_params`` with its ``[test_rig]`` set for the rig of ``fit``: link length x scale,
    ``workspace_scale`` = scale, 7th actuator at mid-stroke; with ``k_axial_N_per_m`` the
    link stiffness changed and its damping scaled by ``sqrt(k / k_file)`` (same damping ratio)."""
    ep = {k: dict(v) for k, v in env_params.items()}
    sec = ep["test_rig"]
    if k_axial_N_per_m is not None:
        k0 = float(sec["k_axial_N_per_m"])
        sec["c_axial_Ns_per_m"] = float(sec["c_axial_Ns_per_m"]) * math.sqrt(float(k_axial_N_per_m) / k0)
        sec["k_axial_N_per_m"] = float(k_axial_N_per_m)
    sec["link_length_m"] = fit.link_length_m
    sec["workspace_scale"] = fit.scale
    sec["x7_mid_m"] = 0.5 * fit.stroke_m
    return ep


@dataclass
class RigSetup:
    """What :func:`build_plant` returns: the plant, how the motion is placed on the rig, and
    the environment parameters the plant was built with."""

    plant: TestRigPlant
    fit: RigFit
    env_params: dict[str, Any]


def build_plant(rig=None, k_axial_N_per_m: float | None = None, env_params: dict[str, Any] | None = None) -> RigSetup:
    """The test-rig plant on ``rig`` (``None``: testrig6dof), mismatch seed 0, and its :class:`RigFit`."""
    ep = load_environment_params() if env_params is None else env_params
    design = (rig if rig is not None else default_rig()).platform()
    sec = ep["test_rig"]
    fit = fit_rig(design, float(sec["link_length_m"]), float(sec["workspace_scale"]))
    ep2 = rig_environment(ep, fit, k_axial_N_per_m)
    X0 = np.asarray(design.X0, float) + np.array([0.0, 0.0, fit.z_start_m, 0.0, 0.0, 0.0])
    plant = TestRigPlant(env_params=ep2, platform=design, X_init=X0, dt_s=DT, mismatch=True, mismatch_seed=0)
    return RigSetup(plant, fit, ep2)


def rig_reference(plant: TestRigPlant, duration_s: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Law references ``[X_d (6), f_d (6), l7_d]`` (N, 13) and the desired swing [rad].

    The motion starts from ``plant.X_init``. The 7th actuator follows from the link
    geometry: with joint A at :math:`A_d = p_d + r_A` and B at height
    :math:`z_B = z_{A,0} + L`, the swing is
    :math:`\theta_d = \operatorname{sign}(y_d)\arccos((z_B - z_{A,d})/L)` and
    :math:`y_{B,d} = y_{A,d} - L \sin\theta_d`.
    """
    env = plant.env
    n = int(round(duration_s / DT))
    dy, dz = _motion(n, scale)
    X = np.tile(plant.X_init, (n, 1))
    X[:, 1] += dy
    X[:, 2] += dz
    rA = np.asarray(env.p["r_A_m"])
    yA, zA = X[:, 1] + rA[1], X[:, 2] + rA[2]
    theta = np.sign(X[:, 1] - plant.X_init[1]) * np.arccos(np.clip((env.B0[2] - zA) / env.L, -1.0, 1.0))
    yB = yA - env.L * np.sin(theta)
    l7 = env.x7_of_yB(yB)
    return np.hstack([X, np.zeros((n, 6)), l7[:, None]]), theta


def _gains(g: dict[str, float], k_f: float) -> ParallelForceGains:
    return ParallelForceGains(k_l_per_m=g["k_l"], k_f_per_N=k_f, kP7_per_m=g["kP7"], kI7_per_m_s=g["kI7"],
                              k_fp_per_N=g["k_fp"], Tp_s=0.05)


def tune_position_gains(duration_s: float = TUNE_S, seed: int = TUNE_SEED, rig=None, on_evaluation=None):
    """Rerun the recorded tuning procedure on ``rig`` (``None``: testrig6dof).

    Returns the :class:`optctl.tuning.TuningResult` (``gains``, ``cost``, ``log``).
    """
    from optctl.tuning import coordinate_search

    st = build_plant(rig)
    plant, s = st.plant, st.fit.scale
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

    return coordinate_search(cost, dict(TUNE_START), factors=TUNE_FACTORS, sweeps=TUNE_SWEEPS,
                             description=TUNE_PROCEDURE, on_evaluation=on_evaluation)


def _reduction(po: dict[str, float], pf: dict[str, float], key: str) -> float:
    a, b = po.get(key, math.nan), pf.get(key, math.nan)
    return float(a / b) if b > 0 else float("nan")


class TestRig002a(Experiment):
    __test__ = False
    name = "seed002a-test-rig"
    description = ("seed 002a: parallel position/force control vs pure position control on the train "
                   "carriage-end test rig (6-DOF HPM + 7th actuator + articulated link); default rig testrig6dof "
                   "with the paper's motion unscaled (another rig: scaled to fit); link-stiffness sweep")
    default_duration_s = 41.0  # 1 s hold + one full 40 s period of the y motion
    ci_duration_s = 21.0  # hold + half a y period: the 35 deg swing is reached at t = 11 s
    rig_legs = 6
    min_duration_s = 1.2

    def position_gains(self, rig=None, retune: bool = False, progress: Progress | None = None):
        """Position-loop gains on ``rig``: :data:`TUNED` on testrig6dof, else the recorded
        procedure's result (tuned on first use, cached by the rig's content hash;
        :func:`optctl.experiments._rig.gains_for`). Returns :class:`optctl.tuning.CachedGains`."""
        from optctl.experiments._rig import gains_for
        from optctl.tuning import CachedGains

        if _is_default(rig) and not retune:
            return CachedGains(dict(TUNED), "package", None, {}, "")
        the_rig = default_rig() if rig is None else rig
        procedure = {"procedure": TUNE_PROCEDURE, "tune_s": TUNE_S, "seed": TUNE_SEED, "start": TUNE_START,
                     "factors": list(TUNE_FACTORS), "sweeps": TUNE_SWEEPS, "mismatch_seed": 0,
                     "environment": load_environment_params()["test_rig"]}
        return gains_for(self.name, "position-loop", the_rig, BUILTIN_RIG, retune=retune, package=None,
                         procedure=procedure,
                         tune=lambda cb: tune_position_gains(rig=the_rig, on_evaluation=cb),
                         expected=GAIN_NAMES, progress=progress)

    def _pair(self, plant, law, ref, theta_d, G, seed, progress=None) -> list[ControllerRun]:
        runs = []
        for name, k_f in (("position-only", 0.0), ("parallel-force", K_F_PER_N)):
            if progress is not None:
                progress.start(name)
            tr = simulate(plant, law, ref, seed=seed, params=_gains(G, k_f).vector(),
                          progress=None if progress is None else progress.update)
            if progress is not None:
                progress.done()
            runs.append(self._metrics(name, tr, ref, theta_d))
        return runs

    def link_stiffness_sweep(self, G: dict[str, float], duration_s: float, seed: int, rig=None,
                             stiffnesses=LINK_STIFFNESS_SWEEP_N_PER_M, nominal: list[ControllerRun] | None = None,
                             progress: Progress | None = None) -> list[dict[str, Any]]:
        """Both controllers (gains ``G``, tuned at the file's stiffness) with the link stiffness
        over ``stiffnesses`` (damping ratio kept); one row per stiffness: peak contact forces,
        the reductions position-only / parallel-force, max task error, divergence.
        ``nominal``: the runs already made at the file's stiffness (reused)."""
        k_file = float(load_environment_params()["test_rig"]["k_axial_N_per_m"])
        rows = []
        for k in stiffnesses:
            if nominal is not None and math.isclose(float(k), k_file, rel_tol=1e-12):
                runs = nominal
            else:
                if progress is not None:
                    progress.start(f"link {k:.0e} N/m")
                st = build_plant(rig, k_axial_N_per_m=float(k))
                law = parallel_force_law(st.plant.design, DT).compiled()
                ref, th = rig_reference(st.plant, duration_s, st.fit.scale)
                runs = self._pair(st.plant, law, ref, th, G, seed)
                if progress is not None:
                    progress.done()
            po, pf = (r.metrics for r in runs)
            row = {"k_axial_N_per_m": float(k),
                   "c_axial_Ns_per_m": float(load_environment_params()["test_rig"]["c_axial_Ns_per_m"])
                   * math.sqrt(float(k) / k_file),
                   "diverged": bool(runs[0].diverged or runs[1].diverged)}
            for tag, m in (("position_only", po), ("parallel_force", pf)):
                for key in ("peak_contact_y_kN", "peak_contact_z_kN", "max_task_mm", "sat_fraction"):
                    row[f"{key}_{tag}"] = float(m.get(key, math.nan))
            row["contact_cut_y"] = _reduction(po, pf, "peak_contact_y_kN")
            row["contact_cut_z"] = _reduction(po, pf, "peak_contact_z_kN")
            rows.append(row)
        return rows

    def run(self, duration_s: float, seed: int, progress: Progress, rig=None, retune: bool = False) -> ExperimentResult:
        """Both controllers on ``rig`` (``None``: testrig6dof, the paper's motion unscaled),
        then the link-stiffness sweep (``extra["link_stiffness_sweep"]``)."""
        from optctl.experiments._rig import check_rig, rig_record

        check_rig(self.name, self.rig_legs, rig)
        cg = self.position_gains(rig, retune, progress)
        G = {k: float(cg.gains[k]) for k in GAIN_NAMES}
        st = build_plant(rig)
        plant, s = st.plant, st.fit.scale
        law = parallel_force_law(plant.design, DT).compiled()
        ref, theta_d = rig_reference(plant, duration_s, s)
        runs = self._pair(plant, law, ref, theta_d, G, seed, progress)
        po, pf = (r.metrics for r in runs)
        cut_y, cut_z = _reduction(po, pf, "peak_contact_y_kN"), _reduction(po, pf, "peak_contact_z_kN")
        pf["contact_cut_y"], pf["contact_cut_z"] = cut_y, cut_z
        sweep = self.link_stiffness_sweep(G, duration_s, seed, rig, nominal=runs, progress=progress)
        note = ("link-stiffness sweep, contact cut y / z (position-only peak / parallel-force peak): "
                + "; ".join(f"{r['k_axial_N_per_m']:.0e} N/m {r['contact_cut_y']:.2f} / {r['contact_cut_z']:.2f}"
                            + (" (diverged)" if r["diverged"] else "") for r in sweep)
                + f"; motion scale {s:g}")
        runs[1].message = " ".join(x for x in (runs[1].message, note) if x)
        sec = st.env_params["test_rig"]
        extra: dict[str, Any] = {
            "rig": rig_record(rig, BUILTIN_RIG) if rig is not None else {
                "name": BUILTIN_RIG, "source": f"built-in {BUILTIN_RIG} (models/params/{BUILTIN_RIG}.toml)",
                "content_hash": str(default_rig().content_hash), "is_builtin": True},
            "workspace_scale": s,
            "rig_fit": st.fit.to_dict(),
            "start_pose": plant.X_init.tolist(),
            "test_rig": dict(sec),
            "mismatch": plant.mismatch_report,
            "mismatch_seed": 0,
            "imperfections": "none: the contact plant integrates the ideal leg equations (no [imperfections] "
                             "section effects); mismatch and sensor noise as stated",
            "tuning": {"gains": G, "procedure": TUNE_PROCEDURE, "source": cg.source, "record": cg.to_dict()},
            "k_f_per_N": K_F_PER_N,
            "link_length_m": plant.env.L,
            "contact_cut_y": cut_y,
            "contact_cut_z": cut_z,
            "link_stiffness_sweep": sweep,
            "link_stiffness_sweep_s": float(duration_s),
            "link_stiffness_sweep_note": ("gains tuned once at the file's k_axial (the stiffness is unknown to the "
                                          "designer); c_axial scaled by sqrt(k / k_file), k_joint unchanged; "
                                          "contact_cut = position-only peak / parallel-force peak"),
        }
        for r in runs:
            extra[f"gains_{r.name}"] = _gains(G, K_F_PER_N if r.name == "parallel-force" else 0.0).as_dict()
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
        paths = [path]
        sweep = result.extra.get("link_stiffness_sweep") or []
        if sweep:
            k = np.array([row["k_axial_N_per_m"] for row in sweep])
            fig, ax = plt.subplots(1, 2, figsize=(11, 4))
            for axis, c in (("y", "C0"), ("z", "C1")):
                ax[0].loglog(k, [row[f"peak_contact_{axis}_kN_position_only"] for row in sweep], "o-", color=c,
                             label=f"{axis}: position-only")
                ax[0].loglog(k, [row[f"peak_contact_{axis}_kN_parallel_force"] for row in sweep], "s--", color=c,
                             label=f"{axis}: parallel-force")
                cut = [row[f"contact_cut_{axis}"] for row in sweep]
                ax[1].semilogx(k, cut, "o-", color=c, label=f"{axis}")
                for kk, v in zip(k, cut):
                    ax[1].annotate(f"{v:.2f}", (kk, v), textcoords="offset points", xytext=(4, 4), fontsize=7)
            ax[1].axhline(2.0, color="k", ls=":", label="2x (issue 15)")
            ax[0].set_title("peak contact force vs link stiffness", fontsize=9)
            ax[0].set_xlabel("k_axial [N/m]")
            ax[0].set_ylabel("peak |F| [kN]")
            ax[1].set_title("contact-force reduction (position-only / parallel-force)", fontsize=9)
            ax[1].set_xlabel("k_axial [N/m]")
            ax[1].set_ylabel("reduction [-]")
            for a in ax:
                a.grid(True, which="both")
                a.legend(fontsize=7)
            fig.tight_layout()
            p2 = out_dir / "link_stiffness_sweep.png"
            fig.savefig(p2, dpi=110)
            plt.close(fig)
            paths.append(p2)
        return paths


EXPERIMENT = TestRig002a()
