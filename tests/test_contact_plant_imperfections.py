"""The rig's ``[imperfections]`` in the contact plants (issue 15: one rig, one set of
imperfections for seeds 000 / 001 / 002c).

:class:`~optctl.sim.contact_plant.ContactPlant` takes ``imperfections=`` with the
meaning of :class:`~optctl.sim.hydraulic_platform.HydraulicPlatformPlant`. Checked
here: off (file ``enabled = false`` with non-zero levels, or ``imperfections=False``)
is the ideal contact plant bit for bit; on, the platform part of a contact plant with
a wrench-free environment follows the platform plant with the same imperfections;
the levels are the rig file's; the extra states exist, the supply moves, the command
reaches the valves one sample late, the sensors carry the platform plant's offset and
span draws; the docking plant under the experiment's law differs from the ideal one
and stays finite. All plants are evaluated by CasADi (``compiled=False``).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import casadi as ca

from optctl.experiments import seed002c_docking as dk
from optctl.models import imperfections as im
from optctl.models.environment import Environment
from optctl.rig import Rig
from optctl.sim import simulate
from optctl.sim.contact_plant import ContactPlant, DockingPlant, TestRigPlant
from optctl.sim.hydraulic_platform import HydraulicPlatformPlant

X_DOCK = np.array([0.0, 0.0, 1.540 + dk.Z_START_M, 0.0, 0.0, 0.0])  # the experiment's start pose


def _rig(**levels):
    return Rig.builtin("zju6dof").with_(**{f"imperfections__{k}": v for k, v in levels.items()}).platform()


class _Free(Environment):
    """No contact: one inert state (``x_e' = 0``), no wrench on the platform."""

    nx = 1
    x_names = ("z_m",)
    sig_names = ("zero_N",)

    def initial_state(self):
        return np.array([0.25])

    def rates(self, p_o, R, v_o, omega, xe, ue, d):
        return ca.SX(0.0), ca.SX.zeros(6), ca.vertcat(0.0 * xe[0])


class _FreePlant(ContactPlant):
    """The contact plant around :class:`_Free` (sensors: the true leg lengths)."""

    def __init__(self, **kw):
        super().__init__(lambda tp, cyls, X0: _Free(), **kw)

    def initial_sensor_state(self, x0):
        return self.outputs(x0)["q"]

    def measure(self, x, s, rng):
        q = self.outputs(x)["q"]
        return q, q


def _u(k: int, n: int = 6) -> np.ndarray:
    return 0.3 * np.sin(2 * np.pi * 2.0 * 0.002 * k + np.arange(n))


def _run(p, U, seed=1):
    rng = np.random.default_rng(seed)
    x = p.initial_state(rng)
    s = p.initial_sensor_state(x)
    X, Y = [], []
    for u in U:
        x = p.advance(x, u, np.zeros(6))
        y, s = p.measure(x, s, rng)
        X.append(x)
        Y.append(y)
    return np.array(X), np.array(Y)


def _dock_U(N):
    return np.array([np.r_[0.04 * np.cos(0.2 * k + np.arange(6)), 0.0] for k in range(N)])


def test_off_is_the_ideal_contact_plant_bit_for_bit():
    """``enabled = false`` (levels non-zero) and ``imperfections=False`` build today's plant."""
    ideal = DockingPlant(X_init=X_DOCK, compiled=False, imperfections=False)
    off = DockingPlant(platform=_rig(enabled=False, spool_overlap=0.05), X_init=X_DOCK, compiled=False)
    forced = DockingPlant(platform=_rig(enabled=True), X_init=X_DOCK, compiled=False, imperfections=False)
    assert ideal.imperfections is None and off.imperfections is None and forced.imperfections is None
    assert ideal.npx == 13 + 4 * 6 and "imperfections" not in ideal.mismatch_report
    U = _dock_U(40)
    xa, ya = _run(ideal, U)
    for p in (off, forced):
        xb, yb = _run(p, U)
        assert np.array_equal(xa, xb) and np.array_equal(ya, yb)
    rig = TestRigPlant(compiled=False, imperfections=False)
    assert rig.imperfections is None and rig.npx == 37


def test_platform_part_follows_the_platform_plant_with_the_same_imperfections():
    """Same calls, same draws: with no wrench from the environment the contact plant's
    platform states (incl. ``p_s, t, u_delayed, u_play``) are the platform plant's."""
    r = _rig(enabled=True)
    hpp = HydraulicPlatformPlant(r, mismatch=True, mismatch_seed=3, load_cells=True, compiled=False)
    cp = _FreePlant(platform=r, mismatch=True, mismatch_seed=3, compiled=False)
    n = 6
    assert cp.npx == hpp.nx == 13 + 4 * n + 2 + 2 * n
    assert cp.mismatch_report["imperfections"]["null_bias"] == hpp.mismatch_report["imperfections"]["null_bias"]
    xh = hpp.initial_state(np.random.default_rng(0))
    xc = cp.initial_state(np.random.default_rng(0))
    assert np.array_equal(xc[:cp.npx], xh) and xc[cp.npx] == 0.25
    for k in range(60):
        xh = hpp.advance(xh, _u(k), np.zeros(6))
        xc = cp.advance(xc, np.r_[_u(k)], np.zeros(6))
    assert np.allclose(xc[:cp.npx], xh, rtol=1e-12, atol=1e-9)
    assert xc[cp.npx] == 0.25
    assert cp.truth(xc)["p_s"][0] == pytest.approx(hpp.truth(xh)["p_s"][0], rel=1e-12)
    assert cp.truth(xc)["p_s"][0] < hpp.cylinders[0].p_supply_Pa - 1e4  # the supply moved


def test_docking_plant_on_uses_the_rig_levels_and_every_imperfection():
    r = _rig(enabled=True)
    on = DockingPlant(platform=r, X_init=X_DOCK, compiled=False)
    also = DockingPlant(X_init=X_DOCK, compiled=False, imperfections=True)  # the file's levels, forced on
    n = 6
    lv = on.mismatch_report["imperfections"]["levels"]
    # zju6dof.toml's values (the dataclass defaults are 0.01, 0 and 0): the rig's section is in effect
    assert lv["valve_hysteresis"] == 0.03 and lv["spool_overlap"] == 0.03 and lv["pump_flow_m3_s"] == 1.6e-3
    assert also.mismatch_report["imperfections"] == on.mismatch_report["imperfections"]
    assert on.npx == 13 + 4 * n + 2 + 2 * n
    rng = np.random.default_rng(0)
    x0 = on.initial_state(rng)
    assert x0.size == on.npx + on.env.nx + on.env.nd
    p_N = on.cylinders[0].p_supply_Pa
    assert on.truth(x0)["p_s"][0] == p_N
    # command path: the first period's command is held back one sample (spool moves only by the null bias)
    u = np.r_[np.full(n, 0.3), 0.0]
    x1 = on.advance(x0, u, np.zeros(6))
    x1z = on.advance(x0, np.zeros(n + 1), np.zeros(6))
    i_xv = slice(13 + 2 * n, 13 + 3 * n)
    assert np.array_equal(x1[i_xv], x1z[i_xv])
    assert np.array_equal(x1[13 + 4 * n + 2:13 + 5 * n + 2], u[:n])  # u_delayed
    x2 = on.advance(x1, u, np.zeros(6))
    x2z = on.advance(x1z, np.zeros(n + 1), np.zeros(6))
    assert np.min(x2[i_xv] - x2z[i_xv]) > 1e-3
    # DAC and play: the held command is the quantised command less half the play width
    q = 2.0 * on.cylinders[0].u_max / 2**16
    assert np.allclose(x2[13 + 5 * n + 2:13 + 6 * n + 2], np.round(0.3 / q) * q - 0.015, rtol=0, atol=1e-12)
    # the supply droops when the valves open wide
    x = x2
    for _ in range(25):
        x = on.advance(x, np.r_[np.full(n, 1.0), 0.0], np.zeros(6))
    assert on.truth(x)["p_s"][0] < p_N - 1e5
    # sensors: the platform plant's per-channel draws on the leg channels, the plate forces their own
    rep = on.mismatch_report["imperfections"]
    g, o = np.array(rep["sensor_gain"]), np.array(rep["sensor_offset"])
    brep = on.base.mismatch_report["imperfections"]  # the platform plant's draws, layout [q, P1, P2, F]
    assert g[:3 * n].tolist() == brep["sensor_gain"][:3 * n] and o[:3 * n].tolist() == brep["sensor_offset"][:3 * n]
    assert np.all(o[:n] != 0.0) and np.all(o[3 * n:3 * n + 3] != 0.0) and np.all(o[3 * n + 3:] == 0.0)
    s0 = on.initial_sensor_state(x0)
    o0 = on.outputs(x0)
    f_c = np.array([float(o0[k]) for k in ("fc_x_N", "fc_y_N", "fc_z_N")])
    true = np.concatenate([o0["q"], o0["P1"], o0["P2"], -f_c + on.m_E * o0["a_com"], np.zeros(3)])
    assert np.allclose(s0[:on.n_filt], g * true + o, rtol=1e-14, atol=1e-9)


def test_docking_under_the_experiment_law_differs_and_stays_finite(monkeypatch):
    """0.4 s of the experiment's set-up (:func:`docking_setup`, hybrid-impedance, noise
    seed 0): the plant with the rig's imperfections on leaves the ideal plant's
    trajectory and stays finite."""
    runs = {}
    for on in (False, True):
        monkeypatch.setattr(dk, "DockingPlant", functools.partial(DockingPlant, compiled=False, imperfections=on))
        plant, ctl = dk.docking_setup(30.0)
        assert (plant.imperfections is not None) == on
        runs[on] = simulate(plant, ctl, np.zeros((200, 0)), seed=0,
                            params=dk.docking_params(ctl, dk.docking_gains(dk.TUNED_SHARED, True)))
    a, b = runs[False], runs[True]
    assert not a.diverged and not b.diverged
    assert np.all(np.isfinite(b.y)) and np.all(np.isfinite(b.truth["X"])) and np.all(np.isfinite(b.u))
    assert np.max(np.abs(b.truth["q"] - a.truth["q"])) > 1e-5  # [m]
    assert np.max(np.abs(b.y[:, :6] - a.y[:, :6])) > 2e-5  # leg-length readings carry the offsets (50 um sd)
    assert np.min(b.truth["p_s"]) < 14.0e6 - 1e3  # [Pa] the supply moved


def test_test_rig_plant_on_runs_finite_with_its_own_sensor_draws():
    """TestRigPlant gets the imperfections through ``**kw`` (here an ``Imperfections``
    object: zju6dof's levels, testrig6dof has no section): extra states, moving supply,
    offsets on every measured channel (7th actuator's length and load cell included)."""
    levels = im.imperfections_from_sections({**_rig().params.sections["imperfections"], "enabled": True})
    off = TestRigPlant(compiled=False)
    on = TestRigPlant(compiled=False, imperfections=levels)
    assert on.imperfections.levels == levels
    n = 6
    assert off.imperfections is None and on.npx == 13 + 4 * n + 2 + 2 * n
    rep = on.mismatch_report["imperfections"]
    assert rep["sensor_channels"] == [["q", n], ["Fleg", n], ["length", 1], ["force", 1], ["P1", n], ["P2", n]]
    o = np.array(rep["sensor_offset"])
    assert o.size == on.ny and np.all(o[2 * n:2 * n + 2] != 0.0)
    U = np.array([np.r_[_u(k), 0.05] for k in range(60)])
    xa, ya = _run(off, U)
    xb, yb = _run(on, U)
    assert np.all(np.isfinite(xb)) and np.all(np.isfinite(yb))
    assert np.max(np.abs(yb[:, :n] - ya[:, :n])) > 1e-5  # [m]
    assert on.truth(xb[-1])["p_s"][0] < on.cylinders[0].p_supply_Pa
    assert on.check(xb[-1]) is None
