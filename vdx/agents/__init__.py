"""vdx learners, one module each, and their registry.

A learner module exports `HYPERPARAMETERS` (sweepable name -> config field of its default) and
`make(config, env) -> vdx.agents.base.Learner` (see `vdx/agents/base.py` for the interface), and
where it has rules on the config beyond each field's own (uvd, vdi, gail), `validate(config)`
raising `vdx.config.ConfigError`. Adding a learner is one new module plus one entry here.
"""
from vdx import config as config_lib
from vdx.agents import bc, gail, her, td3, uvd, vdi
from vdx.agents.base import Learner, Sample, Transition

LEARNERS = {"td3": td3, "her": her, "uvd": uvd, "vdi": vdi, "bc": bc, "gail": gail}

__all__ = ["LEARNERS", "Learner", "Sample", "Transition", "make", "validate"]


def validate(config) -> None:
    """ConfigError unless `config.learner` is registered and its module's rules hold (the
    optional `validate(config)` of the learner's module)."""
    if config.learner not in LEARNERS:
        config_lib.fail("learner", config.learner,
                        f"accepted: {', '.join(LEARNERS)}"
                        f"{config_lib.nearest(config.learner, LEARNERS)}")
    rules = getattr(LEARNERS[config.learner], "validate", None)
    if rules is not None:
        rules(config)


def make(config, env) -> Learner:
    """The learner `config.learner` for `env`."""
    if config.learner not in LEARNERS:
        raise ValueError(f"learner={config.learner!r} is not known; accepted: "
                         f"{', '.join(LEARNERS)}")
    return LEARNERS[config.learner].make(config, env)
