"""Monte Carlo campaigns (``optctl sweep``): an experiment over sampled plants and
noise seeds on ``dask.distributed`` — a local cluster of processes by default, the
same code on an existing cluster (``--scheduler tcp://host:port``).

Needs the optional extra ``optctl[campaign]`` (``dask[distributed]``, ``tqdm``).
See :mod:`optctl.campaign.engine` (execution, output folder, resume),
:mod:`optctl.campaign.spec` (``--vary`` and reproducible draws) and
:mod:`optctl.campaign.report` (table, summary, report); :mod:`optctl.campaign.tune`
(``optctl tune``: one controller's recorded tuning procedure, evaluations as batches);
:mod:`optctl.campaign.policy` (the tuning policy's searches, ``optctl.tuning_policy.tune``,
their simulations on the workers).
"""

from __future__ import annotations

from optctl.campaign.engine import (
    CampaignResult,
    CampaignSpec,
    SampledRig,
    code_digest,
    load_spec,
    make_spec,
    read_sample_records,
    run_campaign,
    run_sample,
    sample_result,
)
from optctl.campaign.spec import DEFAULT_VARY_6DOF, VarySpec, default_vary, draw_sample, parse_vary
from optctl.campaign.tune import (
    TuneOutcome,
    check_controller_name,
    engine_tuning,
    evaluate_candidate,
    tune_controller,
)

__all__ = [
    "CampaignResult",
    "CampaignSpec",
    "SampledRig",
    "code_digest",
    "load_spec",
    "make_spec",
    "read_sample_records",
    "run_campaign",
    "run_sample",
    "sample_result",
    "DEFAULT_VARY_6DOF",
    "VarySpec",
    "default_vary",
    "draw_sample",
    "parse_vary",
    "TuneOutcome",
    "tune_controller",
    "evaluate_candidate",
    "check_controller_name",
    "engine_tuning",
]
