"""The runner's public API and the extension points (issue #13, CLI/runner half).

- ``run_experiment`` takes an :class:`Experiment` object, a registry name or
  ``module:factory``; ``optctl run module:factory`` runs a user's experiment module
  (from ``PYTHONPATH``) through the same runner, metrics, report and manifest;
- installed packages add experiments through the entry-point group
  ``optctl.experiments`` (a fake distribution on ``sys.path``); a broken entry point
  is skipped with a warning, a built-in name is never shadowed;
- the rig contract: a rig for an experiment without ``rig_legs`` or with another
  number of legs is refused before work (naming both counts); a fitting rig reaches
  ``exp.run(..., rig=, retune=)`` and is recorded in ``settings.json``; without rig
  and retune ``exp.run`` gets the three positional arguments only;
- ``optctl rig check FILE``: 0 and the report for a good rig, 2 and one line naming
  file/section/key for a bad file, 1 when the check finds a rig that cannot work;
- ``optctl codegen module:factory`` builds a user's law (or target tuple) into a
  package whose ``make test`` passes; ``--gains`` sets its parameters by name.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from optctl.cli import main
from optctl.exceptions import ConfigError, ExperimentError
from optctl.runner import Experiment, registry, resolve_experiment, run_experiment, verify_run_folder

PARAMS = Path(__file__).resolve().parents[1] / "models" / "params"

MOD = '''
import numpy as np
from optctl.runner import ControllerRun, Experiment, ExperimentResult

class Mine(Experiment):
    """A user's experiment: first-order lag tracking a step, two gains."""
    name = "{name}"
    description = "user experiment: first-order lag, two gains"
    default_duration_s = 0.4
    ci_duration_s = 0.4
    min_duration_s = 0.05
    rig_legs = {legs}
    calls = []

    def run(self, duration_s, seed, progress, **kw):
        self.calls.append((duration_s, seed, kw))
        rng = np.random.default_rng(seed)
        t = np.arange(int(round(duration_s / 0.001))) * 0.001
        runs = []
        for k in (5.0, 20.0):
            y = 1.0 - np.exp(-k * t) + 1e-3 * rng.standard_normal(t.size)
            runs.append(ControllerRun(f"k{{k:g}}", {{"rmse_m": float(np.sqrt(np.mean((1 - y) ** 2)))}},
                                      series={{"t_s": t, "y_m": y}}, units={{"t_s": "s", "y_m": "m"}}))
        return ExperimentResult(self.name, seed, duration_s, runs, {{"k": [5.0, 20.0]}})

def make():
    return Mine()

def not_an_experiment():
    return 42
'''


def _write_module(d: Path, modname: str, name: str, legs: int | None = None) -> None:
    d.mkdir(exist_ok=True)
    (d / f"{modname}.py").write_text(MOD.format(name=name, legs=legs))


@pytest.fixture
def usermod(tmp_path, monkeypatch):
    d = tmp_path / "mods"
    _write_module(d, "myexp_api", "my-lag")
    _write_module(d, "myexp_rig6", "my-rig6", legs=6)
    monkeypatch.syspath_prepend(str(d))
    for m in ("myexp_api", "myexp_rig6"):
        sys.modules.pop(m, None)
    yield d
    for m in ("myexp_api", "myexp_rig6"):
        sys.modules.pop(m, None)


def test_run_experiment_takes_an_object_and_module_factory(usermod, tmp_path):
    import myexp_api

    exp = myexp_api.make()
    res = run_experiment(exp, tmp_path / "a", seed=3, progress=False)
    assert res.experiment == "my-lag" and res.seed == 3 and exp.calls[-1] == (0.4, 3, {})
    assert verify_run_folder(tmp_path / "a") == []
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["controllers"]["k20"]["rmse_m"] < m["controllers"]["k5"]["rmse_m"]
    res2 = run_experiment("myexp_api:make", None, duration_s=0.2, progress=False)
    assert res2.duration_s == 0.2 and resolve_experiment("myexp_api:make").name == "my-lag"


@pytest.mark.parametrize("spec,words", [
    ("myexp_api:not_an_experiment", "returned a int"),
    ("myexp_api:nothing", "has no attribute"),
    ("no_such_module_xyz:make", "cannot import module"),
    ("myexp_api:", "module:factory"),
])
def test_bad_factory_is_a_one_line_usage_error(spec, words, usermod, capsys):
    assert main(["run", spec, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def test_cli_runs_a_user_module_from_pythonpath(usermod, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(usermod) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "optctl", "run", "myexp_api:make", "--out", str(out), "--quiet",
                        "--seed", "5"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "rmse_m" in r.stdout and "k20" in r.stdout
    assert verify_run_folder(out) == []
    assert "# my-lag" in (out / "report.md").read_text()
    assert json.loads((out / "metrics.json").read_text())["seed"] == 5


def _fake_dist(root: Path, dist: str, entries: dict[str, str]) -> None:
    di = root / f"{dist}-0.1.dist-info"
    di.mkdir(parents=True)
    (di / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    lines = ["[optctl.experiments]"] + [f"{k} = {v}" for k, v in entries.items()]
    (di / "entry_points.txt").write_text("\n".join(lines) + "\n")


def test_entry_point_experiments_are_registered(usermod, tmp_path, monkeypatch, capsys):
    site = tmp_path / "site"
    _fake_dist(site, "optctl_user_plugin", {
        "lag": "myexp_api:make",
        "broken": "no_such_module_xyz:make",
        "shadow": "myexp_shadow:make",
    })
    _write_module(site, "myexp_shadow", "pid-sine")  # tries to replace a built-in
    monkeypatch.syspath_prepend(str(site))
    sys.modules.pop("myexp_shadow", None)
    with pytest.warns(RuntimeWarning) as rec:
        reg = registry()
    msgs = " ".join(str(w.message) for w in rec)
    assert "broken" in msgs and "shadowed" in msgs
    assert "my-lag" in reg and type(reg["pid-sine"]).__module__ != "myexp_shadow"
    with pytest.warns(RuntimeWarning):
        assert main(["list"]) == 0
    assert any(ln.startswith("my-lag  ") for ln in capsys.readouterr().out.splitlines())
    with pytest.warns(RuntimeWarning):
        res = run_experiment("my-lag", None, duration_s=0.1, progress=False)
    assert res.experiment == "my-lag"


class _FakeRig:
    def __init__(self, n: int) -> None:
        self.name, self.source, self.n_legs, self.dt_s = f"fake{n}", "mem", n, 0.002
        self.content_hash, self.is_builtin = "0" * 64, False


def test_rig_is_checked_against_the_experiment_before_work(usermod):
    import myexp_api
    import myexp_rig6

    plain, six = myexp_api.make(), myexp_rig6.make()
    with pytest.raises(ExperimentError, match="does not take --rig"):
        run_experiment(plain, None, rig=_FakeRig(6), progress=False)
    with pytest.raises(ExperimentError, match=r"6-leg rig.*has 8 legs"):
        run_experiment(six, None, rig=_FakeRig(8), progress=False)
    with pytest.raises(ExperimentError, match="does not take --retune"):
        run_experiment(plain, None, retune=True, progress=False)
    assert plain.calls == [] and six.calls == []
    rig = _FakeRig(6)
    res = run_experiment(six, None, rig=rig, progress=False)
    assert six.calls[-1][2] == {"rig": rig, "retune": False}
    assert res.extra["rig"]["n_legs"] == 6 and res.extra["rig"]["content_hash"] == "0" * 64
    run_experiment(six, None, retune=True, progress=False)
    assert six.calls[-1][2] == {"rig": None, "retune": True}
    run_experiment(six, None, progress=False)
    assert six.calls[-1][2] == {}


def test_cli_rig_option_loads_and_checks_the_rig(usermod, tmp_path, capsys):
    import myexp_rig6

    exp = myexp_rig6.Mine
    out = tmp_path / "r"
    assert main(["run", "myexp_rig6:make", "--rig", str(PARAMS / "zju6dof.toml"), "--out", str(out), "--quiet"]) == 0
    rig = exp.calls[-1][2]["rig"]
    assert rig.n_legs == 6 and rig.is_builtin
    assert json.loads((out / "settings.json").read_text())["rig"]["content_hash"] == rig.content_hash
    n = len(exp.calls)
    assert main(["run", "myexp_rig6:make", "--rig", str(PARAMS / "shaking_table.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "6-leg" in err and "8 legs" in err
    bad = tmp_path / "bad.toml"
    bad.write_text((PARAMS / "zju6dof.toml").read_text().replace("R0_m = 1.10", "R0_m = 'wide'"))
    assert main(["run", "myexp_rig6:make", "--rig", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.toml" in err and "R0_m" in err and "geometry" in err
    assert main(["run", "myexp_rig6:make", "--rig", str(tmp_path / "missing.toml"), "--quiet"]) == 2
    assert len(exp.calls) == n  # nothing ran


def test_rig_check_exit_codes(tmp_path, capsys):
    good = PARAMS / "zju6dof.toml"
    assert main(["rig", "check", str(good), "--speed-m-s", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "0.3 m/s" in out and "6 legs" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace("[valve]", "[valve]\nbogus_key = 1"))
    assert main(["rig", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.toml" in err and "[valve]" in err and "bogus_key" in err
    # neutral pose outside the stroke: the file is valid, the rig cannot work
    broken = tmp_path / "short.toml"
    broken.write_text(good.read_text().replace("q_min_m = 1.4471", "q_min_m = 1.80"))
    assert main(["rig", "check", str(broken)]) == 1
    assert "stroke" in capsys.readouterr().out
    # a built-in rig by name (the seed-002a test rig): checked like its file
    assert main(["rig", "check", "testrig6dof"]) == 0
    assert "6 legs" in capsys.readouterr().out
    assert main(["rig", "check", "testrig7dof"]) == 2
    err = capsys.readouterr().err
    assert "testrig7dof" in err and "'testrig6dof'" in err


LAW_MOD = '''
import casadi as ca
import numpy as np
from optctl.protocol import CasadiLaw

def _law():
    x, y, r, p = ca.SX.sym("x", 1), ca.SX.sym("y", 1), ca.SX.sym("r", 1), ca.SX.sym("p", 2)
    e = r - y
    xn = x + 0.01 * e
    u = p[0] * e + p[1] * xn
    f = ca.Function("user_pi", [x, y, r, p], [u, xn, ca.SX(0), ca.vertcat(e)], ["x", "y", "r", "p"],
                    ["u", "x_next", "status", "diag"])
    return CasadiLaw("user_pi", f, 0.01, np.zeros(1), np.array([2.0, 0.5]), p_names=("kp", "ki"))

def law():
    return _law()

def target():
    return ("a user's PI law", _law)
'''


@pytest.mark.parametrize("factory", ["law", "target"])
def test_codegen_user_target(factory, tmp_path, monkeypatch, capsys):
    d = tmp_path / "mods"
    d.mkdir()
    (d / "mylaw_api.py").write_text(LAW_MOD)
    monkeypatch.syspath_prepend(str(d))
    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    sys.modules.pop("mylaw_api", None)
    out = tmp_path / "pkg"
    gains = tmp_path / "g.json"
    gains.write_text(json.dumps({"kp": 3.5}))
    assert main(["codegen", f"mylaw_api:{factory}", "--out", str(out), "--gains", str(gains)]) == 0, \
        capsys.readouterr().err
    h = (out / "user_pi.h").read_text()
    assert "KP" in h and "KI" in h
    assert "3.5" in (out / "user_pi_testdata.c").read_text()
    mk = subprocess.run(["make", "-C", str(out), "test"], capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0 and "PASS" in mk.stdout, mk.stdout + mk.stderr
    assert (out / "test_user_pi").exists()
    # a second codegen into the package folder needs --force, then replaces it
    assert main(["codegen", f"mylaw_api:{factory}", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["codegen", f"mylaw_api:{factory}", "--out", str(out), "--force"]) == 0
    assert not (out / "test_user_pi").exists()  # the old build output is gone
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kq": 1.0}))
    assert main(["codegen", f"mylaw_api:{factory}", "--out", str(tmp_path / "p2"), "--gains", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "kq" in err and "kp" in err
    assert not (tmp_path / "p2").exists()
