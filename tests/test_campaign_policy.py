"""The tuning policy's searches on the campaign engine (issue 16, optctl.campaign.policy).

A policy experiment (seed003/004: ``exp.tune(name, duration_s, seed)`` calls
``optctl.tuning_policy.tune`` once, no ``map_fn``) is tuned by ``optctl tune`` and by
``optctl run --tune-workers`` with its simulations on local Dask workers, each worker
rebuilding the experiment's ``evaluate`` from plain data. The results must be those of
the sequential search. Budgets are the policy's smallest (2 candidates per round,
``tests/_policy_factories.py``) and runs 0.2 s long, so each case takes seconds.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from optctl import cli
from optctl import tuning_policy as tp
from optctl.campaign import policy
from optctl.exceptions import ConfigError, ExperimentError

TINY004 = "_policy_factories:seed004_tiny"
TINY003 = "_policy_factories:seed003_tiny"
RIG = Path(__file__).parent / "rigs" / "lab6.toml"


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture
def engine_client(client, monkeypatch):
    """``--workers K`` / ``--tune-workers K`` get a client of the module's cluster (so the
    test can see what its workers did); the code under test closes that client."""
    from dask.distributed import Client

    import optctl.campaign.engine as engine

    monkeypatch.setattr(engine, "_make_client", lambda workers, scheduler: (Client(client.scheduler.address), None))
    return client


def _rebuilt(client) -> int:
    """Evaluates rebuilt on the workers so far."""
    return sum(client.run(lambda: __import__("optctl.campaign.policy", fromlist=["x"])._REBUILDS[0]).values())


def test_tune_on_two_workers_is_the_sequential_search(client, tmp_path):
    from optctl.campaign.tune import tune_controller

    seq = tune_controller(TINY004, "apd", duration_s=0.2, workers=1, out=tmp_path / "g1.json", progress=False)
    before = _rebuilt(client)
    par = tune_controller(TINY004, "apd", duration_s=0.2, client=client, out=tmp_path / "g2.json", progress=False)
    assert seq.workers == 1 and par.workers == 2 and seq.cache_file is None
    assert _rebuilt(client) > before  # the simulations ran on the workers, on evaluates they rebuilt
    g1, g2 = (json.loads((tmp_path / f).read_text()) for f in ("g1.json", "g2.json"))
    assert g1 == g2 == seq.gains == par.gains and set(g1) == {"K_p_N_m", "K_d_Ns_m", "wc_v_rad_s"}
    assert seq.cost == par.cost and seq.evaluations == par.evaluations >= 2
    assert seq.record["log"] == par.record["log"]
    assert seq.record["simulations"] == par.record["simulations"] > seq.evaluations
    assert cli.load_gains(tmp_path / "g1.json") == g1


def test_cli_tune_policy_experiment_on_two_workers(engine_client, tmp_path, capsys):
    """``optctl tune NAME CONTROLLER --workers 2`` on seed003 (tiny budget): the gains
    file is the sequential search's, the simulations ran on the workers."""
    from optctl.campaign.tune import tune_controller

    seq = tune_controller(TINY003, "tracking", duration_s=0.2, workers=1, progress=False)
    before = _rebuilt(engine_client)
    out = tmp_path / "gains.json"
    assert cli.main(["tune", TINY003, "tracking", "--duration", "0.2", "--workers", "2", "--out", str(out),
                     "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "on 2 worker(s)" in text and "robust_ok" in text
    assert json.loads(out.read_text()) == seq.gains
    assert _rebuilt(engine_client) > before


@pytest.mark.parametrize("argv, expect", [
    (["tune", "seed003-ajs-line", "nope"], "controller 'nope': experiment seed003-ajs-line tunes ajs"),
    (["tune", "seed004-cc-circle", "pid"], "controller 'pid'"),
    (["tune", "seed003-ajs-line", "ajs", "--budget", "3"], "takes no tune_budget"),
    (["tune", "seed003-ajs-line", "ajs", "--rig", str(RIG)], "takes no rig"),
    (["tune", "seed004-cc-circle", "apd", "--duration", "0.1"], "--duration"),
])
def test_tune_policy_experiment_validates_before_work(argv, expect, tmp_path, capsys):
    rc = cli.main(argv + ["--out", str(tmp_path / "g.json"), "--quiet"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1 and expect in err[0], err
    assert not (tmp_path / "g.json").exists()


def test_run_tune_workers_gives_the_sequential_run(engine_client, tmp_path):
    """``optctl run NAME --tune-workers 2`` on seed004 (every controller tuned by the
    policy in the run, tiny budget): same gains, tuning logs and metrics as 1 worker,
    every controller's search on the workers."""
    outs = []
    before = _rebuilt(engine_client)
    for k in (1, 2):
        out = tmp_path / f"run{k}"
        assert cli.main(["run", TINY004, "--duration", "0.2", "--tune-workers", str(k), "--out", str(out),
                         "--no-plots", "--quiet"]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        settings = json.loads((out / "settings.json").read_text())
        tuning = {c: (t["gains"], t["policy"]["log"]) for c, t in settings["tuning"].items()}
        outs.append((metrics["controllers"], tuning))
    assert set(outs[0][1]) == {"cc-se1", "cc-se1-jpinv", "cc-se2", "cc-se2-path", "apd"}
    assert outs[0] == outs[1]
    assert _rebuilt(engine_client) >= before + 5  # one rebuilt evaluate per controller (at least)


def test_worker_refuses_a_different_tuning_problem():
    job = policy.policy_job(TINY004, "apd", 0.2, 0)
    cap = policy.capture_policy_evaluate(cli_resolve(TINY004), "apd", 0.2, 0)
    g = {k: tp.GainRange.coerce(k, v).lo for k, v in cap.call["space"].items()}
    r = policy.evaluate_policy_job({**job, "fingerprint": policy.call_fingerprint(cap.call)}, g, tp.NOMINAL, 7)
    assert set(r) >= {"metric", "error", "diverged", "roughness"}
    with pytest.raises(ExperimentError, match="another tuning problem"):
        policy.evaluate_policy_job({**job, "seed": 1, "fingerprint": policy.call_fingerprint(cap.call)}, g,
                                   tp.NOMINAL, 7)


def test_capture_names_unknown_controllers_and_non_policy_tunes():
    exp = cli_resolve(TINY004)
    with pytest.raises(ConfigError, match="no such controller"):
        policy.capture_policy_evaluate(exp, "nope", 0.2, 0)

    class NoPolicy:
        name = "x"

        def tune(self, name, duration_s, seed):
            return None

    with pytest.raises(ExperimentError, match="without calling"):
        policy.capture_policy_evaluate(NoPolicy(), "a", 1.0, 0)


def test_policy_job_is_plain_data_or_none():
    from optctl.rig import Rig

    rig = Rig.from_toml(RIG)
    job = policy.policy_job("e", "c", 1.0, 3, {"rig": rig, "tune_budget": 4})
    assert job["rig_sections"] == rig.sections and job["kw"] == {"tune_budget": 4}
    json.dumps(job)
    assert policy._job_kw(job)["rig"].content_hash == rig.content_hash
    assert policy.policy_job("e", "c", 1.0, 3, {"rig": object()}) is None
    assert policy.policy_job("e", "c", 1.0, 3, {"plant": [1, 2]}) is None


def cli_resolve(name):
    from optctl.runner import resolve_experiment

    return resolve_experiment(name)


def test_route_policy_tuning_wraps_tune_for_the_block_only():
    class Exp:
        name = "x"

        def tune(self, name, duration_s, seed, **kw):
            return tp.active_map()

    exp = Exp()
    fake_client = object()  # never reached: the wrapped tune makes no simulation
    with policy.route_policy_tuning(exp, "x", fake_client):
        assert "tune" in vars(exp)
        m = exp.tune("c", 1.0, 0, tune_budget=3)
        assert isinstance(m, policy.PolicyEngineMap) and m.job["controller"] == "c"
        assert m.job["kw"] == {"tune_budget": 3} and m.client is fake_client
    assert "tune" not in vars(exp) and exp.tune("c", 1.0, 0) is map
    with policy.route_policy_tuning(exp, "x", None):  # no client: nothing changes
        assert "tune" not in vars(exp)


def test_tune_cached_policy_experiment_writes_the_cache_entry_on_two_workers(client, tmp_path, monkeypatch):
    """seed001 tunes by the policy inside its cached procedure (tuned_gains): ``optctl tune``
    writes the cache entry as for a recorded search, the policy's simulations on the
    workers, same gains as in this process (budget 2, 1.5 s tuning run)."""
    from optctl.campaign.tune import tune_controller

    monkeypatch.setenv("OPTCTL_CACHE_DIR", str(tmp_path / "cache"))
    kw = dict(duration_s=1.5, budget=2, progress=False)
    seq = tune_controller("seed001-dob-cascade", "cascade-dob", workers=1, **kw)
    before = _rebuilt(client)
    par = tune_controller("seed001-dob-cascade", "cascade-dob", client=client, **kw)
    assert _rebuilt(client) > before
    assert seq.gains == par.gains and seq.record["log"] == par.record["log"]
    assert par.cache_file is not None and par.cache_file.is_file() and par.cache_file == seq.cache_file
    with pytest.raises(ConfigError, match="'nope'"):  # before any tuning run: the experiment's tune refuses it
        tune_controller("seed001-dob-cascade", "nope", workers=1, **kw)
