"""How `simulate` runs a law: only a law whose step *is* its CasADi function is fused
(an embedded-OSQP MPC law runs its own OSQP step, never its qrqp stand-in), and the
fused-loop caches are keyed by content (a law built at the address of a freed one
never reuses its compiled loop)."""

from __future__ import annotations

import gc
import time

import casadi as ca
import numpy as np
import pytest

from optctl.protocol import CasadiLaw, Controller, StepInfo
from optctl.sim import fused as fused_mod
from optctl.sim import simulate
from optctl.sim.loop import Plant


class LinearTestPlant(Plant):
    r"""A small linear plant with the fused-loop interface (:mod:`optctl.sim.fused`):
    :math:`x_{k+1} = A x_k + B u_k + E d`, measurement ``[x + noise, d]`` (the constant
    load ``d`` measured, as from a disturbance observer), no filter, no quantisation."""

    def __init__(self, A, B, E, d, dt_s: float, noise_sd: float = 0.0) -> None:
        self.A, self.B, self.E = (np.asarray(M, float) for M in (A, B, E))
        self.d = np.asarray(d, float)
        self.dt_s = float(dt_s)
        self.nx_p = self.A.shape[0]
        self.ny = self.nx_p + len(self.d)
        self.nu = self.B.shape[1]
        self.nw = 1
        self.noise_sd = np.r_[np.full(self.nx_p, float(noise_sd)), np.zeros(len(self.d))]
        self.alpha = 0.0
        self.raw_noise_dim = self.ny

    # -- the Python loop ----------------------------------------------------------
    def initial_state(self, rng):
        return np.zeros(self.nx_p)

    def initial_sensor_state(self, x0):
        return np.zeros(self.ny)

    def raw_measure(self, x):
        return np.r_[np.asarray(x, float), self.d]

    def quantise(self, v):
        return v

    def measure(self, x, s, rng):
        y = self.raw_measure(x) + self.noise_sd * rng.standard_normal(self.ny)
        return y, y

    def advance(self, x, u, w):
        return self.A @ x + self.B @ u + self.E @ self.d

    def truth(self, x):
        return {"x": np.array(x)}

    # -- the fused loop -----------------------------------------------------------
    def fused_period(self, law, delay: int = 0) -> ca.Function:
        nx, ny = self.nx_p, self.ny
        xp, s = ca.MX.sym("xp", nx), ca.MX.sym("s", ny)
        c, yp = ca.MX.sym("c", law.nx), ca.MX.sym("yprev", ny)
        r, eps, w = ca.MX.sym("r", law.nr), ca.MX.sym("eps", ny), ca.MX.sym("w", 1)
        p = ca.MX.sym("p", law.np_)
        y = ca.vertcat(xp, ca.DM(self.d)) + ca.DM(self.noise_sd) * eps
        u, c_next, st, dg = law.function(c, yp if delay else y, r, p)
        x_next = ca.DM(self.A) @ xp + ca.DM(self.B) @ u + ca.DM(self.E @ self.d)
        return ca.Function("lin_period", [xp, s, c, yp, r, eps, w, p], [x_next, y, c_next, y, y, u, st, dg, xp],
                           ["xp", "s", "c", "yprev", "r", "eps", "w", "p"],
                           ["xp_next", "s_next", "c_next", "yprev_next", "y", "u", "status", "diag", "truth"])

    def truth_from_vector(self, O):
        return {"x": O}

    def check_vector(self, O):
        bad = np.flatnonzero(~np.all(np.isfinite(O), axis=0))
        return None if bad.size == 0 else (int(bad[0]), "non-finite plant state")


class StepLoop(Controller):
    """Calls a law's own ``step`` (a plain controller: the simulator never fuses it)."""

    def __init__(self, law: Controller) -> None:
        self.law = law
        for a in ("name", "dt_s", "nx", "ny", "nr", "nu", "np_"):
            setattr(self, a, getattr(law, a))

    def initial_state(self, y0=None):
        return self.law.initial_state(y0)

    def default_params(self):
        return self.law.default_params()

    def step(self, state, y, ref, params=None):
        return self.law.step(state, y, ref, params)


# ---------------------------------------------------------------------------------
# the run declaration


def test_declarations():
    from optctl.codegen.mpc_law import OSQPMPCLaw
    from optctl.mpc.linear import QPCasadiLaw

    assert CasadiLaw.fusable and QPCasadiLaw.fusable  # their step is their function
    assert not OSQPMPCLaw.fusable and not Controller.fusable

    class OwnStep(CasadiLaw):  # overrides step without saying how it runs: never fused
        def step(self, state, y, ref, params=None):
            return super().step(state, y, ref, params)

    assert not OwnStep.fusable


def test_osqp_mpc_law_runs_its_own_osqp_step():
    """An embedded-OSQP MPC law in `simulate` gives the commands and OSQP iteration
    counts of its own `step` called in a loop (before: the fused qrqp stand-in, other
    commands and diag[0] = -1) -- and quickly."""
    pytest.importorskip("osqp")
    from optctl.codegen.mpc_law import OSQPMPCLaw, osqp_mpc_law
    from optctl.codegen.mpc_osqp import platform_mpc

    mpc, mdl = platform_mpc(N=20, n=1)
    law = osqp_mpc_law(mpc, name="mpc20_leg_osqp", setup=(np.r_[np.zeros(3), 2000.0], np.zeros(mpc.nr)))
    assert isinstance(law, OSQPMPCLaw)
    plant = LinearTestPlant(mdl["A"], mdl["B"], mdl["E"], [1500.0], law.dt_s, noise_sd=1e-5)
    k = np.arange(120)
    ref = 0.05 * np.sin(2 * np.pi * 2.0 * (k[:, None] + np.arange(law.nr)) * law.dt_s)
    t0 = time.perf_counter()
    tr = simulate(plant, law, ref, seed=3)
    took = time.perf_counter() - t0
    own = simulate(plant, StepLoop(law), ref, seed=3)
    assert tr.n == own.n == len(ref) and not tr.diverged
    np.testing.assert_array_equal(tr.u, own.u)
    np.testing.assert_array_equal(tr.diag, own.diag)
    np.testing.assert_array_equal(tr.status, own.status)
    assert np.all(tr.diag[:, 0] >= 1)  # OSQP's iteration count (the qrqp graph reports -1)
    assert took < 10.0  # [s] measured 0.1 s; the fused qrqp stand-in compiles for ~20 s
    with pytest.raises(ValueError, match="fusable"):
        simulate(plant, law, ref, seed=3, fused=True)


# ---------------------------------------------------------------------------------
# content-keyed caches


def _filter_law(k: int, gain: float, dt_s: float) -> CasadiLaw:
    """A PD-like law on a k-sample moving average of the position error: state size k."""
    x, y, r, p = ca.SX.sym("x", k), ca.SX.sym("y", 3), ca.SX.sym("r", 1), ca.SX.sym("p", 0)
    e = r[0] - y[0]
    hist = ca.vertcat(e, x[: k - 1])
    u = gain * ca.sum1(hist) / k - 0.02 * gain * y[1]
    f = ca.Function(f"filt{k}", [x, y, r, p], [u, hist, ca.DM(0), ca.vertcat(ca.sum1(hist) / k)],
                    ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    return CasadiLaw(f"filt{k}", f, dt_s, np.zeros(k), np.zeros(0))


def _mass_plant(noise_sd: float = 0.0) -> LinearTestPlant:
    dt = 0.01
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    return LinearTestPlant(A, B, np.zeros((2, 1)), [0.0], dt, noise_sd=noise_sd)


def test_fused_cache_never_reuses_a_freed_laws_loop():
    """Laws of different state sizes and gains built, run, dropped and rebuilt in one
    process: each fused run equals the Python loop of *that* law. (The reported failure,
    a law built at a freed law's address reusing its compiled loop, depends on
    CPython's allocator and is not reproducible on demand; the deterministic form of
    the same id-keyed defect is `test_fused_cache_follows_plant_content`.)"""
    plant = _mass_plant(noise_sd=1e-4)
    ref = np.full((60, 1), 0.1)
    for k, gain in [(3, 40.0), (5, 40.0), (3, 80.0), (5, 20.0), (3, 40.0)]:
        law = _filter_law(k, gain, plant.dt_s)
        a = simulate(plant, law, ref, seed=1, fused=True)
        b = simulate(plant, law, ref, seed=1, fused=False)
        np.testing.assert_allclose(a.u, b.u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.truth["x"], b.truth["x"], rtol=1e-12, atol=1e-14)
        del law, a, b
        gc.collect()


def test_fused_cache_follows_plant_content():
    """The same plant object with other content (here its sensor noise) gets another
    compiled loop; an equal law built anew reuses the compiled one (no rebuild)."""
    plant = _mass_plant(noise_sd=0.0)
    ref = np.full((40, 1), 0.1)
    law = _filter_law(4, 40.0, plant.dt_s)
    quiet = simulate(plant, law, ref, seed=2, fused=True)
    n_cached = len(fused_mod._CHUNK_CACHE)
    again = simulate(plant, _filter_law(4, 40.0, plant.dt_s), ref, seed=2, fused=True)
    assert len(fused_mod._CHUNK_CACHE) == n_cached  # same content: same compiled loop
    np.testing.assert_array_equal(quiet.u, again.u)
    plant.noise_sd = np.array([1e-3, 1e-3, 0.0])
    noisy = simulate(plant, law, ref, seed=2, fused=True)
    py = simulate(plant, law, ref, seed=2, fused=False)
    np.testing.assert_allclose(noisy.u, py.u, rtol=1e-12, atol=1e-12)
    assert not np.allclose(noisy.u, quiet.u)


def test_joint_reference_cache_follows_geometry():
    """`joint_reference_function` is keyed by the platform's kinematics, not its id:
    two platforms of other geometry get their own maps, equal ones share one."""
    from optctl.models.stewart import load_platform
    from optctl.sim.reference import joint_reference_function

    a = load_platform("zju6dof")
    b = load_platform("zju6dof")
    assert joint_reference_function(a) is joint_reference_function(b)
    c = load_platform("zju6dof", geometry__R1_m=float(np.linalg.norm(a.params.b[0])) + 0.01)
    fc = joint_reference_function(c)
    assert fc is not joint_reference_function(a)
    q = np.asarray(fc(c.X0, np.zeros(6), np.zeros(6))[0]).ravel()
    np.testing.assert_allclose(q, c.lengths(c.X0), rtol=1e-12)
    assert not np.allclose(q, a.lengths(c.X0))
