"""Valve-controlled cylinder model (seed 001): frequency, equilibrium, signs, no NaN."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from optctl.models import hydraulics as hy


@pytest.fixture(scope="module")
def cyl():
    return hy.load_cylinder("zju6dof")


def _mass_cylinder(cyl, m, F_load):
    """A cylinder pushing a mass against a constant load: states [xL, vL, P1, P2]."""
    x = ca.SX.sym("x", 4)
    xv = ca.SX.sym("xv")
    dP1, dP2 = hy.pressure_rates(x[0], x[1], x[2], x[3], xv, cyl, air_release=False)
    acc = (hy.fluid_force(x[2], x[3], cyl) - F_load) / m
    return ca.Function("f", [x, xv], [ca.vertcat(x[1], acc, dP1, dP2)])


def test_hydraulic_natural_frequency_linearised(cyl):
    m, F = 120.0, 1300.0
    c0 = cyl.with_(Ct_m3_per_s_Pa=0.0)
    f = _mass_cylinder(c0, m, F)
    xL = 0.25
    P1, P2 = hy.equilibrium_pressures(F, c0)
    x0 = np.array([xL, 0.0, P1, P2])
    assert np.allclose(np.asarray(f(x0, 0.0)).reshape(-1), 0.0, atol=1e-6)
    xs = ca.MX.sym("x", 4)
    A = np.asarray(ca.Function("A", [xs], [ca.jacobian(f(xs, 0.0), xs)])(x0))
    lam = np.linalg.eigvals(A)
    w_lin = np.max(np.abs(lam.imag))
    w_ref = hy.hydraulic_natural_frequency(xL, m, c0)
    assert abs(w_lin - w_ref) <= 0.01 * w_ref


def test_static_equilibrium_under_load(cyl):
    """Valve at null, loaded piston at rest: pressures and force balance stay put."""
    F = 2500.0
    P1, P2 = hy.equilibrium_pressures(F, cyl)
    assert hy.fluid_force(P1, P2, cyl) == pytest.approx(F, rel=1e-12)
    f = _mass_cylinder(cyl.with_(Ct_m3_per_s_Pa=0.0), 100.0, F)
    d = np.asarray(f([0.2, 0.0, P1, P2], 0.0)).reshape(-1)
    assert np.allclose(d, 0.0, atol=1e-6)


def test_flow_signs(cyl):
    P1, P2 = hy.equilibrium_pressures(1000.0, cyl)
    Q1, Q2 = hy.orifice_flows(0.5, P1, P2, cyl)
    assert Q1 > 0 and Q2 > 0  # extend: supply into the cap side, rod side to return
    dP1, dP2 = hy.pressure_rates(0.25, 0.0, P1, P2, 0.5, cyl)
    assert dP1 > 0 and dP2 < 0  # so the net force rises and the piston extends
    Q1, Q2 = hy.orifice_flows(-0.5, P1, P2, cyl)
    assert Q1 < 0 and Q2 < 0
    # extending on positive valve input, in a short simulation
    f = _mass_cylinder(cyl, 100.0, 1000.0)
    x = np.array([0.25, 0.0, P1, P2])
    for _ in range(200):
        x = x + 1e-5 * np.asarray(f(x, 0.3)).reshape(-1)
    assert x[1] > 0 and x[0] > 0.25


def test_inner_loop_fg_positive_and_consistent(cyl):
    rng = np.random.default_rng(0)
    for _ in range(200):
        xL = rng.uniform(0.0, cyl.stroke_m)
        vL = rng.uniform(-0.3, 0.3)
        P1 = rng.uniform(cyl.p_return_Pa, cyl.p_supply_Pa)
        P2 = rng.uniform(cyl.p_return_Pa, cyl.p_supply_Pa)
        u = rng.uniform(-1, 1)
        f, g = hy.inner_loop_fg(xL, vL, P1, P2, 1.0 if u >= 0 else -1.0, cyl)
        assert g > 0
        dP1, dP2 = hy.pressure_rates(xL, vL, P1, P2, u, cyl, air_release=False)
        dFp = cyl.A1_m2 * dP1 - cyl.A2_m2 * dP2
        assert dFp == pytest.approx(f + g * u, rel=1e-9, abs=1e-6)


def test_regularised_sqrt_no_nan(cyl):
    for d in (0.0, 1e-12, -1e-12, 1e3, -1e9):
        v = hy.ssqrt(d, cyl.dp_reg_Pa)
        assert math.isfinite(v)
    assert hy.ssqrt(1e6, cyl.dp_reg_Pa) == pytest.approx(1e3, rel=1e-3)
    # derivative at zero drop is finite
    d = ca.SX.sym("d")
    g = ca.Function("g", [d], [ca.jacobian(hy.ssqrt(d, cyl.dp_reg_Pa), d)])
    assert math.isfinite(float(g(0.0)))
    # pressures beyond supply give reverse flow, not NaN
    Q1, _ = hy.orifice_flows(0.5, cyl.p_supply_Pa * 1.2, 1e6, cyl)
    assert Q1 < 0


def test_cavitation_floor(cyl):
    """A chamber being emptied approaches zero absolute pressure but never crosses it."""
    P = 1.0e6
    for _ in range(20000):
        dP1, _ = hy.pressure_rates(0.25, 0.3, P, 1e6, 0.0, cyl)  # piston extends, valve shut
        P = P + 1e-6 * dP1
    assert 0.0 < P < 0.1e6
    assert hy.bulk_modulus(-1e5, cyl) == 0.0


def test_symmetric_variant(tmp_path):
    from optctl.models.config import params_path

    text = params_path("zju6dof").read_text().replace(
        "[cylinder]", "[cylinder]\nsymmetric = true\nA_eff_m2 = 0.0013"
    )
    p = tmp_path / "sym.toml"
    p.write_text(text)
    c = hy.load_cylinder(p)
    assert c.symmetric and c.A1_m2 == c.A2_m2 == 0.0013
    P1, P2 = hy.equilibrium_pressures(0.0, c)
    assert P1 == pytest.approx(P2)
