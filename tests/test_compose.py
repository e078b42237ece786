"""optctl.laws.compose: estimator + outer loop + inner loop as one law, by public calls.

The composed seed-001 cascade (three stand-alone stage laws, :func:`cascade_stages`)
equals the monolithic :func:`build_cascade_law_n` to 1e-12 in command, next state and
status, on random finite data, when saturating, and on non-finite input (hold policy);
it is one casadi.Function (fusable, code-generable) with parameters merged by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws import compose
from optctl.laws.cascade import build_cascade_law_n
from optctl.laws.composition import cascade_stages
from optctl.models.hydraulics import load_cylinder
from optctl.protocol import CasadiLaw, Status

N = 3
DT = 0.002


@pytest.fixture(scope="module")
def cyl():
    return load_cylinder("zju6dof")


@pytest.fixture(scope="module")
def laws(cyl):
    gains = dict(ki_per_s=35.0, ko_per_s=55.0, m_kg=40.0, wc_v_rad_s=110.0, wc_a_rad_s=70.0, wc_F_rad_s=90.0,
                 kff=0.8)
    q0 = np.array([0.60, 0.61, 0.62])
    mono = build_cascade_law_n(N, cyl, q0, DT, ki=gains["ki_per_s"], ko=gains["ko_per_s"], m_kg=gains["m_kg"],
                               wc_v_rad_s=gains["wc_v_rad_s"], wc_a_rad_s=gains["wc_a_rad_s"],
                               wc_F_rad_s=gains["wc_F_rad_s"], kff=gains["kff"])
    comp = compose(*cascade_stages(N, cyl, q0, DT, **gains), name="cascade_composed")
    return mono, comp, q0


def _p_of(comp, mono, p_mono):
    """The composed law's parameter vector holding the monolithic law's values, by name."""
    names = list(mono.p_names)
    return np.array([p_mono[names.index(n)] for n in comp.p_names])


def test_composed_cascade_is_one_function_with_merged_names(laws):
    mono, comp, _ = laws
    assert isinstance(comp, CasadiLaw) and comp.fusable
    assert comp.function.is_a("SXFunction")  # one flat graph: fusable and code-generable
    # m_kg is used by the observer and the outer loop: one parameter
    assert list(comp.p_names).count("m_kg") == 1
    assert set(comp.p_names) <= set(mono.p_names)
    assert (comp.nx, comp.ny, comp.nr, comp.nu) == (mono.nx, mono.ny, mono.nr, mono.nu)
    np.testing.assert_array_equal(_p_of(comp, mono, mono.default_params()), comp.default_params())


def test_composed_equals_hand_built_cascade(laws, cyl):
    mono, comp, q0 = laws
    rng = np.random.default_rng(3)
    y0 = np.concatenate([q0 + 0.1, np.full(N, 8e6), np.full(N, 6e6)])
    np.testing.assert_array_equal(comp.initial_state(y0), mono.initial_state(y0))
    x_m = mono.initial_state(y0)
    x_c = comp.initial_state(y0)
    p_m = mono.default_params()
    p_c = comp.default_params()
    seen = set()
    for k in range(300):
        wide = k % 3 == 0  # every third step far from equilibrium: valve and force clamps
        y = np.concatenate([q0 + 0.1 + (0.02 if wide else 1e-4) * rng.standard_normal(N),
                            rng.uniform(1e6, 2e7, N) if wide else 8e6 + 1e3 * rng.standard_normal(N),
                            rng.uniform(1e6, 2e7, N) if wide else 6e6 + 1e3 * rng.standard_normal(N)])
        amp = 200.0 if wide else 0.01
        r = np.concatenate([y[:N] + amp * 1e-3 * rng.standard_normal(N), amp * 0.1 * rng.standard_normal(N),
                            amp * rng.standard_normal(N)])
        if k == 150:
            y[1] = np.nan  # bad measurement: both hold and command zero
        um, xm, sm, _ = (np.asarray(v, float).ravel() for v in mono.function(x_m, y, r, p_m))
        uc, xc, sc, _ = (np.asarray(v, float).ravel() for v in comp.function(x_c, y, r, p_c))
        np.testing.assert_allclose(uc, um, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(um).max()))
        np.testing.assert_allclose(xc, xm, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(xm).max()))
        assert sc[0] == sm[0]
        seen.add(int(sm[0]))
        x_m, x_c = xm, xc
    assert {int(Status.OK), int(Status.SATURATED), int(Status.E_NONFINITE)} <= seen


def test_with_params_reaches_every_stage(laws):
    mono, comp, q0 = laws
    c2 = comp.with_params(m_kg=70.0, ki_per_s=20.0, lam_per_s=2.0)
    m2 = mono.with_params(m_kg=70.0, ki_per_s=20.0, lam_per_s=2.0)
    y = np.concatenate([q0 + 0.1, np.full(N, 8e6), np.full(N, 6e6)])
    r = np.concatenate([q0 + 0.12, np.zeros(N), np.zeros(N)])
    um = np.asarray(mono.function(mono.initial_state(y), y, r, m2.default_params())[0]).ravel()
    uc = np.asarray(comp.function(comp.initial_state(y), y, r, c2.default_params())[0]).ravel()
    u_old = np.asarray(comp.function(comp.initial_state(y), y, r, comp.default_params())[0]).ravel()
    np.testing.assert_allclose(uc, um, rtol=1e-12, atol=1e-15)
    assert np.abs(uc - u_old).max() > 1e-6  # the change matters


def test_compose_refuses_mismatched_chains(laws, cyl):
    est, outer, inner = cascade_stages(N, cyl, 0.6, DT)
    with pytest.raises(ConfigError, match="takes"):
        compose(est, inner)  # inner expects Fpd too
    with pytest.raises(ConfigError, match="dt_s"):
        compose(est, *cascade_stages(N, cyl, 0.6, 0.001)[1:])
    with pytest.raises(ConfigError, match="different defaults"):
        compose(est, *cascade_stages(N, cyl, 0.6, DT, m_kg=99.0)[1:])
    with pytest.raises(ConfigError, match="at least one"):
        compose()
