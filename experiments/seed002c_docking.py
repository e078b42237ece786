r"""seed002c-docking — hybrid impedance control for auto-docking with a task sequencer (seed 002 §IV).

Plant (:class:`optctl.sim.contact_plant.DockingPlant`): the realistic 6-DOF hydraulic
platform (``zju6dof``, mismatched, mismatch seed 0) starting 90 mm above neutral,
carrying a heavy end-effector with a guide pin behind a 6-axis force plate; a target
on a stepper-driven sliding table moving ±100 mm in y at 50 mm/s and in z at 40 mm/s
(rounded triangle waves) from (133, −26, −93) mm relative to the end-effector's start;
a chamfered pin hole and a latch (``environment.toml [docking]``). Sensors: leg
lengths, chamber pressures, force plate (reads contact + end-effector inertial force),
vision relative pose at 50 Hz with 40 ms latency and noise, latch sensor. Contact is
integrated inside the 5 kHz RK4 stages.

Controllers — both are the docking FSM (:mod:`optctl.sequencer`: initialisation,
retraction to 300 mm, approaching once |e_y|, |e_z| < 10 mm, contacting, locked and
tracking, unlocked and return, finalisation; SAFETY suspends x when the target leaves
range or the lateral force passes 1000 N) composed with
:func:`optctl.laws.compliant.hybrid_impedance_law` (500 Hz inner loop with dynamic
pressure feedback and flow-load compensation, 100 Hz outer loop):

- ``hybrid-impedance``: selection ``S = diag(0, 1, 1, 0, 0, 0)`` (force control in y
  and z, position in x and the attitude; paper §IV-C), ``F_d = 0``.
- ``position-only``: ``S = 0`` — the same vision-servoed position control without the
  force loop.

Tuning (recorded in ``settings.json``):

1. Shared inner loop and vision gains (``kP``, ``k_fp``, ``k_PI`` in y/z) by coordinate
   search on the *position-only* controller over the contact-free part of the
   sequence (9 s: initialisation, retraction, approaching), noise seed 1000; cost =
   max relative y/z error while approaching [mm] + RMS force-plate reading [N] / 50
   (the heavy end-effector's inertial force: penalises vibration), x (1 + 10 sat).
   Result :data:`TUNED_SHARED`.
2. The force-loop integral gain ``k_FI`` of ``hybrid-impedance`` by a 1-D grid
   (:func:`tune_force_gain`) on the full sequence (noise seed 1000): the smallest peak
   lateral contact force among the runs that complete all seven stages. Result
   :data:`TUNED_K_FI` (ties within 5 % go to the smaller gain). ``k_FP`` is fixed at 2e-6 m/N (k_wall k_FP = 0.2).

Metrics: ``peak_contact_N`` (max true lateral contact force |f_y|, |f_z| over the
run), ``peak_contact_locked_N`` (same, locked-and-tracking stage),
``max_rel_err_approach_mm`` (max true |e_y|, |e_z| while approaching),
``stages_completed`` (7 when finalisation finished), ``time_to_lock_s`` (NaN if never
latched), ``safety_entries``. Paper: relative error < 10 mm while approaching, contact
forces < 300 N (limit 1000 N).

Paper criteria (issue 15, 002c: keep them; :func:`paper_criteria`): boolean metrics
``meets_stages`` (all 7 stages, not diverged), ``meets_contact_300N`` (peak lateral
contact force < :data:`CONTACT_LIMIT_N` = 300 N over the whole run),
``meets_approach_10mm`` (max true |e_y|, |e_z| < :data:`APPROACH_LIMIT_MM` = 10 mm
while approaching) and ``meets_paper_criteria`` (all three), for both controllers;
``settings.json`` ``paper_criteria`` holds, per controller and criterion, the value,
the margin to the limit, when and in which stage the worst value occurred, when the
limit was first crossed and every interval beyond it with its stages; the report
carries one sentence per controller (:func:`criteria_note`: which criterion is
missed, where, by how much).

Measured (duration, noise seed: hybrid-impedance | position-only; the run takes
4 - 10 s here):

- 58 s (default), seed 0: 7 stages, contact 227 N (in CONTACT, 11.40 s), approach
  4.99 mm: meets all | 7 stages, approach 4.31 mm, contact **451 N**: misses 300 N by
  151 N (x1.50), peak in y at 25.66 s in LOCKED, first above 300 N at 11.85 s
  (CONTACT, 0.06 s), then 28.2 s of the 34 s LOCKED stage above 300 N.
- 58 s, seed 7: 7, 194 N, 4.81 mm: meets all | 7, 3.92 mm, **448 N** (+148 N, y,
  25.67 s, LOCKED; first above at 12.68 s on entering LOCKED; 27.7 s above).
- 58 s, seed 11: 7, 197 N, 5.61 mm: meets all | 7, 4.21 mm, **435 N** (+135 N, y,
  14.43 s, LOCKED; first above at 12.66 s; 27.5 s above).
- 30 s (CI, 6 s locked), seeds 0 / 7 / 11: hybrid-impedance 227 / 194 / 197 N,
  4.99 / 4.81 / 5.61 mm, meets all; position-only 397 / 430 / 435 N (+97 / +130 /
  +135 N, all in LOCKED, 5.0 - 5.5 s of the 6 s above 300 N), 4.31 / 3.92 / 4.21 mm.

So position-only fails exactly one criterion, the contact force, and fails it in the
locked-and-tracking stage (the latched interface follows the moving target on the
position loop alone); it completes the sequence, and its approach error is below
10 mm too (3.9 - 4.3 mm, vs 4.8 - 5.6 mm for hybrid-impedance). The
hybrid-impedance peak is in the CONTACT stage (pin insertion), its locked-stage peak
is 208 / 181 / 181 N. The axial (x) contact force, outside the paper's y/z
criterion, reaches 650 - 725 N for both (pin pushed home; below the 1000 N limit).

Imperfection levels in effect: ``zju6dof`` with the default
:class:`~optctl.sim.hydraulic_platform.MismatchSpec` (mismatch seed 0: valve
flow-gain spread 5 %, valve-bandwidth spread 10 %, bulk modulus x0.85, friction x1.3
+- 20 %, leakage x2, payload x1.1, no null bias, no geometric error); the rig file's
issue-15 ``[imperfections]`` are off (``enabled = false``, not switched here). The
contact plant follows that section as the platform plant does
(``DockingPlant(imperfections=...)``, default: the file's switch; same levels,
per-valve draws, command path, leg physics, supply state and sensor offsets,
``docs/plant.md``), so switching it on puts seed 000/001's imperfections on this
plant; this experiment takes no rig option: measured with the plant built by
:func:`docking_setup` with ``imperfections=True`` (identical to a copy of
``zju6dof.toml`` with ``enabled = true``), gains as tuned on the ideal plant, not
retuned. Noise seed 0, 30 s: hybrid-impedance 7 stages, approach 8.04 mm, contact
**1199 N** (y, LOCKED, 17.42 s; first above 300 N at 11.69 s in CONTACT; 5.05 s
above) | position-only 7 stages, 9.30 mm, **818 N** (y, LOCKED, 17.26 s; first above
at 11.34 s in CONTACT; 5.62 s above): both miss 300 N, both still meet the stages and
10 mm (approach 4.99 -> 8.04 and 4.31 -> 9.30 mm), and hybrid-impedance is now the
worse one in contact force. 58 s, seed 0: 1373 N (26.2 s above 300 N) | 1047 N (24.4
s), approach as at 30 s. 30 s, seeds 7 / 11: 1098 / 1140 N, 7.78 / 8.46 mm | 775 /
661 N, 9.14 / 9.22 mm. The lateral peaks pass the 1000 N limit (hybrid-impedance on
every run, position-only at 58 s; hybrid-impedance's axial force 1693 N on seed 7);
SAFETY is not entered (``safety_entries`` 0). Supply
minimum 13.42 MPa (of 14.0). One imperfection switched off at a time (30 s, seed 0,
measured outside the experiment): the valve hysteresis (3 % play) causes it —
without it hybrid-impedance gives 235 N, 7.04 mm and meets all three criteria,
position-only 559 N, 5.41 mm; each other one off alone leaves hybrid-impedance at
1003 - 1222 N (null bias and drift off 1003 N, lap off 1031 N, delay off 1056 N).
**Retuned on that plant** by the same recorded procedure (:func:`tune_shared_gains`
then :func:`tune_force_gain`, noise seed 1000, the plant built with
``imperfections=True``; 24 s of tuning): shared ``kP`` 58.8, ``k_fp`` 1e-7, ``k_PI``
10 (ideal plant, :data:`TUNED_SHARED`: 29.4, 5e-8, 14), cost 8.48 (24 evaluations); ``k_FI`` 4e-4 (grid 5e-5 / 1e-4 / 2e-4 / 4e-4 / 8e-4: peak contact 656 /
648 / 566 / 254 N, 8e-4 completes only 2 stages). With those gains, 30 s: seed 0
hybrid-impedance 244 N, 5.83 mm, 7 stages (meets all three criteria) | position-only
544 N, 5.81 mm (fails contact); seed 7: 238 N, 6.02 mm | 581 N, 6.50 mm; seed 11:
260 N, 5.96 mm | 551 N, 6.37 mm. 58 s, seed 0 (34 s locked): hybrid-impedance **307 N**
(misses 300 N by 7 N; the grid chose ``k_FI`` on 30 s runs), 5.83 mm | position-only
606 N. These gains are not the experiment's (the package ships the ideal-plant
section off and :data:`TUNED_SHARED` / :data:`TUNED_K_FI` tuned for it); measured
with ``/tmp`` scripts that set them, 2026-12-24.
Sensors: vision 50 Hz, 40 ms latency, noise 0.5 / 0.3 / 0.3 mm; force plate 3 N
noise; leg and pressure sensors of ``zju6dof.toml``.

Calibration and where the result still disagrees with the paper: nothing is
calibrated to the paper's numbers here. The contact stiffnesses are representative
values, not the paper's (``environment.toml``: wall and lock 1e5 N/m, face 2e5 N/m),
so 300 N is 3 mm of relative error on the latched interface, and position-only's
miss by 100 - 150 N depends on that choice; the paper reports only the compliant
controller (< 300 N, < 10 mm), which this plant reproduces; it gives no
position-only docking run to compare with.

Sequencer: by default the numpy FSM :class:`optctl.sequencer.SequencedController`
around the compiled law. ``Docking002c(sequencer="casadi")`` — and the ``c`` backend
(``optctl run seed002c-docking --backend c``) — instead run the whole controller as one
CasADi function, :func:`optctl.laws.docking_sequencer.docking_controller_law` (the
code-generatable FSM calling the same law), compiled to C or, with ``--backend c``, the
generated embedded package in the loop. The ``casadi`` sequencer reproduces the numpy
runs bit for bit (``tests/test_docking_sequencer_casadi.py``: the CI-length run, every
logged signal identical).

Durations: the locked-and-tracking stage lasts ``max(3, duration − 24) s`` (paper:
34 s, from 51 s to 85 s, in the 58 s default); CI runs 30 s (6 s locked).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from optctl.exceptions import ConfigError
from optctl.laws.compliant import HybridImpedanceGains, hybrid_impedance_law
from optctl.models.environment import load_environment_params
from optctl.runner import ControllerRun, Experiment, ExperimentResult, Progress
from optctl.sequencer import SequencedController, SequencerParams, Stage, transitions_from_stages
from optctl.sim import simulate
from optctl.sim.contact_plant import DockingPlant

__all__ = ["EXPERIMENT", "Docking002c", "docking_setup", "docking_params", "TUNED_SHARED", "TUNED_K_FI",
           "tune_shared_gains", "tune_force_gain", "docking_gains", "paper_criteria", "criteria_note",
           "PAPER_STAGES", "CONTACT_LIMIT_N", "APPROACH_LIMIT_MM"]

PAPER_STAGES = 7  # seed 002 (c): all seven stages of the task sequence, initialisation .. finalisation
CONTACT_LIMIT_N = 300.0  # [N] seed 002 (c): "contact forces in y and z kept below 300 N"
APPROACH_LIMIT_MM = 10.0  # [mm] seed 002 (c): "relative position error < 10 mm while approaching"

DT = 0.002  # [s] inner rate 500 Hz
DT_OUTER = 0.01  # [s] outer rate 100 Hz
Z_START_M = 0.09  # [m] start height above the neutral pose (keeps the docking workspace inside the strokes)
K_FP = 2e-6  # [m/N]
# tune_shared_gains(): 17 evaluations, cost 5.34 (approach error 4.05 mm, plate RMS 64 N, no saturation)
TUNED_SHARED: dict[str, float] = {"kP": 29.4, "k_fp": 5e-8, "k_PI": 14.0}
SHARED_PROCEDURE = ("coordinate search over kP, k_fp, k_PI(y,z); multiples 0.5, 0.7, 1.4, 2; 2 sweeps; start 30, "
                    "1e-7, 10; position-only; 9 s (init/retract/approach); noise seed 1000; cost = max approach "
                    "|e_yz| [mm] + RMS plate force [N]/50, x (1 + 10 sat)")
# tune_force_gain() peaks (seed 1000): 5e-5: 393 N, 1e-4: 430 N, 2e-4: 309 N, 4e-4: 193 N, 8e-4: 192 N
# (all 7 stages); 4e-4 and 8e-4 tie within 5 %, the smaller gain is kept (stability margin).
TUNED_K_FI = 4e-4  # [m/(N s)]
FORCE_PROCEDURE = ("1-D grid k_FI in (5e-5, 1e-4, 2e-4, 4e-4, 8e-4) m/(N s) on hybrid-impedance, full "
                   "sequence (30 s, 6 s locked), noise seed 1000; lowest peak lateral contact force among runs "
                   "completing all 7 stages, ties within 5 % to the smaller gain")


def docking_gains(shared: dict[str, float], force: bool, k_FI: float = TUNED_K_FI) -> HybridImpedanceGains:
    """Gains of either controller: shared inner/vision part, force part only if ``force``."""
    S = (0.0, 1.0, 1.0, 0.0, 0.0, 0.0) if force else (0.0,) * 6
    return HybridImpedanceGains(
        kP_per_m=shared["kP"], kI_per_m_s=5.0, k_fp_per_Pa=shared["k_fp"], Tp_s=0.05, use_h=1.0,
        k_PI_per_s=(4.0, shared["k_PI"], shared["k_PI"], 2.0, 2.0, 2.0),
        k_FP_m_per_N=(0.0, K_FP, K_FP, 0.0, 0.0, 0.0) if force else 0.0,
        k_FI_m_per_Ns=(0.0, k_FI, k_FI, 0.0, 0.0, 0.0) if force else 0.0, S=S)


def sequencer_params(duration_s: float) -> SequencerParams:
    return SequencerParams(dt_s=DT, t_locked_s=float(max(3.0, duration_s - 24.0)), v_approach_m_s=0.03)


SEQUENCERS = ("numpy", "casadi")


def docking_setup(duration_s: float, sequencer: str = "numpy"):
    """``(plant, controller)`` of the experiment for a run of ``duration_s`` [s].

    The :class:`DockingPlant` (environment parameters of the package, start pose
    ``Z_START_M`` above the 1.540 m neutral height, mismatch seed 0) and the hybrid
    impedance law under the docking sequencer (its locked stage lasts until 24 s
    before the end, :func:`sequencer_params`): ``sequencer`` ``"numpy"``
    (:class:`SequencedController`, the law compiled) or ``"casadi"`` (one compiled
    :class:`~optctl.protocol.CasadiLaw`, the codegen target ``docking_hybrid``)."""
    ep = load_environment_params()
    X_s = np.array([0.0, 0.0, 1.540 + Z_START_M, 0.0, 0.0, 0.0])
    plant = DockingPlant(env_params=ep, X_init=X_s, dt_s=DT, mismatch=True, mismatch_seed=0)
    law = hybrid_impedance_law(plant.design, DT, DT_OUTER, X_start=X_s)
    if sequencer == "numpy":
        ctl = SequencedController(law.compiled(), sequencer_params(duration_s))
    elif sequencer == "casadi":
        from optctl.laws.docking_sequencer import docking_controller_law

        ctl = docking_controller_law(law, sequencer_params(duration_s)).compiled()
    else:
        raise ConfigError(f"sequencer must be one of {SEQUENCERS}, got {sequencer!r}")
    return plant, ctl


def docking_params(ctl, gains: HybridImpedanceGains) -> np.ndarray:
    """The parameter vector of a :func:`docking_setup` controller: the law gains ``gains``
    (+ the sequencer thresholds' defaults of a CasadiLaw)."""
    g = gains.vector()
    return np.concatenate([g, ctl.default_params()[len(g):]])


def _run(plant, ctl, duration_s: float, gains: HybridImpedanceGains, seed: int, progress=None):
    N = int(round(duration_s / DT))
    return simulate(plant, ctl, np.zeros((N, 0)), seed=seed, params=docking_params(ctl, gains), progress=progress)


def _summary(tr) -> dict[str, float]:
    stage = tr.diag[:, -2].astype(int)
    fyz = np.maximum(np.abs(tr.truth["fc_y_N"]), np.abs(tr.truth["fc_z_N"]))
    eyz = np.maximum(np.abs(tr.truth["e_y_m"]), np.abs(tr.truth["e_z_m"]))
    app = stage == Stage.APPROACH
    lk = stage == Stage.LOCKED
    done = int(stage[-1]) == Stage.DONE
    reached = int(stage[(stage <= Stage.FINAL)].max()) if np.any(stage <= Stage.FINAL) else 0
    locked_t = tr.t_s[lk][0] if lk.any() else float("nan")
    trans = transitions_from_stages(tr.t_s, stage)
    return {
        "peak_contact_N": float(fyz.max()),
        "peak_contact_locked_N": float(fyz[lk].max()) if lk.any() else float("nan"),
        "max_rel_err_approach_mm": 1e3 * float(eyz[app].max()) if app.any() else float("nan"),
        "stages_completed": float(7 if done else max(0, reached - 1)),
        "time_to_lock_s": float(locked_t),
        "safety_entries": float(sum(1 for _, _, b in trans if b == Stage.SAFETY)),
        "peak_contact_x_N": float(np.abs(tr.truth["fc_x_N"]).max()),
        "sat_fraction": float(np.mean(tr.status == 1)),
    }


def _stage_name(v) -> str:
    return Stage(int(v)).name


def _runs_of(mask: np.ndarray, t_s: np.ndarray, stage: np.ndarray, dt_s: float) -> list[dict[str, Any]]:
    """Contiguous runs of ``mask``: ``[{"t_start_s", "t_end_s", "duration_s", "stages"}]``."""
    if not mask.any():
        return []
    m = mask.astype(int)
    starts = list(np.nonzero(np.diff(np.r_[0, m]) == 1)[0])
    ends = list(np.nonzero(np.diff(np.r_[m, 0]) == -1)[0])
    return [{"t_start_s": float(t_s[a]), "t_end_s": float(t_s[b]) + dt_s, "duration_s": float(b - a + 1) * dt_s,
             "stages": sorted({_stage_name(v) for v in stage[a:b + 1]})} for a, b in zip(starts, ends)]


def paper_criteria(tr, summary: dict[str, float] | None = None) -> tuple[dict[str, bool], dict[str, Any]]:
    r"""The paper's three acceptance criteria on a docking run, and where each is missed.

    Seed 002 (c) (``shared/docs/seed-equations.md``): all :data:`PAPER_STAGES` = 7
    stages completed; the lateral contact force kept below :data:`CONTACT_LIMIT_N`,
    :math:`\max_t \max(|f_{c,y}|, |f_{c,z}|) < 300` N over the whole run (true contact
    force on the end-effector); the relative position error below
    :data:`APPROACH_LIMIT_MM` while approaching,
    :math:`\max_{t \in \text{APPROACH}} \max(|e_y|, |e_z|) < 10` mm (true relative pose).

    Parameters
    ----------
    tr : Trace
        A docking run (:func:`docking_setup` controller: stage in ``diag[:, -2]``).
    summary : dict, optional
        :func:`_summary` of ``tr`` (computed if not given).

    Returns
    -------
    flags : dict
        ``meets_stages``, ``meets_contact_300N``, ``meets_approach_10mm`` and
        ``meets_paper_criteria`` (all three).
    detail : dict
        Per criterion the measured value, the limit, the margin (``limit - value``:
        negative = missed by that much), when and in which stage the worst value
        occurred, when the limit was first crossed, and the intervals spent beyond it
        (with the stages they cover); for the stages, the stage the run ended in and
        since when. ``failed`` lists the missed criteria.
    """
    m = _summary(tr) if summary is None else summary
    t = tr.t_s
    dt = float(t[1] - t[0]) if len(t) > 1 else DT
    stage = tr.diag[:, -2].astype(int)
    fy, fz = np.abs(tr.truth["fc_y_N"]), np.abs(tr.truth["fc_z_N"])
    fyz = np.maximum(fy, fz)
    ey, ez = np.abs(tr.truth["e_y_m"]), np.abs(tr.truth["e_z_m"])
    eyz = 1e3 * np.maximum(ey, ez)
    detail: dict[str, Any] = {}
    # stages
    trans = transitions_from_stages(t, stage)
    n_done = int(m["stages_completed"])
    detail["stages"] = {"required": PAPER_STAGES, "completed": n_done, "margin": n_done - PAPER_STAGES,
                        "final_stage": _stage_name(stage[-1]),
                        "final_stage_since_s": float(trans[-1][0]) if trans else float(t[0]),
                        "diverged": bool(tr.diverged), "message": tr.message if tr.diverged else ""}
    # contact
    k = int(np.argmax(fyz))
    above = fyz >= CONTACT_LIMIT_N
    first = int(np.argmax(above)) if above.any() else None
    detail["contact"] = {
        "limit_N": CONTACT_LIMIT_N, "peak_N": float(fyz[k]), "margin_N": CONTACT_LIMIT_N - float(fyz[k]),
        "peak_ratio": float(fyz[k]) / CONTACT_LIMIT_N, "peak_t_s": float(t[k]), "peak_stage": _stage_name(stage[k]),
        "peak_axis": "y" if fy[k] >= fz[k] else "z",
        "first_above_t_s": None if first is None else float(t[first]),
        "first_above_stage": None if first is None else _stage_name(stage[first]),
        "time_above_s": float(above.sum()) * dt,
        "time_above_by_stage_s": {_stage_name(v): float(np.sum(above & (stage == v))) * dt
                                  for v in np.unique(stage[above])},
        "intervals_above": _runs_of(above, t, stage, dt),
    }
    # approach
    app = stage == Stage.APPROACH
    if app.any():
        ia = np.nonzero(app)[0]
        j = int(ia[np.argmax(eyz[app])])
        over = app & (eyz >= APPROACH_LIMIT_MM)
        f2 = int(np.argmax(over)) if over.any() else None
        detail["approach"] = {
            "limit_mm": APPROACH_LIMIT_MM, "max_mm": float(eyz[j]), "margin_mm": APPROACH_LIMIT_MM - float(eyz[j]),
            "max_t_s": float(t[j]), "max_axis": "y" if ey[j] >= ez[j] else "z",
            "approach_from_s": float(t[ia[0]]), "approach_to_s": float(t[ia[-1]]) + dt,
            "first_above_t_s": None if f2 is None else float(t[f2]), "time_above_s": float(over.sum()) * dt,
            "intervals_above": _runs_of(over, t, stage, dt),
        }
    else:
        detail["approach"] = {"limit_mm": APPROACH_LIMIT_MM, "max_mm": None, "margin_mm": None,
                              "note": "never approached"}
    flags = {
        "meets_stages": bool(n_done == PAPER_STAGES and not tr.diverged),
        "meets_contact_300N": bool(fyz[k] < CONTACT_LIMIT_N),
        "meets_approach_10mm": bool(app.any() and detail["approach"]["max_mm"] < APPROACH_LIMIT_MM),
    }
    flags["meets_paper_criteria"] = bool(all(flags.values()))
    detail["failed"] = [c for c, f in (("stages", flags["meets_stages"]), ("contact_300N", flags["meets_contact_300N"]),
                                       ("approach_10mm", flags["meets_approach_10mm"])) if not f]
    return flags, detail


def criteria_note(flags: dict[str, bool], detail: dict[str, Any]) -> str:
    """One sentence per missed criterion (which, when, in which stage, by how much), for the report."""
    if flags["meets_paper_criteria"]:
        c, a = detail["contact"], detail["approach"]
        return (f"meets the paper's criteria: 7/7 stages, peak contact {c['peak_N']:.0f} N < 300 N, approach "
                f"error {a['max_mm']:.2f} mm < 10 mm")
    parts = []
    st = detail["stages"]
    if not flags["meets_stages"]:
        parts.append(f"stages {st['completed']}/7: ended in {st['final_stage']} (since t = "
                     f"{st['final_stage_since_s']:.2f} s)" + (f", {st['message']}" if st["message"] else ""))
    c = detail["contact"]
    if not flags["meets_contact_300N"]:
        parts.append(f"contact {c['peak_N']:.0f} N > 300 N by {-c['margin_N']:.0f} N (x{c['peak_ratio']:.2f}; peak in "
                     f"{c['peak_axis']} at t = {c['peak_t_s']:.2f} s, {c['peak_stage']}; first above 300 N at t = "
                     f"{c['first_above_t_s']:.2f} s, {c['first_above_stage']}; {c['time_above_s']:.2f} s above)")
    a = detail["approach"]
    if not flags["meets_approach_10mm"]:
        if a["max_mm"] is None:
            parts.append("approach error: the sequence never reached APPROACH")
        else:
            parts.append(f"approach error {a['max_mm']:.2f} mm > 10 mm by {-a['margin_mm']:.2f} mm (in "
                         f"{a['max_axis']} at t = {a['max_t_s']:.2f} s; {a['time_above_s']:.2f} s above)")
    return "fails the paper's criteria: " + "; ".join(parts)


def tune_shared_gains(seed: int = 1000):
    """Rerun procedure 1 (see the module docstring); returns ``(best, cost, log)``."""
    from optctl.tuning import coordinate_search

    plant, ctl = docking_setup(30.0)

    def cost(g):
        tr = _run(plant, ctl, 9.0, docking_gains(g, force=False), seed)
        if tr.diverged:
            return float("inf")
        st = tr.diag[:, -2]
        m = (st == Stage.APPROACH) | (st == Stage.SAFETY)
        if not m.any():
            return float("inf")
        e = np.abs(np.vstack([tr.truth["e_y_m"], tr.truth["e_z_m"]]).T[m]).max()
        Fi = np.linalg.norm(tr.y[tr.t_s > 1.0, 18:21], axis=1)
        sat = float(np.mean(tr.status == 1))
        return (1e3 * e + np.sqrt(np.mean(Fi**2)) / 50.0) * (1.0 + 10.0 * sat)

    x0 = {"kP": 30.0, "k_fp": 1e-7, "k_PI": 10.0}
    mult = np.array([0.5, 0.7, 1.4, 2.0])
    r = coordinate_search(cost, x0, factors=tuple(mult), sweeps=2)
    return r.gains, r.cost, r.log


def tune_force_gain(seed: int = 1000, grid=(5e-5, 1e-4, 2e-4, 4e-4, 8e-4), duration_s: float = 30.0):
    """Rerun procedure 2; returns ``(best k_FI, table)``."""
    plant, ctl = docking_setup(duration_s)
    table = []
    for k in grid:
        tr = _run(plant, ctl, duration_s, docking_gains(TUNED_SHARED, True, k), seed)
        s = _summary(tr)
        table.append((k, s["peak_contact_N"], s["stages_completed"], tr.diverged))
    ok = [row for row in table if row[2] == 7 and not row[3]]
    if not ok:
        return None, table
    f_min = min(r[1] for r in ok)
    best = min(r[0] for r in ok if r[1] <= 1.05 * f_min)  # ties within 5 %: the smaller gain
    return best, table


class Docking002c(Experiment):
    name = "seed002c-docking"
    description = ("seed 002c: vision/force hybrid impedance docking with a 7-stage task sequencer vs "
                   "position-only (vision) control, target moving +-100 mm at 50/40 mm/s")
    default_duration_s = 58.0  # locked and tracking for 34 s, as the paper (51 s -> 85 s)
    ci_duration_s = 30.0

    def __init__(self, sequencer: str = "numpy") -> None:
        if sequencer not in SEQUENCERS:
            raise ConfigError(f"sequencer must be one of {SEQUENCERS}, got {sequencer!r}")
        self.sequencer = sequencer

    def run(self, duration_s: float, seed: int, progress: Progress) -> ExperimentResult:
        from optctl.sim.loop import CONTROLLER_BACKEND

        sequencer = "casadi" if CONTROLLER_BACKEND.get() == "c" else self.sequencer
        plant, ctl = docking_setup(duration_s, sequencer)
        runs = []
        extra: dict[str, Any] = {
            "mismatch": plant.mismatch_report,
            "tuning": {"shared": TUNED_SHARED, "shared_procedure": SHARED_PROCEDURE, "k_FI": TUNED_K_FI,
                       "force_procedure": FORCE_PROCEDURE, "k_FP": K_FP},
            "sequencer": {k: v for k, v in sequencer_params(duration_s).__dict__.items()},
        }
        for name, force in (("hybrid-impedance", True), ("position-only", False)):
            progress.start(name)
            g = docking_gains(TUNED_SHARED, force)
            tr = _run(plant, ctl, duration_s, g, seed, progress.update)
            progress.done()
            extra[f"gains_{name}"] = g.as_dict()
            stage = tr.diag[:, -2].astype(int)
            extra[f"transitions_{name}"] = [
                {"t_s": t, "from": Stage(a).name, "to": Stage(b).name} for t, a, b in transitions_from_stages(tr.t_s, stage)
            ]
            series = {
                "t_s": tr.t_s, "stage": stage, "x_cmd_m": tr.diag[:, -1],
                "e_true_m": np.vstack([tr.truth["e_x_m"], tr.truth["e_y_m"], tr.truth["e_z_m"]]).T,
                "e_vision_m": tr.y[:, 24:27], "f_contact_N": np.vstack([tr.truth["fc_x_N"], tr.truth["fc_y_N"],
                                                                        tr.truth["fc_z_N"]]).T,
                "F_plate_N": tr.y[:, 18:21], "X_true": tr.truth["X"],
                "target_m": np.vstack([tr.truth["pT_x_m"], tr.truth["pT_y_m"], tr.truth["pT_z_m"]]).T,
                "latched": tr.truth["latched"], "u": tr.u,
            }
            units = {"t_s": "s", "stage": "1 (Stage enum)", "x_cmd_m": "m", "e_true_m": "m", "e_vision_m": "m",
                     "f_contact_N": "N (on the end-effector)", "F_plate_N": "N", "X_true": "m, rad",
                     "target_m": "m", "latched": "1", "u": "1"}
            summ = _summary(tr)
            flags, detail = paper_criteria(tr, summ)
            extra.setdefault("paper_criteria", {})[name] = {**flags, **detail}
            note = criteria_note(flags, detail)
            msg = f"{tr.message}; {note}" if tr.message else note
            runs.append(ControllerRun(name, {**summ, **flags}, tr.diverged, msg, series, units))
        extra["paper_criteria_limits"] = {"stages": PAPER_STAGES, "contact_N": CONTACT_LIMIT_N,
                                          "approach_mm": APPROACH_LIMIT_MM}
        return ExperimentResult(self.name, seed, duration_s, runs, extra)

    def plot(self, result: ExperimentResult, out_dir: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        colours = {1: "#dddddd", 2: "#fde0c5", 3: "#c8e6c9", 4: "#ffe082", 5: "#b3e5fc", 6: "#e1bee7",
                   7: "#eeeeee", 8: "#ff8a80", 9: "#ffffff"}
        paths = []
        for r in result.runs:
            s = r.series
            t = s["t_s"]
            fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
            st = s["stage"]
            edges = np.r_[0, np.nonzero(np.diff(st))[0] + 1, len(st)]
            for a in ax:
                for i0, i1 in zip(edges[:-1], edges[1:]):
                    a.axvspan(t[i0], t[min(i1, len(t) - 1)], color=colours.get(int(st[i0]), "w"), alpha=0.6, lw=0)
            for i0 in edges[:-1]:
                ax[0].text(t[i0], 1.0, Stage(int(st[i0])).name[:4], transform=ax[0].get_xaxis_transform(),
                           fontsize=6, va="bottom", rotation=45)
            ax[0].plot(t, 1e3 * s["e_true_m"][:, 0], label="relative x (true)")
            ax[0].plot(t, 1e3 * s["x_cmd_m"], "k--", label="commanded relative x")
            ax[0].set_ylabel("x [mm]")
            ax[1].plot(t, 1e3 * s["e_true_m"][:, 1], label="e_y true")
            ax[1].plot(t, 1e3 * s["e_true_m"][:, 2], label="e_z true")
            ax[1].plot(t, 1e3 * s["e_vision_m"][:, 1], ":", lw=0.8, label="e_y vision")
            ax[1].axhline(10, color="k", lw=0.6)
            ax[1].axhline(-10, color="k", lw=0.6)
            ax[1].set_ylabel("relative error [mm]")
            ax[1].set_ylim(-30, 30)
            ax[2].plot(t, s["f_contact_N"][:, 1], label="contact y")
            ax[2].plot(t, s["f_contact_N"][:, 2], label="contact z")
            ax[2].axhline(300, color="g", lw=0.6, ls="--")
            ax[2].axhline(-300, color="g", lw=0.6, ls="--")
            ax[2].axhline(1000, color="r", lw=0.6)
            ax[2].axhline(-1000, color="r", lw=0.6)
            ax[2].set_ylabel("force [N]")
            ax[3].plot(t, 1e3 * (s["target_m"][:, 1] - s["target_m"][0, 1]), label="target y")
            ax[3].plot(t, 1e3 * (s["target_m"][:, 2] - s["target_m"][0, 2]), label="target z")
            ax[3].plot(t, 1e3 * (s["X_true"][:, 1] - s["X_true"][0, 1]), "--", label="platform y")
            ax[3].plot(t, 1e3 * (s["X_true"][:, 2] - s["X_true"][0, 2]), "--", label="platform z")
            ax[3].set_ylabel("motion [mm]")
            ax[3].set_xlabel("t [s]")
            for a in ax:
                a.grid(True, lw=0.3)
                a.legend(fontsize=7, loc="upper right")
            fig.suptitle(f"{r.name}: stages {int(r.metrics['stages_completed'])}/7, peak contact "
                         f"{r.metrics['peak_contact_N']:.0f} N", fontsize=10)
            fig.tight_layout()
            p = out_dir / f"docking_{r.name}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)
        return paths


EXPERIMENT = Docking002c()
