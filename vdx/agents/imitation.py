"""What the imitation learners (VDI, BC, GAIL) share: the demonstrations a config names, the
authors' state normalisation, and the evaluation against the demonstrated states.

- `load_demonstrations(config, env, pairs)`: the selection `config.demos` of its file in the
  env's observation space (`vdx.demofile`), states and for BC / GAIL's `state_action` the actions
  taken in them; every failure a one-line `DemonstrationError` before anything compiles.
- State normalisation (VDI's appendix B.1 "Normalizing states"; ../shared/docs/vdi-spec.md
  section 2): each feature's [min, max] over the demonstrations and `vdi.normalization_rollouts`
  episodes of freshly initialised noisy policies (`fit_state_space`), constant features dropped,
  the kept ones reordered even indices first (`fit_normalization`) and mapped to [-1, 1]
  (`normalize`). The ranges live in each learner's state (`norm_low`, `norm_high`), so a
  checkpoint carries them; the kept-feature order is static.
- `make_evaluate`: the `Learner.evaluate` hook of all three (`eval_demo_distance`, its
  normalised twin, `eval_normalized_return`, `eval_fall_fraction`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

import envs
from vdx import checks, networks
from vdx import demofile

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RECORD_HINT = ("record one with `python -m vdx.demos record --expert RUN_DIR --episodes 20 "
               "--out {path}` (RUN_DIR: the workdir of a trained expert run)")


class DemonstrationError(checks.RunError, ValueError):
    """The demonstrations a config names cannot be used: one line naming the field or file and
    what is accepted (the runner prints it and exits with status 2 before compiling)."""


# ================================================================================ demonstrations
@dataclasses.dataclass(frozen=True)
class Demonstrations:
    """What a learner takes from `config.demos`: states in the env's observation space, and for
    behaviour cloning the actions taken in them."""

    states: np.ndarray  # (M, observation_size) float32
    actions: np.ndarray | None  # (M, action_size) float32, pairs only
    mean_return: float  # mean return of the selected trajectories in the file
    path: str


def resolve_path(path: str) -> str:
    """`path` as given if it exists (or is absolute), else relative to the repository."""
    if os.path.isabs(path) or os.path.exists(path):
        return path
    in_repo = os.path.join(REPO, path)
    return in_repo if os.path.exists(in_repo) else path


def demonstration_path(config: ml_collections.ConfigDict) -> str:
    """The file `config.demos.path` names (`resolve_path`); DemonstrationError (one line) when
    it is empty or no such file. Cheap: the runner checks it before anything slow."""
    d = config.demos
    if not d.path:
        raise DemonstrationError(
            f"config.demos.path='' but learner {config.learner} needs demonstrations; accepted: "
            f"a .npz demonstration file; " + RECORD_HINT.format(path="FILE.npz"))
    path = resolve_path(d.path)
    if not os.path.isfile(path):
        raise DemonstrationError(f"config.demos.path={d.path!r}: no such demonstration file; "
                                 + RECORD_HINT.format(path=d.path))
    return path


def load_demonstrations(config: ml_collections.ConfigDict, env: envs.Env,
                        pairs: bool = False) -> Demonstrations:
    """The selection `config.demos` of its file, in `env`'s observation space (vdx.demofile
    `load_states` / `select_pairs`); DemonstrationError (one line) for a missing file or a
    selection that does not fit, raised before anything compiles."""
    d = config.demos
    path = demonstration_path(config)
    trajectories = tuple(d.trajectories) or None
    try:
        raw = demofile.load(path, check_env=False)
        if pairs:
            if d.variant != "states":
                raise demofile.DemoError(f"config.demos.variant={d.variant!r} is invalid for "
                                          f"learner {config.learner}; accepted: 'states' "
                                          f"(state-action pairs)")
            demofile.load(path)  # the checks of load_states
            derive = demofile.has_physics(env) and raw.nq + raw.nv > 0
            if not derive:
                demofile.check_against_env(raw, env, same_variant=True)
            states, actions = demofile.select_pairs(raw, trajectories, d.every, d.offset,
                                                     env=env if derive else None)
        else:
            states = demofile.load_states(path, env, trajectories, d.every, d.offset, d.variant)
            actions = None
        chosen = (list(range(raw.num_trajectories)) if trajectories is None
                  else list(trajectories))
    except demofile.DemoError as e:
        raise DemonstrationError(f"config.demos: {' '.join(str(e).split())}") from None
    if states.shape[1] != env.observation_size:
        raise DemonstrationError(
            f"config.demos.variant={d.variant!r} gives states of size {states.shape[1]} but the "
            f"env {config.env_name} observes {env.observation_size}; accepted: a variant in the "
            f"env's observation space (for 'states+previous_action' an env that appends the "
            f"previous action, env_kwargs.previous_action=True)")
    return Demonstrations(states=np.asarray(states, np.float32),
                          actions=None if actions is None else np.asarray(actions, np.float32),
                          mean_return=float(np.mean(raw.returns[chosen])), path=path)


# ================================================================================ normalisation
def fit_normalization(states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(order, low, high) of the authors' state normalisation from the (K, D) states it is
    fitted on: features with max > min kept, in the order kept[0::2] then kept[1::2]; low and
    high their min and max in that order (spec section 2; environment_adapters.NormalizedEnv)."""
    states = np.asarray(states, np.float64)
    low, high = states.min(axis=0), states.max(axis=0)
    kept = np.flatnonzero(high > low)
    if kept.size < 2:
        raise DemonstrationError(
            f"the demonstrations and initial rollouts vary in {kept.size} feature(s); accepted: "
            f"at least 2 (the flows need 2 dimensions)")
    order = np.concatenate([kept[0::2], kept[1::2]])
    return order, low[order].astype(np.float32), high[order].astype(np.float32)


def normalize(x: jax.Array, order: Sequence[int], low: jax.Array, high: jax.Array) -> jax.Array:
    """(x[..., order] - low) / (high - low) * 2 - 1: the kept features in [-1, 1] on the range."""
    x = jnp.take(x, jnp.asarray(order), axis=-1)
    return (x - low) / (high - low) * 2.0 - 1.0


def initial_rollout_states(env: envs.Env, actor: networks.Actor, episodes: int, sigma: float,
                           key: jax.Array) -> np.ndarray:
    """(K, D) observations of `episodes` episodes, each of a freshly initialised `actor` on raw
    observations with Gaussian action noise `sigma` (the authors' random_rollout_bounds): the
    first observation and every one reached while the episode ran."""
    def episode(key):
        init_key, reset_key, noise_key = jax.random.split(key, 3)
        first = env.reset(reset_key)
        params = actor.init(init_key, first.obs)["params"]

        def step(carry, k):
            state, alive = carry
            action = actor.apply({"params": params}, state.obs)
            action = jnp.clip(action + sigma * jax.random.normal(k, action.shape), -1.0, 1.0)
            nxt = env.step(state, action)
            return (nxt, alive * (1.0 - nxt.done)), (nxt.obs, alive)

        _, (obs, alive) = jax.lax.scan(step, (first, jnp.float32(1.0)),
                                       jax.random.split(noise_key, env.episode_length))
        return jnp.concatenate([first.obs[None], obs]), jnp.concatenate([jnp.ones(1), alive])

    obs, alive = jax.jit(jax.vmap(episode))(jax.random.split(key, episodes))
    obs, alive = np.asarray(obs), np.asarray(alive)
    return obs[alive > 0]


def fit_state_space(config: ml_collections.ConfigDict, env: envs.Env, demo_states: np.ndarray,
                    actor: networks.Actor):
    """`fit_normalization` over the demonstrations and `vdi.normalization_rollouts` initial
    rollouts (key: fold_in(key(seed), 1); sigma: config.exploration_noise)."""
    states = [demo_states]
    if config.vdi.normalization_rollouts:
        key = jax.random.fold_in(jax.random.key(config.seed), 1)
        states.append(initial_rollout_states(env, actor, config.vdi.normalization_rollouts,
                                             config.exploration_noise, key))
    return fit_normalization(np.concatenate(states))


# ================================================================================ evaluation
def demo_distance(visited: jax.Array, mask: jax.Array, demo: jax.Array) -> jax.Array:
    """Per episode, the mean over demonstrated states (M, D) of the smallest Euclidean distance
    to a visited state (E, T, D) where `mask` (E, T) is 1: (E,)."""
    d2 = jnp.sum((visited[:, :, None, :] - demo[None, None]) ** 2, axis=-1)  # (E, T, M)
    d2 = jnp.where(mask[:, :, None] > 0, d2, jnp.inf)
    return jnp.mean(jnp.sqrt(jnp.min(d2, axis=1)), axis=-1)


def make_evaluate(order: Sequence[int], raw_demos: jax.Array, mean_return: float):
    """The `Learner.evaluate` hook of the imitation learners: closeness of the visited states
    to the demonstrated ones, raw and normalised, and the return relative to the demos'."""
    order = jnp.asarray(order)

    def evaluate(state, episodes):
        obs, mask = episodes["obs"], episodes["mask"]
        raw = jnp.take(raw_demos, order, axis=-1)
        metrics = {
            "eval_demo_distance": jnp.mean(demo_distance(jnp.take(obs, order, axis=-1), mask,
                                                         raw)),
            "eval_demo_distance_normalized": jnp.mean(demo_distance(
                normalize(obs, order, state.norm_low, state.norm_high), mask,
                normalize(raw_demos, order, state.norm_low, state.norm_high)))}
        if mean_return > 0 and math.isfinite(mean_return):  # a fraction of a negative return
            # reads backwards (a worse agent scores higher), so it is left out
            metrics["eval_normalized_return"] = jnp.mean(episodes["return"]) / mean_return
        fall = episodes.get("env_metrics", {}).get("reward_fall")
        if fall is not None:  # the locomotion envs' fall penalty term (Humanoid-NonExploitable)
            step_mask = episodes["step_mask"]
            metrics["eval_fall_fraction"] = (jnp.sum((fall < 0) * step_mask)
                                             / jnp.maximum(jnp.sum(step_mask), 1.0))
        return metrics

    return evaluate
