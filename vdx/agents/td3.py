"""TD3 (Fujimoto et al., 2018): the actor, twin critics and targets every vdx learner shares.

The learners (`td3`, `her`, `uvd`) differ only in the regression target y of the critic; this
module holds everything else:

- clipped double-Q TD target  y = r + gamma * (1 - terminated) * min_i Q'_i(s', a'),
  a' = clip(mu'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, sigma_target^2)  (sigma may be 0);
- critic loss  sum_i mean_batch (Q_i(s, a) - y)^2  (both heads, as the authors' code);
- deterministic policy gradient actor loss  -mean_batch Q_1(s, mu(s)), applied every
  `policy_delay` critic updates once the actor's burn-in is over, and the Polyak target updates
  theta' <- (1 - tau) theta' + tau theta every `target_delay` updates (the target actor once the
  burn-in is over, the target critics throughout): update i (0-based) steps the actor when
  i % policy_delay == 0 and the targets when i % target_delay == 0. The authors' Fetch code:
  policy_delay 1, target_delay 2 (vdx's base default 2 / 2 is Fujimoto's TD3); `actor_loss` is
  reported as 0 where no actor step happened;
- optimisers from `vdx.optim` (Adam, RMSprop or torch's RMSprop; the learning rate a sweepable
  leaf).

Networks see the goal-conditioned state `concat(desired_goal, obs)` (reference protocol), after
the configured `observation_normalizer` (the authors' Slide normaliser, envs/fetch/base.py).
The evaluated (deterministic) policy is the online actor mu, or with `eval_policy="target"` the
target actor mu' (the authors evaluate their behaviour policy's mean, mu').

As a learner (`make`): the critic regresses to y = r + gamma (1 - terminated) min_i Q'_i(s', a')
on uniform transitions with the env's sparse reward. `her` and `uvd` reuse `make_actor_critic`,
`init_state`, `act` and `learn` with their own batches and targets.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

import envs
from vdx import config as config_lib
from vdx import networks, optim
from vdx.agents.base import Learner, Sample, Transition

HYPERPARAMETERS = {"actor_lr": "actor_lr", "critic_lr": "critic_lr"}
CRITIC_OUTPUT = "tanh"  # the default critic head of td3 and her (rewards in [-1/(1-gamma), 0])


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
    target_delay: int = 2
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    normalize: Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]] | None = None
    eval_target_policy: bool = False
    target_clip: tuple[float, ...] = ()  # () or (low, high): y clipped (OpenAI baselines' HER)

    def state(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """The networks' input: concat(goal, obs), both normalised first if configured."""
        if self.normalize is not None:
            obs, goal = self.normalize(obs, goal)
        return goal_state(obs, goal)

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


def goal_state(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The networks' input: concat(goal, obs) (the authors' layout)."""
    return jnp.concatenate([goal, obs], axis=-1)


def make_actor_critic(config: ml_collections.ConfigDict, env: envs.Env,
                      default_critic_output: str = CRITIC_OUTPUT) -> ActorCritic:
    """The actor, twin critics and optimisers of `config` (`critic_output` "" = the default)."""
    c = config
    if c.observation_normalizer not in config_lib.CHOICES["observation_normalizer"]:
        raise ValueError(f"observation_normalizer={c.observation_normalizer!r} is not known")
    normalize = None
    if c.observation_normalizer == "fetch_slide":
        from envs.fetch import slide_normalize  # (MuJoCo imported only where it is used)
        normalize = slide_normalize
    return ActorCritic(
        actor=networks.Actor(env.action_size, tuple(c.actor_hidden), c.activation,
                             precision=c.actor_precision, initializer=c.network_init,
                             last_layer_std=networks.ACTOR_OUTPUT_STD[c.actor_output_init]),
        critic=networks.TwinCritic(tuple(c.critic_hidden), c.activation,
                                   c.critic_output or default_critic_output, c.critic_output_scale,
                                   precision=c.critic_precision, initializer=c.network_init),
        actor_optimizer=optim.make_optimizer(c.optimizer, c.actor_lr),
        critic_optimizer=optim.make_optimizer(c.optimizer, c.critic_lr),
        gamma=c.gamma, tau=c.tau, policy_delay=c.policy_delay, target_delay=c.target_delay,
        target_noise=c.target_noise, target_noise_clip=c.target_noise_clip, normalize=normalize,
        eval_target_policy=c.eval_policy == "target",
        target_clip=tuple(float(v) for v in c.critic_target_clip))


def init(ac: ActorCritic, key: jax.Array, state_size: int, action_size: int,
         actor_lr: jax.Array, critic_lr: jax.Array) -> ActorCriticState:
    actor_key, critic_key = jax.random.split(key)
    state = jnp.zeros((state_size,), jnp.float32)
    action = jnp.zeros((action_size,), jnp.float32)
    actor = ac.actor.init(actor_key, state)["params"]
    critic = ac.critic.init(critic_key, state, action)["params"]
    actor_opt = optim.set_learning_rate(ac.actor_optimizer.init(actor), actor_lr)
    critic_opt = optim.set_learning_rate(ac.critic_optimizer.init(critic), critic_lr)
    copy = lambda tree: jax.tree.map(jnp.copy, tree)  # own buffers, so the state can be donated
    return ActorCriticState(actor=actor, critic=critic, target_actor=copy(actor),
                            target_critic=copy(critic), actor_opt=actor_opt, critic_opt=critic_opt)


def target_action(ac: ActorCritic, target_actor_params, next_state: jax.Array,
                  key: jax.Array) -> jax.Array:
    """a' = clip(mu'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, target_noise^2) (no draw at
    target_noise 0: the same a')."""
    action = ac.policy(target_actor_params, next_state)
    if ac.target_noise == 0:
        return jnp.clip(action, -1.0, 1.0)
    noise = jnp.clip(ac.target_noise * jax.random.normal(key, action.shape),
                     -ac.target_noise_clip, ac.target_noise_clip)
    return jnp.clip(action + noise, -1.0, 1.0)


def bootstrap_value(ac: ActorCritic, params: ActorCriticState, next_state: jax.Array,
                    terminated: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """gamma * (1 - terminated) * min_i Q'_i(s', a') and the target action a' used for it."""
    next_action = target_action(ac, params.target_actor, next_state, key)
    next_q = jnp.min(ac.q_values(params.target_critic, next_state, next_action), axis=0)
    return ac.gamma * (1.0 - terminated) * next_q, next_action


def critic_loss(ac: ActorCritic, critic_params, state: jax.Array, action: jax.Array,
                target: jax.Array) -> tuple[jax.Array, dict]:
    """sum_i mean (Q_i(s, a) - y)^2 with y held fixed; also returns Q_1's batch mean and max and,
    for tanh heads, the fraction of both heads' Q values that are saturated
    (`TwinCritic.saturated`: no slope left, the collapse of issue 23)."""
    q = ac.q_values(critic_params, state, action)
    loss = jnp.sum(jnp.mean((q - jax.lax.stop_gradient(target)) ** 2, axis=-1))
    stats = {"q_mean": jnp.mean(q[0]), "q_max": jnp.max(q[0])}
    if ac.critic.output == "tanh":
        stats["critic_saturation"] = jnp.mean(ac.critic.saturated(q))
    return loss, stats


def clip_target(ac: ActorCritic, target: jax.Array) -> jax.Array:
    """y clipped to `ac.target_clip` = (low, high), unchanged for (): OpenAI baselines' HER clips
    to (-1/(1-gamma), 0), the returns that rewards in [-1, 0] allow, so that a tanh head is never
    asked for Q = -1/(1-gamma) = -50 at gamma 0.98, where its pre-activation would be infinite."""
    if not ac.target_clip:
        return target
    return jnp.clip(target, *ac.target_clip)


def actor_loss(ac: ActorCritic, actor_params, critic_params, state: jax.Array) -> jax.Array:
    """Deterministic policy gradient: -mean Q_1(s, mu(s)) (Silver et al., 2014)."""
    return -jnp.mean(ac.q_values(critic_params, state, ac.policy(actor_params, state))[0])


def polyak(target, online, tau: float):
    with jax.named_scope("target_update"):
        return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def update(ac: ActorCritic, params: ActorCriticState, state: jax.Array, action: jax.Array,
           target: jax.Array, update_index: jax.Array, actor_enabled: jax.Array,
           actor_state: jax.Array | None = None) -> tuple[ActorCriticState, dict]:
    """One critic step towards `target`; every `policy_delay`-th update (counted by
    `update_index`) and when `actor_enabled`, one actor step; every `target_delay`-th, the
    Polyak steps of the target critics and (when `actor_enabled`) of the target actor. The actor
    loss is taken on `actor_state` (default: `state`, the critic's)."""
    actor_state = state if actor_state is None else actor_state
    same_schedule = ac.policy_delay == ac.target_delay
    with jax.named_scope("critic_step"):
        critic, critic_opt, loss, q_stats = optim.gradient_step(
            lambda c: critic_loss(ac, c, state, action, target), params.critic,
            params.critic_opt, ac.critic_optimizer)
    params = params.replace(critic=critic, critic_opt=critic_opt)

    def actor_step(p: ActorCriticState) -> tuple[ActorCriticState, jax.Array]:
        with jax.named_scope("actor_step"):
            actor, actor_opt, a_loss, _ = optim.gradient_step(
                lambda a: (actor_loss(ac, a, p.critic, actor_state), None), p.actor, p.actor_opt,
                ac.actor_optimizer)
        if same_schedule:  # (the target actor's step inside the actor's, as before the split)
            return p.replace(actor=actor, actor_opt=actor_opt,
                             target_actor=polyak(p.target_actor, actor, ac.tau)), a_loss
        return p.replace(actor=actor, actor_opt=actor_opt), a_loss

    def skip(p: ActorCriticState) -> tuple[ActorCriticState, jax.Array]:
        return p, jnp.float32(0.0)

    delayed = update_index % ac.target_delay == 0
    do_actor = jnp.logical_and(update_index % ac.policy_delay == 0, actor_enabled)
    params, a_loss = jax.lax.cond(do_actor, actor_step, skip, params)
    if not same_schedule:
        params = params.replace(target_actor=jax.lax.cond(
            jnp.logical_and(delayed, actor_enabled), lambda t: polyak(t, params.actor, ac.tau),
            lambda t: t, params.target_actor))
    # The critic's target follows the critic on the delayed schedule even while the actor is
    # still burning in (the critic keeps learning then).
    params = params.replace(target_critic=jax.lax.cond(
        delayed, lambda t: polyak(t, params.critic, ac.tau), lambda t: t, params.target_critic))
    metrics = {"critic_loss": loss, **q_stats, "actor_loss": a_loss,
               "actor_updated": do_actor.astype(jnp.float32)}
    return params, metrics


# ------------------------------------------------------------------ the learner
def summarize(metrics) -> dict:
    """Means over the updates of a train step; `actor_loss` over the updates that stepped it;
    `q_max` the max."""
    n_actor = jnp.maximum(jnp.sum(metrics["actor_updated"]), 1.0)
    mean = {k: jnp.max(v) if k == "q_max" else jnp.mean(v) for k, v in metrics.items()}
    mean["actor_loss"] = jnp.sum(metrics["actor_loss"]) / n_actor
    return mean


def init_state(ac: ActorCritic, env: envs.Env, key: jax.Array, hparams) -> ActorCriticState:
    """`init` for the goal-conditioned state size of `env`, learning rates from `hparams`."""
    return init(ac, key, env.observation_size + env.goal_size, env.action_size,
                hparams["actor_lr"], hparams["critic_lr"])


def act(ac: ActorCritic, params: ActorCriticState, obs: jax.Array, goal: jax.Array,
        behaviour: bool, explore_with_target_policy: bool) -> jax.Array:
    """mu(concat(goal, obs)); the behaviour policy is the target actor mu' when configured, the
    deterministic (evaluation) policy with `ac.eval_target_policy`."""
    target = explore_with_target_policy if behaviour else ac.eval_target_policy
    actor = params.target_actor if target else params.actor
    return ac.policy(actor, ac.state(obs, goal))


def learn(ac: ActorCritic, params: ActorCriticState, batch: Transition, goal: jax.Array,
          target_fn: Callable[[jax.Array, jax.Array, jax.Array], tuple[jax.Array, dict]],
          key: jax.Array, update_index: jax.Array, actor_burnin: int,
          actor_goal: jax.Array | None = None) -> tuple[ActorCriticState, dict]:
    """One TD3 update on `batch` conditioned on `goal`, the critic regressing to
    `target_fn(bootstrap, s', a') -> (y, extra metrics)` with bootstrap = gamma (1 - terminated)
    min_i Q'_i(s', a'), a' the smoothed target action; the actor conditioned on `actor_goal`
    (default `goal`; uvd's shuffled goals train only the critic, as in the authors' code)."""
    s, s2 = ac.state(batch.obs, goal), ac.state(batch.next_obs, goal)
    with jax.named_scope("td_target"):
        bootstrap, next_action = bootstrap_value(ac, params, s2, batch.terminated, key)
        target, metrics = target_fn(bootstrap, s2, next_action)
        target = clip_target(ac, target)
    actor_state = None if actor_goal is None else ac.state(batch.obs, actor_goal)
    params, ac_metrics = update(ac, params, s, batch.action, target, update_index,
                                update_index >= actor_burnin, actor_state)
    metrics = {**metrics, **ac_metrics, "target_mean": jnp.mean(target)}
    return params, metrics


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    """TD3 on the env's sparse reward: y = r + gamma (1 - terminated) min_i Q'_i(s', a')."""
    c = config
    ac = make_actor_critic(c, env)

    def update(params, draw, keys, update_index):
        _, batch_key, target_key = keys  # (the first is uvd's density key: common random numbers)
        sample_key, _, _ = jax.random.split(batch_key, 3)  # (her's and uvd's split, one stream)
        batch = draw("critic", sample_key)
        return learn(ac, params, batch, batch.desired_goal,
                     lambda bootstrap, s2, a2: (batch.reward + bootstrap, {}),
                     target_key, update_index, c.actor_burnin)

    return Learner(
        name="td3", samples={"critic": Sample(batch_size=c.batch_size)},
        losses=("critic_loss", "actor_loss"),
        init=lambda keys, hparams: init_state(ac, env, keys[0], hparams),
        update=update,
        act=lambda params, obs, goal, behaviour: act(ac, params, obs, goal, behaviour,
                                                     c.explore_with_target_policy),
        summarize=summarize)
