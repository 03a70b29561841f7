"""One scanned, jit-compiled `train_step` for any learner of `vdx.agents` (Algorithm 1's loop).

`make_train(config, env)` returns a `Trainer` of pure functions:

    state = init_seeds(trainer)                     # TrainState, leading seed axis (the one way)
    state = trainer.init(key, hparams)              # TrainState of one seed
    state, metrics = trainer.train_step(state)      # k env steps x N envs, then u updates
    state, metrics = trainer.train_chunk(state, n)  # lax.scan of n train_steps, one device call
    metrics = trainer.evaluate(state, key)          # E deterministic episodes

A sweep is `jax.jit(jax.vmap(partial(trainer.train_chunk, num_steps=n)))` over the leading seed
axis of `TrainState` (`Trainer.sweep_chunk`); nothing reduces across seeds, and the sweepable
hyper-parameters (`TrainState.hparams`: the learner's learning rates and the exploration noise)
are leaves of the state, so one compile serves a grid of settings as well as of seeds.

Data path of one train_step (all on the device):
  rollout k steps of N envs (the learner's behaviour policy + Gaussian noise, automatic full
  resets) -> buffer.add (a `Transition` per env; the recent window is a view of the buffer)
  -> u updates (after the learner's optional `before_updates`), each
  `learner.update(learner_state, draw, keys, update_index)`, where `draw`
  samples the batches the learner declared (`learner.samples`); an on-policy learner declares
  `Sample(rollout=True)` and gets this train step's k x N steps (`Rollout`: time-major, done
  flags, its own behaviour policy's extras, `Learner.behaviour`) instead of replay samples;
  then the learner's optional `diagnose` on the updated state.
The trainer knows nothing of a learner but the `Learner` interface (vdx/agents/base.py).
A seed whose declared losses or parameters turn non-finite is frozen: its learner state stops
changing and `diverged`, `diverged_iteration` and `diverged_loss` record when and which loss.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import struct

import envs
from vdx import agents, buffers
from vdx import config as config_lib
from vdx.agents.base import Learner, Rollout, Transition

# Sweepable hyper-parameters the trainer itself owns (name -> config field of the default).
TRAINER_HYPERPARAMETERS = {"exploration_noise": "exploration_noise"}
# `Learner.diagnose`'s key: jax.random.fold_in(TrainState.key, DIAGNOSE_STREAM), off the stream
# the updates split, so the diagnostics change nothing a learner trains on
DIAGNOSE_STREAM = 0x0D1A6


def hyperparameter_fields(learner_name: str) -> dict[str, str]:
    """Every sweepable name of `learner_name` -> the config field holding its default."""
    return {**agents.LEARNERS[learner_name].HYPERPARAMETERS, **TRAINER_HYPERPARAMETERS}


def validate(config: ml_collections.ConfigDict) -> None:
    """The validation of a config before anything compiles; ConfigError (one line). Each layer
    checks its own: every field on its own terms (`config.validate_fields`), the learner is
    registered and its module's rules hold (`agents.validate`), and the sweep (the trainer's):
    names the learner's or the trainer's hyper-parameters, one number per seed, each valid as
    the field it sweeps (the config validated with that value). The devices are checked where
    the run places its seeds (`vdx.sharding.select`)."""
    c = config
    config_lib.validate_fields(c)
    agents.validate(c)
    fields = hyperparameter_fields(c.learner)
    for name, values in c.sweep.items():
        if name not in fields:
            config_lib.fail(f"sweep.{name}", values,
                            f"accepted names for learner {c.learner}: {', '.join(fields)}"
                            f"{config_lib.nearest(name, fields)}")
        if len(values) != c.num_seeds:
            config_lib.fail(f"sweep.{name}", values,
                            f"accepted: a list of num_seeds={c.num_seeds} numbers")
    for name, values in c.sweep.items():
        for i, v in enumerate(values):
            if not config_lib.number(v):
                config_lib.fail(f"sweep.{name}", list(values),
                                "accepted: a list of numbers, one per seed")
            single = ml_collections.ConfigDict(c.to_dict())
            single.sweep = ml_collections.ConfigDict()
            node, leaf = single, fields[name].split(".")
            for part in leaf[:-1]:
                node = node[part]
            old = node[leaf[-1]]
            node[leaf[-1]] = int(v) if isinstance(old, int) and float(v).is_integer() else v
            try:
                validate(single)
            except config_lib.ConfigError as e:
                why = str(e).split(" is invalid: ", 1)[-1]
                raise config_lib.ConfigError(f"config.sweep.{name}[{i}]={v!r} is invalid: {why} "
                                             f"(as config.{fields[name]}, the field it sweeps)"
                                             ) from None


@struct.dataclass
class TrainState:
    learner: Any  # the learner's state (its parameters, targets and optimiser states)
    buffer: buffers.ReplayBuffer  # of `Transition`s
    env_state: envs.State  # (num_envs,) batched env states
    key: jax.Array
    iteration: jax.Array  # int32 train steps done
    updates: jax.Array  # int32 gradient updates done (updates start once min_replay_size is met)
    hparams: dict  # sweepable name -> float32 scalar (see `hyperparameter_fields`)
    diverged: jax.Array  # int32 0/1
    diverged_iteration: jax.Array  # int32 iteration at which the seed diverged (-1 if not)
    diverged_loss: jax.Array  # int32 code: index into `Trainer.diverged_loss_names`


def _field(config: ml_collections.ConfigDict, path: str):
    node = config
    for part in path.split("."):
        node = node[part]
    return node


def default_hparams(config: ml_collections.ConfigDict, seed_index: int | None = None) -> dict:
    """Sweepable hyper-parameters from the config; with `seed_index`, per-seed values from
    `config.sweep`."""
    values = {name: _field(config, path)
              for name, path in hyperparameter_fields(config.learner).items()}
    if seed_index is not None:
        for name, per_seed in config.sweep.items():
            values[name] = per_seed[seed_index]
    return {k: jnp.float32(v) for k, v in values.items()}


def stacked_hparams(config: ml_collections.ConfigDict) -> dict:
    """(num_seeds,) hyper-parameters for a sweep."""
    per_seed = [default_hparams(config, i) for i in range(config.num_seeds)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *per_seed)


def seed_keys(config: ml_collections.ConfigDict) -> jax.Array:
    """Seed i's key: split(key(config.seed), num_seeds)[i]."""
    return jax.random.split(jax.random.key(config.seed), config.num_seeds)


def init_seeds(trainer: "Trainer") -> TrainState:
    """The seed-stacked initial TrainState of `trainer.config` (leading axis num_seeds): the one
    function the runner, the benchmarks and the tests build a sweep's state with.
    `jax.eval_shape(lambda: init_seeds(trainer))` gives its shapes without computing it."""
    c = trainer.config
    return jax.jit(jax.vmap(trainer.init))(seed_keys(c), stacked_hparams(c))


def seed_stacked(trainer: "Trainer", shapes: TrainState | None = None) -> TrainState:
    """Per leaf of `init_seeds`'s TrainState, whether it carries the leading seed axis: False
    for an array that every env of the batch shares, which vmap leaves unstacked (MuJoCo Warp's
    contact buffer, physics="warp": `mujoco.mjx.warp.types.DATA_NON_VMAP`, one array for all
    the envs a call steps, of a size fixed by the env's `warp_max_envs`). `shapes`: the
    `jax.eval_shape` of `init_seeds(trainer)`, traced here if not given; a second trace with one
    seed more tells the leaves apart (nothing is computed)."""
    c = trainer.config
    if shapes is None:
        shapes = jax.eval_shape(lambda: init_seeds(trainer))
    more = jax.tree.map(lambda x: jax.ShapeDtypeStruct((c.num_seeds + 1, *x.shape[1:]), x.dtype),
                        (seed_keys(c), stacked_hparams(c)))
    return jax.tree.map(lambda x, y: x.shape != y.shape, shapes,
                        jax.eval_shape(jax.vmap(trainer.init), *more))


def seed_policy(trainer: "Trainer", state: TrainState, seed_index: int = 0):
    """`policy(obs, goal) -> action`: the deterministic policy of seed `seed_index` of a
    seed-stacked state, as the env is given it (`Trainer.env_action`). Only `state.learner` is
    read, so a state restored without its replay buffer serves."""
    learner_state = jax.tree.map(lambda x: x[seed_index], state.learner)
    return lambda obs, goal: trainer.env_action(
        trainer.learner.act(learner_state, obs, goal, False))


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: ml_collections.ConfigDict
    env: envs.Env
    learner: Learner
    trace_counts: dict  # python-side counters of how often train_step / evaluate were traced

    @property
    def diverged_loss_names(self) -> tuple[str, ...]:
        """Names of the `TrainState.diverged_loss` codes (0 = none)."""
        return ("none", *self.learner.losses, "parameters")

    # ---------------------------------------------------------------- init
    def init(self, key: jax.Array, hparams: dict | None = None) -> TrainState:
        c, env, learner = self.config, self.env, self.learner
        hparams = default_hparams(c) if hparams is None else hparams
        key, *learner_keys, env_key = jax.random.split(key, 2 + learner.num_init_keys)
        learner_state = learner.init(tuple(learner_keys), hparams)
        env_state = jax.vmap(env.reset)(jax.random.split(env_key, c.num_envs))
        buffer = buffers.init(self.example_transition(), num_envs=c.num_envs,
                              capacity=self.buffer_capacity, max_episode_length=env.episode_length)
        i32 = lambda v: jnp.asarray(v, jnp.int32)
        state = TrainState(learner=learner_state, buffer=buffer, env_state=env_state, key=key,
                          iteration=i32(0), updates=i32(0), hparams=hparams, diverged=i32(0),
                          diverged_iteration=i32(-1), diverged_loss=i32(0))
        # Every leaf its own buffer (targets start as copies, next_obs as obs, ...), so the whole
        # state can be donated to the compiled chunk.
        return jax.tree.map(jnp.copy, state)

    @property
    def buffer_capacity(self) -> int:
        """Transitions the replay buffer holds: `config.replay_size`; for a learner that reads no
        replay (on-policy), the smallest buffer `buffers.init` accepts (two episodes per env),
        whatever replay_size says."""
        c = self.config
        if self.learner.reads_replay:
            return c.replay_size
        return 2 * self.env.episode_length * c.num_envs

    def example_transition(self) -> Transition:
        env = self.env
        z = lambda *shape: jnp.zeros(shape, jnp.float32)
        return Transition(obs=z(env.observation_size), desired_goal=z(env.goal_size),
                          action=z(env.action_size), reward=z(), terminated=z(),
                          next_obs=z(env.observation_size), next_achieved_goal=z(env.goal_size))

    # ---------------------------------------------------------------- acting
    def act(self, state: TrainState, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """The deterministic (evaluation) policy of one seed's state, in the learners' action
        space [-1, 1]^A; `obs` and `goal` may carry leading batch axes."""
        return self.learner.act(state.learner, obs, goal, False)

    def env_action(self, action: jax.Array) -> jax.Array:
        """What the env is given for a learner's `action`: clipped to [-1, 1], then mapped onto
        the env's action range (`envs.scale_action`; Humanoid's is [-0.4, 0.4]) when
        `config.scale_actions`, else as is (the authors' VDI: MuJoCo clamps ctrl, the control
        cost is charged on the action given). The replay stores the learner's action."""
        if self.config.scale_actions:
            return envs.scale_action(self.env, action)
        return jnp.clip(action, -1.0, 1.0)

    def env_policy(self, state: TrainState, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """`act`, as the env is given it (`env_action`): what evaluation and recording run."""
        return self.env_action(self.act(state, obs, goal))

    def _behaviour(self, state: TrainState, env_state: envs.State, key: jax.Array):
        """(action, extras), before clipping to [-1, 1] (and `env_action`): the learner's own
        behaviour policy where it has one (`Learner.behaviour`), else `_behaviour_action` (no
        extras)."""
        if self.learner.behaviour is not None:
            return self.learner.behaviour(state.learner, env_state.obs, env_state.desired_goal, key)
        return self._behaviour_action(state, env_state, key), {}

    def _behaviour_action(self, state: TrainState, env_state: envs.State, key: jax.Array):
        c = self.config
        action = self.learner.act(state.learner, env_state.obs, env_state.desired_goal, True)
        noise_key, random_key = jax.random.split(key)
        sigma = state.hparams["exploration_noise"]
        if self.learner.exploration_noise is not None:  # the learner's schedule
            sigma = self.learner.exploration_noise(sigma, state.updates)
        action = action + sigma * jax.random.normal(noise_key, action.shape)  # clipped by _rollout
        if c.random_action_steps:
            random_action = jax.random.uniform(random_key, action.shape, minval=-1.0, maxval=1.0)
            early = state.iteration * c.env_steps_per_train_step < c.random_action_steps
            action = jnp.where(early, random_action, action)
        return action

    # ---------------------------------------------------------------- rollout
    def _rollout(self, state: TrainState) -> tuple[TrainState, dict, Rollout | None]:
        env = self.env
        step = jax.vmap(functools.partial(envs.step_with_auto_reset, env))
        keep = self.learner.uses_rollout  # the steps are handed to the updates as well

        def one_step(carry, _):
            env_state, buffer, key = carry
            key, action_key = jax.random.split(key)
            with jax.named_scope("act"):
                noisy_action, extras = self._behaviour(state, env_state, action_key)
                action = jnp.clip(noisy_action, -1.0, 1.0)
            with jax.named_scope("env_step"):
                nxt = step(env_state, self.env_action(action))
            stored_action = noisy_action if self.config.store_unclipped_action else action
            transition = Transition(obs=env_state.obs, desired_goal=env_state.desired_goal,
                                    action=stored_action, reward=nxt.reward,
                                    terminated=nxt.terminated, next_obs=nxt.next_obs,
                                    next_achieved_goal=nxt.next_achieved_goal)
            with jax.named_scope("buffer_add"):
                buffer = buffers.add(buffer, transition, nxt.done)
            stats = (nxt.done, nxt.done * nxt.success, nxt.reward)
            if keep:
                stats = (*stats, Rollout(transitions=transition, done=nxt.done, extras=extras))
            return (nxt, buffer, key), stats

        (env_state, buffer, key), (done, final_success, reward, *rollout) = jax.lax.scan(
            one_step, (state.env_state, state.buffer, state.key), None,
            length=self.config.env_steps_per_train_step)
        episodes = jnp.sum(done)
        metrics = {"train_reward": jnp.mean(reward), "train_episodes": episodes,
                   "train_final_success": jnp.sum(final_success) / jnp.maximum(episodes, 1.0)}
        return (state.replace(env_state=env_state, buffer=buffer, key=key), metrics,
                rollout[0] if keep else None)

    # ---------------------------------------------------------------- updates
    def _draw(self, buffer: buffers.ReplayBuffer, rollout: Rollout | None = None):
        """`draw(name, key)`: samples the batch `name` that the learner declared (a rollout
        sample: this train step's `Rollout`, the key unused)."""
        def draw(name: str, key: jax.Array):
            spec = self.learner.samples[name]
            if spec.rollout:
                return rollout
            with jax.named_scope(f"sample_{name}"):
                if spec.future:
                    return buffers.sample_future(buffer, key, spec.batch_size, gamma=spec.gamma,
                                                 max_offset=spec.max_offset,
                                                 offset_distribution=spec.offsets,
                                                 window=spec.window)
                return buffers.sample_transitions(buffer, key, spec.batch_size,
                                                  window=spec.window)
        return draw

    def _update(self, state: TrainState, _, rollout: Rollout | None = None
                ) -> tuple[TrainState, dict]:
        key, *update_keys = jax.random.split(state.key, 1 + self.learner.num_update_keys)
        learner_state, metrics = self.learner.update(state.learner,
                                                     self._draw(state.buffer, rollout),
                                                     tuple(update_keys), state.updates)
        return state.replace(learner=learner_state, key=key, updates=state.updates + 1), metrics

    def _updates(self, state: TrainState, rollout: Rollout | None = None
                 ) -> tuple[TrainState, dict]:
        """u gradient updates, once the buffer holds min_replay_size transitions."""
        c = self.config

        def run(state):
            if self.learner.before_updates is not None:
                state = state.replace(learner=self.learner.before_updates(state.learner,
                                                                          state.updates))
            state, metrics = jax.lax.scan(functools.partial(self._update, rollout=rollout),
                                          state, None, length=c.updates_per_train_step,
                                          unroll=c.update_unroll)
            metrics = self.learner.summarize(metrics)
            if self.learner.diagnose is not None:  # a key off the stream: training unchanged
                key = jax.random.fold_in(state.key, DIAGNOSE_STREAM)
                metrics = {**metrics, **self.learner.diagnose(
                    state.learner, self._draw(state.buffer, rollout), key)}
            return state, metrics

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
        state, rollout_metrics, rollout = self._rollout(state)
        before = state
        state, update_metrics = self._updates(state, rollout)
        with jax.named_scope("divergence_check"):
            state = self._freeze_if_diverged(before, state, update_metrics)
        state = state.replace(iteration=state.iteration + 1)
        with jax.named_scope("metrics"):
            action = self.act(state, state.env_state.obs, state.env_state.desired_goal)
        metrics = {**rollout_metrics, **update_metrics,
                   "action_norm": jnp.mean(jnp.linalg.norm(action, axis=-1)),
                   "diverged": state.diverged.astype(jnp.float32)}
        return state, metrics

    def _freeze_if_diverged(self, before: TrainState, after: TrainState, metrics: dict):
        """Reverts the learner to `before` and flags the seed if anything turned non-finite."""
        losses = self.learner.losses
        params_finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                           for x in jax.tree.leaves(after.learner)]))
        checks = [(i + 1, metrics[name]) for i, name in enumerate(losses)]
        checks.append((len(losses) + 1, jnp.where(params_finite, 0.0, jnp.nan)))
        code = jnp.int32(0)
        for value, loss in reversed(checks):  # the first non-finite one in order wins
            code = jnp.where(jnp.isfinite(loss), code, value)
        newly = jnp.logical_and(code > 0, after.diverged == 0)
        learner = jax.tree.map(lambda n, o: jnp.where(newly, o, n), after.learner, before.learner)
        return after.replace(
            learner=learner,
            diverged=jnp.where(newly, 1, after.diverged),
            diverged_iteration=jnp.where(newly, after.iteration, after.diverged_iteration),
            diverged_loss=jnp.where(newly, code, after.diverged_loss))

    def train_chunk(self, state: TrainState, num_steps: int) -> tuple[TrainState, dict]:
        """`num_steps` train_steps as one lax.scan; metrics stacked along the first axis."""
        return jax.lax.scan(lambda s, _: self.train_step(s), state, None, length=num_steps)

    def sweep_chunk(self, num_steps: int, sharding: jax.sharding.Sharding | None = None):
        """jit(vmap(train_chunk)) over a leading seed axis, the state donated. With `sharding`
        (`vdx.sharding.Layout.sharding`), the state and the metrics stay sharded along the seed
        axis (no collectives: seeds never interact)."""
        placed = {} if sharding is None else {"in_shardings": sharding, "out_shardings": sharding}
        return jax.jit(jax.vmap(functools.partial(self.train_chunk, num_steps=num_steps)),
                       donate_argnums=0, **placed)

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, state: TrainState, key: jax.Array) -> dict:
        """E episodes of the deterministic policy (no noise).

        success_any: the goal reached at any step (the authors' count, the episode stops at first
        success); success_final: reached at the final step (HER's is_success); return: sum of
        rewards; for goal-less envs only the return."""
        self.trace_counts["evaluate"] = self.trace_counts.get("evaluate", 0) + 1
        env, c = self.env, self.config
        env_state = jax.vmap(env.reset)(jax.random.split(key, c.eval_episodes))
        policy = functools.partial(self.env_policy, state)
        learner_metrics = self.learner.evaluate  # optional: it sees the visited observations
        env_metrics = getattr(env, "metrics", None)  # optional per-step env terms (locomotion)
        env_metrics = env_metrics if callable(env_metrics) and learner_metrics else None

        def one_step(carry, _):
            env_state, alive, ret, reached, length = carry
            action = policy(env_state.obs, env_state.desired_goal)
            nxt = jax.vmap(env.step)(env_state, action)
            ret = ret + alive * nxt.reward
            length = length + alive
            reached = jnp.maximum(reached, alive * nxt.success)
            visited = None
            if learner_metrics is not None:
                visited = (nxt.obs, alive,
                           jax.vmap(env_metrics)(nxt) if env_metrics is not None else {})
            alive = alive * (1.0 - nxt.done)
            return (nxt, alive, ret, reached, length), visited

        ones = jnp.ones((c.eval_episodes,), jnp.float32)
        (final, _, ret, reached, length), visited = jax.lax.scan(
            one_step, (env_state, ones, 0.0 * ones, 0.0 * ones, 0.0 * ones), None,
            length=env.episode_length)
        metrics = {"eval_return": jnp.mean(ret), "eval_length": jnp.mean(length)}
        if learner_metrics is not None:
            obs, mask, step_metrics = visited  # (T, E, ...): time-major from the scan
            episodes = episode_record(
                jnp.concatenate([env_state.obs[:, None], jnp.swapaxes(obs, 0, 1)], axis=1),
                jnp.concatenate([ones[:, None], mask.T], axis=1), ret,
                {k: x.T for k, x in step_metrics.items()})
            metrics.update(learner_metrics(state.learner, episodes))
        if env.goal_size:
            metrics["eval_success_any"] = jnp.mean(reached)
            metrics["eval_success_final"] = jnp.mean(final.success)
        metrics.update(env.exact_evaluation(functools.partial(self.env_policy, state)))
        return metrics


def episode_record(obs: jax.Array, mask: jax.Array, returns: jax.Array,
                   env_metrics: dict | None = None) -> dict:
    """What a learner's `evaluate` hook sees of E episodes: `obs` (E, T + 1, n) from the first
    observation on, `mask` (E, T + 1) (1 while the episode runs; the first is always 1),
    `return` (E,), `step_mask` (E, T) (the step was taken: mask[:, 1:]) and `env_metrics`
    {name: (E, T)} (the env's per-step terms, where it has them)."""
    return {"obs": obs, "mask": mask, "return": returns, "step_mask": mask[:, 1:],
            "env_metrics": dict(env_metrics or {})}


def make_train(config: ml_collections.ConfigDict, env: envs.Env | None = None) -> Trainer:
    """Builds the Trainer for `config` (and `env`, by default `envs.make(config.env_name)`)."""
    if env is None:
        env = envs.make(config.env_name, **dict(config.env_kwargs))
    low, high = env.action_range
    if config.scale_actions and config.learner in agents.IMITATION and not (
            np.all(low == -1.0) and np.all(high == 1.0)):
        config_lib.fail("scale_actions", True,
                        f"accepted: False for learner {config.learner} on {config.env_name} "
                        f"(action range [{float(low.min()):g}, {float(high.max()):g}]): its "
                        f"demonstrations hold the env's own actions, which the learner is "
                        f"given as is")
    return Trainer(config=config, env=env, learner=agents.make(config, env), trace_counts={})
