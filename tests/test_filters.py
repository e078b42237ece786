"""Discretised first-order filters against their continuous responses."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy import signal

from optctl.exceptions import ConfigError
from optctl.filters import (
    filter_function,
    filter_init,
    filter_step,
    first_order_coeffs,
    freq_response,
    highpass_coeffs,
    lowpass_coeffs,
)

DT = 0.002  # [s] 500 Hz, the 002c inner-loop rate
T = 0.05  # [s]


def run(c, u):
    s = 0.0
    out = []
    for uk in u:
        y, s = filter_step(c, s, uk)
        out.append(y)
    return np.array(out)


def continuous(kind):
    num = [T, 0.0] if kind == "highpass" else [1.0]
    return signal.lti(num, [T, 1.0])


@pytest.mark.parametrize("kind", ["lowpass", "highpass"])
@pytest.mark.parametrize("method", ["tustin", "matched"])
def test_step_response_matches_continuous(kind, method):
    n = 200
    t = np.arange(n) * DT
    c = first_order_coeffs(kind, T, DT, method)
    yd = run(c, np.ones(n))
    _, yc = signal.step(continuous(kind), T=t)
    # both discretisations are O(dt/T) accurate on the step; dt/T = 0.04
    err = np.max(np.abs(yd - yc))
    assert err < 0.6 * DT / T, err
    # halving dt roughly halves (matched) or quarters (tustin) the error: consistency
    c2 = first_order_coeffs(kind, T, DT / 2, method)
    yd2 = run(c2, np.ones(2 * n))[::2]
    assert np.max(np.abs(yd2 - yc)) < 0.6 * err
    # final value: LP -> 1, HP -> 0
    yinf = run(c, np.ones(5000))[-1]
    assert yinf == pytest.approx(1.0 if kind == "lowpass" else 0.0, abs=1e-9)


@pytest.mark.parametrize("kind", ["lowpass", "highpass"])
def test_tustin_is_bilinear_map_and_matches_scipy(kind):
    c = first_order_coeffs(kind, T, DT, "tustin")
    sysc = continuous(kind)
    bd, ad, _ = signal.cont2discrete((sysc.num, sysc.den), DT, method="bilinear")
    bd = np.ravel(bd) / ad[0]
    ad = np.ravel(ad) / ad[0]
    assert [c.b0, c.b1] == pytest.approx(list(bd), abs=1e-12)
    assert -c.a == pytest.approx(ad[1], abs=1e-12)
    # frequency warping identity: H_d(e^{jw dt}) = H_c(j 2/dt tan(w dt/2))
    w = np.logspace(-1, np.log10(0.9 * np.pi / DT), 40)
    hd = freq_response(c, w, DT)
    wc = 2.0 / DT * np.tan(w * DT / 2.0)
    _, hc = signal.freqresp(sysc, wc)
    assert np.max(np.abs(hd - hc)) < 1e-10


@pytest.mark.parametrize("kind", ["lowpass", "highpass"])
@pytest.mark.parametrize("method", ["tustin", "matched"])
def test_frequency_response_below_a_tenth_of_nyquist(kind, method):
    c = first_order_coeffs(kind, T, DT, method)
    w = np.logspace(-1, np.log10(0.1 * np.pi / DT), 30)
    _, hc = signal.freqresp(continuous(kind), w)
    hd = freq_response(c, w, DT)
    assert np.max(np.abs(hd - hc)) < 0.05
    # corner: |H| = 1/sqrt(2) at w = 1/T within 2 %
    h = abs(freq_response(c, np.array([1.0 / T]), DT)[0])
    assert h == pytest.approx(1 / np.sqrt(2), rel=0.02)


def test_matched_pole_exact_and_hp_gain_at_nyquist():
    c = highpass_coeffs(T, DT, "matched")
    assert c.a == pytest.approx(np.exp(-DT / T), rel=1e-14)
    assert abs(freq_response(c, np.array([np.pi / DT]), DT)[0]) == pytest.approx(1.0, rel=1e-12)
    lp = lowpass_coeffs(T, DT, "matched")
    assert abs(freq_response(lp, np.array([1e-9]), DT)[0]) == pytest.approx(1.0, rel=1e-9)
    assert abs(freq_response(lp, np.array([np.pi / DT]), DT)[0]) < 1e-12


def test_casadi_function_equals_numpy_and_t_is_symbolic():
    f = filter_function("highpass", "matched", DT, n=3)
    Ts = np.array([0.01, 0.05, 0.2])
    rng = np.random.default_rng(3)
    u = rng.normal(size=(50, 3))
    s_ca = np.zeros(3)
    s_np = np.zeros(3)
    c = highpass_coeffs(Ts, DT, "matched")
    for k in range(50):
        y_ca, s_ca = f(s_ca, u[k], Ts)
        y_np, s_np = filter_step(c, s_np, u[k])
        assert np.allclose(np.array(y_ca).ravel(), y_np, atol=1e-12)
    # differentiable in T (used when a law's Tp is a parameter)
    Tsym = ca.SX.sym("T")
    y, _ = filter_step(highpass_coeffs(Tsym, DT, "tustin"), 0.0, 1.0)
    dydT = ca.Function("d", [Tsym], [ca.jacobian(y, Tsym)])
    h = 1e-7
    fd = (float(filter_step(highpass_coeffs(T + h, DT), 0.0, 1.0)[0])
          - float(filter_step(highpass_coeffs(T - h, DT), 0.0, 1.0)[0])) / (2 * h)
    assert float(dydT(T)) == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("kind", ["lowpass", "highpass"])
def test_filter_init_is_steady_state(kind):
    c = first_order_coeffs(kind, T, DT, "tustin")
    u0 = 7.3e6  # e.g. a load pressure [Pa]
    s = filter_init(c, u0)
    y0 = None
    for _ in range(10):
        y, s = filter_step(c, s, u0)
        y0 = y if y0 is None else y0
        assert y == pytest.approx(y0, abs=1e-6)
    assert y0 == pytest.approx(u0 if kind == "lowpass" else 0.0, abs=1e-6)


def test_bad_arguments_raise_config_error():
    with pytest.raises(ConfigError, match="time constant"):
        highpass_coeffs(0.0, DT)
    with pytest.raises(ConfigError, match="method"):
        highpass_coeffs(T, DT, "euler")
    with pytest.raises(ConfigError, match="kind"):
        first_order_coeffs("bandpass", T, DT)
    with pytest.raises(ConfigError, match="dt_s"):
        lowpass_coeffs(T, -1.0)
