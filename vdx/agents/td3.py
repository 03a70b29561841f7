"""TD3 (Fujimoto et al., 2018): the actor, twin critics and targets every vdx learner shares.

The learners (`td3`, `her`, `uvd`) differ only in the regression target y of the critic; this
module holds everything else:

- clipped double-Q TD target  y = r + gamma * (1 - terminated) * min_i Q'_i(s', a'),
  a' = clip(mu'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, sigma_target^2)  (sigma may be 0);
- critic loss  sum_i mean_batch (Q_i(s, a) - y)^2  (both heads, as the authors' code);
- deterministic policy gradient actor loss  -mean_batch Q_1(s, mu(s)), applied every
  `policy_delay` critic updates once the actor's burn-in is over, with the Polyak target updates
  theta' <- (1 - tau) theta' + tau theta on the same delayed schedule (the critic's target also
  during the actor's burn-in); `actor_loss` is reported as 0 where no actor step happened;
- optimisers chosen in config (Adam or RMSprop; the authors' code used RMSprop), with the learning
  rate a pytree leaf of the optimiser state (`optax.inject_hyperparams`) so one compiled program
  serves a grid of learning rates.

Networks see the goal-conditioned state `concat(desired_goal, obs)` (reference protocol).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from vdx import networks

OPTIMIZERS = ("adam", "rmsprop")


def make_optimizer(name: str, learning_rate: float | jax.Array, weight_decay: float = 0.0
                   ) -> optax.GradientTransformation:
    """Adam or RMSprop whose learning rate lives in the optimiser state (a sweepable leaf).

    RMSprop follows torch's defaults (decay 0.99, eps 1e-8) as the authors used torch; weight
    decay is L2 added to the gradient (torch's `weight_decay`)."""
    if name not in OPTIMIZERS:
        raise ValueError(f"optimizer={name!r} is not known; accepted: {', '.join(OPTIMIZERS)}")

    def build(learning_rate):
        base = (optax.adam(learning_rate) if name == "adam"
                else optax.rmsprop(learning_rate, decay=0.99, eps=1e-8))
        if weight_decay:
            return optax.chain(optax.add_decayed_weights(weight_decay), base)
        return base

    return optax.inject_hyperparams(build)(learning_rate=learning_rate)


def set_learning_rate(opt_state, learning_rate: jax.Array):
    """Returns `opt_state` (of `make_optimizer`) with its learning-rate leaf replaced."""
    hyperparams = dict(opt_state.hyperparams, learning_rate=jnp.asarray(learning_rate, jnp.float32))
    return opt_state._replace(hyperparams=hyperparams)


@dataclasses.dataclass(frozen=True)
class ActorCritic:
    """The static parts: network modules, optimisers and TD3 settings (closed over by jit)."""

    actor: networks.Actor
    critic: networks.TwinCritic
    actor_optimizer: optax.GradientTransformation
    critic_optimizer: optax.GradientTransformation
    gamma: float = 0.98
    tau: float = 0.01
    policy_delay: int = 2
    target_noise: float = 0.0
    target_noise_clip: float = 0.5

    def policy(self, actor_params, state: jax.Array) -> jax.Array:
        return self.actor.apply({"params": actor_params}, state)

    def q_values(self, critic_params, state: jax.Array, action: jax.Array) -> jax.Array:
        """(2, ...) twin Q values."""
        return self.critic.apply({"params": critic_params}, state, action)


@struct.dataclass
class ActorCriticState:
    actor: Any
    critic: Any
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any


def init(ac: ActorCritic, key: jax.Array, state_size: int, action_size: int,
         actor_lr: jax.Array, critic_lr: jax.Array) -> ActorCriticState:
    actor_key, critic_key = jax.random.split(key)
    state = jnp.zeros((state_size,), jnp.float32)
    action = jnp.zeros((action_size,), jnp.float32)
    actor = ac.actor.init(actor_key, state)["params"]
    critic = ac.critic.init(critic_key, state, action)["params"]
    actor_opt = set_learning_rate(ac.actor_optimizer.init(actor), actor_lr)
    critic_opt = set_learning_rate(ac.critic_optimizer.init(critic), critic_lr)
    copy = lambda tree: jax.tree.map(jnp.copy, tree)  # own buffers, so the state can be donated
    return ActorCriticState(actor=actor, critic=critic, target_actor=copy(actor),
                            target_critic=copy(critic), actor_opt=actor_opt, critic_opt=critic_opt)


def target_action(ac: ActorCritic, target_actor_params, next_state: jax.Array,
                  key: jax.Array) -> jax.Array:
    """a' = clip(mu'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, target_noise^2)."""
    action = ac.policy(target_actor_params, next_state)
    noise = jnp.clip(ac.target_noise * jax.random.normal(key, action.shape),
                     -ac.target_noise_clip, ac.target_noise_clip)
    return jnp.clip(action + noise, -1.0, 1.0)


def bootstrap_value(ac: ActorCritic, params: ActorCriticState, next_state: jax.Array,
                    terminated: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """gamma * (1 - terminated) * min_i Q'_i(s', a') and the target action a' used for it."""
    next_action = target_action(ac, params.target_actor, next_state, key)
    next_q = jnp.min(ac.q_values(params.target_critic, next_state, next_action), axis=0)
    return ac.gamma * (1.0 - terminated) * next_q, next_action


def td_target(ac: ActorCritic, params: ActorCriticState, reward: jax.Array,
              next_state: jax.Array, terminated: jax.Array, key: jax.Array) -> jax.Array:
    """Clipped double-Q target y = r + gamma (1 - terminated) min_i Q'_i(s', a')."""
    bootstrap, _ = bootstrap_value(ac, params, next_state, terminated, key)
    return reward + bootstrap


def critic_loss(ac: ActorCritic, critic_params, state: jax.Array, action: jax.Array,
                target: jax.Array) -> tuple[jax.Array, jax.Array]:
    """sum_i mean (Q_i(s, a) - y)^2 with y held fixed; also returns the mean of Q_1."""
    q = ac.q_values(critic_params, state, action)
    loss = jnp.sum(jnp.mean((q - jax.lax.stop_gradient(target)) ** 2, axis=-1))
    return loss, jnp.mean(q[0])


def actor_loss(ac: ActorCritic, actor_params, critic_params, state: jax.Array) -> jax.Array:
    """Deterministic policy gradient: -mean Q_1(s, mu(s)) (Silver et al., 2014)."""
    return -jnp.mean(ac.q_values(critic_params, state, ac.policy(actor_params, state))[0])


def polyak(target, online, tau: float):
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def update(ac: ActorCritic, params: ActorCriticState, state: jax.Array, action: jax.Array,
           target: jax.Array, update_index: jax.Array, actor_enabled: jax.Array
           ) -> tuple[ActorCriticState, dict]:
    """One critic step towards `target`; every `policy_delay`-th update (counted by
    `update_index`) and when `actor_enabled`, one actor step and the Polyak target updates."""
    (loss, q_mean), grads = jax.value_and_grad(
        lambda c: critic_loss(ac, c, state, action, target), has_aux=True)(params.critic)
    updates, critic_opt = ac.critic_optimizer.update(grads, params.critic_opt, params.critic)
    params = params.replace(critic=optax.apply_updates(params.critic, updates),
                            critic_opt=critic_opt)

    def actor_step(p: ActorCriticState) -> tuple[ActorCriticState, jax.Array]:
        a_loss, a_grads = jax.value_and_grad(
            lambda a: actor_loss(ac, a, p.critic, state))(p.actor)
        a_updates, actor_opt = ac.actor_optimizer.update(a_grads, p.actor_opt, p.actor)
        actor = optax.apply_updates(p.actor, a_updates)
        return p.replace(actor=actor, actor_opt=actor_opt,
                         target_actor=polyak(p.target_actor, actor, ac.tau)), a_loss

    def skip(p: ActorCriticState) -> tuple[ActorCriticState, jax.Array]:
        return p, jnp.float32(0.0)

    delayed = update_index % ac.policy_delay == 0
    do_actor = jnp.logical_and(delayed, actor_enabled)
    params, a_loss = jax.lax.cond(do_actor, actor_step, skip, params)
    # The critic's target follows the critic on the delayed schedule even while the actor is
    # still burning in (the critic keeps learning then).
    params = params.replace(target_critic=jax.lax.cond(
        delayed, lambda t: polyak(t, params.critic, ac.tau), lambda t: t, params.target_critic))
    metrics = {"critic_loss": loss, "q_mean": q_mean, "actor_loss": a_loss,
               "actor_updated": do_actor.astype(jnp.float32)}
    return params, metrics
