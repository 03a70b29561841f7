"""Behaviour cloning: the deterministic policy regressed onto demonstrated actions.

    L(theta) = mean_batch || pi_theta(s_bar) - a_bar ||^2,   (s_bar, a_bar) uniform from the
    demonstrated state-action pairs (`config.demos` selection, `vdx.demofile.select_pairs`)

(the paper's section 2.3 / 4 baseline: maximum likelihood of a_bar under a Gaussian policy with
fixed variance is this squared error). It runs on the same harness as VDI: states normalised as
VDI's (the demonstrated states and a few rollouts of fresh noisy policies,
`vdx.agents.imitation`), the same evaluation metrics (distance of visited to demonstrated states,
normalised return). It does not learn from the env: the trainer's rollouts only fill the replay
buffer, from whose recent window BC draws states for one diagnostic, `visited_demo_distance`
(mean distance of recently visited states to their nearest demonstrated state, normalised space).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

import envs
from vdx import networks, optim
from vdx.agents import imitation
from vdx.agents.base import Learner, Sample

HYPERPARAMETERS = {"actor_lr": "actor_lr"}


@struct.dataclass
class State:
    actor: Any
    actor_opt: Any
    norm_low: jax.Array  # (N,) the state range of the normalisation (imitation.normalize)
    norm_high: jax.Array


def bc_loss(policy_fn, params, states: jax.Array, actions: jax.Array) -> jax.Array:
    """mean_batch || pi(s) - a ||^2."""
    return jnp.mean(jnp.sum((policy_fn(params, states) - actions) ** 2, axis=-1))


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    c = config
    demos = imitation.load_demonstrations(c, env, pairs=True)
    actor = networks.Actor(env.action_size, tuple(c.actor_hidden), c.activation)
    order, low, high = imitation.fit_state_space(c, env, demos.states, actor)
    order = tuple(int(i) for i in order)
    optimizer = optim.make_optimizer(c.optimizer, c.actor_lr)
    states, actions = jnp.asarray(demos.states), jnp.asarray(demos.actions)
    num_pairs = states.shape[0]
    capacity = (c.replay_size // c.num_envs) * c.num_envs
    window = max(min(c.vdi.density_window, capacity), c.num_envs)  # recent states

    def norm(state, x):
        return imitation.normalize(x, order, state.norm_low, state.norm_high)

    def policy(params, s):
        return actor.apply({"params": params}, s)

    def init(keys, hparams):
        params = actor.init(keys[0], jnp.zeros((len(order),), jnp.float32))["params"]
        opt = optim.set_learning_rate(optimizer.init(params), hparams["actor_lr"])
        return State(actor=params, actor_opt=opt, norm_low=jnp.asarray(low),
                     norm_high=jnp.asarray(high))

    def update(state: State, draw, keys, update_index):
        pair_key, visited_key = keys
        idx = jax.random.randint(pair_key, (c.batch_size,), 0, num_pairs)
        s, a = norm(state, states[idx]), actions[idx]
        with jax.named_scope("actor_step"):
            params, opt, loss, _ = optim.gradient_step(
                lambda p: (bc_loss(policy, p, s, a), None), state.actor, state.actor_opt,
                optimizer)
        visited = norm(state, draw("visited", visited_key).obs)
        demo = norm(state, states)
        distance = jnp.sqrt(jnp.min(jnp.sum((visited[:, None] - demo[None]) ** 2, -1), -1))
        return state.replace(actor=params, actor_opt=opt), {
            "bc_loss": loss, "visited_demo_distance": jnp.mean(distance)}

    def act(state: State, obs, goal, behaviour):
        del goal, behaviour
        return policy(state.actor, norm(state, obs))

    return Learner(
        name="bc", samples={"visited": Sample(batch_size=c.batch_size, window=window)},
        losses=("bc_loss",), init=init, update=update, act=act,
        num_init_keys=1, num_update_keys=2,
        evaluate=imitation.make_evaluate(order, states, demos.mean_return))
