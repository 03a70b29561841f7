"""vdx learners, one module each, and their registry.

A learner module exports `HYPERPARAMETERS` (sweepable name -> config field of its default) and
`make(config, env) -> vdx.agents.base.Learner` (see `vdx/agents/base.py` for the interface).
Adding a learner is one new module plus one entry here.
"""
from vdx.agents import bc, gail, her, td3, uvd, vdi
from vdx.agents.base import Learner, Sample, Transition

LEARNERS = {"td3": td3, "her": her, "uvd": uvd, "vdi": vdi, "bc": bc, "gail": gail}

__all__ = ["LEARNERS", "Learner", "Sample", "Transition", "make"]


def make(config, env) -> Learner:
    """The learner `config.learner` for `env`."""
    if config.learner not in LEARNERS:
        raise ValueError(f"learner={config.learner!r} is not known; accepted: "
                         f"{', '.join(LEARNERS)}")
    return LEARNERS[config.learner].make(config, env)
