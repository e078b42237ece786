"""Experiment factories for the policy-tuning engine tests (``module:factory`` names,
importable by the local Dask workers, which inherit the test process's ``sys.path``).

Budgets are tiny so a test runs in seconds: the point is that the engine gives the
sequential search's result, not that the gains are good.
"""

from __future__ import annotations


def seed004_tiny():
    """seed004-cc-circle with ``tune_budget=2`` (the policy's smallest) per search round."""
    from optctl.experiments.seed004_cc_circle import CCCircleExperiment

    return CCCircleExperiment(tune_budget=2)


def seed003_tiny():
    """seed003-ajs-line with ``tune_budget=2`` per search round."""
    from optctl.experiments.seed003_ajs_line import AJSLineExperiment

    return AJSLineExperiment(tune_budget=2)
