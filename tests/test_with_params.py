"""`CasadiLaw.with_params`: default parameters replaced by name, a new law, input checked."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws.docking_sequencer import P_NAMES, sequencer_casadi_law
from optctl.sequencer import SequencerParams


@pytest.fixture(scope="module")
def law():
    return sequencer_casadi_law(SequencerParams())


def test_with_params_by_name_equals_explicit_params(law):
    a, b = P_NAMES[0], P_NAMES[3]
    p = law.default_params()
    i, j = law.p_names.index(a), law.p_names.index(b)
    new = law.with_params(**{a: 2.0 * p[i] + 1.0, b: 0.5 * p[j]})
    assert type(new) is type(law) and new is not law
    np.testing.assert_array_equal(law.default_params(), p)  # the original keeps its defaults
    p[i], p[j] = 2.0 * p[i] + 1.0, 0.5 * p[j]
    np.testing.assert_array_equal(new.default_params(), p)
    np.testing.assert_array_equal(law.with_params().default_params(), law.default_params())
    y = np.r_[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(6), 0.0]
    x = law.initial_state(y)
    for _ in range(3):
        u_new, xn_new, _ = new.step(x, y, np.zeros(0))
        u_exp, xn_exp, _ = law.step(x, y, np.zeros(0), p)
        np.testing.assert_array_equal(u_new, u_exp)
        np.testing.assert_array_equal(xn_new, xn_exp)
        x = xn_exp


def test_with_params_refuses_unknown_names_and_bad_values(law):
    with pytest.raises(ConfigError, match=f"no parameter 'Kp'.*{P_NAMES[0]}"):
        law.with_params(Kp=1.0)
    with pytest.raises(ConfigError, match="finite"):
        law.with_params(**{P_NAMES[0]: float("nan")})
