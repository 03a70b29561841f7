"""Experts trained with brax's PPO (`brax.training.agents.ppo`) on a vdx env, for envs where
thousands of parallel episodes learn faster than TD3 (issue 22: the Humanoid expert).

    python -m vdx.brax_ppo train --env Humanoid --out DIR [--timesteps N] [--seconds S]
                                 [--num-envs E] [--seed K] [--env-kwargs JSON]
    python -m vdx.demos record --expert DIR --episodes 20 --out FILE.npz   # DIR: such a run

`BraxEnv` adapts one goal-free vdx env (`envs.make`) to brax's `Env` interface: the vdx
`State` is brax's `pipeline_state`, brax's `done` is vdx's `terminated` (brax's EpisodeWrapper
applies the time limit, so truncation bootstraps) and brax's AutoResetWrapper restores each
env's first state on a reset (brax's convention, not vdx's fresh reset). PPO's actions in
[-1, 1] are mapped onto the env's action range (`envs.scale_action`, as the trainer's
`scale_actions`; Humanoid's is [-0.4, 0.4]) in training, evaluation and `load_policy`. Nothing of
the env's dynamics, observation or reward changes: the recorded demonstrations are the env's
own, with the actions the env was given.

A run directory holds `brax_ppo.json` (env, settings, PPO hyper-parameters, env steps done,
wall-clock, evaluation returns) and `checkpoints/<env steps>/` (brax's own orbax checkpoint of
(normaliser, policy, value) parameters with its network config). `train` on an existing DIR
resumes from its latest checkpoint (parameters and observation statistics; the optimiser state
starts afresh, as brax's restore does) until `--timesteps` in all; `--seconds` stops it after
the first evaluation past that wall-clock budget, so one call fits a time slice. `--init-from
RUN` starts a new DIR from another run's latest checkpoint: an expert trained on cheaper
physics (`--env-kwargs '{"integrator":"euler"}'`, 4x fewer forward passes than Humanoid's RK4)
is finished on the env's own, or recorded there directly (`vdx.demos record --env-kwargs`).

Hyper-parameters (`PPO_SETTINGS`): the MJX tutorial's Humanoid (brax/mujoco "MJX" colab):
3072 envs, unroll 10, batch 512 x 24 minibatches, 8 updates per batch, gamma 0.97, lr 3e-4,
entropy 1e-3, reward scaling 0.1, normalised observations.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp

import envs
from vdx import console

RUN_FILE = "brax_ppo.json"
CHECKPOINTS = "checkpoints"
PPO_SETTINGS = dict(num_envs=3072, unroll_length=10, batch_size=512, num_minibatches=24,
                    num_updates_per_batch=8, discounting=0.97, learning_rate=3e-4,
                    entropy_cost=1e-3, reward_scaling=0.1, normalize_observations=True,
                    action_repeat=1, num_eval_envs=128)


def _jax_compatibility() -> None:
    """brax 0.14.2's PPO still calls `jax.device_put_replicated`, which jax 0.10 removed (it
    raises AttributeError); its documented drop-in is a stack of one copy per device, which
    `jax.pmap` then places, one row per device."""
    try:
        jax.device_put_replicated  # noqa: B018 (present on older jax)
    except AttributeError:
        def device_put_replicated(x, devices):
            return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        jax.device_put_replicated = device_put_replicated


class BudgetReached(Exception):
    """Raised from brax's progress callback once the wall-clock budget is spent."""


def brax_env(env: envs.Env):
    """A brax `Env` over the goal-free vdx `env` (see the module docstring)."""
    from brax.envs import base as brax_base  # brax imports its physics pipelines

    if env.goal_size:
        raise ValueError(f"{type(env).__name__} has goals; brax PPO here takes goal-free envs")

    class BraxEnv(brax_base.Env):
        def reset(self, rng: jax.Array) -> brax_base.State:
            s = env.reset(rng)
            zero = jnp.zeros((), jnp.float32)
            return brax_base.State(pipeline_state=s, obs=s.obs, reward=zero, done=zero)

        def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
            s = env.step(state.pipeline_state, envs.scale_action(env, action))
            return state.replace(pipeline_state=s, obs=s.obs, reward=s.reward, done=s.terminated)

        @property
        def observation_size(self) -> int:
            return env.observation_size

        @property
        def action_size(self) -> int:
            return env.action_size

        @property
        def backend(self) -> str:
            return "mjx"

    return BraxEnv()


def is_run(path: str) -> bool:
    return os.path.isfile(os.path.join(path, RUN_FILE))


def read_run(path: str) -> dict:
    with open(os.path.join(path, RUN_FILE)) as f:
        return json.load(f)


def _write_run(path: str, run: dict) -> None:
    tmp = os.path.join(path, RUN_FILE + ".tmp")
    with open(tmp, "w") as f:
        json.dump(run, f, indent=1)
    os.replace(tmp, os.path.join(path, RUN_FILE))


def latest_checkpoint(path: str) -> str | None:
    root = os.path.join(path, CHECKPOINTS)
    steps = sorted(d for d in os.listdir(root) if d.isdigit()) if os.path.isdir(root) else []
    return os.path.join(root, steps[-1]) if steps else None


def train(env_name: str, out: str, timesteps: int, seconds: float | None = None, seed: int = 0,
          env_kwargs: dict | None = None, settings: dict | None = None,
          num_evals: int = 25, init_from: str | None = None,
          log: Callable[[str], None] = print) -> dict:
    """Trains (or resumes) a PPO expert in `out`; returns the run record (`brax_ppo.json`).

    `init_from`: another run whose latest checkpoint (parameters and observation statistics)
    starts a new `out`, e.g. an expert trained on cheaper physics (`integrator="euler"`) and
    finished on the env's own; it must observe and act alike. Ignored once `out` has a
    checkpoint of its own."""
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    _jax_compatibility()
    os.makedirs(out, exist_ok=True)
    settings = {**PPO_SETTINGS, **(settings or {})}
    run = read_run(out) if is_run(out) else dict(
        env_name=env_name, env_kwargs=env_kwargs or {}, seed=seed, ppo=settings, env_steps=0,
        wall_seconds=0.0, evaluations=[])
    if (run["env_name"], run["env_kwargs"]) != (env_name, env_kwargs or {}):
        raise ValueError(f"--out {out} is a run of {run['env_name']} {run['env_kwargs']}; "
                         f"accepted: a new directory, or the same --env and --env-kwargs")
    settings = run["ppo"]
    env = envs.make(env_name, **run["env_kwargs"])
    left = timesteps - run["env_steps"]
    if left <= 0:
        log(f"brax_ppo: {out} has {run['env_steps']} env steps already (>= {timesteps})")
        return run
    restore = latest_checkpoint(out)
    if restore is None and init_from is not None:
        restore = _initial_checkpoint(init_from, env)
        run["init_from"] = restore
    done_before, t0 = run["env_steps"], time.time()
    log(f"brax_ppo: {env_name} PPO, {left} env steps to go"
        + (f", resuming {restore}" if restore else "") + " (compiling first)")

    def progress(step: int, metrics: dict) -> None:
        elapsed = time.time() - t0
        ret = float(metrics.get("eval/episode_reward", float("nan")))
        run["evaluations"].append(dict(env_steps=done_before + int(step), episode_reward=ret,
                                       wall_seconds=run["wall_seconds"] + elapsed))
        run["env_steps"] = done_before + int(step)
        _write_run(out, run)
        log(f"brax_ppo: env steps {run['env_steps']} | eval return {ret:.1f} | "
            f"{elapsed:.0f} s")
        if seconds is not None and elapsed > seconds and step > 0:
            raise BudgetReached

    network_config = ppo_checkpoint.network_config(
        observation_size=env.observation_size, action_size=env.action_size,
        normalize_observations=settings["normalize_observations"],
        network_factory=ppo_networks.make_ppo_networks)

    def save(step: int, make_policy, params) -> None:  # named by env steps in all (resumes too)
        if step > 0:
            ppo_checkpoint.save(os.path.abspath(os.path.join(out, CHECKPOINTS)),
                                done_before + int(step), params, network_config)

    try:
        ppo.train(environment=brax_env(env), num_timesteps=left, episode_length=env.episode_length,
                  seed=run["seed"] + len(run["evaluations"]), num_evals=num_evals,
                  restore_checkpoint_path=restore, policy_params_fn=save, progress_fn=progress,
                  **settings)
    except BudgetReached:
        log(f"brax_ppo: stopped after the {seconds:g} s budget; the same command resumes")
    run["wall_seconds"] += time.time() - t0
    _write_run(out, run)
    return run


def _initial_checkpoint(path: str, env: envs.Env) -> str:
    """The latest checkpoint of run `path`, checked to fit `env` (see `train`'s init_from)."""
    if not is_run(path):
        raise ValueError(f"--init-from {path}: not a brax PPO run (no {RUN_FILE}); accepted: "
                         f"the --out of an earlier `python -m vdx.brax_ppo train`")
    source = read_run(path)
    source_env = envs.make(source["env_name"], **source["env_kwargs"])
    if ((source_env.observation_size, source_env.action_size)
            != (env.observation_size, env.action_size)):
        raise ValueError(f"--init-from {path}: its env {source['env_name']} "
                         f"{source['env_kwargs']} observes {source_env.observation_size}-D and "
                         f"acts {source_env.action_size}-D, this one {env.observation_size}-D "
                         f"and {env.action_size}-D; accepted: a run that observes and acts alike")
    ckpt = latest_checkpoint(path)
    if ckpt is None:
        raise ValueError(f"--init-from {path}: no checkpoint yet")
    return os.path.abspath(ckpt)


def load_policy(path: str):
    """(env_name, env_kwargs, env, policy_fn) of a brax PPO run: its deterministic policy (the
    mean action) from the latest checkpoint as `policy_fn(obs, desired_goal) -> action`, with
    `policy_fn.description`."""
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint
    from brax.training.agents.ppo import networks as ppo_networks

    run = read_run(path)
    ckpt = latest_checkpoint(path)
    if ckpt is None:
        raise ValueError(f"{path}: no checkpoint yet")
    env = envs.make(run["env_name"], **run["env_kwargs"])
    # The networks `train` made (brax's defaults); brax 0.14.2's own `load_policy` fails on the
    # config it writes (a null `mean_kernel_init_fn` is looked up as a name).
    network = ppo_networks.make_ppo_networks(
        env.observation_size, env.action_size,
        preprocess_observations_fn=(running_statistics.normalize
                                    if run["ppo"]["normalize_observations"] else lambda x, y: x))
    params = ppo_checkpoint.load(ckpt)
    inference = ppo_networks.make_inference_fn(network)(tuple(params)[:2], deterministic=True)
    key = jax.random.key(0)

    def policy_fn(obs, desired_goal):
        del desired_goal
        return envs.scale_action(env, inference(obs, key)[0])

    policy_fn.description = (f"brax PPO run {os.path.abspath(path)} (env steps "
                             f"{os.path.basename(ckpt).lstrip('0') or 0})")
    return run["env_name"], run["env_kwargs"], env, policy_fn


def main(argv: list[str] | None = None) -> int:
    parser = console.ArgumentParser(prog="python -m vdx.brax_ppo",
                                    description="Train an expert with brax's PPO on a vdx env.")
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train")
    tr.add_argument("--env", required=True, help="registered vdx env name, e.g. Humanoid")
    tr.add_argument("--out", required=True, metavar="DIR")
    tr.add_argument("--timesteps", type=int, default=50_000_000)
    tr.add_argument("--seconds", type=float, default=None,
                    help="stop after the first evaluation past this wall-clock budget")
    tr.add_argument("--num-envs", type=int, default=PPO_SETTINGS["num_envs"])
    tr.add_argument("--num-evals", type=int, default=25)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--env-kwargs", default="{}", metavar="JSON")
    tr.add_argument("--init-from", default=None, metavar="RUN_DIR",
                    help="start a new --out from this run's latest checkpoint (same "
                         "observation and action; e.g. trained with integrator=euler)")
    tr.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a PPO setting (PPO_SETTINGS), e.g. --set batch_size=256")
    args = parser.parse_args(argv)
    settings = dict(num_envs=args.num_envs)
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in PPO_SETTINGS:
            parser.error(f"--set {item}: unknown setting; accepted: {', '.join(PPO_SETTINGS)}")
        kind = type(PPO_SETTINGS[name])
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = None
        numbers = {bool: (bool,), int: (int,), float: (int, float)}[kind]
        if not isinstance(parsed, numbers) or (kind is not bool and isinstance(parsed, bool)):
            parser.error(f"--set {item}: accepted: {name}=<a JSON {kind.__name__}>, e.g. "
                         f"{name}={json.dumps(PPO_SETTINGS[name])}")
        settings[name] = kind(parsed)
    accepted = "accepted: a JSON object, e.g. '{\"physics\": \"mujoco\"}'"
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except ValueError as e:
        parser.error(f"--env-kwargs {args.env_kwargs}: not JSON ({e}); {accepted}")
    if not isinstance(env_kwargs, dict):
        parser.error(f"--env-kwargs {args.env_kwargs}: {accepted}")
    log = lambda m: print(m, file=sys.stderr, flush=True)
    try:
        run = train(args.env, args.out, args.timesteps, args.seconds, args.seed,
                    env_kwargs, settings, args.num_evals, args.init_from,
                    log)
    except ValueError as e:
        print(f"vdx.brax_ppo: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    best = max((e["episode_reward"] for e in run["evaluations"]), default=float("nan"))
    log(f"brax_ppo: {run['env_steps']} env steps in {run['wall_seconds']:.0f} s; best eval "
        f"return {best:.1f}; {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
