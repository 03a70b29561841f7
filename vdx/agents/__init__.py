"""vdx learners, one module each, and their registry.

A learner module exports `HYPERPARAMETERS` (sweepable name -> config field of its default) and
`make(config, env) -> vdx.agents.base.Learner` (see `vdx/agents/base.py` for the interface), and
where it has rules on the config beyond each field's own (uvd, vdi, gail), `validate(config)`
raising `vdx.config.ConfigError`. Adding a learner is one new module plus one entry here.
"""
from vdx import config as config_lib
from vdx.agents import bc, gail, her, imitation, td3, uvd, vdi
from vdx.agents.base import Learner, Sample, Transition

LEARNERS = {"td3": td3, "her": her, "uvd": uvd, "vdi": vdi, "bc": bc, "gail": gail}
# learners of demonstrations, whose states they normalise (vdx.agents.imitation.fit_state_space)
IMITATION = ("vdi", "bc", "gail")

__all__ = ["IMITATION", "LEARNERS", "Learner", "Sample", "Transition", "check_files", "make",
           "setup_phase", "validate"]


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


def check_files(config) -> None:
    """The learner's files that can be checked at once (an imitation learner's demonstration
    file: `vdx.agents.imitation.demonstration_path`); a one-line RunError otherwise."""
    if config.learner in IMITATION:
        imitation.demonstration_path(config)


def setup_phase(config) -> str | None:
    """What making the learner of `config` does that takes a while (the runner's phase line),
    None where it is quick: an imitation learner loads its demonstrations, then fits the state
    normalisation on them and on `vdi.normalization_rollouts` episodes of fresh policies (the
    env's first compile)."""
    if config.learner not in IMITATION:
        return None
    rollouts = config.vdi.normalization_rollouts
    return (f"loading the demonstrations {config.demos.path}, fitting the state normalisation"
            + (f" on them and {rollouts} episodes of fresh policies (compiles the env)"
               if rollouts else ""))


def make(config, env) -> Learner:
    """The learner `config.learner` for `env`."""
    if config.learner not in LEARNERS:
        raise ValueError(f"learner={config.learner!r} is not known; accepted: "
                         f"{', '.join(LEARNERS)}")
    return LEARNERS[config.learner].make(config, env)
