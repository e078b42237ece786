"""seed001-dob-cascade — observer-based cascade control in joint space (Pi & Wang 2010, Fig. 5-10, 12).

The paper's slow experiment: heave ``z = 1.540 + 0.050 sin(pi t / 8)`` m, other pose
coordinates held, 500 Hz control on the realistic 6-DOF hydraulic platform (valve
dynamics, friction, sensor noise, parameter mismatch). Controllers ``cascade-dob``,
``cascade-prior-lo/mid/hi`` (the "no DOB" switch: cascade-dob's gains, fixed prior),
``p-ff`` (the paper's P + velocity feed-forward, one gain), ``p-ff-dir`` (issue 15
section 4: one feed-forward gain per direction for the single-rod cylinder, area ratio
0.53; :mod:`optctl.laws.pff_directional`) and ``pid``; every tuned controller tuned by
the one policy :func:`optctl.tuning_policy.tune` (:meth:`Seed001Experiment.tune`; cost
``rmse_joint_mm`` on the nominal plant over a 17 s tuning run = fade-in + one period, noise
seed ``seed + 1000``, robust on ``HYDRAULIC_SET`` with peak joint error <= 10 mm, valve
roughness <= 0.02; see :mod:`optctl.experiments._seed001_common`, which holds the whole
procedure, metrics and plots). The per-term switch "no feedback linearisation" is
``cascade-nofl``: cascade-dob's law (observer on) and tuned gains with the force loop's
inversion of eqs. 31-33 (eq. 34, :math:`u = (v - f)/g`) replaced by the constant gain
:math:`u = v/g_0` (``feedback_linearisation=False`` of
:func:`optctl.laws.cascade.build_cascade_law`). ``extra["prior_curve"]`` is the fixed-prior
sensitivity curve (``prior_sensitivity.png``).

Tuning budget (measured, 2026-12-24, this machine: 2 cores shared with four other jobs,
load average 4-6): one 6 s closed loop costs 0.045 s after compilation (the first run of
a law on a plant 0.9-1.0 s, compiling the fused loop; unloaded); a candidate costs 1 +
up to 5 variant runs (2.0-4.0 simulations per candidate measured: variants run only for
candidates that can become the best). Budget: 25 candidates per searched gain and round
(P+FF 50, P+FF-dir and PID 75, cascade 125), plus range extensions. Measured on zju6dof
(17 s tuning run): cascade-dob 124 candidates / 294 simulations / 209 s, p-ff 46 / 151 /
93 s, p-ff-dir 74 / 194 / 52 s, pid 148 / 243 / 115 s (one Kd extension); the whole
32 s run 554 s including the tuning; the second run is served from the cache (100 s,
its assessment and paper-gain runs). On the imperfect plant below: 807 s for the three
noise seeds including the tuning (717 s seed 0 with tuning).

Measured on the built-in rig (ideal servo plant, ``[imperfections] enabled = false``;
mismatch seed 0, noise seed 0, 32 s; gains tuned on noise seed 1000), ``rmse_joint_mm``:
cascade-dob 0.0218, cascade-prior-lo/mid/hi 0.190 / 0.188 / 0.191, p-ff 0.769,
p-ff-dir 0.124, pid 0.0163; ``robust_ok`` (assessed on the reported seed) true for
cascade-dob, p-ff, p-ff-dir and pid, false for the fixed priors (loop gain x 2: 12.7-14.3
mm peak error). The paper's cascade gains (ki 30, lam 1, phi 0.3, ko 60; design mass
the leg share) do not track (29.5 mm RMS; diverge at flow gain +15 % and loop gain x 2):
the tuning is what makes the cascade work. The direction-dependent P+FF is 6.2x below
the paper-literal one (tuned ``Kv_ratio`` = Kv_ret / Kv_ext = 1.45), more than issue 15's
"halves". Disagreement with the paper: the tuned PID (Ki 1156) beats cascade-dob by
1.34x at the slow trajectory; the cascade wins only at the faster one
(``seed001-fast``).

Per-term ablations (issue 15 section 4; measured 2026-12-24 on the built-in rig as it
ships, ``[imperfections] enabled = false``; mismatch seed 0; the cached gains of noise
seed 0's tuning above, on seeds 7 and 11 through :func:`optctl.tuning.fixed_gains`):

- **No feedback linearisation** (``cascade-nofl``, cascade-dob's gains, observer on):
  ``rmse_joint_mm`` 1.403 / 1.402 / 1.407 on noise seeds 0 / 7 / 11 (32 s) against
  cascade-dob's 0.0218 / 0.0215 / 0.0216 (64x); peak 3.4 mm, mean offset -0.46 mm,
  force-tracking error ``rmse_force_N`` 1467 N (cascade-dob 110 N), roughness 0.039 (over
  the 0.02 budget), no saturation; ``robust_ok`` false on every seed (17 s assessment:
  bulk modulus x 0.6 216-262 mm, loop gain x 2 188-189 mm peak error; the other variants
  seed 0: 3.1-3.6 mm). The removed term is not small: on cascade-dob's own 17 s run (seed 0) the
  drift :math:`f` of eq. 32 has RMS 1.36e5 N/s, the order of the whole command
  :math:`g_0 u` (1.67e5 N/s), and :math:`g/g_0` (eq. 33 over the run) spans 0.74-1.19
  (1st-99th percentile). The gains were tuned *with* the linearisation, so this measures
  the term inside the tuned law, not the best a linear force loop could do (not tuned).
- **No DOB, fixed prior: the sensitivity curve** (``extra["prior_curve"]``,
  ``prior_sensitivity.png``): prior = f x the mean true load (1325 N in the 32 s
  cascade-dob run of seed 0), runs of ``min(17 s, duration)``, seeds 0 / 7 / 11;
  ``rmse_joint_mm`` at f = 0.25 / 0.5 / 0.75 / 1 / 1.25 / 1.5 / 2: 0.585 / 0.415 / 0.265 /
  0.189 / 0.262 / 0.411 / 0.757 (the three seeds agree within 0.0005 mm), signed mean
  offset +0.55 mm at f = 0.25 to -0.73 mm at f = 2, saturated fraction 0 everywhere;
  cascade-dob on the same runs 0.0218 / 0.0213 / 0.0215. On this plant the curve is a
  smooth V with no knife edge and no seed dependence: the issue's "seed 7 saturates 75 %"
  is not reproduced with these gains. Cost: 30 runs (9 factors incl. the lo/mid/hi 0.96 /
  1.00 / 1.04, plus cascade-dob per seed), 5.2 s wall at 17 s and 3.0 s at the CI duration
  (8 s), so it is part of every run, CI included.

With imperfections on (the ``enabled = true`` copy as ``--rig``, its cached tuned gains
below; 32 s, seeds 0 / 7 / 11): ``cascade-nofl`` 26.4 / 26.6 / 26.0 mm RMS (cascade-dob
0.525 / 0.563 / 0.538; mean offset q_d - q of -19 to -20 mm: the legs run long; no saturation,
roughness 0.032-0.033, ``robust_ok`` false, nominal peak 65-69 mm). Fixed-prior curve (17 s, mean true
load 1397 N): f = 0.25 31.8 / 26.0 / 38.0 mm and f = 0.5 3.96 / 11.7 / 5.14 mm, valve at its
limit 99-100 % of the time (a bang-bang limit cycle; with the tuned boundary layer phi =
0.004 m/s the sliding term is nearly a sign function);
every f >= 0.75 diverges on all three seeds (both saturation fractions 1). Here the
knife edge is real: the only prior that keeps the reference is a low one, and the seed
moves its error by 3x (f = 0.5).

Plant imperfections (issue 15; ``[imperfections]`` of ``models/params/zju6dof.toml``,
``docs/plant.md``): the built-in rig ships the section with ``enabled = false`` (the
seed-000 calibration target is not reached with the sourced levels, ``docs/plant.md``).
Calibration measurement on that plant switched on (a temporary copy of the file with
``enabled = true`` as ``--rig FILE``; the shipped file unchanged): tuned **once** by
the policy (reported seed 0 -> tuning seed 1000), the same gains run on noise seeds
0 / 7 / 11 (32 s, mismatch seed 0; seeds 7 and 11 through :func:`optctl.tuning.fixed_gains`
with seed 0's gains — ``optctl run --seed 7`` would tune on noise seed 1007),
``rmse_joint_mm``:

- cascade-dob 0.525 / 0.563 / 0.538, ``robust_ok`` false on all three (no candidate
  met the policy);
- cascade-prior-lo/mid/hi 60-74 (lose the reference, saturated >= 99 %), false;
- cascade-nofl 26.4 / 26.6 / 26.0 (measured later, above: the tuned gains from the cache), false;
- p-ff 0.530 / 0.531 / 0.530, ``robust_ok`` true / false / false (loop gain x 2: 17 mm);
- p-ff-dir 0.528 / 0.528 / 0.527, true / true / false (loop gain x 2: 16.9 mm);
- pid 0.283 / 0.285 / 0.283, true / true / false (loop gain x 2: 14.9 mm).

Tuned gains: cascade-dob the least violating of 125 candidates (lam 48.6, phi 0.0040,
ki 759, ko 808, m 50.6; its loop-gain x 2 run diverges, flow gain -15 % reaches 11.9 mm;
roughness 0.018); p-ff Kp 33.0, Kv 4.30; p-ff-dir Kp 32.1, Kv 4.53, ratio 0.88; pid Kp
34.3, Ki 176, Kd 5.2e-4. **Done-when not met**: cascade-dob is not 1.5x below p-ff
(1.0x) and is 1.9x *above* the PID. Before (coordinate search, no robustness): pid
0.227, cascade-dob 0.298, p-ff 0.384 — that cascade (lam 100, phi 0.03, ki 300, ko 21)
fails the policy's loop-gain x 2 run on this plant (14.5 mm on the 17 s tuning run,
seed 1000; rmse 0.298, roughness 0.011), and so do the P+FF and PID of then (6 s,
seed 0: bulk modulus x 0.6 21.2 / 20.4 mm, loop gain x 2 21.8 / 10.8 mm from ~1 mm nominal). Evidence that
the physics, not only the search, limits the cascade here (17 s tuning runs, seed 1000,
lam 30-100, phi 0.03-0.1, ko 21, m 132): with force-loop gain ki <= 200 /s the legs do not
follow at all (15-36 mm RMS, peak error 59-92 mm: the proportional force loop cannot
drive the valve through the 3 % spool lap against the 2 x Coulomb breakaway), with
ki = 300 /s they track but have no gain margin of 2 (lam 100 / phi 0.03: 0.298 mm, x 2
run 14.5 mm; lam 30 / 0.03: 0.628 mm, 77.9 mm; lam 100 / 0.1: 0.585 mm, 12.0 mm). The
roughness comes from the one-sample computation delay: on 6 s runs (seed 1000), switching
off only the delay brings gains (lam 20, ki 300, ko 7) from 0.150 to 0.0026 and (lam 40.6,
ki 560, ko 7.1) from 0.229 to 0.0054; no other single imperfection changes it by more
than 11 %. The PID's integrator drives through the lap. The fixed-prior cascades, which share cascade-dob's
gains but lack the observer, lose the reference and saturate on every seed (the
issue's "knife edge" of noise seed 7 is now on every seed with these gains). The
direction-dependent P+FF gains nothing on this plant (tuned ratio 0.88; the per-valve
flow-gain asymmetry of 5 % and the lap dominate). ``robust_ok`` of the marginal
baselines flips between noise seeds (the loop-gain x 2 runs sit at 10-17 mm against the
10 mm bound).
"""

from __future__ import annotations

import numpy as np

from optctl.experiments._seed001_common import Seed001Experiment

__all__ = ["EXPERIMENT"]

EXPERIMENT = Seed001Experiment(
    name="seed001-dob-cascade",
    description=(
        "seed 001: cascade (force inner loop + DOB + sliding outer loop) vs fixed-prior variants, "
        "P+velocity feed-forward and PID on the 6-DOF hydraulic platform, heave 50 mm sin(pi t/8)"
    ),
    omega_rad_s=np.pi / 8,  # [rad/s] paper: z = 1540 + 50 sin(pi t / 8) mm
    amplitude_m=0.050,
    default_duration_s=32.0,  # two periods
    ci_duration_s=8.0,  # half a period: includes the velocity reversal at t = 4 s
    tune_s=17.0,  # the 1 s fade-in + one whole period: both directions and both reversals (t = 4, 12 s)
    prior_curve=True,  # extra["prior_curve"]: the fixed-prior sensitivity curve (docstring)
)
