"""The learner interface: what every vdx learner is, and the data it trades with the trainer.

A learner is one module in `vdx/agents/` exporting

    HYPERPARAMETERS: dict[str, str]   # sweepable name -> config field that holds its default
    make(config, env) -> Learner      # everything static closed over; the functions are pure

and one entry in the registry `vdx.agents.LEARNERS`. The trainer (`vdx/train.py`) owns the env
rollout, the replay buffer, the update loop, divergence freezing and evaluation; it calls only
the `Learner` fields below and never branches on a learner's name.

- `samples`: what the learner draws from the replay buffer, declared as data (`Sample`): uniform
  transitions or (transition, future transition) pairs with an offset distribution, from the
  whole buffer or only its recent window. `update` receives `draw(name, key) -> batch`, which
  samples the declared batch `name`; the learner chooses when and with which key.
- `init(keys, hparams) -> learner state` (a pytree; the trainer stores it in
  `TrainState.learner`), `keys` being `num_init_keys` independent PRNG keys.
- `update(learner_state, draw, keys, update_index) -> (learner_state, metrics)`: one gradient
  update; `keys` are `num_update_keys` independent keys (split by the trainer from its own key,
  so learners asking for the same number of keys see common random numbers),
  `update_index` the int32 count of updates done before this one.
- `act(learner_state, obs, goal, behaviour) -> action` in [-1, 1]: the deterministic policy
  (behaviour=False: evaluation) or the policy the behaviour noise is added to (behaviour=True;
  the authors explore around the target policy).
- `losses`: names of `update`'s metrics that must stay finite (a non-finite one freezes the
  seed; the trainer reports which).
- `summarize(metrics stacked over the updates of one train step) -> dict of scalars`.
- optional `before_updates(learner_state, update_index) -> learner_state`: run once per train
  step before its u updates, `update_index` the count of updates done before them (a multiple
  of u): work due at update indices that are multiples of a period that u divides (VDI's
  refresh of its target flows), which in `update` would be computed at every update (under the
  seed vmap a cond computes both branches).
- optional `diagnose(learner_state, draw, key) -> dict of scalars`: metrics computed once per
  train step after its updates (merged into the summarized ones), for diagnostics too costly to
  compute at every update; `key` is derived from the trainer's key without advancing it, so a
  learner's training is the same with or without them.
- optional `exploration_noise(sigma, updates) -> sigma`: the behaviour noise after `updates`
  gradient updates, given the configured (sweepable) sigma (a schedule; None: sigma throughout).
- optional `behaviour(learner_state, obs, goal, key) -> (action, extras)`: the learner's own
  stochastic behaviour policy (an on-policy learner needs the probability of what it did). When
  set, the trainer acts with it instead of `act(..., behaviour=True)` + its Gaussian noise
  (exploration_noise, its schedule and random_action_steps do not apply); `extras` (a pytree of
  per-env arrays, e.g. the log-probability, the value, the unclipped sample) is recorded in the
  rollout beside the transition.
- a `Sample(rollout=True)` batch is not drawn from the buffer: it is the rollout of the current
  train step, a `Rollout` of every env's k steps, time-major (k, N), with done flags and the
  behaviour extras (the on-policy shape: PPO/GAIL). `draw(name, key)` returns it whatever the key.
- optional `evaluate(learner_state, episodes) -> dict of scalars`: extra evaluation metrics from
  the trainer's deterministic evaluation episodes, `episodes` = {"obs": (E, T+1, D) the
  observations visited (the first one and after every step), "mask": (E, T+1) 1 where the episode
  was still running, "return": (E,), "step_mask": (E, T) 1 for the steps taken while running,
  "env_metrics": {name: (E, T)} the env's per-step `metrics(state)` where it has that hook};
  computed inside the compiled evaluation.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One stored env step (or a batch of them, leaves with leading axes)."""

    obs: jax.Array  # (observation_size,) the observation the action was taken in (no goal)
    desired_goal: jax.Array  # (goal_size,) the episode's goal (0-sized for goal-less envs)
    action: jax.Array  # (action_size,) the executed action
    reward: jax.Array  # () the env's reward for the step
    terminated: jax.Array  # () 1.0 if the step ended in a state with no future
    next_obs: jax.Array  # (observation_size,) the true observation reached (never post-reset)
    next_achieved_goal: jax.Array  # (goal_size,) the goal achieved by the step


@dataclasses.dataclass(frozen=True)
class Sample:
    """One batch a learner draws from the replay buffer per update.

    `future=False`: `batch_size` uniform transitions (a `Transition` batch). `future=True`:
    (transition t, transition t + j) pairs of the same episode (`buffers.FutureSample`), j from
    `offsets` ("uniform" with weight gamma^j, "geometric", or "final") on [0, T), T = at most
    `max_offset` (None: to the episode's end). `window`: only the most recent `window`
    transitions (the short "density" replay memory of Algorithm 1), None = the whole buffer."""

    batch_size: int
    future: bool = False
    offsets: str = "uniform"
    max_offset: int | None = None
    window: int | None = None
    gamma: float = 0.98
    rollout: bool = False  # the current train step's `Rollout` instead of replay samples


@struct.dataclass
class Rollout:
    """The k env steps of all N envs of one train step, time-major, as the behaviour policy took
    them (what a `Sample(rollout=True)` draw returns; the learner state that acted is the one
    `update` receives first in that train step)."""

    transitions: Transition  # (k, N, ...); next_obs is the true successor (never post-reset)
    done: jax.Array  # (k, N) 1.0 where the episode ended with the step (terminated or time limit)
    extras: Any  # (k, N, ...) what `Learner.behaviour` returned beside the action ({} if none)


def mean_metrics(metrics: Mapping[str, jax.Array]) -> dict:
    """The default `summarize`: every metric's mean over the updates of a train step."""
    return {k: jnp.mean(v) for k, v in metrics.items()}


@dataclasses.dataclass(frozen=True)
class Learner:
    name: str
    samples: Mapping[str, Sample]
    losses: tuple[str, ...]
    init: Callable[[tuple, Mapping[str, jax.Array]], Any]
    update: Callable[[Any, Callable, tuple, jax.Array], tuple[Any, dict]]
    act: Callable[[Any, jax.Array, jax.Array, bool], jax.Array]
    summarize: Callable[[Mapping[str, jax.Array]], dict] = mean_metrics
    num_init_keys: int = 2
    num_update_keys: int = 3
    exploration_noise: Callable[[jax.Array, jax.Array], jax.Array] | None = None
    evaluate: Callable[[Any, Mapping[str, jax.Array]], dict] | None = None
    behaviour: Callable[[Any, jax.Array, jax.Array, jax.Array], tuple] | None = None
    before_updates: Callable[[Any, jax.Array], Any] | None = None
    diagnose: Callable[[Any, Callable, jax.Array], dict] | None = None

    @property
    def uses_rollout(self) -> bool:
        """Whether a declared sample is the current train step's rollout (on-policy)."""
        return any(s.rollout for s in self.samples.values())

    @property
    def reads_replay(self) -> bool:
        """Whether a declared sample is drawn from the replay buffer (off-policy); an on-policy
        learner (gail) reads only its rollouts, and the trainer keeps the smallest buffer."""
        return any(not s.rollout for s in self.samples.values())
