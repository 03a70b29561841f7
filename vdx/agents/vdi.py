"""Value Density Imitation (VDI; paper section 4, Algorithm 2, appendices B.2 and D).

Imitation from demonstrated states alone: no reward, no discriminator. Two normalizing flows are
trained on the agent's own recent experience (the short replay window), with averaged logits
(appendix D: log F = mean over the N per-dimension terms, i.e. the N-th root of the density):

    F(s_bar - s | s, a)   the discounted density of the future state s_bar seen from (s, a)
    d(s_bar)              the agent's state density

    L_flows = -mean log F(y - s_t | s_t, a_t) - mean log d(y),   y = s_{t+k+1} + eps,
    eps ~ N(0, spatial_smoothing^2 I),  k ~ truncated geometric with ratio gamma^N on [0, T)

(T = min(sequence_length, steps stored ahead); the authors' offset sampler with
`discount_factor ** state_dim`; `vdx.buffers.sample_future` with gamma = gamma^N). Both flows are
kept as one pair with a leading axis of 2 and stepped in one vmap (`pair_flows`). The twin
critics Q_i(s, a; s_bar) (input [s, a, s_bar - s]) regress, for demonstrated s_bar drawn
uniformly, towards the density-bounded target (eqs. 3-4 with temporal smoothing, appendix B.2;
the authors' form, ../shared/docs/vdi-spec.md section 4):

    td = gamma * min_i Q'_i(s', pi'(s'); s_bar)
    f  = exp(mean-logit log F'(s_bar - s | s, a))          (the density at (s, a), factor 1)
    y  = max(td, lambda * td + (1 - lambda) * f)           (= lambda td + (1 - lambda) max(td, f))

with a Huber (smooth L1) or squared loss. The actor maximises Q_1(s, pi(s); s_bar) for s_bar
drawn with P(s_bar_j) proportional to min(mean_i d'(s_bar_i) / d'(s_bar_j), density_factor)
(eq. 5: the state-distribution gradient is the policy gradient weighted by 1 / d(s_bar);
appendix B.2 "Bounding weights"). F', d' and the weights are frozen copies refreshed every
`target_period` updates (appendix B.1 "Delayed density updates"), from update 0.

State normalisation (`vdx.agents.imitation`, shared with BC and GAIL; appendix B.1 "Normalizing
states"; spec section 2): each feature's [min, max] over the demonstrations and
`normalization_rollouts` episodes of freshly initialised policies with Gaussian noise sigma =
exploration_noise; constant features dropped; mapped to [-1, 1]; the kept features reordered even
indices first, then odd ones (the coupling masks split halves). This runs on the host when the
learner is made (one jitted rollout); the resulting ranges are part of the learner state (so a
checkpoint carries them), the kept-feature order is static. Networks, flows and demonstrations all
live in the normalised space; the replay buffer holds the env's raw observations.

Evaluation adds (the `Learner.evaluate` hook, `imitation.make_evaluate`): `eval_demo_distance`, the
mean over demonstrated states of the smallest distance to a state the episode visited (raw
observation units of the kept features; mean over episodes), its normalised-space twin,
`eval_normalized_return`, the return over the demonstrations' mean return (where that is positive),
and where the env reports a fall penalty (`metrics(state)["reward_fall"]`, Humanoid-NonExploitable)
`eval_fall_fraction`, the fraction of evaluation steps that ended fallen.

Training metrics beside the losses: the critic's `q_mean`, `target_mean`, `density_value` and
`bound_active_fraction` (f > td), and where the actor goes (`action_diagnostics`):
`action_saturation`, `q_outward_fraction`, `density_outward_fraction`.

Paper and code disagree in places (spec section 5); the code's choice is the default, the
paper's a config value: optimizer adam, vdi.critic_loss squared, vdi.flow_lr 1e-4,
vdi.exploration_decay_updates 25_000, vdi.offset_discount gamma (with sequence_length 0: the
untruncated Geom(1 - gamma) of Algorithm 2), vdi.state_density_on state (d trained on s_t).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

import envs
from vdx import config as config_lib
from vdx import flows, networks, optim
from vdx import precision as precision_lib
from vdx.agents.base import Learner, Sample
from vdx.agents.imitation import fit_state_space, load_demonstrations, make_evaluate, normalize

HYPERPARAMETERS = {"actor_lr": "actor_lr", "critic_lr": "critic_lr", "flow_lr": "vdi.flow_lr",
                   "actor_preactivation_l2": "vdi.actor_preactivation_l2",
                   "actor_preactivation_margin": "vdi.actor_preactivation_margin"}
# The value check of the evaluation episodes (`value_check`): every VALUE_CHECK_GOAL_STRIDE-th
# demonstrated state as s_bar, Q compared at every VALUE_CHECK_TIME_STRIDE-th step of the
# episode's first half (the fixed point's truncation at T weighs gamma^(T/2) there)
VALUE_CHECK_GOAL_STRIDE = 5
VALUE_CHECK_TIME_STRIDE = 10
# The actor update's metrics; `diagnose`'s, once per train step on DIAGNOSTIC_ROWS transitions
ACTOR_METRICS = ("actor_loss",)
DIAGNOSTIC_METRICS = ("action_saturation", "q_outward_fraction", "density_outward_fraction")
DIAGNOSTIC_ROWS = 32
SATURATED_ACTION = math.tanh(networks.SATURATION_PREACTIVATION)  # |a| beyond: slope < 0.01


# ================================================================================ the math
def offset_ratio(gamma: float, num_features: int, discount: str = "gamma^N") -> float:
    """The ratio of the truncated-geometric offsets: gamma^N (the authors' code) or gamma
    (Algorithm 2's Geom(1 - gamma))."""
    return float(gamma) ** num_features if discount == "gamma^N" else float(gamma)


def log_density(flow: flows.FlowParams, x: jax.Array, context: jax.Array | None,
                precision: str = "global") -> jax.Array:
    """Averaged logits (appendix D): mean over dimensions of the per-dimension log terms."""
    return flows.log_prob(flow, x, context, reduce="mean", precision=precision)


def future_density(flow: flows.FlowParams, goal: jax.Array, state: jax.Array,
                   action: jax.Array, precision: str = "global") -> jax.Array:
    """f = exp(mean-logit log F(s_bar - s | s, a))."""
    return jnp.exp(log_density(flow, goal - state, jnp.concatenate([state, action], -1),
                               precision))


def pair_flows(future: flows.FlowParams, state_density: flows.FlowParams) -> flows.FlowParams:
    """F and d as one flow with a leading axis of 2 (F, then d), so that one vmapped step trains
    both: half the kernels of two steps, which at VDI's sizes is what a step costs
    (benchmarks/RESULTS.md, "VDI's two flows as one vmapped pair"). d takes F's context through
    first-layer rows of zeros; their gradient is zero, so RMSprop (its weight decay too) keeps
    them zero and d stays unconditional. Both flows have the same masks, layers and widths."""
    if future.masks != state_density.masks:
        raise ValueError("pair_flows: F and d must have the same coupling masks")
    context_dim = future.layers[0][0]["w"].shape[0] - state_density.layers[0][0]["w"].shape[0]
    padded = [[dict(layer) for layer in mlp] for mlp in state_density.layers]
    for mlp in padded:
        w = mlp[0]["w"]
        mlp[0]["w"] = jnp.concatenate([w, jnp.zeros((context_dim, w.shape[1]), w.dtype)])
    return jax.tree.map(lambda f, d: jnp.stack([f, d]), future,
                        flows.FlowParams(layers=padded, masks=state_density.masks))


def unpair_flows(pair: flows.FlowParams) -> dict:
    """{"F": F, "d": d} of `pair_flows`'s pair, d without its zero context rows."""
    future = jax.tree.map(lambda p: p[0], pair)
    state_density = jax.tree.map(lambda p: p[1], pair)
    x_dim = len(pair.masks[0])
    layers = [[dict(layer) for layer in mlp] for mlp in state_density.layers]
    for mlp in layers:
        mlp[0]["w"] = mlp[0]["w"][:x_dim]
    return {"F": future, "d": flows.FlowParams(layers=layers, masks=pair.masks)}


def paired_log_density(pair: flows.FlowParams, future_x: jax.Array, context: jax.Array,
                       state_x: jax.Array, precision: str = "global") -> jax.Array:
    """(2, ...) averaged logits log F(future_x | context) and log d(state_x), both flows of
    `pair_flows`'s pair in one vmap (d's context is zeros, which its zero rows ignore)."""
    return jax.vmap(lambda p, x, ctx: log_density(p, x, ctx, precision))(
        pair, jnp.stack([future_x, state_x]), jnp.stack([context, jnp.zeros_like(context)]))


def critic_target(td: jax.Array, density: jax.Array, temporal_smoothing: float) -> jax.Array:
    """y = max(td, lambda * td + (1 - lambda) * f)  (eqs. 3-4 with temporal smoothing, B.2)."""
    return jnp.maximum(td, temporal_smoothing * td + (1.0 - temporal_smoothing) * density)


def fixed_point_values(density: jax.Array, bootstrap: jax.Array, gamma: float,
                       temporal_smoothing: float) -> jax.Array:
    """The critic's fixed point along one deterministic episode: Q*_t = max(gamma Q*_{t+1},
    lambda gamma Q*_{t+1} + (1 - lambda) f_t) (the target of eqs. 3-4, `critic_target`),
    backwards from Q*_T = `bootstrap`. density: (T, ...) f_t of the transitions; returns
    (T, ...) Q*_0 .. Q*_{T-1}. With lambda = 0 this is max_k gamma^k f_{t+k} (up to T)."""
    def back(next_value, f):
        value = critic_target(gamma * next_value, f, temporal_smoothing)
        return value, value

    _, values = jax.lax.scan(back, bootstrap, density, reverse=True)
    return values


def demo_weights(state_density: jax.Array, density_factor: float) -> jax.Array:
    """Unnormalised sampling weights of the demonstrated states, min(mean d / d, factor)
    (eq. 5's 1 / d(s_bar), bounded: appendix B.2; the authors' clamp)."""
    return jnp.minimum(jnp.mean(state_density) / state_density, density_factor)


def critic_loss_fn(kind: str):
    """Elementwise loss of the TD error: smooth L1 (the authors' code) or squared (the paper)."""
    if kind == "huber":
        return lambda q, y: optax.huber_loss(q, y, delta=1.0)
    if kind == "squared":
        return lambda q, y: (q - y) ** 2
    raise ValueError(f"vdi.critic_loss={kind!r}; accepted: huber, squared")


def action_saturation(action: jax.Array) -> jax.Array:
    """The fraction of action components beyond tanh(3), where tanh's slope is below 0.01."""
    return jnp.mean((jnp.abs(action) > SATURATED_ACTION).astype(jnp.float32))


def preactivation_penalty(x: jax.Array, margin: jax.Array) -> jax.Array:
    """mean(max(|x| - margin, 0)^2) of the actor's pre-tanh outputs x (not the authors'): with
    margin 0 the plain mean(x^2), which pulls every action towards 0; with margin 3 only the x
    where tanh's slope is below 0.01, where Q's gradient vanishes and the policy can end at
    exactly +-1 (RESULTS.md, "Why the HalfCheetah policy saturates")."""
    return jnp.mean(jnp.maximum(jnp.abs(x) - margin, 0.0) ** 2)


def outward_fraction(gradient: jax.Array, action: jax.Array) -> jax.Array:
    """The fraction of action components whose gradient has their sign: ascending it pushes
    |a| towards 1 (0.5 where the gradient has no preference)."""
    return jnp.mean((gradient * jnp.sign(action) > 0).astype(jnp.float32))


# ================================================================================ networks
class GoalCritic(nn.Module):
    """Q(s, a; s_bar) = MLP([s, a, s_bar - s]) / divisor; hidden layers initialised as
    `networks.dense` (`initializer`), last layer N(0, 0.01), bias `bias` (the authors' QNetwork:
    400-400 leaky ReLU, torch's default init, bias -1 HalfCheetah, 0 Humanoid)."""

    hidden_sizes: Sequence[int] = (400, 400)
    activation: str = "leaky_relu"
    bias: float = -1.0
    divisor: float = 10.0
    precision: str = "global"  # vdx.precision.PRECISIONS
    initializer: str = "flax"  # networks.INITS

    @nn.compact
    def __call__(self, state, action, goal):
        act = networks.activation(self.activation)
        dot_general = precision_lib.dot_general(self.precision)
        x = jnp.concatenate([state, action, goal - state], -1)
        for size in self.hidden_sizes:
            x = act(networks.dense(size, x.shape[-1], self.initializer, dot_general)(x))
        q = nn.Dense(1, dot_general=dot_general, kernel_init=nn.initializers.normal(0.01),
                     bias_init=nn.initializers.constant(self.bias))(x)[..., 0]
        return q / self.divisor


class TwinGoalCritic(nn.Module):
    """Two independent `GoalCritic`s from one vmapped init; returns (2, ...)."""

    hidden_sizes: Sequence[int] = (400, 400)
    activation: str = "leaky_relu"
    bias: float = -1.0
    divisor: float = 10.0
    precision: str = "global"
    initializer: str = "flax"

    @nn.compact
    def __call__(self, state, action, goal):
        twin = nn.vmap(GoalCritic, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=2)
        return twin(self.hidden_sizes, self.activation, self.bias, self.divisor,
                    self.precision, self.initializer)(state, action, goal)


@struct.dataclass
class State:
    actor: Any
    target_actor: Any  # pi', the behaviour and evaluation policy (the authors')
    critic: Any  # twin Q(s, a; s_bar)
    target_critic: Any
    flows: flows.FlowParams  # F(s_bar - s | s, a) and d(s_bar) as one pair (`pair_flows`)
    target_flows: dict  # the frozen {"F": F', "d": d'} (`unpair_flows`)
    actor_opt: Any
    critic_opt: Any
    flow_opt: Any  # one optimiser over both flows (the authors')
    demo_weights: jax.Array  # (M,) unnormalised sampling weights of the demonstrated states
    norm_low: jax.Array  # (N,) the state range of the normalisation, kept features
    norm_high: jax.Array  # (N,)
    actor_preactivation_l2: jax.Array  # () the weight of `preactivation_penalty`
    actor_preactivation_margin: jax.Array  # () its margin: |x| up to this is free


def refresh_period(update_index: jax.Array, v: ml_collections.ConfigDict) -> jax.Array:
    """Updates between refreshes of F', d' and the weights: target_period_early while
    update < target_early_updates, then target_period (the authors' Humanoid schedule)."""
    return jnp.where(update_index < v.target_early_updates, v.target_period_early,
                     v.target_period)


# ================================================================================ the learner
def validate(config: ml_collections.ConfigDict) -> None:
    """VDI's rule beyond the fields' own (`vdx.train.validate` calls it): the flows' window is a
    view of the replay buffer, so at most replay_size; the refresh is checked once per train
    step (`before_updates`), so its periods are multiples of updates_per_train_step;
    ConfigError."""
    if config.vdi.density_window > config.replay_size:
        config_lib.fail("vdi.density_window", config.vdi.density_window,
                        f"accepted: at most replay_size={config.replay_size} (the window is a "
                        f"view of the buffer)")
    u = config.updates_per_train_step
    for field in ("target_period", "target_period_early"):
        if config.vdi[field] % u:
            config_lib.fail(f"vdi.{field}", config.vdi[field],
                            f"accepted: a multiple of updates_per_train_step={u} (the refresh "
                            f"is checked once per train step)")


def make(config: ml_collections.ConfigDict, env: envs.Env) -> Learner:
    c, v = config, config.vdi
    demos = load_demonstrations(c, env)
    actor = networks.Actor(env.action_size, tuple(c.actor_hidden), c.activation,
                           precision=c.actor_precision, initializer=c.network_init,
                           last_layer_std=networks.ACTOR_OUTPUT_STD[c.actor_output_init])
    order, low, high = fit_state_space(c, env, demos.states, actor)
    order = tuple(int(i) for i in order)
    n = len(order)
    critic = TwinGoalCritic(tuple(c.critic_hidden), c.activation, v.critic_output_bias,
                            v.critic_output_divisor, precision=c.critic_precision,
                            initializer=c.network_init)
    fp = c.flow_precision
    actor_optimizer = optim.make_optimizer(c.optimizer, c.actor_lr)
    critic_optimizer = optim.make_optimizer(c.optimizer, c.critic_lr)
    flow_optimizer = optim.make_optimizer(c.optimizer, v.flow_lr, v.flow_weight_decay)
    td_loss = critic_loss_fn(v.critic_loss)
    raw_demos = jnp.asarray(demos.states)
    num_demos = raw_demos.shape[0]
    samples = {
        "critic": Sample(batch_size=c.batch_size),
        "density": Sample(batch_size=c.batch_size, future=True, offsets="geometric",
                          max_offset=v.sequence_length or None, window=v.density_window,
                          gamma=offset_ratio(c.gamma, n, v.offset_discount)),
    }

    def norm(state: State, x):
        return normalize(x, order, state.norm_low, state.norm_high)

    def policy(params, s):
        return actor.apply({"params": params}, s)

    def preactivation(params, s):
        """x with pi(s) = tanh(x)."""
        return actor.apply({"params": params}, s, method=networks.Actor.preactivation)

    def init(keys, hparams):
        ac_key, flow_key = keys
        actor_key, critic_key = jax.random.split(ac_key)
        f_key, d_key = jax.random.split(flow_key)
        s = jnp.zeros((n,), jnp.float32)
        a = jnp.zeros((env.action_size,), jnp.float32)
        actor_params = actor.init(actor_key, s)["params"]
        critic_params = critic.init(critic_key, s, a, s)["params"]
        flow_params = pair_flows(
            flows.init(f_key, n, n + env.action_size, num_layers=v.flow_layers,
                       hidden_sizes=tuple(v.flow_hidden)),
            flows.init(d_key, n, 0, num_layers=v.flow_layers, hidden_sizes=tuple(v.flow_hidden)))
        copy = lambda tree: jax.tree.map(jnp.copy, tree)
        return refreshed(State(
            actor=actor_params, target_actor=copy(actor_params), critic=critic_params,
            target_critic=copy(critic_params), flows=flow_params,
            target_flows=unpair_flows(flow_params),
            actor_opt=optim.set_learning_rate(actor_optimizer.init(actor_params),
                                              hparams["actor_lr"]),
            critic_opt=optim.set_learning_rate(critic_optimizer.init(critic_params),
                                               hparams["critic_lr"]),
            flow_opt=optim.set_learning_rate(flow_optimizer.init(flow_params),
                                             hparams["flow_lr"]),
            demo_weights=jnp.ones((num_demos,), jnp.float32),
            norm_low=jnp.asarray(low), norm_high=jnp.asarray(high),
            actor_preactivation_l2=hparams["actor_preactivation_l2"],
            actor_preactivation_margin=hparams["actor_preactivation_margin"]))

    def refreshed(state: State) -> State:
        """F', d' <- F, d and the demo weights from d'."""
        target = unpair_flows(state.flows)
        density = jnp.exp(log_density(target["d"], norm(state, raw_demos), None, fp))
        return state.replace(target_flows=target,
                             demo_weights=demo_weights(density, v.density_factor))

    def before_updates(state: State, update_index):
        """The refresh of F', d' and the demo weights at every update index that is a multiple
        of refresh_period (Alg. 2's target networks), checked once per train step at its first
        update: `validate` makes the periods multiples of updates_per_train_step, so no
        multiple falls inside a train step. (Under the seed vmap the cond is a select, so this
        computes the refresh once per train step instead of once per update.)"""
        with jax.named_scope("density_refresh"):
            return jax.lax.cond(update_index % refresh_period(update_index, v) == 0,
                                refreshed, lambda s: s, state)

    def flow_update(state: State, draw, key):
        sample_key, noise_key = jax.random.split(key)
        sample = draw("density", sample_key)
        s, a = norm(state, sample.now.obs), sample.now.action
        y = norm(state, sample.future.next_obs)
        y = y + v.spatial_smoothing * jax.random.normal(noise_key, y.shape)
        d_on = y if v.state_density_on == "future" else s

        def loss(p):
            nll_f, nll_d = -jnp.mean(
                paired_log_density(p, y - s, jnp.concatenate([s, a], -1), d_on, fp), axis=-1)
            return nll_f + nll_d, (nll_f, nll_d)

        params, opt, total, (nll_f, nll_d) = optim.gradient_step(loss, state.flows,
                                                                  state.flow_opt, flow_optimizer)
        return state.replace(flows=params, flow_opt=opt), {
            "flow_loss": total, "flow_nll": nll_f, "state_flow_nll": nll_d}

    def critic_update(state: State, batch, goal, key, update_index):
        s, s2 = norm(state, batch.obs), norm(state, batch.next_obs)
        a2 = policy(state.target_actor, s2)
        if c.target_noise:
            noise = jnp.clip(c.target_noise * jax.random.normal(key, a2.shape),
                             -c.target_noise_clip, c.target_noise_clip)
            a2 = jnp.clip(a2 + noise, -1.0, 1.0)
        with jax.named_scope("td_target"):
            alive = 1.0 - batch.terminated
            td = c.gamma * alive * jnp.min(critic.apply({"params": state.target_critic}, s2, a2,
                                                        goal), axis=0)
            f = future_density(state.target_flows["F"], goal, s, batch.action, fp)
            y = jax.lax.stop_gradient(alive * critic_target(td, f, v.temporal_smoothing))

        def loss(p):
            q = critic.apply({"params": p}, s, batch.action, goal)
            return jnp.sum(jnp.mean(td_loss(q, y[None]), axis=-1)), jnp.mean(q[0])

        with jax.named_scope("critic_step"):
            params, opt, value, q_mean = optim.gradient_step(loss, state.critic,
                                                             state.critic_opt, critic_optimizer)
        k = update_index - v.density_burnin + 1  # critic updates done, this one included
        with jax.named_scope("target_update"):
            target = jax.lax.cond(k % v.critic_target_period == 0,
                                  lambda t: optim_polyak(t, params, c.tau), lambda t: t,
                                  state.target_critic)
        metrics = {"critic_loss": value, "q_mean": q_mean, "target_mean": jnp.mean(y),
                   "density_value": jnp.mean(f),
                   "bound_active_fraction": jnp.mean((f > td).astype(jnp.float32))}
        return state.replace(critic=params, critic_opt=opt, target_critic=target), metrics

    def actor_update(state: State, batch, goal, update_index):
        s = norm(state, batch.obs)
        margin = jnp.where(update_index >= v.actor_preactivation_margin_from,
                           state.actor_preactivation_margin, 0.0)

        def loss(p):
            """-mean Q_1(s, pi(s); s_bar) (Alg. 2), + l2 times `preactivation_penalty` of
            pi's pre-tanh x (its margin from update vdi.actor_preactivation_margin_from on)."""
            x = preactivation(p, s)
            a = jnp.tanh(x)
            q = critic.apply({"params": state.critic}, s, a, goal)[0]
            penalty = preactivation_penalty(x, margin)
            return -jnp.mean(q) + state.actor_preactivation_l2 * penalty, a

        with jax.named_scope("actor_step"):
            params, opt, value, a = optim.gradient_step(loss, state.actor, state.actor_opt,
                                                        actor_optimizer)
        with jax.named_scope("target_update"):
            target_actor = optim_polyak(state.target_actor, params, c.tau)
        return (state.replace(actor=params, actor_opt=opt, target_actor=target_actor),
                {"actor_loss": value})

    def diagnose(state: State, draw, key):
        """`action_diagnostics` once per train step, after its updates: pi(s) on DIAGNOSTIC_ROWS
        replay states, with goals drawn by the demo weights as the actor's are."""
        sample_key, goal_key = jax.random.split(key)
        with jax.named_scope("action_diagnostics"):
            s = norm(state, draw("critic", sample_key).obs[:DIAGNOSTIC_ROWS])
            goal = norm(state, raw_demos)[jax.random.categorical(
                goal_key, jnp.log(state.demo_weights), shape=(s.shape[0],))]
            return action_diagnostics(s, policy(state.actor, s), goal, state)

    def action_diagnostics(s, a, goal, state: State):
        """Where the policy's actions go: `action_saturation`, the fraction of pi(s)'s
        components beyond tanh(3) (slope of tanh below 0.01; at exactly +-1 in float32 the
        actor's gradient is 0); `q_outward_fraction` and `density_outward_fraction`, the
        fraction of components where the gradient of Q_1 (what the actor follows) and of
        log F'(s_bar - s | s, a) (the bound it is regressed on) has the sign of a, i.e. pushes
        |a| towards 1 (0.5: no preference)."""
        dq = jax.grad(lambda x: jnp.sum(critic.apply({"params": state.critic}, s, x, goal)[0]))(a)
        dlogf = jax.grad(lambda x: jnp.sum(log_density(
            state.target_flows["F"], goal - s, jnp.concatenate([s, x], -1), fp)))(a)
        return {"action_saturation": action_saturation(a),
                "q_outward_fraction": outward_fraction(dq, a),
                "density_outward_fraction": outward_fraction(dlogf, a)}

    def update(state: State, draw, keys, update_index):
        flow_key, critic_key, actor_key = keys
        with jax.named_scope("flow_step"):
            state, metrics = flow_update(state, draw, flow_key)
        sample_key, uniform_key, noise_key = jax.random.split(critic_key, 3)
        batch = draw("critic", sample_key)
        demo = norm(state, raw_demos)
        uniform_goal = demo[jax.random.randint(uniform_key, (c.batch_size,), 0, num_demos)]
        weighted_goal = demo[jax.random.categorical(actor_key, jnp.log(state.demo_weights),
                                                    shape=(c.batch_size,))]

        def skip_critic(state):
            zero = jnp.float32(0.0)
            return state, {"critic_loss": zero, "q_mean": zero, "target_mean": zero,
                           "density_value": zero, "bound_active_fraction": zero}

        state, critic_metrics = jax.lax.cond(
            update_index >= v.density_burnin,
            lambda s: critic_update(s, batch, uniform_goal, noise_key, update_index),
            skip_critic, state)
        do_actor = update_index >= c.actor_burnin

        def skip_actor(state):
            return state, {name: jnp.float32(0.0) for name in ACTOR_METRICS}

        state, actor_metrics = jax.lax.cond(do_actor,
                                            lambda s: actor_update(s, batch, weighted_goal,
                                                                   update_index),
                                            skip_actor, state)
        p = state.demo_weights / jnp.sum(state.demo_weights)
        metrics = {**metrics, **critic_metrics, **actor_metrics,
                   "actor_updated": do_actor.astype(jnp.float32),
                   "critic_updated": (update_index >= v.density_burnin).astype(jnp.float32),
                   "demo_weight_max": jnp.max(p) * num_demos,
                   "demo_weight_effective": 1.0 / (jnp.sum(p ** 2) * num_demos)}
        return state, metrics

    def summarize(metrics):
        """Means over the updates of a train step; actor / critic metrics over the updates that
        stepped them."""
        mean = {k: jnp.mean(x) for k, x in metrics.items()}
        for flag, names in (("actor_updated", ACTOR_METRICS),
                            ("critic_updated", ("critic_loss", "q_mean", "target_mean",
                                                "density_value", "bound_active_fraction"))):
            n_steps = jnp.maximum(jnp.sum(metrics[flag]), 1.0)
            for name in names:
                mean[name] = jnp.sum(metrics[name] * metrics[flag]) / n_steps
        return mean

    def act(state: State, obs, goal, behaviour):
        del goal, behaviour  # goal-less; pi' acts and is evaluated (the authors')
        params = state.target_actor if c.explore_with_target_policy else state.actor
        return policy(params, norm(state, obs))

    exploration = None
    if v.exploration_decay_updates:
        def exploration(sigma, updates):
            return jnp.where(updates >= v.exploration_decay_updates,
                             jnp.float32(v.exploration_decay_noise), sigma)

    def value_check(state: State, episodes):
        """Is Q what its own target makes it, along the evaluated episodes? For s_bar in a
        subset of the demonstrated states (VALUE_CHECK_GOAL_STRIDE), the deterministic
        episode's actions a_t = pi'(s_t) and f_t = f(s_bar; s_t, a_t) under F', the fixed point
        Q*_t (`fixed_point_values`, bootstrapped at the last state by min_i Q'_i) beside
        min_i Q_i(s_t, a_t; s_bar), both averaged over the first half's steps (every
        VALUE_CHECK_TIME_STRIDE-th) and the goals: `eval_q_value`, `eval_q_fixed_point`.
        Q well above Q* is over-estimation the bootstrapping made; the episodes visit only
        states pi' reaches, where Q is trained on the replay's. Termination is ignored (the VDI
        envs never terminate); the episode's `mask` weighs the steps compared."""
        s = norm(state, episodes["obs"])  # (E, T + 1, n)
        a = policy(state.target_actor, s)
        goals = norm(state, raw_demos[::VALUE_CHECK_GOAL_STRIDE])  # (G, n)
        compared = slice(0, (s.shape[1] - 1) // 2, VALUE_CHECK_TIME_STRIDE)

        def per_goal(goal):
            g = jnp.broadcast_to(goal, s.shape)
            f = future_density(state.target_flows["F"], g[:, :-1], s[:, :-1], a[:, :-1], fp)
            last = jnp.min(critic.apply({"params": state.target_critic}, s[:, -1], a[:, -1],
                                        g[:, -1]), axis=0)
            q_star = fixed_point_values(f.T, last, c.gamma, v.temporal_smoothing).T  # (E, T)
            q = jnp.min(critic.apply({"params": state.critic}, s[:, compared], a[:, compared],
                                     g[:, compared]), axis=0)
            return q, q_star[:, compared]

        q, q_star = jax.lax.map(per_goal, goals)  # (G, E, steps)
        weight = jnp.broadcast_to(episodes["mask"][:, 1:][:, compared], q.shape)  # step taken
        total = jnp.maximum(jnp.sum(weight), 1.0)
        return {"eval_q_value": jnp.sum(q * weight) / total,
                "eval_q_fixed_point": jnp.sum(q_star * weight) / total}

    closeness = make_evaluate(order, raw_demos, demos.mean_return)

    def evaluate(state: State, episodes):
        return {**closeness(state, episodes), **value_check(state, episodes)}

    return Learner(
        name="vdi", samples=samples,
        losses=("flow_loss", "critic_loss", "actor_loss"),
        init=init, update=update, act=act, summarize=summarize,
        before_updates=before_updates, diagnose=diagnose,
        exploration_noise=exploration,
        evaluate=evaluate)


def optim_polyak(target, online, tau: float):
    """theta' <- (1 - tau) theta' + tau theta."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
