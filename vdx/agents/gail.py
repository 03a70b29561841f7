"""GAIL (Ho & Ermon 2016): PPO with GAE whose reward comes from a discriminator between the
agent's and the demonstrations' states (or state-action pairs): the paper's Figure 3 baseline in
the same harness as VDI (same envs, demonstrations, normalisation and evaluation).

On-policy, through the learner interface's second shape (vdx/agents/base.py): the learner acts
with its own Gaussian policy (`Learner.behaviour`: a sampled action, its log-probability and the
value, recorded with the step) and declares `Sample(rollout=True)`, so every update receives the
current train step's k x N steps, time-major. One update is one GAIL iteration:

    r_t = reward(D(x_t))  from the discriminator as it was when the steps were taken
          positive: -log(1 - sigmoid(l)) = softplus(l)   (OpenAI baselines' GAIL)
          negative: log sigmoid(l) = -softplus(-l)
          logit:    l = log D - log(1 - D)               (AIRL's form)
    GAE:  delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t)
          A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}  (A_k = 0; s'_t the true successor,
          so time-limit ends and the rollout's end bootstrap from V), R_t = A_t + V(s_t)
    PPO:  `epochs` passes over the k N steps in minibatches of `batch_size`:
          L = -mean min(rho A, clip(rho, 1 - eps, 1 + eps) A) + c_v 0.5 mean (V - R)^2
              - c_e mean H(pi),   rho = pi(u | s) / pi_old(u | s)
          (A normalised per minibatch; one Adam step on policy and value together, gradients
          clipped to a global norm)
    D:    `discriminator_steps` Adam steps on `discriminator_batch` agent and as many demo rows:
          L_D = -mean log sigmoid(l_demo) - mean log(1 - sigmoid(l_agent))
                - entropy_weight * mean H(Bernoulli(sigmoid(l)))          (baselines' entcoeff)
                + penalty_weight * mean (||grad_x l(x_hat)|| - 1)^2, x_hat on the segments
                  between demo and agent rows (the WGAN-GP / DAC gradient penalty)

x is the normalised state (`discriminator_input="state"`) or [state, action]
(`"state_action"`, demonstrations as `vdx.demofile.select_pairs`). States are normalised as VDI's
(the authors' min/max over the demonstrations and `vdi.normalization_rollouts` fresh noisy
rollouts; constant features dropped; `vdx.agents.imitation.fit_state_space`), clipped to
[-obs_clip, obs_clip]. The policy is a Gaussian N(mu(s), diag(exp(log_std))) with a
state-independent log std; the env receives the sample clipped to [-1, 1], the ratio uses the
unclipped sample. Evaluation: the mean action, and VDI's metrics (`eval_demo_distance`,
`eval_normalized_return`, ...).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

import envs
from vdx import config as config_lib
from vdx import networks, optim
from vdx.agents import imitation
from vdx.agents.base import Learner, Rollout, Sample

HYPERPARAMETERS = {"actor_lr": "actor_lr", "discriminator_lr": "gail.discriminator_lr"}
LOG_2PI = math.log(2.0 * math.pi)


# ================================================================================ the math
def gaussian_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log N(x; mean, diag(exp(log_std))^2), summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z ** 2 - log_std - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """H(N(., diag(exp(log_std))^2)) = sum_d (log_std_d + 0.5 log(2 pi e))."""
    return jnp.sum(log_std + 0.5 * (LOG_2PI + 1.0), axis=-1)


def gae(rewards, values, next_values, terminated, done, gamma: float, lam: float):
    """(advantages, returns) of time-major (T, N) arrays: delta_t = r_t + gamma (1 - term_t)
    V(s'_t) - V(s_t); A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}, A_T = 0; R = A + V."""
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values

    def back(carry, x):
        delta, d = x
        a = delta + gamma * lam * (1.0 - d) * carry
        return a, a

    _, adv = jax.lax.scan(back, jnp.zeros_like(deltas[0]), (deltas, done), reverse=True)
    return adv, adv + values


def ppo_losses(log_prob, old_log_prob, advantages, values, returns, log_std, clip: float):
    """(policy loss, value loss, entropy) of a minibatch: -mean min(rho A, clip(rho) A),
    0.5 mean (V - R)^2, mean Gaussian entropy (advantages as given: normalise before)."""
    ratio = jnp.exp(log_prob - old_log_prob)
    surrogate = jnp.minimum(ratio * advantages,
                            jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    entropy = jnp.mean(jnp.broadcast_to(gaussian_entropy(log_std), log_prob.shape))
    return -jnp.mean(surrogate), 0.5 * jnp.mean((values - returns) ** 2), entropy


def discriminator_reward(logits: jax.Array, kind: str) -> jax.Array:
    """The agent's reward from the discriminator logit l (D = sigmoid(l), 1 = demonstration)."""
    if kind == "positive":
        return jax.nn.softplus(logits)  # -log(1 - D)
    if kind == "negative":
        return -jax.nn.softplus(-logits)  # log D
    if kind == "logit":
        return logits  # log D - log(1 - D)
    raise ValueError(f"gail.reward={kind!r}; accepted: positive, negative, logit")


def bernoulli_entropy(logits: jax.Array) -> jax.Array:
    """H(Bernoulli(sigmoid(l))) = (1 - sigmoid(l)) l + softplus(-l)."""
    return (1.0 - jax.nn.sigmoid(logits)) * logits + jax.nn.softplus(-logits)


def discriminator_losses(logit_fn, demo_x, agent_x, entropy_weight: float,
                         penalty_weight: float, key: jax.Array):
    """(total, (cross-entropy, entropy, gradient penalty)) of the discriminator `logit_fn(x)`,
    demonstrations labelled 1, the agent 0; the penalty on x_hat = e demo + (1 - e) agent,
    e ~ U(0, 1) per row (computed only with a non-zero weight)."""
    demo_l, agent_l = logit_fn(demo_x), logit_fn(agent_x)
    cross_entropy = jnp.mean(jax.nn.softplus(-demo_l)) + jnp.mean(jax.nn.softplus(agent_l))
    entropy = jnp.mean(bernoulli_entropy(jnp.concatenate([demo_l, agent_l])))
    penalty = jnp.float32(0.0)
    if penalty_weight:
        eps = jax.random.uniform(key, (demo_x.shape[0], 1))
        x_hat = eps * demo_x + (1.0 - eps) * agent_x
        grads = jax.vmap(jax.grad(lambda x: logit_fn(x[None])[0]))(x_hat)
        penalty = jnp.mean((jnp.sqrt(jnp.sum(grads ** 2, -1) + 1e-12) - 1.0) ** 2)
    total = cross_entropy - entropy_weight * entropy + penalty_weight * penalty
    return total, (cross_entropy, entropy, penalty)


# ================================================================================ networks
class GaussianPolicy(nn.Module):
    """mu(s) = MLP(s) (linear head, std 0.01 init) and a state-independent log std."""

    action_size: int
    hidden_sizes: Sequence[int] = (64, 64)
    activation: str = "tanh"
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, s):
        mean = networks.MLP(self.hidden_sizes, self.action_size, self.activation, 0.01)(s)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                             (self.action_size,))
        return mean, log_std


class Scalar(nn.Module):
    """MLP(x) -> () (the value V(s) and the discriminator logit l(x))."""

    hidden_sizes: Sequence[int] = (64, 64)
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        return networks.MLP(self.hidden_sizes, 1, self.activation)(x)[..., 0]


@struct.dataclass
class State:
    agent: Any  # {"policy": ..., "value": ...}
    discriminator: Any
    agent_opt: Any
    discriminator_opt: Any
    norm_low: jax.Array  # (N,) the state range of the normalisation (imitation.normalize)
    norm_high: jax.Array


def clipped_step(loss_fn, params, opt_state, optimizer, max_norm: float):
    """`optim.gradient_step` with the gradient clipped to global norm `max_norm` (0: no clip)."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    norm = optax.global_norm(grads)
    if max_norm:
        grads = jax.tree.map(lambda g: g * jnp.minimum(1.0, max_norm / (norm + 1e-6)), grads)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, (aux, norm)


# ================================================================================ the learner
def validate(config: ml_collections.ConfigDict) -> None:
    """GAIL's rules beyond the fields' own (`vdx.train.validate` calls it): the rollout splits
    into PPO minibatches, one update per train step, learns from every step; ConfigError."""
    c = config
    steps = c.num_envs * c.env_steps_per_train_step
    if steps % c.batch_size:
        config_lib.fail("batch_size", c.batch_size,
                        f"accepted for learner gail: a divisor of num_envs * "
                        f"env_steps_per_train_step = {steps} (the PPO minibatch of the rollout)")
    if c.updates_per_train_step != 1:
        config_lib.fail("updates_per_train_step", c.updates_per_train_step,
                        "accepted for learner gail: 1 (one update is one GAIL iteration over "
                        "the rollout; passes: gail.epochs)")
    if c.min_replay_size > steps:
        config_lib.fail("min_replay_size", c.min_replay_size,
                        f"accepted for learner gail: at most num_envs * env_steps_per_train_step "
                        f"= {steps} (every train step's rollout is learned from)")
    if c.random_action_steps:
        config_lib.fail("random_action_steps", c.random_action_steps,
                        "accepted for learner gail: 0 (the policy's own samples are its "
                        "behaviour)")


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    c, g = config, config.gail
    pairs = g.discriminator_input == "state_action"
    demos = imitation.load_demonstrations(c, env, pairs=pairs)
    range_actor = networks.Actor(env.action_size, tuple(c.actor_hidden), c.activation)
    order, low, high = imitation.fit_state_space(c, env, demos.states, range_actor)
    order = tuple(int(i) for i in order)
    n = len(order)
    policy = GaussianPolicy(env.action_size, tuple(c.actor_hidden), c.activation, g.init_log_std)
    value = Scalar(tuple(c.critic_hidden), c.activation)
    discriminator = Scalar(tuple(g.discriminator_hidden), g.discriminator_activation)
    agent_optimizer = optim.make_optimizer("adam", c.actor_lr)
    disc_optimizer = optim.make_optimizer("adam", g.discriminator_lr)
    raw_demos = jnp.asarray(demos.states)
    demo_actions = None if demos.actions is None else jnp.asarray(demos.actions)
    num_demos = raw_demos.shape[0]
    steps = c.num_envs * c.env_steps_per_train_step
    num_minibatches = steps // c.batch_size
    disc_batch = g.discriminator_batch or steps

    def norm(state: State, x):
        return jnp.clip(imitation.normalize(x, order, state.norm_low, state.norm_high),
                        -g.obs_clip, g.obs_clip)

    def disc_input(state: State, obs, action):
        s = norm(state, obs)
        return jnp.concatenate([s, action], -1) if pairs else s

    def logits(params, x):
        return discriminator.apply({"params": params}, x)

    def init(keys, hparams):
        agent_key, disc_key = keys
        p_key, v_key = jax.random.split(agent_key)
        s = jnp.zeros((n,), jnp.float32)
        x = jnp.zeros((n + env.action_size * pairs,), jnp.float32)
        agent = {"policy": policy.init(p_key, s)["params"], "value": value.init(v_key, s)["params"]}
        disc = discriminator.init(disc_key, x)["params"]
        return State(
            agent=agent, discriminator=disc,
            agent_opt=optim.set_learning_rate(agent_optimizer.init(agent), hparams["actor_lr"]),
            discriminator_opt=optim.set_learning_rate(disc_optimizer.init(disc),
                                                      hparams["discriminator_lr"]),
            norm_low=jnp.asarray(low), norm_high=jnp.asarray(high))

    def behaviour(state: State, obs, goal, key):
        del goal
        s = norm(state, obs)
        mean, log_std = policy.apply({"params": state.agent["policy"]}, s)
        raw = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        extras = {"raw_action": raw, "log_prob": gaussian_log_prob(raw, mean, log_std),
                  "value": value.apply({"params": state.agent["value"]}, s)}
        return jnp.clip(raw, -1.0, 1.0), extras

    def act(state: State, obs, goal, behaviour_flag):
        del goal, behaviour_flag  # the trainer acts through `behaviour`; this is the mean
        return jnp.clip(policy.apply({"params": state.agent["policy"]}, norm(state, obs))[0],
                        -1.0, 1.0)

    def discriminator_update(state: State, rollout: Rollout, key):
        tr = rollout.transitions
        flat_x = disc_input(state, tr.obs, tr.action).reshape(steps, -1)

        def one(carry, key):
            params, opt = carry
            agent_key, demo_key, penalty_key = jax.random.split(key, 3)
            agent_x = flat_x[jax.random.randint(agent_key, (disc_batch,), 0, steps)]
            idx = jax.random.randint(demo_key, (disc_batch,), 0, num_demos)
            demo_x = disc_input(state, raw_demos[idx],
                                demo_actions[idx] if pairs else None)
            params, opt, loss, (aux, _) = clipped_step(
                lambda p: discriminator_losses(lambda x: logits(p, x), demo_x, agent_x,
                                               g.discriminator_entropy, g.gradient_penalty,
                                               penalty_key),
                params, opt, disc_optimizer, 0.0)
            demo_acc = jnp.mean(logits(params, demo_x) > 0)
            agent_acc = jnp.mean(logits(params, agent_x) < 0)
            return (params, opt), (loss, *aux, demo_acc, agent_acc)

        (params, opt), (loss, ce, ent, pen, demo_acc, agent_acc) = jax.lax.scan(
            one, (state.discriminator, state.discriminator_opt),
            jax.random.split(key, g.discriminator_steps))
        return state.replace(discriminator=params, discriminator_opt=opt), {
            "discriminator_loss": loss[-1], "discriminator_cross_entropy": ce[-1],
            "discriminator_entropy": ent[-1], "gradient_penalty": pen[-1],
            "discriminator_demo_accuracy": demo_acc[-1],
            "discriminator_agent_accuracy": agent_acc[-1]}

    def ppo_update(state: State, rollout: Rollout, rewards, key):
        tr, ex = rollout.transitions, rollout.extras
        next_values = value.apply({"params": state.agent["value"]}, norm(state, tr.next_obs))
        advantages, returns = gae(rewards, ex["value"], next_values, tr.terminated,
                                  rollout.done, c.gamma, g.gae_lambda)
        flat = jax.tree.map(lambda x: x.reshape((steps,) + x.shape[2:]), {
            "s": norm(state, tr.obs), "u": ex["raw_action"], "log_prob": ex["log_prob"],
            "advantage": advantages, "return": returns})

        def loss_fn(params, mb):
            mean, log_std = policy.apply({"params": params["policy"]}, mb["s"])
            log_prob = gaussian_log_prob(mb["u"], mean, log_std)
            adv = mb["advantage"]
            if g.normalize_advantages:
                adv = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
            v = value.apply({"params": params["value"]}, mb["s"])
            pl, vl, ent = ppo_losses(log_prob, mb["log_prob"], adv, v, mb["return"], log_std,
                                     g.clip)
            total = pl + g.value_coef * vl - g.entropy_coef * ent
            log_ratio = log_prob - mb["log_prob"]
            kl = jnp.mean(jnp.exp(log_ratio) - 1.0 - log_ratio)  # the k3 estimator
            clipped = jnp.mean((jnp.abs(jnp.exp(log_ratio) - 1.0) > g.clip).astype(jnp.float32))
            return total, (pl, vl, ent, kl, clipped)

        def minibatch(carry, mb):
            params, opt = carry
            params, opt, loss, (aux, grad_norm) = clipped_step(
                lambda p: loss_fn(p, mb), params, opt, agent_optimizer, g.max_grad_norm)
            return (params, opt), (loss, *aux, grad_norm)

        def epoch(carry, key):
            perm = jax.random.permutation(key, steps)
            batches = jax.tree.map(
                lambda x: x[perm].reshape((num_minibatches, c.batch_size) + x.shape[1:]), flat)
            return jax.lax.scan(minibatch, carry, batches)

        (params, opt), stats = jax.lax.scan(epoch, (state.agent, state.agent_opt),
                                            jax.random.split(key, g.epochs))
        total, pl, vl, ent, kl, clipped, grad_norm = (jnp.mean(x) for x in stats)
        log_std = params["policy"]["log_std"]
        return state.replace(agent=params, agent_opt=opt), {
            "ppo_loss": total, "policy_loss": pl, "value_loss": vl, "entropy": ent,
            "approx_kl": kl, "clip_fraction": clipped, "grad_norm": grad_norm,
            "policy_std": jnp.mean(jnp.exp(log_std)),
            "advantage_std": jnp.std(advantages), "return_mean": jnp.mean(returns)}

    def update(state: State, draw, keys, update_index):
        del update_index
        disc_key, ppo_key = keys
        rollout = draw("rollout", disc_key)
        tr = rollout.transitions
        # the reward of the discriminator that was current when the steps were taken
        rewards = discriminator_reward(
            logits(state.discriminator, disc_input(state, tr.obs, tr.action)), g.reward)
        with jax.named_scope("ppo_step"):
            state, ppo_metrics = ppo_update(state, rollout, rewards, ppo_key)
        with jax.named_scope("discriminator_step"):
            state, disc_metrics = discriminator_update(state, rollout, disc_key)
        return state, {**ppo_metrics, **disc_metrics, "gail_reward": jnp.mean(rewards)}

    return Learner(
        name="gail", samples={"rollout": Sample(batch_size=steps, rollout=True)},
        losses=("ppo_loss", "discriminator_loss"),
        init=init, update=update, act=act, behaviour=behaviour,
        num_init_keys=2, num_update_keys=2,
        evaluate=imitation.make_evaluate(order, raw_demos, demos.mean_return))
