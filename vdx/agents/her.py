"""Hindsight experience replay (Andrychowicz et al., 2017) as a goal relabelling of critic batches.

"future" strategy: with probability p (`her.relabel_probability`; base default 0.8, the authors'
Fetch code 1 - 1/her_k = 0.75 with her_k = 4) the desired goal of a sampled transition t is
replaced by an achieved goal drawn uniformly from the rest of the same episode (offsets j in
[0, T), j = 0 being the goal achieved right after t). "final": by the last achieved goal of the
episode stored so far. The reward (`her.reward`):

- "recomputed" (standard HER): r = env.compute_reward(achieved_goal_{t+1}, g), g the goal after
  relabelling, so a relabelled sample is rewarded only if the goal was reached right after t;
- "future_achieved" (the authors' code, their fetch.py:98-100 `replace_goals`: compute_reward
  of the future achieved goal and the state's goal *after* it was replaced):
  r = env.compute_reward(achieved_goal_{t+j+1}, g). Every relabelled sample (g is that achieved
  goal) gets r = 0, the success reward; a sample that kept its goal gets r = 0 if the future
  achieved goal reaches it, else -1 (not whether step t reached it).

The paper's section 3.1 explains why HER is biased in stochastic domains (hindsight bias).

As a learner: TD3 (`vdx.agents.td3`) whose critic batch is a (transition, future transition)
pair sample, relabelled before the TD target y = r + gamma (1 - terminated) min_i Q'_i(s', a').
The relabelling probability is sweepable (`--config.sweep.relabel_probability`). At p = 0 with
the "recomputed" reward the learner is TD3, update for update (the same batch, target noise and
reward; tests/test_her_uvd_protocol.py), so Figure 2's TD3 and TD3+HER seeds can share one
compiled program.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

import envs
from vdx.agents import td3
from vdx.config import CHOICES
from vdx.agents.base import Learner, Sample

HYPERPARAMETERS = {**td3.HYPERPARAMETERS, "relabel_probability": "her.relabel_probability"}
# her.strategy -> the buffer's offset distribution of the relabelling goal
OFFSETS = {"future": "uniform", "final": "final"}


def relabel(key: jax.Array, desired_goal: jax.Array, future_achieved_goal: jax.Array,
            probability: jax.Array) -> jax.Array:
    """Each row's goal replaced by `future_achieved_goal` with probability `probability`."""
    replace = jax.random.uniform(key, desired_goal.shape[:-1]) < probability
    return jnp.where(replace[..., None], future_achieved_goal, desired_goal)


def relabelled_reward(env: envs.Env, mode: str, next_achieved_goal: jax.Array,
                      future_achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
    """The reward of a critic batch whose goals are `goal` (after relabelling), `her.reward`
    `mode`: "recomputed" compute_reward(achieved_{t+1}, goal); "future_achieved" (the authors')
    compute_reward(achieved_{t+j+1}, goal), 0 wherever the goal was relabelled."""
    achieved = future_achieved_goal if mode == "future_achieved" else next_achieved_goal
    return env.compute_reward(achieved, goal)


@struct.dataclass
class State:
    ac: td3.ActorCriticState  # actor, twin critics, their targets and optimiser states
    relabel_probability: jax.Array  # () this seed's p (a sweepable hyper-parameter)


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    c = config
    if c.her.reward not in CHOICES["her.reward"]:
        raise ValueError(f"her.reward={c.her.reward!r}; accepted: "
                         f"{', '.join(CHOICES['her.reward'])}")
    ac = td3.make_actor_critic(c, env)
    critic_sample = Sample(batch_size=c.batch_size, future=True,
                           offsets=OFFSETS[c.her.strategy], max_offset=None, gamma=c.gamma)

    def init(keys, hparams):
        return State(ac=td3.init_state(ac, env, keys[0], hparams),
                     relabel_probability=jnp.float32(hparams["relabel_probability"]))

    def update(state: State, draw, keys, update_index):
        _, batch_key, target_key = keys
        sample_key, relabel_key, _ = jax.random.split(batch_key, 3)
        sample = draw("critic", sample_key)
        batch = sample.now
        goal = relabel(relabel_key, batch.desired_goal, sample.future.next_achieved_goal,
                       state.relabel_probability)
        reward = relabelled_reward(env, c.her.reward, batch.next_achieved_goal,
                                   sample.future.next_achieved_goal, goal)
        params, metrics = td3.learn(ac, state.ac, batch, goal,
                                    lambda bootstrap, s2, a2: (reward + bootstrap, {}),
                                    target_key, update_index, c.actor_burnin)
        return state.replace(ac=params), metrics

    return Learner(
        name="her", samples={"critic": critic_sample}, losses=("critic_loss", "actor_loss"),
        init=init, update=update,
        act=lambda state, obs, goal, behaviour: td3.act(ac, state.ac, obs, goal, behaviour,
                                                        c.explore_with_target_policy),
        summarize=td3.summarize)
