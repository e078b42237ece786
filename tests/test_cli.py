"""The command line: list, run (files written), usage errors, bench listing."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from optctl.cli import main


def test_list_prints_name_then_description(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [ln.split()[0] for ln in lines]
    assert "pid-sine" in names
    assert all(len(ln.split(None, 1)) == 2 for ln in lines)


def test_unknown_experiment_is_usage_error(capsys):
    assert main(["run", "no-such-experiment", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "pid-sine" in err and "unknown experiment" in err


def test_bad_option_exits_2():
    with pytest.raises(SystemExit) as exc:
        main(["run", "pid-sine", "--duration", "abc"])
    assert exc.value.code == 2


@pytest.mark.parametrize("sub", ["list", "run", "bench", "codegen"])
def test_help_on_every_subcommand(sub, tmp_path):
    # cwd away from the source tree: `-m` would otherwise import the unmapped sources
    out = subprocess.run([sys.executable, "-m", "optctl", sub, "--help"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert out.returncode == 0 and "usage" in out.stdout


def test_run_pid_sine_writes_files(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "pid-sine", "--out", str(out), "--duration", "3", "--seed", "7", "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == "pid-sine" and m["seed"] == 7 and m["duration_s"] == 3.0
    for name in ("pid", "pid-ff"):
        c = m["controllers"][name]
        assert c["diverged"] is False
        assert 0 < c["rmse_joint_mm"] < 50
    # velocity feed-forward must help a velocity-source actuator on a sine
    assert m["controllers"]["pid-ff"]["rmse_joint_mm"] < m["controllers"]["pid"]["rmse_joint_mm"]
    ts = np.load(out / "timeseries.npz")
    assert "pid/q_true_m" in ts.files and "units" in ts.files
    assert (out / "tracking.png").stat().st_size > 1000
    assert (out / "report.md").exists()
    assert "rmse_joint_mm" in capsys.readouterr().out
