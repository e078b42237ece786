"""Property-based tests (Hypothesis) of the step protocol for every registered law.

For every codegen target's law (:func:`optctl.codegen.targets.targets`, the laws
``optctl codegen --list`` generates) plus the analytic laws that are not targets (the
seed-001 baselines, the cascade without observer / with the difference velocity
estimator), any sequence of inputs mixing finite, huge (+-1e308), denormal, NaN and
+-inf values in the measurement, the reference and the parameters must give

* a finite command and a finite state, every step;
* a status in the documented set (:class:`optctl.protocol.Status`);
* ``Status.E_NONFINITE`` whenever an input is non-finite (the bad-input policy).

Python and C agree: for a few cheap generated packages (``pid_axes``, ``pid6``,
``cascade6``; the same cached builds as ``tests/test_codegen_package.py``) the Python
:class:`~optctl.protocol.CasadiLaw` and its C (:class:`~optctl.codegen.sil.CController`)
fed the same inputs report the same status and command at every step. Parameters
there are finite (huge and denormal included): the C API cannot hold a non-finite
parameter (``set_param`` / ``set_params`` reject it with ``E_ARG``).

Deterministic in CI: ``derandomize=True``, no example database, fixed example counts.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from optctl.codegen.targets import targets
from optctl.protocol import Status

STATUSES = {int(s) for s in Status}
SPECIAL = (np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2e-308, 0.0, -0.0)
NONFINITE = (np.nan, np.inf, -np.inf)
# no shrinking: it is what costs time on a failing law; the first failing example is shown
_SETTINGS = dict(derandomize=True, database=None, deadline=None, print_blob=True,
                 phases=(Phase.explicit, Phase.reuse, Phase.generate),
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _analytic_laws() -> dict:
    from optctl.laws.baselines import p_ff_law, pid_law
    from optctl.laws.cascade import build_cascade_law
    from optctl.models.stewart import load_platform

    pf = load_platform("zju6dof")
    return {
        "p_ff": lambda: p_ff_law(6, 0.002),
        "pid_baseline": lambda: pid_law(6, 0.002),
        "cascade_prior_diff": lambda: build_cascade_law(pf, dob=False, velocity="diff", Fd_prior_N=1250.0),
    }


FACTORIES = {**{n: t.factory for n, t in targets().items()}, **_analytic_laws()}
_LAWS: dict = {}


def _law(name: str):
    if name not in _LAWS:
        _LAWS[name] = FACTORIES[name]()
    return _LAWS[name]


def _vector(nominal: np.ndarray, finite_only: bool = False):
    """A vector near ``nominal`` with some entries replaced by extreme values."""
    n = nominal.size
    specials = [v for v in SPECIAL if not (finite_only and not np.isfinite(v))]
    entry = st.one_of(
        st.sampled_from(specials),
        st.floats(allow_nan=not finite_only, allow_infinity=not finite_only, width=64),
        st.floats(-10.0, 10.0),
    )
    return st.lists(st.tuples(st.integers(0, max(n - 1, 0)), entry), max_size=min(n, 4)).map(
        lambda subs: _apply(nominal, subs)
    )


def _apply(nominal: np.ndarray, subs) -> np.ndarray:
    v = nominal.copy()
    for i, x in subs:
        if v.size:
            v[i] = x
    return v


def _nominal(law) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sane operating point: registered trajectory's first sample if cheap, else ones."""
    y = np.zeros(law.ny)
    r = np.zeros(law.nr)
    return y, r, law.default_params()


def _check(law, x, y, r, p):
    u, xn, info = law.step(x, y, r, p)
    assert np.all(np.isfinite(u)), f"{law.name}: non-finite command {u} for y={y}, r={r}"
    assert np.all(np.isfinite(xn)), f"{law.name}: non-finite state"
    assert info.status in STATUSES, f"{law.name}: status {info.status} not documented"
    bad = not (np.isfinite(y).all() and np.isfinite(r).all() and np.isfinite(p).all())
    if bad:
        assert info.status == Status.E_NONFINITE, f"{law.name}: non-finite input gave status {info.status}"
    return xn


# Defects these properties found (owners notified in the report of issue #14); strict:
# the test fails as soon as one is fixed, so the mark is removed with the fix.
KNOWN_DEFECTS: dict[str, str] = {}  # name -> reason, run as strict xfail (none left)
EXAMPLES = {"docking_hybrid": 3}  # its CasADi-VM step costs ~0.5 s


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_DEFECTS[n])) if n in KNOWN_DEFECTS else n
    for n in sorted(FACTORIES)
])
def test_any_input_gives_finite_command_and_documented_status(name):
    law = _law(name)
    y0, r0, p0 = _nominal(law)
    step = st.tuples(_vector(y0), _vector(r0), _vector(p0))

    @settings(max_examples=EXAMPLES.get(name, 12), **_SETTINGS)
    @given(st.lists(step, min_size=1, max_size=3))
    def prop(seq):
        x = law.initial_state(None)
        for y, r, p in seq:
            x = _check(law, x, y, r, p)

    prop()


# --------------------------------------------------------------------------- Python vs C

C_TARGETS = ("pid_axes", "pid6", "cascade6")


@pytest.fixture(scope="module")
def c_pairs(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    from optctl.codegen import package as pkg
    from optctl.codegen.sil import CController
    from optctl.codegen.targets import trajectory_for

    out = {}
    for name in C_TARGETS:
        d = pkg.generate(name, tmp_path_factory.mktemp(name))
        law = FACTORIES[name]()
        Y, R = trajectory_for(name)(law)
        out[name] = (law, CController(d, law), Y, R)
    return out


@pytest.mark.parametrize("name", C_TARGETS)
def test_python_and_c_agree_on_status(c_pairs, name):
    law, c, Y, R = c_pairs[name]
    p0 = law.default_params()
    k0 = len(Y) // 2  # an operating point of the law's own closed loop
    step = st.tuples(_vector(Y[k0]), _vector(R[k0]), _vector(p0, finite_only=True))

    @settings(max_examples=40, **_SETTINGS)
    @given(st.lists(step, min_size=1, max_size=4))
    def prop(seq):
        # start both from the same valid state: run the recorded trajectory up to k0
        x = law.initial_state(Y[0])
        s = c.initial_state(Y[0])
        for k in range(0, k0, 25):
            _, x, _ = law.step(x, Y[k], R[k], p0)
            _, s, _ = c.step(s, Y[k], R[k], p0)
        for y, r, p in seq:
            u, x, ip = law.step(x, y, r, p)
            uc, s, ic = c.step(s, y, r, p)
            assert ip.status == ic.status, f"{name}: Python status {ip.status}, C {ic.status} for y={y}, r={r}, p={p}"
            assert np.all(np.isfinite(u)) and np.all(np.isfinite(uc))
            scale = 1.0 + np.abs(u)
            assert np.all(np.abs(u - uc) <= 1e-9 * scale), f"{name}: commands differ {u} vs {uc}"

    prop()
