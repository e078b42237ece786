"""Registry of code-generation targets: every law the team writes becomes a C package.

:func:`targets` maps a target name (also the C prefix) to ``(description,
factory)`` where ``factory() -> CasadiLaw`` builds the law with its default
parameters. A target may also register a closed-loop trajectory maker
``trajectory(law) -> (Y, R)`` used to record the C test data and for the SIL
equivalence test (:func:`trajectory_for`); without one a seeded synthetic
excitation is used.

Adding a law
------------
Either call :func:`register` from this module's ``_builtin()`` list, or define in
any module of ``optctl.laws``, ``optctl.estimators`` or ``optctl.mpc``::

    CODEGEN_TARGETS = {"name": ("description", factory)}            # or
    CODEGEN_TARGETS = {"name": ("description", factory, trajectory)}  # or
    CODEGEN_TARGETS = {"name": ("description", factory, trajectory, n_legs)}

which is discovered automatically (a module that fails to import is skipped with a
warning so one broken law never hides the others).

Targets for any rig
-------------------
A target that is not tied to one rig by nature registers with ``rig_legs=n``: its
factory is then ``factory(rig=None)`` and its maker ``trajectory(law, rig=None)``
(``rig`` an :class:`optctl.rig.Rig` with ``n`` legs; ``None`` = the built-in
``zju6dof``), so ``optctl codegen NAME --rig FILE`` builds the law for that rig and
records its replay trajectory on that rig's simulated plant
(:func:`optctl.codegen.package.generate`). :func:`rig_legs` tells which targets
accept a rig (today: ``pid6``, ``cascade6``, ``cascade_ik6``, ``sync_cascade6``,
``dob6``, ``diff_lpf6``, ``kalman6`` and the linear MPC laws ``mpc20_leg``,
``mpc20_leg_osqp``, ``mpc20``, ``ccmpc20``, ``ofmpc20_leg``, built by the public recipe
:func:`optctl.mpc.builders.linear_mpc_for_rig`, and the nonlinear ``nmpc_rti``, the split RTI
of :mod:`optctl.codegen.nmpc_dense`); a
discovered ``CODEGEN_TARGETS`` entry declares it with a fourth item ``n_legs``.
:data:`TIED_TO` names the rig of the others that are known to be tied to one.
"""

from __future__ import annotations

import importlib
import pkgutil
import warnings
from typing import Callable, NamedTuple

import numpy as np

from optctl.protocol import CasadiLaw

__all__ = ["Target", "targets", "register", "trajectory_for", "rig_legs", "TIED_TO", "DISCOVERY_PACKAGES", "DISCOVERY_MODULES"]

DISCOVERY_PACKAGES = ("optctl.laws", "optctl.estimators", "optctl.mpc")
#: Modules above this layer whose ``CODEGEN_TARGETS`` are registered too, imported by
#: name (plugin discovery, never a static import): targets bound to an experiment.
DISCOVERY_MODULES = ("optctl.experiments._codegen_targets",)

TrajectoryMaker = Callable[[CasadiLaw], tuple[np.ndarray, np.ndarray]]


class Target(NamedTuple):
    """A generatable law: unpacks as ``(description, factory)``."""

    description: str
    factory: Callable[[], CasadiLaw]


_REGISTRY: dict[str, Target] = {}
_TRAJ: dict[str, TrajectoryMaker] = {}
_RIG_LEGS: dict[str, int] = {}
_DISCOVERED = False

#: Targets tied to one rig by nature: name -> (rig, why), for the error message.
TIED_TO: dict[str, tuple[str, str]] = {
    "alloc8": ("shaking_table", "8-actuator allocation of the HPM-2AR table"),
    "cascade_qp8": ("shaking_table", "8-actuator shaking-table cascade with its allocation QP"),
    "mpc_alloc8": ("shaking_table", "allocation-aware MPC of the 8-actuator table"),
    "shaking_table_hybrid": ("shaking_table", "8-actuator internal-force law"),
    "parallel_force": ("zju6dof", "seed-002a test rig with a 7th actuator and load cells"),
    "hybrid_impedance": ("zju6dof", "seed-002c docking rig (force plate, vision)"),
    "docking_sequencer": ("zju6dof", "seed-002c docking sequence"),
    "ajs3": ("planar3rrr", "planar 3-RRR robot"),
    "tracking3": ("planar3rrr", "planar 3-RRR robot"),
    "cc_se2": ("planar3rrr", "planar 3-RRR robot"),
    "cc_se1": ("planar3rrr", "planar 3-RRR robot"),
    "apd3": ("planar3rrr", "planar 3-RRR robot"),
}


def register(
    name: str,
    description: str,
    factory: Callable[[], CasadiLaw],
    trajectory: TrajectoryMaker | None = None,
    *,
    rig_legs: int | None = None,
) -> None:
    """Add (or replace) target ``name``; ``name`` must be a valid C prefix.

    ``rig_legs=n`` declares that the target accepts any ``n``-leg rig: ``factory(rig)``
    and ``trajectory(law, rig)`` then take it (see the module docstring)."""
    from optctl.codegen.csource import sanitize_prefix
    from optctl.exceptions import ConfigError

    if sanitize_prefix(name) != name:
        raise ConfigError(f"codegen target name {name!r} must be a lower-case C identifier")
    _REGISTRY[name] = Target(description, factory)
    if trajectory is not None:
        _TRAJ[name] = trajectory
    if rig_legs is not None:
        _RIG_LEGS[name] = int(rig_legs)
    else:
        _RIG_LEGS.pop(name, None)


def _builtin() -> None:
    from optctl.codegen import _demo_laws as demo

    register(
        "pid_axes",
        "3-axis discrete PID, derivative on measurement, back-calculation anti-windup, "
        "output saturation (Astrom & Hagglund 2006)",
        lambda: demo.pid_axes_law(3),
        lambda law: demo.demo_pid_trajectory(law, 400, seed=0),
    )
    register(
        "pid_axes6",
        "6-axis variant of pid_axes (one loop per actuator of a Stewart platform)",
        lambda: demo.pid_axes_law(6, name="pid_axes6"),
        lambda law: demo.demo_pid_trajectory(law, 400, seed=1),
    )


def _platform(rig=None):
    if rig is not None:
        return rig.platform()
    from optctl.models.stewart import load_platform

    return load_platform("zju6dof")


def _dt(rig=None) -> float:
    return 0.002 if rig is None else float(rig.dt_s)


def _team() -> None:
    """The team's laws and estimators (each guarded: a law that does not import or
    build is skipped with a warning, never hides the others)."""
    from optctl.codegen import trajectories as tj

    def joint_loop(law, rig=None):
        return tj.platform_closed_loop(law, seconds=0.4, seed=0, rig=rig)

    def pose_loop(law, rig=None):
        return tj.platform_closed_loop(law, seconds=0.4, seed=0, pose=True, rig=rig)

    entries = []

    def pid6(rig=None):
        from optctl.laws.baselines import JointGainLaw
        from optctl.laws.pid import joint_pid_law

        # named gains (Kp0 .. Kv5, Tf_s, Tt_s, u_max) in the header and for --gains
        return JointGainLaw.of(joint_pid_law(6, _dt(rig)), 6)

    entries.append(("pid6", "joint-space PID with anti-windup, 6 legs, y=[q,P1,P2], 500 Hz "
                    "(optctl.laws.pid, default gains)", pid6, joint_loop))

    def cascade6(rig=None):
        from optctl.laws.cascade import build_cascade_law

        return build_cascade_law(_platform(rig), outer="sliding", dob=True, dt_s=_dt(rig))

    entries.append(("cascade6", "seed-001 cascade for 6 legs: velocity filter + DOB + sliding outer "
                    "loop + force inner loop, joint reference, 500 Hz", cascade6, joint_loop))

    def cascade_ik6(rig=None):
        from optctl.laws.cascade import build_pose_cascade_law

        return build_pose_cascade_law(_platform(rig), name="cascade_ik6", dt_s=_dt(rig))

    entries.append(("cascade_ik6", "complete 6-actuator controller: pose reference -> inverse kinematics "
                    "(q_d, J Xd, J Xdd + dJ Xd), velocity filter, DOB, sliding outer loop, force inner loop, "
                    "500 Hz", cascade_ik6, pose_loop))

    def sync_cascade6(rig=None):
        from optctl.laws.synchronous import build_sync_cascade_law

        return build_sync_cascade_law(_platform(rig), dt_s=_dt(rig))

    entries.append(("sync_cascade6", "complete 6-actuator controller: pose reference -> IK/FK, "
                    "synchronous (seed 000) outer loop, force inner loop for all six legs, 500 Hz",
                    sync_cascade6, pose_loop))

    def dob6(rig=None):
        from optctl.estimators.dob import build_dob_law

        return build_dob_law(6, _dt(rig), m_kg=float(_platform(rig).params.m_rod_kg))

    entries.append(("dob6", "disturbance observer (seed 001) for 6 legs, y=[v,Fp]", dob6,
                    lambda law, rig=None: tj.platform_estimator_inputs(law, "v_Fp", rig=rig)))

    def diff6(rig=None):
        from optctl.estimators.differentiator import build_differentiator_law

        return build_differentiator_law(6, _dt(rig))

    entries.append(("diff_lpf6", "difference + low-pass velocity/acceleration estimator, 6 legs",
                    diff6, lambda law, rig=None: tj.platform_estimator_inputs(law, "q", rig=rig)))

    def kalman6(rig=None):
        from optctl.estimators.kalman import build_kalman_law

        return build_kalman_law(6, _dt(rig))

    entries.append(("kalman6", "constant-acceleration Kalman filter per leg (covariance in the state), "
                    "6 legs", kalman6, lambda law, rig=None: tj.platform_estimator_inputs(law, "q", rig=rig)))
    any_rig = {"pid6", "cascade6", "cascade_ik6", "sync_cascade6", "dob6", "diff_lpf6", "kalman6"}

    def parallel_force():
        from optctl.laws.compliant import parallel_force_law

        return parallel_force_law(_platform(), 0.002)

    def hybrid_impedance():
        from optctl.laws.compliant import hybrid_impedance_law

        pf = _platform()
        return hybrid_impedance_law(pf, 0.002, 0.01, X_start=pf.X0)

    entries += [
        ("parallel_force", "seed-002a parallel position/force law: 6 legs + 7th actuator PI with "
         "high-pass force feedback, 500 Hz", parallel_force,
         lambda law: tj.platform_compliant_inputs(law, "parallel")),
        ("hybrid_impedance", "seed-002c hybrid impedance law, 500 Hz inner / 100 Hz outer in one step",
         hybrid_impedance, lambda law: tj.platform_compliant_inputs(law, "hybrid")),
    ]

    def planar(builder: str, *args):
        def make():
            import importlib

            mod, fn = builder.rsplit(".", 1)
            return getattr(importlib.import_module(mod), fn)(tj._planar()[1], *args)

        return make

    entries += [
        ("ajs3", "planar 3-RRR active-joint synchronisation law (seed 003), joint reference",
         planar("optctl.laws.ajs.build_ajs_law"), lambda law: tj.planar_closed_loop(law, joint=True)),
        ("tracking3", "planar 3-RRR Slotine-Li joint tracking law (seed 003 baseline)",
         planar("optctl.laws.slotine_li.build_tracking_law"), lambda law: tj.planar_closed_loop(law, joint=True)),
        ("cc_se2", "planar 3-RRR cross-coupled contour law, SE(2) error (seed 004), task reference",
         planar("optctl.laws.crosscoupled.build_crosscoupled_law", "se2"),
         lambda law: tj.planar_closed_loop(law, joint=False)),
        ("cc_se1", "planar 3-RRR cross-coupled contour law, contour error only (seed 004)",
         planar("optctl.laws.crosscoupled.build_crosscoupled_law", "se1"),
         lambda law: tj.planar_closed_loop(law, joint=False)),
        ("apd3", "planar 3-RRR augmented PD task-space baseline (seed 004)",
         planar("optctl.laws.crosscoupled.build_apd_law"), lambda law: tj.planar_closed_loop(law, joint=False)),
    ]

    def alloc8():
        from optctl.codegen.alloc_law import allocation_law

        return allocation_law()

    def alloc8_traj(law):
        from optctl.codegen.alloc_law import alloc_trajectory

        return alloc_trajectory(law)

    entries.append(("alloc8", "bounded 8x6 force-allocation QP (seed 002(b) shaking table), exact closed-form "
                    "2-D null-space solve, direction-preserving fallback, tracked null-space basis, 1 kHz",
                    alloc8, alloc8_traj))

    from optctl.codegen.mpc_law import RIG_AWARE, mpc_targets

    entries += mpc_targets()
    any_rig |= set(RIG_AWARE)

    def nmpc_rti(rig=None):
        from optctl.codegen.nmpc_dense import nmpc_rti_target

        return nmpc_rti_target(rig)

    from optctl.mpc.nonlinear import nmpc_cylinder_trajectory as nmpc_rti_traj

    entries.append(("nmpc_rti", "nonlinear MPC (split RTI, Gauss-Newton, multiple shooting, N = 20, RK4) of one "
                    "valve-controlled cylinder (seed 001 model): preparation linearises and condenses to a dense "
                    "N-input QP, feedback solves it by the warm-started dense dual active set (iteration cap, "
                    "shifted-plan fallback); <prefix>_prepare / <prefix>_feedback, 500 Hz",
                    nmpc_rti, nmpc_rti_traj))
    any_rig.add("nmpc_rti")
    for name, desc, factory, traj in entries:
        register(name, desc, factory, traj, rig_legs=6 if name in any_rig else None)


def _discover() -> None:
    for pkg_name in DISCOVERY_PACKAGES:
        try:
            pkg = importlib.import_module(pkg_name)
        except Exception:  # noqa: BLE001 - an absent package simply has no targets
            continue
        for m in sorted(pkgutil.iter_modules(getattr(pkg, "__path__", [])), key=lambda m: m.name):
            if m.name.startswith("_"):
                continue
            try:
                mod = importlib.import_module(f"{pkg_name}.{m.name}")
            except Exception as exc:  # noqa: BLE001
                warnings.warn(f"codegen targets: skipping {pkg_name}.{m.name}: {exc}", RuntimeWarning)
                continue
            for name, entry in sorted(getattr(mod, "CODEGEN_TARGETS", {}).items()):
                register(name, entry[0], entry[1], entry[2] if len(entry) > 2 else None,
                         rig_legs=entry[3] if len(entry) > 3 else None)
    for mod_name in DISCOVERY_MODULES:
        try:
            mod = importlib.import_module(mod_name)
        except Exception as exc:  # noqa: BLE001
            warnings.warn(f"codegen targets: skipping {mod_name}: {exc}", RuntimeWarning)
            continue
        for name, entry in sorted(getattr(mod, "CODEGEN_TARGETS", {}).items()):
            register(name, entry[0], entry[1], entry[2] if len(entry) > 2 else None,
                     rig_legs=entry[3] if len(entry) > 3 else None)


def _ensure() -> None:
    global _DISCOVERED
    if not _DISCOVERED:
        _DISCOVERED = True
        _builtin()
        _team()
        _discover()


def targets() -> dict[str, Target]:
    """Every generatable target by name: ``{name: (description, factory)}``."""
    _ensure()
    return dict(_REGISTRY)


def rig_legs(name: str | None = None):
    """Leg count of the rigs target ``name`` accepts (``None``: tied to its own rig);
    without ``name`` the whole ``{name: n_legs}`` map of rig-aware targets."""
    _ensure()
    return dict(_RIG_LEGS) if name is None else _RIG_LEGS.get(name)


def trajectory_for(name: str) -> TrajectoryMaker | None:
    """The closed-loop trajectory maker registered for ``name``, if any."""
    _ensure()
    return _TRAJ.get(name)
