"""Run folders are complete or absent (issue #14, defect 2).

- the output location is checked before any work (a file, a path under a file, an
  unwritable place, a folder holding another run without ``--force``, a foreign
  non-empty folder: exit 2, one line, nothing run);
- a run is written into a temporary sibling ``DIR.tmp.<pid>.<rand>`` with a
  ``manifest.json`` (every file, size, SHA-256) and renamed into place; ``--force``
  replaces a previous run completely (no stale plots of the old run survive);
- real interrupts: ``SIGINT`` and ``SIGKILL`` sent to ``optctl run`` subprocesses at
  several moments (during the run, while plots are being written, around the
  publish) leave either a complete
  folder (verified against its manifest) or none; SIGINT exits 130 with one line and
  leaves no temporary sibling; the temporary sibling a SIGKILL leaves is removed by
  the next run.

The experiment used for the timed kills is a tiny one loaded through ``module:factory``
(written into ``tmp_path``) whose run and plots take a known time, so each kill lands
in the intended phase; it goes through the same runner code as every experiment. A
real experiment is too slow for this file: ``optctl run pid-sine --duration 1.2``
takes 18-54 s here (its tuning runs), so the real Ctrl-C-while-saving case was
checked by hand (see the commit message) and is not repeated in CI.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from optctl.cli import main
from optctl.fsutil import TMP_MARK
from optctl.runner import clean_stale_siblings, run_experiment, verify_run_folder

TINY = '''
import os, time
from pathlib import Path
import numpy as np
from optctl.runner import ControllerRun, Experiment, ExperimentResult

def _phase(tag):
    f = os.environ.get("TINY_PHASE_FILE")
    if f:
        with open(f, "a") as fh:
            fh.write(tag + "\\n")

class Tiny(Experiment):
    name = "tiny"
    description = "tiny test experiment: a noisy sine, timed run and plots"
    default_duration_s = 0.5
    ci_duration_s = 0.5
    min_duration_s = 0.1

    def run(self, duration_s, seed, progress):
        _phase("run")
        time.sleep(float(os.environ.get("TINY_RUN_S", "0")))
        t = np.arange(int(round(duration_s / 0.001))) * 0.001
        y = np.sin(t) + 0.01 * np.random.default_rng(seed).standard_normal(t.size)
        runs = [ControllerRun(c, {"rms_m": float(np.sqrt(np.mean((k * y) ** 2)))}, series={"t_s": t, "y_m": k * y},
                              units={"t_s": "s", "y_m": "m"}) for k, c in ((1.0, "a"), (2.0, "b"))]
        return ExperimentResult(self.name, seed, duration_s, runs, {"gains": {"k": 1.0}})

    def plot(self, result, out_dir):
        _phase("plot")
        paths = []
        for i in range(int(os.environ.get("TINY_PLOTS", "3"))):
            p = Path(out_dir) / f"plot{i}_seed{result.seed}.png"
            with open(p, "wb") as fh:  # written in place, as savefig does
                fh.write(b"\\x89PNG" + bytes(200_000))
                fh.flush()
                time.sleep(float(os.environ.get("TINY_PLOT_S", "0")))
            paths.append(p)
        _phase("plotted")
        return paths

def make():
    return Tiny()
'''


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """Module ``tinyexp_run_folder`` on sys.path (and PYTHONPATH for subprocesses)."""
    d = tmp_path / "mods"
    d.mkdir()
    (d / "tinyexp_run_folder.py").write_text(TINY)
    monkeypatch.syspath_prepend(str(d))
    monkeypatch.setenv("PYTHONPATH", str(d) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for k in ("TINY_RUN_S", "TINY_PLOT_S", "TINY_PLOTS", "TINY_PHASE_FILE"):
        monkeypatch.delenv(k, raising=False)
    sys.modules.pop("tinyexp_run_folder", None)
    yield "tinyexp_run_folder:make"
    sys.modules.pop("tinyexp_run_folder", None)


def _siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(out.name + TMP_MARK))


def _one_line_error(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------------------
# in-process: checks before work, manifest, --force


def test_run_folder_has_manifest_of_every_file(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "3"]) == 0
    assert verify_run_folder(out) == []
    mf = json.loads((out / "manifest.json").read_text())
    assert set(mf["files"]) == {"metrics.json", "timeseries.npz", "settings.json", "report.md",
                                "plot0_seed3.png", "plot1_seed3.png", "plot2_seed3.png"}
    assert mf["seed"] == 3 and mf["experiment"] == "tiny"
    assert _siblings(out) == []
    # a truncated file is detected
    (out / "timeseries.npz").write_bytes(b"")
    assert any("timeseries.npz" in p for p in verify_run_folder(out))


def test_rerun_into_previous_run_is_refused_before_work(tiny, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    import tinyexp_run_folder as m

    def boom(self, *a, **k):
        raise AssertionError("run started although the output folder is refused")

    monkeypatch.setattr(m.Tiny, "run", boom)
    assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "2"]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "--force" in line and str(out) in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_force_replaces_previous_run_without_stale_files(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "1"]) == 0
    assert (out / "plot0_seed1.png").exists()
    assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "2", "--force"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "plot0_seed1.png" not in names and "plot0_seed2.png" in names  # no old plot beside new numbers
    assert json.loads((out / "metrics.json").read_text())["seed"] == 2
    assert verify_run_folder(out) == []
    assert _siblings(out) == []


def test_foreign_folder_is_never_replaced(tiny, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    for extra in ([], ["--force"]):
        assert main(["run", tiny, "--out", str(out), "--quiet", *extra]) == 2
        assert "does not hold a previous run" in _one_line_error(capsys.readouterr().err)
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]


def test_empty_existing_folder_is_used(tiny, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", tiny, "--out", str(out), "--quiet"]) == 0
    assert verify_run_folder(out) == []


@pytest.mark.parametrize("where", ["file", "under_file", "proc"])
def test_bad_out_location_is_refused_before_work(where, tiny, tmp_path, capsys, monkeypatch):
    f = tmp_path / "afile"
    f.write_text("x")
    out = {"file": f, "under_file": f / "sub" / "run", "proc": Path("/proc/optctl-no/run")}[where]
    import tinyexp_run_folder as m

    monkeypatch.setattr(m.Tiny, "run", lambda *a, **k: pytest.fail("run started"))
    assert main(["run", tiny, "--out", str(out), "--quiet"]) == 2
    _one_line_error(capsys.readouterr().err)
    assert f.read_text() == "x"


def test_error_while_writing_leaves_nothing(tiny, tmp_path, monkeypatch):
    import tinyexp_run_folder as m

    exp = m.make()
    out = tmp_path / "run"
    for exc in (RuntimeError("disk full"), KeyboardInterrupt()):
        def bad_plot(result, out_dir, exc=exc):
            (Path(out_dir) / "half.png").write_bytes(b"\x89PNG")
            raise exc

        monkeypatch.setattr(exp, "plot", bad_plot)
        with pytest.raises(type(exc)):
            run_experiment(exp, out, progress=False)
        assert not out.exists() and _siblings(out) == []


def test_stale_siblings_of_dead_processes_are_removed(tmp_path):
    out = tmp_path / "run"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"run{TMP_MARK}{dead.pid}.abc"
    stale.mkdir()
    (stale / "metrics.json").write_text("{}")
    live = tmp_path / f"run{TMP_MARK}{os.getppid()}.def"  # a live writer (our parent)
    live.mkdir()
    other = tmp_path / f"other{TMP_MARK}{dead.pid}.x"  # belongs to another folder
    other.mkdir()
    assert clean_stale_siblings(out) == 1
    assert not stale.exists() and live.exists() and other.exists()


# ---------------------------------------------------------------------------
# real interrupts of a subprocess


def _start(spec: str, out: Path, phase: Path, *extra: str, **env: str) -> subprocess.Popen:
    e = {**os.environ, "TINY_PHASE_FILE": str(phase), **env}
    return subprocess.Popen([sys.executable, "-m", "optctl", "run", spec, "--out", str(out), "--quiet", *extra],
                            cwd=out.parent, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def _default_sigint() -> None:
    # a test runner started in the background by a non-interactive shell inherits SIGINT
    # ignored, and Python then installs no KeyboardInterrupt handler: give the child the
    # terminal's default, as a user's Ctrl-C has
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_phase(proc: subprocess.Popen, phase: Path, tag: str, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if phase.exists() and tag in phase.read_text().split():
            return
        if proc.poll() is not None:
            raise AssertionError(f"process ended before phase {tag!r}: {proc.stderr.read()}")
        time.sleep(0.002)
    raise AssertionError(f"phase {tag!r} not reached")


def _complete_or_absent(out: Path) -> str:
    if not out.exists():
        return "absent"
    assert verify_run_folder(out) == [], verify_run_folder(out)
    return "complete"


# (phase to wait for, extra delay [s]): during the run, while the plots are written
# (temporary folder exists), after the plots (report, manifest, rename)
MOMENTS = [("run", 0.05), ("plot", 0.05), ("plot", 0.25), ("plotted", 0.0), ("plotted", 0.004)]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupt_at_any_moment_leaves_complete_or_no_folder(sig, tiny, tmp_path):
    outcomes = []
    for i, (tag, delay) in enumerate(MOMENTS):
        out = tmp_path / f"run{i}"
        phase = tmp_path / f"phase{i}"
        p = _start(tiny, out, phase, TINY_RUN_S="0.3", TINY_PLOT_S="0.1", TINY_PLOTS="4")
        _wait_phase(p, phase, tag)
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        outcomes.append(_complete_or_absent(out))
        if sig == signal.SIGINT:
            if p.returncode == -signal.SIGINT:
                # after main() returned, interpreter teardown restores the default SIGINT
                # action (the child's, from _default_sigint), so a late interrupt kills it by
                # the signal: seen once at load ~5. Only legitimate once the run was published.
                assert outcomes[-1] == "complete", err
            elif p.returncode != 0:  # the interrupt arrived before the publish
                assert p.returncode == 130, err
                assert "interrupted" in _one_line_error(err)
            assert _siblings(out) == [], "SIGINT must remove the temporary folder"
        else:
            assert p.returncode == -signal.SIGKILL
    assert "absent" in outcomes  # the kills did land inside the run
    if sig == signal.SIGKILL:
        # the next run into one of these places removes the dead writer's temporary folder
        out = tmp_path / "run1"
        assert _siblings(out), "expected the killed writer's temporary folder"
        assert main(["run", tiny, "--out", str(out), "--quiet"]) == 0
        assert _siblings(out) == [] and verify_run_folder(out) == []


def test_kill_during_force_replace_never_mixes_runs(tiny, tmp_path):
    """--force over a previous run, killed around the publish: the folder is the old run,
    the new run, or absent -- never old files beside new ones."""
    seen = set()
    for i, delay in enumerate((0.0, 0.002, 0.006)):
        out = tmp_path / f"run{i}"
        assert main(["run", tiny, "--out", str(out), "--quiet", "--seed", "1"]) == 0
        phase = tmp_path / f"phase{i}"
        p = _start(tiny, out, phase, "--force", "--seed", "2", TINY_PLOTS="2")
        _wait_phase(p, phase, "plotted")
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        state = _complete_or_absent(out)
        if state == "complete":
            seed = json.loads((out / "metrics.json").read_text())["seed"]
            assert all(f"seed{seed}" in n for n in os.listdir(out) if n.endswith(".png"))
            state += f" seed {seed}"
        seen.add(state)
    assert seen
