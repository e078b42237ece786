"""``optctl bench peers --problems mpc6``: the six-leg package starts from the same state
as the peers (the law's ``initial_state`` of the first measurement, ``u_prev`` = the
load-compensating force), so its first commands equal DAQP's on the very QPs the Python
MPC solved. From ``mpc20_init``'s state (``u_prev = 0``) step 0 differed by 2.9 kN (the
force-rate bound, 4 kN per step, from zero). No timing asserted.
"""

from __future__ import annotations

import json
import shutil

import pytest

from optctl.bench.peers import main

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")


def test_mpc6_first_commands_equal_daqp(tmp_path, monkeypatch):
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "peers.json"
    assert main(["--problems", "mpc6", "--steps", "6", "--json", str(out), "--pkg-opt=-O0"]) == 0
    rows = json.loads(out.read_text())
    daqp = [r for r in rows if r["problem"] == "mpc6" and str(r["peer"]).startswith("DAQP")]
    assert len(daqp) == 1 and daqp[0]["peer_failures"] == 0
    assert daqp[0]["max_abs_u_diff"] < 1e-3, daqp[0]["max_abs_u_diff"]  # [N] of ±20 kN; was 2.9e3 at step 0
