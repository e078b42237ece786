"""``optctl bench peers``: the JSON rows for a tiny instance count (no timing asserted).

DAQP, quadprog and OSQP are installed with the project, so their rows must be timed
rows that solved the very QP optctl solved (the first commands agree); acados is an
optional peer (``[bench]`` extra, its own venv): present -> timed rows, absent -> a
row that says why, never a crash.
"""

from __future__ import annotations

import importlib.util
import json
import shutil

import pytest

from optctl.bench import benchmarks
from optctl.bench.peers import ROW_KEYS, main

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")


def test_bench_peers_is_discovered():
    assert "peers" in benchmarks()


def test_peers_json_rows(tmp_path, capsys):
    out = tmp_path / "peers.json"
    assert main(["--problems", "alloc8,mpc1-smooth", "--instances", "20", "--reps", "1", "--steps", "12",
                 "--json", str(out), "--pkg-opt=-O0"]) == 0
    rows = json.loads(out.read_text())
    assert {r["problem"] for r in rows} == {"alloc8", "mpc1-smooth"}
    for r in rows:
        assert set(ROW_KEYS) <= set(r), r
        assert r["optctl"] in ("alloc8_step", "mpc20_leg_step")
        assert r["optctl_median_us"] > 0 and r["optctl_median_us"] <= r["optctl_p99_us"] <= r["optctl_max_us"]
    timed = {(r["problem"], r["peer"].split()[0]): r for r in rows if r["peer_median_us"] is not None}
    for problem in ("alloc8", "mpc1-smooth"):
        for peer in ("DAQP", "quadprog", "OSQP"):
            r = timed[(problem, peer)]
            assert 0 < r["peer_median_us"] <= r["peer_p99_us"] <= r["peer_max_us"]
            assert r["peer_failures"] == 0
    # the same QP: DAQP and quadprog (exact active-set solvers) give optctl's command
    assert timed[("alloc8", "DAQP")]["max_abs_u_diff"] < 1e-6  # [N] of ±36 kN bounds
    assert timed[("alloc8", "quadprog")]["max_abs_u_diff"] < 1e-6
    assert timed[("mpc1-smooth", "DAQP")]["max_abs_u_diff"] < 1e-3  # [N], qrqp vs DAQP tolerances
    assert timed[("mpc1-smooth", "quadprog")]["max_abs_u_diff"] < 1e-3
    acados = [r for r in rows if r["problem"] == "mpc1-smooth" and r["peer"].startswith("acados")]
    assert acados
    if importlib.util.find_spec("acados") is None:
        assert all(r["peer_median_us"] is None and r["note"].startswith("skipped: acados not installed")
                   for r in acados)
    else:
        assert all(r["peer_median_us"] is not None for r in acados)
    text = capsys.readouterr().out
    assert "load average" in text and "| alloc8 |" in text


def test_unknown_problem_is_a_config_error():
    from optctl.exceptions import ConfigError

    with pytest.raises(ConfigError, match="choose from"):
        main(["--problems", "mpc7"])


def test_pkg_opt_holds_for_one_call_only(tmp_path):
    """``--pkg-opt=-O0`` of one call must not stay for later builds in the process (it did:
    a -O0 test run left ``bench alloc --callgrind`` in the same pytest worker at -O0)."""
    from optctl.bench import peers

    before = peers._PKG_OPT[0]
    assert main(["--problems", "alloc8", "--instances", "5", "--reps", "1", "--pkg-opt=-O0",
                 "--keep", str(tmp_path / "k")]) == 0
    assert peers._PKG_OPT[0] == before
