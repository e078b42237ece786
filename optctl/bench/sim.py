"""Simulator speed: compile time (cold, cached), wall time and real-time factor.

Runs the ``pid-sine`` loop (6-DOF hydraulic platform, 500 Hz control, 5 kHz RK4, the
tuned-gain PID) for 20 s of simulated time, four ways:

1. the fused compiled loop (plant, sensors and law in one C call per 250 samples; the
   default whenever the law is a CasADi law);
2. the Python loop with compiled plant and compiled law;
3. the Python loop with compiled plant, law through CasADi's Python call;
4. the Python loop with plant and law through CasADi's Python call (no compilation).

Usage: ``optctl bench sim [--duration S] [--plant-rate HZ]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

__all__ = ["DESCRIPTION", "main"]

DESCRIPTION = "closed-loop simulator: compile time (cold/cached), wall time, real-time factor (C vs CasADi VM)"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="optctl bench sim", description=DESCRIPTION)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    ap.add_argument("--plant-rate", type=float, default=5000.0, help="RK4 rate [Hz]")
    a = ap.parse_args(argv)

    from optctl.laws.pid import joint_pid_law, pid_params
    from optctl.sim import simulate
    from optctl.sim.hydraulic_platform import HydraulicPlatformPlant
    from optctl.experiments.pid_sine import DT, HEAVE, RAMP_S
    from optctl.sim.reference import joint_reference, sine_pose_trajectory

    rows = []
    with tempfile.TemporaryDirectory() as cold:
        old = os.environ.get("OPTCTL_CACHE_DIR")
        os.environ["OPTCTL_CACHE_DIR"] = cold
        t0 = time.perf_counter()
        plant = HydraulicPlatformPlant(dt_s=DT, plant_rate_hz=a.plant_rate, mismatch=True)
        law_c = joint_pid_law(plant.n, DT).compiled()
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        HydraulicPlatformPlant(dt_s=DT, plant_rate_hz=a.plant_rate, mismatch=True)
        joint_pid_law(plant.n, DT).compiled()
        t_cached = time.perf_counter() - t0
        if old is None:
            del os.environ["OPTCTL_CACHE_DIR"]
        else:
            os.environ["OPTCTL_CACHE_DIR"] = old
    print(f"build incl. C generation + gcc, cold cache:   {t_cold:7.2f} s")
    print(f"build again, cached shared objects:          {t_cached:7.2f} s")

    t = np.arange(int(round(a.duration / DT))) * DT
    X, Xd, Xdd = sine_pose_trajectory(plant.design.X0, [HEAVE], t, ramp_s=RAMP_S)
    ref = joint_reference(plant.design, X, Xd, Xdd)
    p = pid_params(plant.n, 56.0, 56.0, 0.025)
    law_py = joint_pid_law(plant.n, DT)
    plant_vm = HydraulicPlatformPlant(dt_s=DT, plant_rate_hz=a.plant_rate, mismatch=True, compiled=False)
    t0 = time.perf_counter()
    simulate(plant, law_c, ref[:10], seed=0, params=p, fused=True)  # builds the fused loop
    print(f"fused closed-loop build (first run; cached after): {time.perf_counter() - t0:7.2f} s")
    for label, pl, law, dur, fz in (
        ("fused C loop (plant+sensors+law)", plant, law_c, a.duration, True),
        ("Python loop, plant C, law C", plant, law_c, a.duration, False),
        ("Python loop, plant C, law CasADi call", plant, law_py, a.duration, False),
        ("Python loop, plant+law CasADi call", plant_vm, law_py, min(a.duration, 2.0), False),
    ):
        n = int(round(dur / DT))
        t0 = time.perf_counter()
        tr = simulate(pl, law, ref[:n], seed=0, params=p, fused=fz)
        wall = time.perf_counter() - t0
        rows.append((label, dur, wall, dur / wall, tr.diverged))
    print(f"\n{'backend':<40} {'sim [s]':>8} {'wall [s]':>9} {'RT factor':>10}")
    for label, dur, wall, rtf, div in rows:
        print(f"{label:<40} {dur:8.1f} {wall:9.3f} {rtf:10.1f}" + ("  (diverged)" if div else ""))
    print(f"\ncompiled (fused) over CasADi-call loop: {rows[0][3] / rows[-1][3]:.0f}x; "
          f"goal RT factor >= 100: {'met' if rows[0][3] >= 100 else 'not met'}")
    print(f"plant RK4 rate {a.plant_rate:.0f} Hz, control 500 Hz, 6 legs, state dimension {plant.n * 4 + 13}")
    return 0
