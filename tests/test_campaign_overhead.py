"""``optctl bench sweep``'s engine-overhead measurement (issue 16): the same samples,
warm, interleaved, on a 1-worker Dask cluster and in a bare process. ``pid-sine`` for
its shortest duration with given gains (noise seed only), so it takes seconds; the
numbers are not judged here (a shared machine), only that both sides ran the same
samples and the overhead is computed from them.
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip("dask.distributed")

from optctl.bench.sweep import measure_overhead  # noqa: E402
from optctl.campaign import make_spec  # noqa: E402

GAINS = {"pid": {"Kp": 56.0, "Ki": 56.0, "Kd": 0.025}, "pid-ff": {"Kp": 56.0, "Ki": 56.0, "Kd": 0.025, "Kv": 3.0}}


def test_overhead_times_the_same_samples_on_both_sides():
    spec, _, _ = make_spec("pid-sine", samples=4, vary=[], duration_s=1.2, seed=5, gains=GAINS)
    ov = measure_overhead(spec.to_dict(), [1, 2, 3])
    assert ov["samples"] == [1, 2, 3]
    for k in ("engine_s", "bare_s", "engine_cpu_s", "bare_cpu_s", "engine_inside_s", "bare_inside_s"):
        assert len(ov[k]) == 3 and all(v > 0 and math.isfinite(v) for v in ov[k]), (k, ov[k])
    # a round trip contains the task it timed
    assert all(o >= i for o, i in zip(ov["engine_s"], ov["engine_inside_s"]))
    assert all(o >= i for o, i in zip(ov["bare_s"], ov["bare_inside_s"]))
    assert ov["overhead_wall"] == pytest.approx(sum(ov["engine_s"]) / sum(ov["bare_s"]) - 1)
    assert ov["overhead_cpu"] == pytest.approx(sum(ov["engine_cpu_s"]) / sum(ov["bare_cpu_s"]) - 1)
    assert set(ov["warm_s"]) == {"engine", "bare"}


def _worker_settings():
    import os

    import dask

    return {"profile": dask.config.get("distributed.worker.profile.enabled"),
            "memory_monitor": dask.config.get("distributed.worker.memory.monitor-interval"),
            "openblas": os.environ.get("OPENBLAS_NUM_THREADS"), "omp": os.environ.get("OMP_NUM_THREADS")}


def test_local_cluster_workers_get_the_engine_settings():
    """The engine's local workers run without Dask's 10 ms stack profiler, with the slower
    monitors and one BLAS thread (LOCAL_CLUSTER_CONFIG); this process's settings stay."""
    import dask

    from optctl.campaign.engine import _make_client

    client, cluster = _make_client(1, None)
    try:
        got = list(client.run(_worker_settings).values())
    finally:
        client.close()
        cluster.close()
    assert got == [{"profile": False, "memory_monitor": "1s", "openblas": "1", "omp": "1"}]
    assert dask.config.get("distributed.worker.profile.enabled") is True
