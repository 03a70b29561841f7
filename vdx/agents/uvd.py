"""Universal Value Density Estimation (paper section 3, Algorithm 1, appendix B).

A conditional flow F(x | s, a, g_bar) models the discounted density of the future density target
x = env.density_target(h(s_{t+j+1}), obs_t) (eq. 2); the goal g_bar rides in the context through
the goal-conditioned state s = concat(g_bar, obs). It is trained by weighted maximum likelihood
on the recent window, with offsets j truncated to `sequence_length` steps (appendix B,
"Truncating the time horizon"):

    L_F = -mean_batch w_j * log F(x_{t+j} + eps | s_t, a_t),   eps ~ N(0, smoothing^2)  (spatial
          smoothing, appendix B.2); w_j = gamma^j for uniform offsets, 1 for geometric ones.

The critic regresses towards the density-bounded TD target (eqs. 3-4; the authors' form, see
the reference protocol: no environment reward term):

    y = max(gamma * min_i Q'_i(s', a'),  reward_factor * exp(log F'(x* | s', a')))
    x* = env.density_target(g_bar, obs'),  a' = mu'(s')

with temporal smoothing lambda (appendix B.2): y = lambda * TD + (1 - lambda) * max(TD, F).
log F is the sum of the flow's per-dimension terms, or their mean ("averaging logits",
appendix D) when `average_logits`. F' is a frozen copy of the flow refreshed every M updates
(appendix B.1 "Delayed density updates"; M = 1 is the authors' Fetch setting).

`uvd.shuffle_goals` (the authors' FetchSlide setting; in their code a parameter of UVD only):
the critic's goals g_bar are permuted within the batch (the bound evaluated at the permuted
goal), while the actor's loss keeps each transition's own goal (their uvd.py:100-103, 246).
With an `observation_normalizer` the flow's target x and context are in normalised coordinates.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

import envs
from vdx import config as config_lib
from vdx import flows, optim
from vdx.agents import td3
from vdx.agents.base import Learner, Sample

HYPERPARAMETERS = {**td3.HYPERPARAMETERS, "flow_lr": "uvd.flow_lr"}
CRITIC_OUTPUT = "linear"  # densities are unbounded above: no tanh head


def flow_nll(flow_params: flows.FlowParams, target: jax.Array, context: jax.Array,
             weight: jax.Array, precision: str = "global") -> jax.Array:
    """-mean(w * log F(target | context)), log F the full (summed) log density."""
    return -jnp.mean(weight * flows.log_prob(flow_params, target, context, reduce="sum",
                                             precision=precision))


def density_value(flow_params: flows.FlowParams, target: jax.Array, context: jax.Array,
                  reward_factor: jax.Array, average_logits: bool,
                  precision: str = "global") -> jax.Array:
    """reward_factor * exp(log F(target | context)), the scaled density used as a lower bound."""
    reduce = "mean" if average_logits else "sum"
    return reward_factor * jnp.exp(flows.log_prob(flow_params, target, context, reduce=reduce,
                                                  precision=precision))


def bounded_target(bootstrap: jax.Array, density: jax.Array,
                   temporal_smoothing: float) -> jax.Array:
    """y = lambda * TD + (1 - lambda) * max(TD, density)   (eqs. 3-4, appendix B.2)."""
    bound = jnp.maximum(bootstrap, density)
    if temporal_smoothing:
        return temporal_smoothing * bootstrap + (1.0 - temporal_smoothing) * bound
    return bound


def network_density_target(ac: td3.ActorCritic, env: envs.Env, goal: jax.Array,
                           obs: jax.Array) -> jax.Array:
    """env.density_target in the networks' coordinates (after the `observation_normalizer`: the
    authors' Slide flow models the normalised displacement)."""
    if ac.normalize is not None:
        obs, goal = ac.normalize(obs, goal)
    return env.density_target(goal, obs)


@struct.dataclass
class State:
    ac: td3.ActorCriticState  # actor, twin critics, their targets and optimiser states
    flow: flows.FlowParams  # F(x | s, a), trained on the recent window
    target_flow: flows.FlowParams  # F', the frozen copy used in the critic's target
    flow_opt: Any  # optimiser state of the flow


def validate(config: ml_collections.ConfigDict) -> None:
    """UVD's rule beyond the fields' own (`vdx.train.validate` calls it): the density window is
    a view of the replay buffer, so at most replay_size; ConfigError."""
    if config.uvd.density_window > config.replay_size:
        config_lib.fail("uvd.density_window", config.uvd.density_window,
                        f"accepted: at most replay_size={config.replay_size} (the window is a "
                        f"view of the buffer)")


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    """TD3 whose critic regresses to the density-bounded target (eqs. 3-4), the flow updated
    first in every update on (transition, future transition) pairs of the recent window."""
    c, u = config, config.uvd
    ac = td3.make_actor_critic(c, env, default_critic_output=CRITIC_OUTPUT)
    flow_optimizer = optim.make_optimizer(c.optimizer, u.flow_lr, u.flow_weight_decay)
    state_size = env.observation_size + env.goal_size
    density_target = functools.partial(network_density_target, ac, env)
    samples = {
        "critic": Sample(batch_size=c.batch_size),
        "density": Sample(batch_size=c.batch_size, future=True, offsets=u.offset_distribution,
                          max_offset=u.sequence_length or None, window=u.density_window,
                          gamma=c.gamma),
    }

    def init(keys, hparams):
        ac_key, flow_key = keys
        flow = flows.init(flow_key, env.density_target_size, state_size + env.action_size,
                          num_layers=u.flow_layers, hidden_sizes=tuple(u.flow_hidden),
                          random_order=u.flow_random_order, mask_seed=c.seed)
        flow_opt = optim.set_learning_rate(flow_optimizer.init(flow), hparams["flow_lr"])
        return State(ac=td3.init_state(ac, env, ac_key, hparams), flow=flow,
                     target_flow=jax.tree.map(jnp.copy, flow), flow_opt=flow_opt)

    def flow_update(state: State, draw, key, update_index):
        sample_key, noise_key = jax.random.split(key)
        sample = draw("density", sample_key)
        now = sample.now
        context = jnp.concatenate([ac.state(now.obs, now.desired_goal), now.action], -1)
        target = density_target(sample.future.next_achieved_goal, now.obs)
        if u.spatial_smoothing:
            target = target + u.spatial_smoothing * jax.random.normal(noise_key, target.shape)
        with jax.named_scope("flow_step"):
            flow, flow_opt, nll, _ = optim.gradient_step(
                lambda f: (flow_nll(f, target, context, sample.weight, c.flow_precision), None),
                state.flow, state.flow_opt, flow_optimizer)
        refresh = (update_index + 1) % u.flow_target_period == 0
        target_flow = jax.tree.map(lambda new, old: jnp.where(refresh, new, old), flow,
                                   state.target_flow)
        return state.replace(flow=flow, flow_opt=flow_opt, target_flow=target_flow), nll

    def update(state: State, draw, keys, update_index):
        flow_key, batch_key, target_key = keys
        state, nll = flow_update(state, draw, flow_key, update_index)
        sample_key, _, shuffle_key = jax.random.split(batch_key, 3)
        batch = draw("critic", sample_key)
        goal = batch.desired_goal
        if u.shuffle_goals:  # the critic's goals permuted within the batch, not the actor's
            goal = jax.random.permutation(shuffle_key, goal, axis=0)
        bound_at = density_target(goal, batch.next_obs)

        def target_fn(bootstrap, s2, next_action):
            density = density_value(state.target_flow, bound_at,
                                    jnp.concatenate([s2, next_action], -1), u.reward_factor,
                                    u.average_logits, c.flow_precision)
            target = bounded_target(bootstrap, density, u.temporal_smoothing)
            return target, {"flow_nll": nll,
                            "bound_active_fraction": jnp.mean((density > bootstrap)
                                                              .astype(jnp.float32)),
                            "density_value": jnp.mean(density)}

        ac_state, metrics = td3.learn(ac, state.ac, batch, goal, target_fn, target_key,
                                      update_index, c.actor_burnin,
                                      actor_goal=batch.desired_goal if u.shuffle_goals else None)
        return state.replace(ac=ac_state), metrics

    return Learner(
        name="uvd", samples=samples, losses=("critic_loss", "actor_loss", "flow_nll"),
        init=init, update=update,
        act=lambda state, obs, goal, behaviour: td3.act(ac, state.ac, obs, goal, behaviour,
                                                        c.explore_with_target_policy),
        summarize=td3.summarize)
