"""Campaigns on Dask (issue 16): specs, reproducible draws, the sampled rig, fixed gains,
local cluster / scheduler address / killed worker / Ctrl-C + resume, reruns.

Every campaign here runs ``pid-sine`` for the shortest duration it accepts with given
gains (no tuning); the Dask tests vary only the noise seed (the nominal plant's
compiled loop is cached, a sampled plant costs a compile or the CasADi VM: the one
varied campaign has one sample).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dask.distributed")

from optctl.campaign import (  # noqa: E402
    SampledRig,
    draw_sample,
    load_spec,
    make_spec,
    parse_vary,
    run_campaign,
    run_sample,
)
from optctl.campaign.report import table_rows  # noqa: E402
from optctl.exceptions import ConfigError, ExperimentError  # noqa: E402

GAINS = {"pid": {"Kp": 56.0, "Ki": 56.0, "Kd": 0.025}, "pid-ff": {"Kp": 56.0, "Ki": 56.0, "Kd": 0.025, "Kv": 3.0}}
DUR = 1.2
N = 3


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def reference(client, tmp_path_factory):
    """A 4-sample campaign on the test's LocalCluster (noise seed varied only)."""
    out = tmp_path_factory.mktemp("camp") / "ref"
    res = run_campaign("pid-sine", out, samples=N, vary=[], duration_s=DUR, seed=5, gains=GAINS, client=client,
                       progress=False)
    return res


def _rows(out: Path) -> str:
    return (Path(out) / "samples.csv").read_text()


# ---------------------------------------------------------------------------
# specifications and draws


def test_parse_vary_forms_and_errors():
    s = parse_vary("fluid.beta_e_Pa=*0.5..1.2")
    assert (s.section, s.key, s.mode, s.dist, s.a, s.b) == ("fluid", "beta_e_Pa", "*", "uniform", 0.5, 1.2)
    assert parse_vary("body.m_payload_kg=+0..300").apply(200.0, 150.0) == 350.0
    assert parse_vary("fluid.beta_e_Pa=5e8..9e8").apply(7e8, 6e8) == 6e8
    n = parse_vary("body.m_payload_kg=+normal(0,50)")
    assert (n.dist, n.a, n.b) == ("normal", 0.0, 50.0)
    lg = parse_vary("valve.Q_rated_m3_s=*loguniform(0.5,2)")
    rng = np.random.default_rng(0)
    v = np.array([lg.draw(rng) for _ in range(2000)])
    assert v.min() >= 0.5 and v.max() <= 2.0 and abs(np.mean(np.log(v))) < 0.05  # log-symmetric about 1
    assert parse_vary(s.text) == s  # canonical text parses to the same spec
    for bad in ("beta=*1..2", "fluid.beta_e_Pa", "fluid.beta_e_Pa=*2..1", "fluid.beta_e_Pa=*loguniform(0,2)",
                "fluid.beta_e_Pa=*normal(1,-1)", "fluid.beta_e_Pa=*gamma(1,2)", "fluid.beta_e_Pa=*inf..2"):
        with pytest.raises(ConfigError):
            parse_vary(bad)


def test_make_spec_validates_before_work(tmp_path):
    with pytest.raises(ConfigError, match="no value 'nope'"):
        make_spec("pid-sine", samples=2, vary=["fluid.nope=*1..2"])
    with pytest.raises(ConfigError, match="varied twice"):
        make_spec("pid-sine", samples=2, vary=["fluid.beta_e_Pa=*1..2", "fluid.beta_e_Pa=*1..3"])
    with pytest.raises(ConfigError, match="--samples"):
        make_spec("pid-sine", samples=0)
    with pytest.raises(ConfigError, match="--duration"):
        make_spec("pid-sine", samples=2, duration_s=0.5)
    with pytest.raises(ExperimentError, match="built-in plant only"):
        make_spec("seed002c-docking", samples=2, vary=["fluid.beta_e_Pa=*1..2"])
    spec, _, rig = make_spec("pid-sine", samples=3)  # default uncertainty set of a 6-leg experiment
    assert [s.name for s in spec.specs()] == ["fluid.beta_e_Pa", "body.m_payload_kg", "valve.Q_rated_m3_s"]
    assert rig.is_builtin and spec.rig_hash == rig.content_hash
    # what a worker gets is plain JSON data: no path of this machine (no shared folder assumed)
    blob = json.dumps(spec.to_dict())
    assert "/" not in "".join(str(v) for v in json.loads(blob).values() if isinstance(v, str))
    (tmp_path / "x").write_text("not ours")
    with pytest.raises(ConfigError, match="non-empty folder"):
        run_campaign("pid-sine", tmp_path, samples=1, gains=GAINS, workers=1, progress=False)


def test_draws_depend_on_seed_and_index_only():
    specs = [parse_vary(t) for t in ("fluid.beta_e_Pa=*0.5..1.2", "body.m_payload_kg=+0..300")]
    sec = {"fluid": {"beta_e_Pa": 7e8}, "body": {"m_payload_kg": 200.0}}
    forward = [draw_sample(11, i, specs, sec) for i in range(20)]
    backward = [draw_sample(11, i, specs, sec) for i in reversed(range(20))][::-1]
    assert forward == backward
    assert len({f[0] for f in forward}) == 20  # a noise seed per sample
    assert draw_sample(12, 3, specs, sec) != forward[3]
    ss = np.random.default_rng(np.random.SeedSequence([11, 3]))  # the documented recipe, by hand
    noise = int(ss.integers(0, 2**32))
    beta = 7e8 * (0.5 + 0.7 * ss.random())
    assert forward[3][0] == noise and forward[3][1]["fluid.beta_e_Pa"] == beta
    assert all(0.5 * 7e8 <= f[1]["fluid.beta_e_Pa"] <= 1.2 * 7e8 for f in forward)


def test_sampled_rig_shows_nominal_design_and_simulates_the_sampled_plant():
    from optctl.rig import Rig

    nom = Rig.builtin("zju6dof")
    sr = SampledRig(nom, {"body__m_payload_kg": 450.0, "fluid__beta_e_Pa": 3.5e8}, compiled=False)
    assert sr.content_hash == nom.content_hash and sr.is_builtin and sr.n_legs == 6
    plant = sr.plant(mismatch=True, mismatch_seed=0)
    assert plant.design is nom.platform()  # what the controllers, references and metrics know
    assert plant.plant.design is not nom.platform()
    # the truth: the sampled payload (x the mismatch's 1.1) and bulk modulus (x the mismatch's 0.85)
    assert plant.mismatch_report["payload_kg"] == pytest.approx(1.1 * 450.0)
    assert plant.cylinders[0].beta_e_Pa == pytest.approx(0.5 * 0.85 * nom.platform().cylinder.beta_e_Pa)
    assert not hasattr(plant, "fused_period")  # one compile per sample, not per plant x law
    assert SampledRig(nom, {}).plant(mismatch=True, mismatch_seed=0, compiled=False).design is not None


def test_sampled_rig_at_nominal_values_reproduces_the_nominal_run():
    """The sampled-plant path (nominal design shown, Python loop, CasADi-VM plant) gives the
    nominal run's numbers bit for bit when the sampled values are the nominal ones."""
    from optctl.experiments.pid_sine import EXPERIMENT
    from optctl.rig import Rig
    from optctl.runner import Progress
    from optctl.tuning import fixed_gains

    nom = Rig.builtin("zju6dof")
    same = {"body__m_payload_kg": float(nom.sections["body"]["m_payload_kg"])}
    with fixed_gains(GAINS):
        a = EXPERIMENT.run(DUR, 7, Progress(False), rig=nom).metrics_dict()["controllers"]
        b = EXPERIMENT.run(DUR, 7, Progress(False), rig=SampledRig(nom, same, compiled=False)).metrics_dict()
    assert b["controllers"] == a


def test_fixed_gains_bypass_cache_and_tuning(tmp_path, monkeypatch):
    from optctl.rig import Rig
    from optctl.tuning import fixed_gains, tuned_gains

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path))
    rig = Rig.builtin("zju6dof")

    def tune():
        raise AssertionError("tuned although the gains were fixed")

    with fixed_gains({"pid": {"Kp": 1.0, "Ki": 2.0, "Kd": 3.0}}):
        cg = tuned_gains("pid-sine", "pid", rig, {"x": 1}, tune, expected=["Kp", "Ki", "Kd"])
        with pytest.raises(ConfigError, match="lack Kv"):
            tuned_gains("pid-sine", "pid", rig, {"x": 1}, tune, expected=["Kp", "Ki", "Kd", "Kv"])
    assert (cg.gains, cg.source) == ({"Kp": 1.0, "Ki": 2.0, "Kd": 3.0}, "fixed")
    assert not any(tmp_path.rglob("*.json"))  # nothing cached
    cg2 = tuned_gains("pid-sine", "pid", rig, {"x": 1}, lambda: {"gains": {"Kp": 4.0, "Ki": 5.0, "Kd": 6.0}},
                      expected=["Kp", "Ki", "Kd"])
    assert cg2.source == "tuned"  # outside the block: as before


def test_failed_sample_is_a_row_with_its_reason():
    spec, _, _ = make_spec("pid-sine", samples=2, vary=["body.m_payload_kg=-5000..-4000"], duration_s=DUR,
                           gains=GAINS)
    rec = run_sample(spec.to_dict(), 1)
    assert rec["status"] == "failed" and rec["reason"] and rec["params"]["body.m_payload_kg"] < 0
    head, rows = table_rows(spec, [rec], None)
    assert [r[head.index("status")] for r in rows] == ["failed"]  # no controller known: one row
    assert rows[0][head.index("reason")] == rec["reason"]


def test_table_columns_are_the_samples_metrics_not_how_the_nominal_gains_came():
    """A campaign whose gains were given and one that tuned them have identical samples but
    nominal runs with different metrics (robust_ok_tuning_seed only when tuned): same table."""
    spec, _, _ = make_spec("pid-sine", samples=2, vary=[], duration_s=DUR, gains=GAINS)
    recs = [{"sample": i, "noise_seed": 10 + i, "params": {}, "status": "ok", "reason": "",
             "controllers": {"pid": {"rmse_joint_mm": 0.1 * (i + 1), "robust_ok": True, "diverged": False,
                                     "reason": ""}}} for i in range(2)]
    tuned = {"pid": {"max_joint_mm": 0.3, "rmse_joint_mm": 0.1, "robust_ok": True, "robust_ok_tuning_seed": True}}
    given = {"pid": {"max_joint_mm": 0.3, "rmse_joint_mm": 0.1, "robust_ok": True}}
    assert table_rows(spec, recs, tuned) == table_rows(spec, recs, given)
    head, _ = table_rows(spec, recs, tuned)
    assert head[-2:] == ["rmse_joint_mm", "robust_ok"]
    failed = [{"sample": 0, "noise_seed": 1, "params": {}, "status": "failed", "reason": "x", "controllers": {}}]
    assert table_rows(spec, failed, tuned)[0][-4:] == ["max_joint_mm", "rmse_joint_mm", "robust_ok",
                                                       "robust_ok_tuning_seed"]


EXTRAS_MOD = '''
from optctl.runner import ControllerRun, Experiment, ExperimentResult, extras_wanted

class WithExtras(Experiment):
    name = "with-extras"
    description = "an experiment whose sweep feeds only extra"
    default_duration_s = ci_duration_s = 0.1
    min_duration_s = 0.05
    sweeps = []

    def run(self, duration_s, seed, progress, **kw):
        extra = {"extras": extras_wanted()}
        if extras_wanted():
            extra["sweep"] = [seed * k for k in range(3)]
            self.sweeps.append(seed)
        return ExperimentResult(self.name, seed, duration_s, [ControllerRun("c", {"e_m": seed % 97 * 1e-3})], extra)

def make():
    return WithExtras()
'''


def test_campaign_samples_skip_the_work_that_feeds_only_extra(tmp_path, monkeypatch):
    from optctl.campaign import sample_result
    from optctl.runner import extras_wanted, metrics_only

    (tmp_path / "withextras_mod.py").write_text(EXTRAS_MOD)
    monkeypatch.syspath_prepend(str(tmp_path))
    import withextras_mod

    spec, exp, _ = make_spec("withextras_mod:make", samples=3, vary=[], duration_s=0.1)
    rec = run_sample(spec.to_dict(), 1)  # what a worker runs
    assert rec["status"] == "ok" and not withextras_mod.WithExtras.sweeps
    alone, _, _ = sample_result(spec, 1)  # optctl run --campaign DIR --sample 1: everything
    assert alone.extra["extras"] is True and alone.extra["sweep"] and withextras_mod.WithExtras.sweeps
    assert rec["controllers"]["c"]["e_m"] == alone.runs[0].metrics["e_m"]
    with metrics_only():
        assert not extras_wanted()
    assert extras_wanted()


# ---------------------------------------------------------------------------
# campaigns on Dask


def test_campaign_on_local_cluster(reference):
    out = reference.out_dir
    assert reference.ran == N and reference.failed == 0 and len(reference.records) == N
    lines = _rows(out).splitlines()
    assert len(lines) == 1 + 2 * N and lines[0].startswith("sample,noise_seed,controller,status,diverged,reason,")
    summary = json.loads((out / "summary.json").read_text())
    for c in ("pid", "pid-ff"):
        s = summary["controllers"][c]
        assert s["fraction_converged"] == 1.0
        q = s["metrics"]["rmse_joint_mm"]
        assert q["p5"] <= q["p50"] <= q["p95"] and q["n"] == N
    assert len({r["noise_seed"] for r in reference.records}) == N
    # the noise seed changes the numbers
    assert len({r["controllers"]["pid"]["rmse_joint_mm"] for r in reference.records}) == N
    report = (out / "report.md").read_text()
    assert "plots/hist_rmse_joint_mm.png" in report and (out / "plots" / "hist_rmse_joint_mm.png").stat().st_size
    assert f"optctl run pid-sine --campaign {out} --sample" in report
    assert sorted(p.name for p in (out / "samples").iterdir()) == [f"{i:06d}.json" for i in range(N)]


def test_scheduler_address_and_one_worker_give_identical_rows(reference, tmp_path):
    """A LocalCluster started separately, passed by address; then 1 local worker: same bytes."""
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        r = run_campaign("pid-sine", tmp_path / "sched", samples=N, vary=[], duration_s=DUR, seed=5, gains=GAINS,
                         scheduler=cl.scheduler_address, progress=False, report=False)
    assert r.ran == N
    assert _rows(tmp_path / "sched") == _rows(reference.out_dir)
    with pytest.raises(ConfigError, match="--scheduler"):
        run_campaign("pid-sine", tmp_path / "nope", samples=1, vary=[], duration_s=DUR, gains=GAINS,
                     scheduler="tcp://127.0.0.1:9", progress=False)


def test_killed_worker_every_sample_accounted_for(client, reference, tmp_path):
    out = tmp_path / "kill"
    pids = client.run(os.getpid)  # {worker address: pid}
    killed: list[int] = []

    def killer():
        t0 = time.time()
        while time.time() - t0 < 120:
            if (out / "samples").is_dir() and any((out / "samples").iterdir()):
                pid = sorted(pids.values())[0]
                os.kill(pid, signal.SIGKILL)  # mid-campaign: the others still running or queued
                killed.append(pid)
                return
            time.sleep(0.05)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    r = run_campaign("pid-sine", out, samples=N + 1, vary=[], duration_s=DUR, seed=5, gains=GAINS, client=client,
                     progress=False, report=False)
    th.join()
    assert killed, "no worker was killed"
    assert sorted(rec["sample"] for rec in r.records) == list(range(N + 1))
    ok = [rec for rec in r.records if rec["status"] == "ok"]
    assert all(rec["status"] == "ok" or "KilledWorker" in rec["reason"] for rec in r.records)
    # rescheduled samples give the same numbers as the undisturbed campaign
    ref = {rec["sample"]: rec["controllers"] for rec in reference.records}
    assert all(rec["controllers"] == ref[rec["sample"]] for rec in ok if rec["sample"] in ref)


def test_resume_runs_only_missing_and_gives_same_table(client, reference, tmp_path):
    import shutil

    out = tmp_path / "res"
    shutil.copytree(reference.out_dir, out)
    for i in (0, 2):
        (out / "samples" / f"{i:06d}.json").unlink()  # as an interrupted campaign leaves it
    (out / "samples.csv").unlink()
    with pytest.raises(ConfigError, match="--resume"):
        run_campaign("pid-sine", out, samples=N, vary=[], duration_s=DUR, seed=5, gains=GAINS, client=client,
                     progress=False)
    with pytest.raises(ConfigError, match="other seed"):
        run_campaign("pid-sine", out, samples=N, vary=[], duration_s=DUR, seed=6, client=client, resume=True,
                     progress=False)
    r = run_campaign("pid-sine", out, samples=N, vary=[], duration_s=DUR, seed=5, client=client, resume=True,
                     progress=False, report=False)
    assert r.ran == 2
    assert _rows(out).replace(str(out), "") == _rows(reference.out_dir).replace(str(reference.out_dir), "")


def test_code_digest_follows_the_files_and_is_cached_per_process(tmp_path, monkeypatch):
    from optctl.campaign import engine

    pkg = tmp_path / "digestpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    (pkg / "gains.json").write_text("{}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(engine, "CODE_PACKAGES", ("digestpkg",))
    monkeypatch.setattr(engine, "_CODE_DIGEST", None)
    d0 = engine.code_digest()
    (pkg / "gains.json").write_text('{"Kp": 2}\n')  # recorded gains are code too
    assert engine.code_digest() == d0  # a process keeps the digest of the code it imported
    d1 = engine.code_digest(cached=False)
    assert d1 != d0 and engine.code_digest() == d1
    (pkg / "gains.json").write_text("{}\n")
    assert engine.code_digest(cached=False) == d0


def test_worker_with_other_code_returns_failed_rows_and_resume_refuses(client, reference, tmp_path):
    import shutil

    from optctl.campaign import code_digest

    spec = dict(reference.spec.to_dict(), code="0" * 16)
    assert reference.spec.code == code_digest()
    rec = run_sample(spec, 0)
    assert rec["status"] == "failed" and "other optctl code" in rec["reason"] and not rec["controllers"]
    out = tmp_path / "other"
    shutil.copytree(reference.out_dir, out)
    (out / "samples" / "000001.json").unlink()
    stored = json.loads((out / "campaign.json").read_text())
    stored["spec"]["code"] = "0" * 16
    (out / "campaign.json").write_text(json.dumps(stored))
    with pytest.raises(ConfigError, match="other optctl code"):
        run_campaign("pid-sine", out, samples=N, vary=[], duration_s=DUR, seed=5, client=client, resume=True,
                     progress=False)


def test_ctrl_c_keeps_finished_rows(tmp_path):
    out = tmp_path / "int"
    gf = tmp_path / "gains.json"
    gf.write_text(json.dumps(GAINS))
    cmd = [sys.executable, "-m", "optctl", "sweep", "pid-sine", "--samples", "40", "--vary", "none",
           "--duration", str(DUR), "--seed", "5", "--workers", "1", "--gains", str(gf), "--out", str(out),
           "--quiet", "--no-plots"]
    # cwd away from the source tree: `-m` would otherwise import the unmapped sources
    # SIGINT at its default in the child: a test runner started in the background by a
    # non-interactive shell passes it on ignored, and Python then installs no handler
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    while time.time() - t0 < 180 and p.poll() is None:
        if (out / "samples").is_dir() and any((out / "samples").glob("*.json")):
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "--resume" in err
    done = sorted((out / "samples").glob("*.json"))
    assert 1 <= len(done) < 40
    lines = _rows(out).splitlines()  # the table of the finished samples was written
    assert len(lines) == 1 + 2 * len(done)
    for f in done:
        json.loads(f.read_text())  # complete files only (atomic writes)


def test_varied_sample_reruns_alone(client, tmp_path, capsys):
    """One sample with the default uncertainty set: the rerun command gives its numbers."""
    from optctl import cli

    out = tmp_path / "var"
    r = run_campaign("pid-sine", out, samples=1, duration_s=DUR, seed=2, gains=GAINS, client=client,
                     progress=False, report=False)
    rec = r.records[0]
    assert rec["status"] == "ok", rec["reason"]
    spec, _ = load_spec(out)
    assert not spec.plant_compiled  # 2 controllers x 1.2 s: below VM_BELOW_S, the CasADi VM
    assert set(rec["params"]) == {"fluid.beta_e_Pa", "body.m_payload_kg", "valve.Q_rated_m3_s"}
    assert cli.main(["run", "pid-sine", "--campaign", str(out), "--sample", "0", "--out", str(tmp_path / "one"),
                     "--no-plots", "--quiet"]) == 0
    m = json.loads((tmp_path / "one" / "metrics.json").read_text())["controllers"]
    for c, row in rec["controllers"].items():
        assert m[c]["rmse_joint_mm"] == row["rmse_joint_mm"]
    assert cli.main(["run", "pid-sine", "--campaign", str(out), "--sample", "1"]) == 2
    assert "--sample must be < 1" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# compiled once per campaign: the parametric plant


def _sampled_rig_values():
    from optctl.rig import Rig

    nom = Rig.builtin("zju6dof")
    s = nom.sections
    return nom, {"fluid__beta_e_Pa": 0.62 * s["fluid"]["beta_e_Pa"], "body__m_payload_kg": s["body"]["m_payload_kg"]
                 + 230.0, "valve__Q_rated_m3_s": 1.11 * s["valve"]["Q_rated_m3_s"]}


@pytest.mark.parametrize("imperfections", [False, True])
def test_parametric_plant_equals_the_baked_in_plant(imperfections):
    """A sampled plant with its numbers as inputs (theta) simulates what the plant with
    them baked in simulates: 1e-12 relative on a short run (VM, Python loop, seed 3)."""
    from optctl.laws import pid_law
    from optctl.sim import simulate

    nom, ov = _sampled_rig_values()
    rig = nom.with_(**ov)
    kw = dict(mismatch=True, mismatch_seed=0, compiled=False, imperfections=imperfections)
    baked, par = rig.plant(**kw), rig.plant(parametric=True, **kw)
    assert baked.fused_theta is None and par.fused_theta is not None
    law = pid_law(6, 0.002)
    q0 = baked.design.lengths(baked.design.X0)
    ref = np.tile(np.concatenate([q0 + 0.01, np.zeros(law.nr - 6)]), (60, 1))
    a = simulate(baked, law, ref, seed=3, fused=False)
    b = simulate(par, law, ref, seed=3, fused=False)
    assert not a.diverged and a.truth["q"].shape == b.truth["q"].shape
    for k in ("q", "qd", "P1", "P2", "xv", "Fleg", "X"):
        A, B = a.truth[k], b.truth[k]
        scale = np.maximum(np.abs(A), np.max(np.abs(A), axis=0, keepdims=True) * 1e-6 + 1e-300)
        assert np.max(np.abs(A - B) / scale) <= 1e-12, k
    assert np.max(np.abs(a.u - b.u)) <= 1e-12 * max(1.0, np.max(np.abs(a.u)))


def test_sampled_plants_share_one_compiled_fused_loop():
    """The fused period of a sampled plant is keyed by structure: two samples with other
    payload, bulk modulus and flow gain give the same content digest (one compile per law
    for the campaign); the constant-form plant's digest is another one."""
    from optctl.laws import pid_law
    from optctl.sim.fused import period_digest

    nom, ov = _sampled_rig_values()
    law = pid_law(6, 0.002)
    p1 = SampledRig(nom, ov, compiled=False).plant(mismatch=True, mismatch_seed=0).plant
    p2 = SampledRig(nom, {"body__m_payload_kg": 90.0, "fluid__beta_e_Pa": 4e8},
                    compiled=False).plant(mismatch=True, mismatch_seed=0).plant
    f1, f2 = p1.fused_period(law), p2.fused_period(law)
    assert f1.n_in() == 9 and f1.name_in(8) == "theta"
    assert period_digest(f1) == period_digest(f2)
    assert not np.array_equal(p1.fused_theta, p2.fused_theta)
    baked = nom.with_(**ov).plant(mismatch=True, mismatch_seed=0, compiled=False)
    assert period_digest(baked.fused_period(law)) != period_digest(f1)
