"""The linear MPC codegen targets accept ``--rig`` (issue #13 item 4).

One target is built in CI (``mpc20_leg``, a few seconds): for ``tests/rigs/lab6.toml``
the package is the public recipe's law (:func:`optctl.mpc.builders.linear_mpc_for_rig`)
with a trajectory recorded on that design's model, its C test passes, and its embedded
data differ from the built-in (``zju6dof``) package's.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from optctl.codegen import package as pkg
from optctl.codegen.mpc_law import RIG_AWARE
from optctl.codegen.targets import rig_legs, targets, trajectory_for
from optctl.rig import Rig

RIGS = Path(__file__).parent / "rigs"


def test_mpc_targets_accept_a_six_leg_rig():
    legs = rig_legs()
    assert set(RIG_AWARE) == {"mpc20_leg", "mpc20_leg_osqp", "mpc20", "ccmpc20", "ofmpc20_leg", "ofmpc20_leg_osqp"}
    assert {name: legs.get(name) for name in RIG_AWARE} == {name: 6 for name in RIG_AWARE}
    assert rig_legs("mpc_alloc8") is None  # the 8-actuator table's MPC stays tied


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
def test_mpc20_leg_package_for_lab6(tmp_path, monkeypatch):
    from optctl.laws.cascade import force_limits
    from optctl.mpc.builders import linear_mpc_for_rig

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    lab6 = Rig.from_toml(RIGS / "lab6.toml")
    d = pkg.generate("mpc20_leg", tmp_path / "lab6", rig=lab6)
    # -O0: the same C as the -O2 build of tests/test_codegen_mpc_law.py, only other numbers;
    # half the compile time of the 400 kB core and 670 kB test data
    r = subprocess.run(["make", "-s", "-j2", "-C", str(d), "test", "OPT=-O0"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "PASS" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]

    # the law is lab6's recipe (leg 0's mass, lab6's force range and stroke, preview)
    law = targets()["mpc20_leg"][1](lab6)
    ref_law = linear_mpc_for_rig(lab6, leg=0, N=20).build("linear", name="mpc20_leg").casadi_law(name="mpc20_leg")
    assert law.dt_s == pytest.approx(lab6.dt_s)
    assert law.nr == ref_law.nr == 21  # preview: N + 1 reference samples (the built-in leg takes 1)
    y = np.array([0.01, 0.0, 500.0, 1500.0])  # [m, m/s, N, N]: x = [q, v, F], measured load d
    r = np.full(21, 0.05)  # [m] a 5 cm step over the whole preview
    u, _, _ = law.step(law.initial_state(y), y, r)
    u_ref, _, _ = ref_law.step(ref_law.initial_state(y), y, r)
    np.testing.assert_allclose(np.asarray(u, float), np.asarray(u_ref, float), rtol=1e-9, atol=1e-6)
    Fmin, Fmax = force_limits(lab6.platform().cylinder)
    assert Fmax != pytest.approx(2e4)  # lab6's force range is not the generic leg's +-20 kN
    # the replay trajectory of the package is the one recorded on lab6's design model,
    # its reference inside lab6's stroke room
    Y, R = trajectory_for("mpc20_leg")(law, lab6)
    dsg = lab6.platform()
    qn = np.asarray(dsg.lengths(dsg.X0), float)
    room = np.min(np.minimum(qn - dsg.params.q_min_m, dsg.params.q_min_m + dsg.params.stroke_m - qn))
    assert 0.0 < np.max(np.abs(R)) <= 0.5 * room
    meta = (d / "mpc20_leg.json").read_text()
    assert '"nr": 21' in meta

    # the built-in package (rig=None) is another law with other embedded data
    d0 = pkg.generate("mpc20_leg", tmp_path / "zju6dof")
    assert '"nr": 1,' in (d0 / "mpc20_leg.json").read_text()
    for f in ("mpc20_leg_core.c", "mpc20_leg_testdata.c"):
        assert (d / f).read_bytes() != (d0 / f).read_bytes(), f
