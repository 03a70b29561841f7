"""One scanned, jit-compiled `train_step` for TD3, TD3+HER and TD3+UVD (Algorithm 1).

`make_train(config, env)` returns a `Trainer` of pure functions:

    state = trainer.init(key, hparams)              # TrainState of one seed
    state, metrics = trainer.train_step(state)      # k env steps x N envs, then u updates
    state, metrics = trainer.train_chunk(state, n)  # lax.scan of n train_steps, one device call
    metrics = trainer.evaluate(state, key)          # E deterministic episodes

A sweep is `jax.jit(jax.vmap(partial(trainer.train_chunk, num_steps=n)))` over a leading seed
axis of `TrainState` (see `Trainer.sweep_chunk`); nothing reduces across seeds, and the
sweepable hyper-parameters (`HParams`: learning rates, exploration noise) are leaves of the
state, so one compile serves a grid of settings as well as of seeds.

Data path of one train_step (all on the device):
  rollout k steps of N envs (behaviour policy + Gaussian noise, automatic full resets)
  -> buffer.add (the long buffer; the recent window is a view of it)
  -> u updates, each: [UVD] flow update on the recent window with truncated future offsets;
     critic update towards the learner's target; delayed actor and Polyak target updates.
A seed whose losses or parameters turn non-finite is frozen: its learner state stops changing
and `diverged`, `diverged_iteration` and `diverged_loss` record when and which loss.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

import envs
from vdx import buffers, flows, networks
from vdx.agents import her, td3, uvd

# Codes of `TrainState.diverged_loss` (0 = finite).
DIVERGED_LOSSES = {0: "none", 1: "critic_loss", 2: "actor_loss", 3: "flow_nll", 4: "parameters"}


@struct.dataclass
class HParams:
    """Plain-number hyper-parameters that ride along as leaves (sweepable per seed)."""

    actor_lr: jax.Array
    critic_lr: jax.Array
    flow_lr: jax.Array
    exploration_noise: jax.Array


@struct.dataclass
class TrainState:
    ac: td3.ActorCriticState  # actor, twin critics, their targets and optimiser states
    flow: Any  # flows.FlowParams (UVD) or None
    target_flow: Any  # frozen copy of the flow used in the critic target (UVD) or None
    flow_opt: Any  # optimiser state over flow.layers (UVD) or None
    buffer: buffers.ReplayBuffer
    env_state: envs.State  # (num_envs,) batched env states
    key: jax.Array
    iteration: jax.Array  # int32 train steps done
    updates: jax.Array  # int32 gradient updates done (updates start once min_replay_size is met)
    hparams: HParams
    diverged: jax.Array  # int32 0/1
    diverged_iteration: jax.Array  # int32 iteration at which the seed diverged (-1 if not)
    diverged_loss: jax.Array  # int32 code in DIVERGED_LOSSES


def default_hparams(config: ml_collections.ConfigDict, seed_index: int | None = None) -> HParams:
    """HParams from the config; with `seed_index`, per-seed values from `config.sweep`."""
    values = {"actor_lr": config.actor_lr, "critic_lr": config.critic_lr,
              "flow_lr": config.uvd.flow_lr, "exploration_noise": config.exploration_noise}
    if seed_index is not None:
        for name, per_seed in config.sweep.items():
            values[name] = per_seed[seed_index]
    return HParams(**{k: jnp.float32(v) for k, v in values.items()})


def stacked_hparams(config: ml_collections.ConfigDict) -> HParams:
    """(num_seeds,) HParams for a sweep."""
    per_seed = [default_hparams(config, i) for i in range(config.num_seeds)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *per_seed)


def goal_state(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The networks' input: concat(goal, obs) (the authors' layout)."""
    return jnp.concatenate([goal, obs], axis=-1)


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: ml_collections.ConfigDict
    env: envs.Env
    ac: td3.ActorCritic
    flow_optimizer: Any
    trace_counts: dict  # python-side counters of how often train_step / evaluate were traced

    # ---------------------------------------------------------------- init
    def init(self, key: jax.Array, hparams: HParams | None = None) -> TrainState:
        c, env = self.config, self.env
        hparams = default_hparams(c) if hparams is None else hparams
        key, ac_key, flow_key, env_key = jax.random.split(key, 4)
        state_size = env.observation_size + env.goal_size
        ac_state = td3.init(self.ac, ac_key, state_size, env.action_size,
                            hparams.actor_lr, hparams.critic_lr)
        flow = target_flow = flow_opt = None
        if c.learner == "uvd":
            flow = flows.init(flow_key, env.density_target_size, state_size + env.action_size,
                              num_layers=c.uvd.flow_layers, hidden_sizes=tuple(c.uvd.flow_hidden),
                              random_order=c.uvd.flow_random_order)
            target_flow = jax.tree.map(jnp.copy, flow)  # own buffers (the state is donated)
            flow_opt = td3.set_learning_rate(self.flow_optimizer.init(flow.layers), hparams.flow_lr)
        env_state = jax.vmap(env.reset)(jax.random.split(env_key, c.num_envs))
        buffer = buffers.init(self._example_transition(), num_envs=c.num_envs,
                              capacity=c.replay_size, max_episode_length=env.episode_length)
        i32 = lambda v: jnp.asarray(v, jnp.int32)
        state = TrainState(ac=ac_state, flow=flow, target_flow=target_flow, flow_opt=flow_opt,
                          buffer=buffer, env_state=env_state, key=key, iteration=i32(0),
                          updates=i32(0), hparams=hparams, diverged=i32(0),
                          diverged_iteration=i32(-1), diverged_loss=i32(0))
        # Every leaf its own buffer (targets start as copies, next_obs as obs, ...), so the whole
        # state can be donated to the compiled chunk.
        return jax.tree.map(jnp.copy, state)

    def _example_transition(self) -> dict:
        env = self.env
        z = lambda *shape: jnp.zeros(shape, jnp.float32)
        return {"obs": z(env.observation_size), "desired_goal": z(env.goal_size),
                "action": z(env.action_size), "reward": z(), "terminated": z(),
                "next_obs": z(env.observation_size), "next_achieved_goal": z(env.goal_size)}

    # ---------------------------------------------------------------- rollout
    def _behaviour_action(self, state: TrainState, env_state: envs.State, key: jax.Array):
        c = self.config
        actor = state.ac.target_actor if c.explore_with_target_policy else state.ac.actor
        action = self.ac.policy(actor, goal_state(env_state.obs, env_state.desired_goal))
        noise_key, random_key = jax.random.split(key)
        action = action + state.hparams.exploration_noise * jax.random.normal(noise_key, action.shape)
        action = jnp.clip(action, -1.0, 1.0)
        if c.random_action_steps:
            random_action = jax.random.uniform(random_key, action.shape, minval=-1.0, maxval=1.0)
            early = state.iteration * c.env_steps_per_train_step < c.random_action_steps
            action = jnp.where(early, random_action, action)
        return action

    def _rollout(self, state: TrainState) -> tuple[TrainState, dict]:
        env = self.env
        step = jax.vmap(functools.partial(envs.step_with_auto_reset, env))

        def one_step(carry, _):
            env_state, buffer, key = carry
            key, action_key = jax.random.split(key)
            action = self._behaviour_action(state, env_state, action_key)
            nxt = step(env_state, action)
            transition = {"obs": env_state.obs, "desired_goal": env_state.desired_goal,
                          "action": action, "reward": nxt.reward, "terminated": nxt.terminated,
                          "next_obs": nxt.next_obs, "next_achieved_goal": nxt.next_achieved_goal}
            buffer = buffers.add(buffer, transition, nxt.done)
            stats = (nxt.done, nxt.done * nxt.success, nxt.reward)
            return (nxt, buffer, key), stats

        (env_state, buffer, key), (done, final_success, reward) = jax.lax.scan(
            one_step, (state.env_state, state.buffer, state.key), None,
            length=self.config.env_steps_per_train_step)
        episodes = jnp.sum(done)
        metrics = {"train_reward": jnp.mean(reward), "train_episodes": episodes,
                   "train_final_success": jnp.sum(final_success) / jnp.maximum(episodes, 1.0)}
        return state.replace(env_state=env_state, buffer=buffer, key=key), metrics

    # ---------------------------------------------------------------- updates
    def _critic_batch(self, buffer, key):
        """(state, action, reward, next_state, terminated, goal, next_obs) for the critic."""
        c, env = self.config, self.env
        sample_key, relabel_key, shuffle_key = jax.random.split(key, 3)
        if c.learner == "her":
            sample = buffers.sample_future(
                buffer, sample_key, c.batch_size, gamma=c.gamma, max_offset=None,
                offset_distribution="uniform" if c.her.strategy == "future" else "final")
            batch = sample.now
            goal = her.relabel(relabel_key, batch["desired_goal"],
                               sample.future["next_achieved_goal"], c.her.relabel_probability)
        else:
            batch = buffers.sample_transitions(buffer, sample_key, c.batch_size)
            goal = batch["desired_goal"]
        if c.shuffle_goals:
            goal = jax.random.permutation(shuffle_key, goal, axis=0)
        if c.learner == "uvd":
            reward = jnp.zeros_like(batch["reward"])  # the authors' UVD target has no r term
        elif c.learner == "her" or c.shuffle_goals:
            reward = env.compute_reward(batch["next_achieved_goal"], goal)
        else:
            reward = batch["reward"]
        return (goal_state(batch["obs"], goal), batch["action"], reward,
                goal_state(batch["next_obs"], goal), batch["terminated"], goal, batch["next_obs"])

    def _flow_update(self, state: TrainState, key: jax.Array):
        c, env = self.config, self.env
        sample_key, noise_key = jax.random.split(key)
        sample = buffers.sample_future(
            state.buffer, sample_key, c.batch_size, gamma=c.gamma,
            max_offset=c.uvd.sequence_length or None,
            offset_distribution=c.uvd.offset_distribution, window=c.uvd.density_window)
        now = sample.now
        context = jnp.concatenate([goal_state(now["obs"], now["desired_goal"]), now["action"]], -1)
        target = env.density_target(sample.future["next_achieved_goal"], now["obs"])
        if c.uvd.spatial_smoothing:
            target = target + c.uvd.spatial_smoothing * jax.random.normal(noise_key, target.shape)
        nll, grads = jax.value_and_grad(
            lambda layers: uvd.flow_nll(state.flow.replace(layers=layers), target, context,
                                        sample.weight))(state.flow.layers)
        updates, flow_opt = self.flow_optimizer.update(grads, state.flow_opt, state.flow.layers)
        flow = state.flow.replace(layers=optax.apply_updates(state.flow.layers, updates))
        refresh = (state.updates + 1) % c.uvd.flow_target_period == 0
        target_flow = jax.tree.map(lambda new, old: jnp.where(refresh, new, old), flow,
                                   state.target_flow)
        return state.replace(flow=flow, flow_opt=flow_opt, target_flow=target_flow), nll

    def _update(self, state: TrainState, _) -> tuple[TrainState, dict]:
        c = self.config
        key, flow_key, batch_key, target_key = jax.random.split(state.key, 4)
        state = state.replace(key=key)
        metrics = {}
        if c.learner == "uvd":
            state, metrics["flow_nll"] = self._flow_update(state, flow_key)
        s, a, r, s2, terminated, goal, next_obs = self._critic_batch(state.buffer, batch_key)
        bootstrap, next_action = td3.bootstrap_value(self.ac, state.ac, s2, terminated, target_key)
        if c.learner == "uvd":
            density = uvd.density_value(
                state.target_flow, self.env.density_target(goal, next_obs),
                jnp.concatenate([s2, next_action], -1), c.uvd.reward_factor,
                c.uvd.average_logits)
            target = uvd.bounded_target(bootstrap, density, c.uvd.temporal_smoothing)
            metrics["bound_active_fraction"] = jnp.mean((density > bootstrap).astype(jnp.float32))
            metrics["density_value"] = jnp.mean(density)
        else:
            target = r + bootstrap
        actor_enabled = state.updates >= c.actor_burnin
        ac_state, ac_metrics = td3.update(self.ac, state.ac, s, a, target, state.updates,
                                          actor_enabled)
        metrics.update(ac_metrics)
        metrics["target_mean"] = jnp.mean(target)
        return state.replace(ac=ac_state, updates=state.updates + 1), metrics

    def _updates(self, state: TrainState) -> tuple[TrainState, dict]:
        """u gradient updates, once the buffer holds min_replay_size transitions."""
        c = self.config

        def run(state):
            state, metrics = jax.lax.scan(self._update, state, None,
                                          length=c.updates_per_train_step)
            n_actor = jnp.maximum(jnp.sum(metrics["actor_updated"]), 1.0)
            mean = {k: jnp.mean(v) for k, v in metrics.items()}
            mean["actor_loss"] = jnp.sum(metrics["actor_loss"]) / n_actor
            return state, mean

        def skip(state):
            shapes = jax.eval_shape(run, state)[1]
            return state, {k: jnp.zeros(v.shape, v.dtype) for k, v in shapes.items()}

        ready = jnp.logical_and(buffers.size(state.buffer) >= c.min_replay_size,
                                state.diverged == 0)
        return jax.lax.cond(ready, run, skip, state)

    # ---------------------------------------------------------------- train_step
    def train_step(self, state: TrainState) -> tuple[TrainState, dict]:
        """k env steps for each of N envs, buffer insertion, then u gradient updates."""
        self.trace_counts["train_step"] = self.trace_counts.get("train_step", 0) + 1
        state, rollout_metrics = self._rollout(state)
        before = state
        state, update_metrics = self._updates(state)
        state = self._freeze_if_diverged(before, state, update_metrics)
        state = state.replace(iteration=state.iteration + 1)
        metrics = {**rollout_metrics, **update_metrics,
                   "action_norm": jnp.mean(jnp.linalg.norm(
                       self.ac.policy(state.ac.actor, goal_state(state.env_state.obs,
                                                                 state.env_state.desired_goal)),
                       axis=-1)),
                   "diverged": state.diverged.astype(jnp.float32)}
        return state, metrics

    def _freeze_if_diverged(self, before: TrainState, after: TrainState, metrics: dict):
        """Reverts the learner to `before` and flags the seed if anything turned non-finite."""
        codes = [(1, metrics["critic_loss"]), (2, metrics["actor_loss"])]
        if "flow_nll" in metrics:
            codes.append((3, metrics["flow_nll"]))
        learner = (after.ac, after.flow)
        params_finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                           for x in jax.tree.leaves(learner)]))
        code = jnp.int32(0)
        for value, loss in reversed(codes + [(4, jnp.where(params_finite, 0.0, jnp.nan))]):
            code = jnp.where(jnp.isfinite(loss), code, value)
        newly = jnp.logical_and(code > 0, after.diverged == 0)
        keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(newly, o, n), new, old)
        return after.replace(
            ac=keep(after.ac, before.ac), flow=keep(after.flow, before.flow),
            target_flow=keep(after.target_flow, before.target_flow),
            flow_opt=keep(after.flow_opt, before.flow_opt),
            diverged=jnp.where(newly, 1, after.diverged),
            diverged_iteration=jnp.where(newly, after.iteration, after.diverged_iteration),
            diverged_loss=jnp.where(newly, code, after.diverged_loss))

    def train_chunk(self, state: TrainState, num_steps: int) -> tuple[TrainState, dict]:
        """`num_steps` train_steps as one lax.scan; metrics stacked along the first axis."""
        return jax.lax.scan(lambda s, _: self.train_step(s), state, None, length=num_steps)

    def sweep_chunk(self, num_steps: int):
        """jit(vmap(train_chunk)) over a leading seed axis, the state donated."""
        return jax.jit(jax.vmap(functools.partial(self.train_chunk, num_steps=num_steps)),
                       donate_argnums=0)

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, state: TrainState, key: jax.Array) -> dict:
        """E episodes of the deterministic policy mu(s) (no noise).

        success_any: the goal reached at any step (the authors' count, the episode stops at first
        success); success_final: reached at the final step (HER's is_success); return: sum of
        rewards; for goal-less envs only the return."""
        self.trace_counts["evaluate"] = self.trace_counts.get("evaluate", 0) + 1
        env, c = self.env, self.config
        env_state = jax.vmap(env.reset)(jax.random.split(key, c.eval_episodes))

        def one_step(carry, _):
            env_state, alive, ret, reached = carry
            action = self.ac.policy(state.ac.actor, goal_state(env_state.obs, env_state.desired_goal))
            nxt = jax.vmap(env.step)(env_state, action)
            ret = ret + alive * nxt.reward
            reached = jnp.maximum(reached, alive * nxt.success)
            alive = alive * (1.0 - nxt.done)
            return (nxt, alive, ret, reached), None

        ones = jnp.ones((c.eval_episodes,), jnp.float32)
        (final, _, ret, reached), _ = jax.lax.scan(
            one_step, (env_state, ones, 0.0 * ones, 0.0 * ones), None, length=env.episode_length)
        metrics = {"eval_return": jnp.mean(ret)}
        if env.goal_size:
            metrics["eval_success_any"] = jnp.mean(reached)
            metrics["eval_success_final"] = jnp.mean(final.success)
        metrics.update(env.exact_evaluation(
            lambda obs, goal: self.ac.policy(state.ac.actor, goal_state(obs, goal))))
        return metrics


def make_train(config: ml_collections.ConfigDict, env: envs.Env | None = None) -> Trainer:
    """Builds the Trainer for `config` (and `env`, by default `envs.make(config.env_name)`)."""
    c = config
    if env is None:
        env = envs.make(c.env_name, **dict(c.env_kwargs))
    critic_output = c.critic_output or ("linear" if c.learner == "uvd" else "tanh")
    ac = td3.ActorCritic(
        actor=networks.Actor(env.action_size, tuple(c.actor_hidden), c.activation),
        critic=networks.TwinCritic(tuple(c.critic_hidden), c.activation, critic_output,
                                   c.critic_output_scale),
        actor_optimizer=td3.make_optimizer(c.optimizer, c.actor_lr),
        critic_optimizer=td3.make_optimizer(c.optimizer, c.critic_lr),
        gamma=c.gamma, tau=c.tau, policy_delay=c.policy_delay, target_noise=c.target_noise,
        target_noise_clip=c.target_noise_clip)
    flow_optimizer = td3.make_optimizer(c.optimizer, c.uvd.flow_lr, c.uvd.flow_weight_decay)
    return Trainer(config=c, env=env, ac=ac, flow_optimizer=flow_optimizer, trace_counts={})
