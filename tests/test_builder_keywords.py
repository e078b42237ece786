"""Builder keywords equal parameter names (issue #13, item 5).

For each law builder that takes gains, ``builder(**{name: value})`` sets exactly the
default of the parameter ``name`` of ``law.p_names``, i.e. equals
``builder().with_params(**{name: value})``; the saved gains file of seed 000 feeds the
sync-cascade builder by name.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from optctl.exceptions import ConfigError
from optctl.laws.cascade import CASCADE_PARAMS, build_cascade_law, build_cascade_law_n
from optctl.laws.synchronous import SYNC_CASCADE_PARAMS, build_sync_cascade_law
from optctl.models.hydraulics import load_cylinder
from optctl.models.stewart import load_platform

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def platform():
    return load_platform("zju6dof")


def _value(law, name):
    v = law.default_params()[list(law.p_names).index(name)]
    return 1.37 * v + 0.11  # a different finite value


def _check(builder, names):
    base = builder()
    assert len(set(base.p_names)) == len(base.p_names)
    for name in names:
        assert name in base.p_names, name
        v = _value(base, name)
        by_kw = builder(**{name: v}).default_params()
        by_name = base.with_params(**{name: v}).default_params()
        np.testing.assert_array_equal(by_kw, by_name, err_msg=name)
        assert not np.array_equal(by_kw, base.default_params()), name


def test_cascade_n_keywords_are_parameter_names():
    cyl = load_cylinder("zju6dof")
    names = [n for n in CASCADE_PARAMS] + ["lam_per_s", "phi_m_s", "k_m_s2"]
    _check(lambda **kw: build_cascade_law_n(2, cyl, 0.6, 0.002, **kw), names)


def test_cascade_platform_keywords_are_parameter_names(platform):
    _check(lambda **kw: build_cascade_law(platform, **kw), list(CASCADE_PARAMS) + ["lam_per_s", "phi_m_s", "k_m_s2"])


def test_cascade_unknown_keyword_names_the_parameters():
    cyl = load_cylinder("zju6dof")
    with pytest.raises(ConfigError, match="lam_per_s"):
        build_cascade_law_n(2, cyl, 0.6, lam=3.0)


def test_sync_cascade_keywords_are_parameter_names(platform):
    # the five gains that became keywords, and one that always was (each build takes ~2 s)
    _check(lambda **kw: build_sync_cascade_law(platform, **kw), SYNC_CASCADE_PARAMS[:6])


def test_saved_sync_gains_feed_the_builder_by_name(platform):
    saved = json.loads((ROOT / "experiments" / "seed000_sync_cascade_gains.json").read_text())["sync-cascade"]["gains"]
    assert set(saved) <= set(SYNC_CASCADE_PARAMS)
    law = build_sync_cascade_law(platform, **saved)
    np.testing.assert_array_equal(law.default_params(), build_sync_cascade_law(platform).with_params(**saved).default_params())
