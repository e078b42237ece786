"""No CLI value ends in a traceback (issue #14, defect 3).

Every option of ``optctl run``, ``optctl codegen`` and ``optctl rig check`` is
validated before any work: an odd value exits 2 with one line stating the accepted
range, and the experiment's ``run`` / the package generator is never entered (both
are replaced by a sentinel that fails the test if reached, so each case costs
nothing). Parametrised lists hold the values of the issue (``--duration inf``,
``1e9``, ``0.001``, ``0.002``, ``0.004``, ``--seed -1``) and more; Hypothesis checks
``--duration`` and ``--seed`` over arbitrary numbers and text: a value is either
accepted (the run is reached with exactly that value) or refused in one line.

An unexpected exception inside a run is one line ``optctl run: internal error: ...``
and exit 1 (the traceback only with ``--debug`` or ``OPTCTL_DEBUG=1``); Ctrl-C
(``KeyboardInterrupt``) is exit 130, one line, no run folder.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from optctl.cli import main
from optctl.runner import MAX_DURATION_S, SEED_LIMIT, get_experiment

PARAMS = Path(__file__).resolve().parents[1] / "models" / "params"
EXP = "pid-sine"


class _Ran(BaseException):
    """Raised by the sentinel: the command got past validation (not an Exception, so
    the CLI's internal-error handler does not swallow it)."""


def _sentinel(*args, **kw):
    raise _Ran(args, kw)


def _generate_sentinel(name, out_dir, rig=None, gains=None):
    raise _Ran((name, out_dir), {"rig": rig, "gains": gains})


@pytest.fixture
def no_work(monkeypatch):
    """Experiments' run, the package generators and rig checks fail the test if reached."""
    from optctl.codegen import package

    exp = get_experiment(EXP)
    monkeypatch.setattr(type(exp), "run", lambda self, *a, **k: _sentinel(*a, **k))
    monkeypatch.setattr(type(get_experiment("seed003-ajs-line")), "run", lambda self, *a, **k: _sentinel(*a, **k))
    monkeypatch.setattr(package, "generate", _generate_sentinel)
    monkeypatch.setattr(package, "generate_package", _sentinel)
    return exp


def _run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, err.getvalue()


def _assert_usage_error(argv: list[str], *words: str) -> str:
    rc, err = _run_cli(argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, (argv, rc, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "error" in lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture
def files(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    nonutf8 = tmp_path / "latin1.json"
    nonutf8.write_bytes(b'{"kp": 1.0, "\xe9": 2}')
    run = tmp_path / "oldrun"
    run.mkdir()
    (run / "metrics.json").write_text("{}")
    return {"file": f, "dir": tmp_path, "nonutf8": nonutf8, "oldrun": run, "tmp": tmp_path}


DURATIONS = ["inf", "-inf", "nan", "1e309", "1e9", "3600.5", "0", "-0", "-1", "0.001", "0.002", "0.004", "1.19",
             "1e-400", "abc", "", "1,5", "0x10"]


@pytest.mark.parametrize("value", DURATIONS)
def test_run_duration_rejected_before_work(value, no_work, files):
    line = _assert_usage_error(["run", EXP, f"--duration={value}", "--out", str(files["tmp"] / "o"), "--quiet"],
                               "--duration")
    assert any(w in line for w in ("between", "finite", "number", "> 0"))


def test_duration_range_message_states_the_range(no_work, files):
    line = _assert_usage_error(["run", EXP, "--duration", "0.002", "--out", str(files["tmp"] / "o")])
    assert f"{no_work.min_duration_s:g}" in line and f"{MAX_DURATION_S:g}" in line


SEEDS = ["-1", str(SEED_LIMIT), str(2**64), "1.5", "1e3", "abc", "", "0x1"]


@pytest.mark.parametrize("value", SEEDS)
def test_run_seed_rejected_before_work(value, no_work, files):
    line = _assert_usage_error(["run", EXP, f"--seed={value}", "--out", str(files["tmp"] / "o"), "--quiet"], "--seed")
    assert "2**32" in line


@pytest.mark.parametrize("argv,words", [
    (["run", "no-such-experiment"], ("unknown experiment", "pid-sine")),
    (["run", "a:b:c"], ("module:factory",)),
    (["run", ":make"], ("module:factory",)),
    (["run", "os:getcwd"], ("returned a str",)),
    (["run", "os:path"], ("not an Experiment",)),
    (["run", EXP, "--backend", "cuda"], ("--backend",)),
    (["run", EXP, "--backend", ""], ("--backend",)),
    (["run", EXP, "--out", "{file}"], ("is a file",)),
    (["run", EXP, "--out", "{file}/sub/run"], ("is a file",)),
    (["run", EXP, "--out", "/proc/optctl-nowhere/run"], ("cannot create folders",)),
    (["run", EXP, "--out", "{oldrun}"], ("--force",)),
    (["run", EXP, "--out", "{dir}"], ("does not hold a previous run",)),
    (["run", EXP, "--rig", "{tmp}/missing.toml"], ("missing.toml",)),
    (["run", EXP, "--rig", "{dir}"], ()),
    (["run", EXP, "--rig", "{nonutf8}"], ("latin1.json",)),
    (["run", EXP, "--rig", str(PARAMS / "shaking_table.toml")], ("6-leg", "8 legs")),
    (["run", "seed003-ajs-line", "--rig", str(PARAMS / "zju6dof.toml")], ("does not take --rig",)),
    (["run", "seed003-ajs-line", "--retune"], ("does not take --retune",)),
    (["run", "seed003-ajs-line", "--tune-budget", "5"], ("does not take --tune-budget",)),
    (["run", EXP, "--tune-budget", "0"], ("--tune-budget", "[1, 100000]")),
    (["run", EXP, "--tune-budget", "1000001"], ("--tune-budget", "[1, 100000]")),
    (["run", EXP, "--tune-budget", "x"], ("--tune-budget",)),
    (["run", EXP, "--no-such-option"], ("unrecognized",)),
])
def test_run_odd_values_rejected_before_work(argv, words, no_work, files):
    argv = [a.format(**files) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(files["tmp"] / "o")]
    _assert_usage_error(argv + ["--quiet"], *words)


GAINS = ['{"kp": NaN}', '{"kp": Infinity}', '{"kp": -Infinity}', '{"kp": 1e400}', '[1, 2]', '{}', '3',
         '{"kp": "x"}', '{"kp": true}', '{"kp": [1.0]}', '{"kp": null}', '{"kp": 1', '']


@pytest.mark.parametrize("text", GAINS)
def test_codegen_gains_rejected_before_work(text, no_work, files):
    g = files["tmp"] / "g.json"
    g.write_text(text)
    _assert_usage_error(["codegen", "cascade6", "--out", str(files["tmp"] / "pkg"), "--gains", str(g)], "--gains",
                        "g.json")
    assert not (files["tmp"] / "pkg").exists()


@pytest.mark.parametrize("argv,words", [
    (["codegen", "no_such_target", "--out", "{tmp}/p"], ("unknown target", "cascade6")),
    (["codegen", "cascade6"], ("--out",)),
    (["codegen", "--out", "{tmp}/p"], ("NAME",)),
    (["codegen", "cascade6", "--out", "{file}"], ("is a file",)),
    (["codegen", "cascade6", "--out", "{file}/x"], ("is a file",)),
    (["codegen", "cascade6", "--out", "/proc/optctl-nowhere/p"], ("cannot create folders",)),
    (["codegen", "cascade6", "--out", "{dir}"], ("does not hold a generated package",)),
    (["codegen", "cascade6", "--out", "{tmp}/p", "--gains", "{tmp}/missing.json"], ("missing.json",)),
    (["codegen", "cascade6", "--out", "{tmp}/p", "--gains", "{dir}"], ("folder",)),
    (["codegen", "cascade6", "--out", "{tmp}/p", "--gains", "{nonutf8}"], ("UTF-8",)),
    (["codegen", "cascade6", "--out", "{tmp}/p", "--rig", str(PARAMS / "shaking_table.toml")], ("6-leg", "8 legs")),
    (["codegen", "pid_axes", "--out", "{tmp}/p", "--rig", str(PARAMS / "zju6dof.toml")], ("takes no --rig",)),
    (["codegen", "mpc20_osqp", "--out", "{tmp}/p", "--rig", str(PARAMS / "zju6dof.toml")], ("takes no --rig",)),
    (["codegen", "cascade6", "--out", "{tmp}/p", "--rig", "{tmp}/missing.toml"], ("missing.toml",)),
    (["codegen", "os:getcwd", "--out", "{tmp}/p"], ("returned a str",)),
])
def test_codegen_odd_values_rejected_before_work(argv, words, no_work, files):
    _assert_usage_error([a.format(**files) for a in argv], *words)
    assert not (files["tmp"] / "p").exists()


@pytest.mark.parametrize("value", ["0", "-1", "inf", "nan", "11", "abc", ""])
def test_rig_check_speed_rejected(value, no_work):
    _assert_usage_error(["rig", "check", str(PARAMS / "zju6dof.toml"), f"--speed-m-s={value}"], "--speed-m-s")


@pytest.mark.parametrize("which", ["missing", "dir", "nonutf8", "file"])
def test_rig_check_bad_file_is_one_line(which, files):
    p = {"missing": files["tmp"] / "nope.toml", "dir": files["dir"], "nonutf8": files["nonutf8"],
         "file": files["file"]}[which]
    _assert_usage_error(["rig", "check", str(p)])


# ---------------------------------------------------------------------------
# property-based: any number or text for --duration / --seed


def _float_text():
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.floats(min_value=-10, max_value=5000).map(lambda v: f"{v:g}"),
        st.integers(min_value=-10**20, max_value=10**20).map(str),
        st.text(max_size=8),
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_float_text())
def test_any_duration_is_accepted_exactly_or_refused_in_one_line(text, no_work, files):
    if text.startswith("-"):
        text = " " + text  # argparse would read a leading '-' as an option; the value is the same
    argv = ["run", EXP, "--duration", text, "--out", str(files["tmp"] / "o"), "--quiet"]
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    ok = math.isfinite(v) and no_work.min_duration_s <= v <= MAX_DURATION_S
    if ok:
        with pytest.raises(_Ran) as ran:
            _run_cli(argv)
        assert ran.value.args[0][0] == v  # exp.run(duration_s, seed, progress)
    else:
        _assert_usage_error(argv, "--duration")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.one_of(st.integers(min_value=-2**70, max_value=2**70).map(str), st.text(max_size=6)))
def test_any_seed_is_accepted_exactly_or_refused_in_one_line(text, no_work, files):
    if text.startswith("-"):
        text = " " + text
    argv = ["run", EXP, "--seed", text, "--out", str(files["tmp"] / "o"), "--quiet"]
    try:
        v = int(text, 10)
    except ValueError:
        v = -1
    if 0 <= v < SEED_LIMIT:
        with pytest.raises(_Ran) as ran:
            _run_cli(argv)
        assert ran.value.args[0][1] == v
    else:
        _assert_usage_error(argv, "--seed")


# ---------------------------------------------------------------------------
# failures inside a run

BAD_MOD = '''
from optctl.runner import Experiment

class Bad(Experiment):
    name = "bad"
    description = "raises inside its run"
    default_duration_s = 0.5
    ci_duration_s = 0.5
    min_duration_s = 0.1

    def run(self, duration_s, seed, progress):
        if seed == 1:
            raise KeyboardInterrupt
        return {"not": "a result"}[int(duration_s * 0)]

def make():
    return Bad()
'''


@pytest.fixture
def bad_mod(tmp_path, monkeypatch):
    (tmp_path / "badexp_cli.py").write_text(BAD_MOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("OPTCTL_DEBUG", raising=False)
    sys.modules.pop("badexp_cli", None)
    yield "badexp_cli:make"
    sys.modules.pop("badexp_cli", None)


def test_internal_error_is_one_line_exit_1(bad_mod, tmp_path, monkeypatch):
    out = tmp_path / "o"
    rc, err = _run_cli(["run", bad_mod, "--out", str(out), "--quiet"])
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("optctl run: internal error: KeyError") and "--debug" in lines[0]
    assert not out.exists()
    rc, err = _run_cli(["run", bad_mod, "--out", str(out), "--quiet", "--debug"])
    assert rc == 1 and "Traceback" in err and "internal error: KeyError" in err
    monkeypatch.setenv("OPTCTL_DEBUG", "1")
    rc, err = _run_cli(["run", bad_mod, "--out", str(out), "--quiet"])
    assert rc == 1 and "Traceback" in err


def test_keyboard_interrupt_is_exit_130_one_line(bad_mod, tmp_path):
    out = tmp_path / "o"
    rc, err = _run_cli(["run", bad_mod, "--out", str(out), "--quiet", "--seed", "1"])
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 130 and len(lines) == 1 and "interrupted" in lines[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith("o.tmp.")]


def test_valid_values_still_reach_the_run(no_work, files):
    """The checks are not over-strict: boundary values pass to exp.run unchanged."""
    for dur in (str(no_work.min_duration_s), "3600", "2.5"):
        with pytest.raises(_Ran) as ran:
            _run_cli(["run", EXP, "--duration", dur, "--seed", str(SEED_LIMIT - 1), "--out",
                      str(files["tmp"] / "fresh"), "--quiet"])
        assert ran.value.args[0][:2] == (float(dur), SEED_LIMIT - 1)
    g = files["tmp"] / "g.json"
    g.write_text(json.dumps({"kp": 1.0, "ki": -2}))
    with pytest.raises(_Ran) as ran:
        _run_cli(["codegen", "cascade6", "--out", str(files["tmp"] / "pkg"), "--gains", str(g)])
    assert ran.value.args[1]["gains"] == {"kp": 1.0, "ki": -2}
