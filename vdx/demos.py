"""Demonstrations: record them from a trained policy, re-observe and describe them (the CLI).

    python -m vdx.demos record --expert RUN_DIR --episodes N --out FILE.npz [--seed S]
                               (RUN_DIR: a vdx.run workdir or a vdx.brax_ppo run)
                               [--seed-index I] [--max-steps T] [--chunk-size K]
                               [--min-return R] [--physics mjx|mujoco] [--force]
    python -m vdx.demos info FILE.npz [--trajectories] [--check-env]
    python -m vdx.demos reobserve FILE.npz --env NAME [--env-kwargs JSON] --out FILE.npz [--force]

The file format, its validation and the selection a learner reads are `vdx.demofile` (a leaf
below the learners); this module records (from a vdx run: `load_policy`, the one place that knows
how a run stores its actor; from a brax PPO run: `vdx.brax_ppo.load_policy`), re-derives
observations in another variant of the same physics (`reobserve`), describes a file
(`info_text`) and is the command line. Every malformed file or argument raises
`demofile.DemoError`, one line naming the file, the field and what is accepted; the CLI prints it
and exits with status 2, writing nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from vdx import brax_ppo, checks, console, loop, train
from vdx import logging as log_lib
from vdx.demofile import (DemoError, Demonstrations, check_arrays, check_derivable,
                          derive_observations, env_nq_nv, fields, filter_returns, first_line,
                          load, make_named_env, save)


# ================================================================================ recording
def record(env, policy_fn: Callable, episodes: int, key, *, env_name: str | None = None,
           env_kwargs: dict | None = None, source: str = "", max_steps: int | None = None,
           chunk_size: int | None = None,
           progress: Callable[[int, int], None] | None = None) -> Demonstrations:
    """Rolls out the deterministic `policy_fn(obs, desired_goal) -> action` for `episodes` full
    episodes of `env` and returns them as Demonstrations.

    Episode b starts from `env.reset(jax.random.split(key, episodes)[b])` and ends at the first
    `done` or after `max_steps` (default `env.episode_length`) steps. The rollout is one jitted
    `lax.scan` over steps, vmapped over episodes; `chunk_size` episodes run per call (default
    all; the result does not depend on it) and `progress(done, total)` is called after each.
    `env_name` / `env_kwargs` are stored as the metadata (default: the class name, {}).
    """
    episodes = _positive_int(episodes, "episodes")
    steps = _positive_int(env.episode_length if max_steps is None else max_steps, "max_steps")
    chunk = episodes if chunk_size is None else min(_positive_int(chunk_size, "chunk_size"),
                                                    episodes)
    keys = jax.random.split(key, episodes)
    episode = _episode_fn(env, policy_fn, steps)
    first = jax.eval_shape(env.reset, keys[0])
    action = jax.eval_shape(policy_fn, first.obs, first.desired_goal)
    if getattr(action, "shape", None) != (env.action_size,):
        raise DemoError(f"policy_fn returns {getattr(action, 'shape', type(action).__name__)} "
                        f"for one observation; accepted: policy_fn(obs, desired_goal) -> action "
                        f"of shape ({env.action_size},), the action size of env "
                        f"{type(env).__name__}")
    rollout = jax.jit(jax.vmap(episode))
    parts = []
    for start in range(0, episodes, chunk):
        chunk_keys = keys[start:start + chunk]
        real = chunk_keys.shape[0]
        if real < chunk:  # pad the last chunk with copies so it reuses the compiled program
            chunk_keys = jax.numpy.concatenate([chunk_keys, keys[:chunk - real]])
        out = jax.tree.map(lambda x: np.asarray(x)[:real], rollout(chunk_keys))
        parts.append(out)
        if progress is not None:
            progress(start + real, episodes)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    demos = Demonstrations(
        obs=arrays["obs"], actions=arrays["actions"], rewards=arrays["rewards"],
        lengths=arrays["lengths"], qpos=arrays["qpos"], qvel=arrays["qvel"],
        returns=arrays["returns"], env_name=env_name or type(env).__name__,
        env_kwargs=dict(env_kwargs or {}), source=str(source),
        created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    check_arrays(fields(demos), demos.name)
    return demos


def _episode_fn(env, policy_fn: Callable, steps: int) -> Callable:
    """key -> dict of one episode's padded arrays (see the module docstring)."""
    nq, nv = env_nq_nv(env)

    def physics(state):
        if nq == 0 and nv == 0:
            return jnp.zeros((0,), jnp.float32), jnp.zeros((0,), jnp.float32)
        qpos, qvel = env.physics(state)
        return jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)

    def episode(key):
        first = env.reset(key)

        def step(carry, _):
            state, alive = carry
            qpos, qvel = physics(state)
            action = jnp.asarray(policy_fn(state.obs, state.desired_goal), jnp.float32)
            stepped = env.step(state, action)
            out = {"obs": jnp.asarray(state.obs, jnp.float32), "actions": action,
                   "rewards": jnp.asarray(stepped.reward, jnp.float32), "qpos": qpos,
                   "qvel": qvel}
            out = jax.tree.map(lambda x: jnp.where(alive, x, jnp.zeros_like(x)), out)
            out["alive"] = alive
            # an ended episode stays frozen in its last state (the step's output is discarded)
            state = jax.tree.map(lambda new, old: jnp.where(alive, new, old), stepped, state)
            alive = jnp.logical_and(alive, stepped.done <= 0)
            return (state, alive), out

        (last, _), traj = jax.lax.scan(step, (first, jnp.asarray(True)), None, length=steps)
        length = jnp.sum(traj.pop("alive").astype(jnp.int32))
        final_qpos, final_qvel = physics(last)
        qpos = jnp.concatenate([traj.pop("qpos"), jnp.zeros((1, nq), jnp.float32)])
        qvel = jnp.concatenate([traj.pop("qvel"), jnp.zeros((1, nv), jnp.float32)])
        traj["qpos"] = qpos.at[length].set(final_qpos)
        traj["qvel"] = qvel.at[length].set(final_qvel)
        traj["lengths"] = length
        traj["returns"] = jnp.sum(traj["rewards"])
        return traj

    return episode


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise DemoError(f"{name}={value!r} is invalid; accepted: an integer >= 1")
    return int(value)


def reobserve(demos: Demonstrations, env, env_name: str, env_kwargs: dict | None = None,
              ) -> Demonstrations:
    """The same trajectories with `obs` re-derived in another observation variant of the same
    physics, `env` (built as `envs.make(env_name, **env_kwargs)`): obs[b, t] =
    `env.observe(qpos[b, t], qvel[b, t], actions[b, t-1])`. Actions, rewards, returns, lengths
    and qpos/qvel are kept (rewards stay the recording env's; `source` says so). E.g. a Humanoid
    recording (348-D observations) becomes a Humanoid-NonExploitable file (43-D, + 17 with the
    previous action), about 40% of its size. DemoError when the physics does not match."""
    check_derivable(demos, env)
    b, t = np.nonzero(np.arange(demos.max_length)[None, :] < demos.lengths[:, None])
    derived = derive_observations(demos, env, b, t)
    obs = np.zeros(demos.obs.shape[:2] + (derived.shape[1],), np.float32)
    obs[b, t] = derived
    source = (f"{demos.source}; observations re-derived from {demos.env_description()} "
              f"(rewards are its)")
    return dataclasses.replace(demos, obs=obs, env_name=env_name,
                               env_kwargs=dict(env_kwargs or {}), source=source, path="")


# ================================================================================ info
def info_text(demos: Demonstrations, per_trajectory: bool = False) -> str:
    """What `python -m vdx.demos info` prints: source, trajectories, lengths, returns
    (min/mean/max), observation, action and physical-state sizes."""
    lengths, returns = demos.lengths, demos.returns.astype(np.float64)
    lines = [
        f"file: {demos.name}",
        f"env: {demos.env_description()}",
        f"source: {demos.source or '(not stated)'}",
        f"created: {demos.created} (format version {demos.format_version})",
        f"trajectories: {demos.num_trajectories} (padded to T={demos.max_length} steps, "
        f"{int(lengths.sum())} steps in all)",
        f"lengths: min {int(lengths.min())} mean {lengths.mean():.1f} max {int(lengths.max())}",
        f"returns: min {returns.min():.1f} mean {returns.mean():.1f} max {returns.max():.1f}",
        f"sizes: obs {demos.observation_size}, action {demos.action_size}, qpos {demos.nq}, "
        f"qvel {demos.nv}",
    ]
    if per_trajectory:
        lines.extend(f"  trajectory {b}: length {int(lengths[b])}, return {returns[b]:.1f}"
                     for b in range(demos.num_trajectories))
    return "\n".join(lines)


# ================================================================================ experts
def load_policy(run_dir: str, seed_index: int = 0):
    """(config, env, policy_fn) of a vdx training run: the config of RUN_DIR/config.json, its env
    and the deterministic policy of seed `seed_index` from the latest checkpoint (learner only,
    read-only), as `policy_fn(obs, desired_goal) -> action` (pure, traceable).
    `policy_fn.description` names the run, learner, step and seed. DemoError when RUN_DIR is not
    a run, has no checkpoint, or the seed index is out of range.

    The run's state comes from `vdx.loop.restore_run` (the one way the tools read a run), its
    policy from `train.seed_policy`.
    """
    try:
        config = loop.read_run_config(run_dir)
    except checks.RunError as e:
        raise DemoError(f"--expert {run_dir}: {first_line(e)}") from None
    if isinstance(seed_index, bool) or not 0 <= seed_index < config.num_seeds:
        raise DemoError(f"--seed-index={seed_index} is invalid for {run_dir}; accepted: 0 .. "
                        f"{config.num_seeds - 1} (the run has {config.num_seeds} seeds)")
    try:
        env = checks.make_env(config)
        trainer, state, step = loop.restore_run(run_dir, config, env,
                                                log=lambda m: print(m, file=sys.stderr))
    except checks.RunError as e:
        raise DemoError(f"--expert {run_dir}: {first_line(e)}") from None
    policy = train.seed_policy(trainer, state, seed_index)

    def policy_fn(obs, desired_goal):
        return policy(obs, desired_goal)

    policy_fn.description = (f"vdx run {os.path.abspath(run_dir)} (learner {config.learner}, "
                             f"step {step}, seed index {seed_index})")
    return config, env, policy_fn


# ================================================================================ CLI
def _parser() -> argparse.ArgumentParser:
    parser = console.ArgumentParser(prog="python -m vdx.demos",
                     description="Record and inspect demonstration files (vdx/demos.py).")
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="roll out a trained run's deterministic policy")
    rec.add_argument("--expert", required=True, metavar="RUN_DIR",
                     help="workdir of a vdx.run training run or a vdx.brax_ppo run (its "
                          "latest checkpoint)")
    rec.add_argument("--episodes", required=True, type=int, metavar="N")
    rec.add_argument("--out", required=True, metavar="FILE", help="output .npz")
    rec.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes' resets")
    rec.add_argument("--seed-index", type=int, default=0, help="which seed of the run")
    rec.add_argument("--max-steps", type=int, default=None,
                     help="cut episodes after this many steps (default: the env's limit)")
    rec.add_argument("--chunk-size", type=int, default=None,
                     help="episodes per compiled call (default: all at once)")
    rec.add_argument("--min-return", type=float, default=None,
                     help="keep only episodes with at least this return (error if none)")
    rec.add_argument("--physics", choices=("mjx", "mujoco"), default=None,
                     help="roll out on this physics of the run's env (default: the run's; an "
                          "expert trained with physics=mujoco is recorded on mjx, the physics "
                          "the learners train on, with --physics mjx)")
    rec.add_argument("--env-kwargs", default=None, metavar="JSON",
                     help="env settings over the run's, as a JSON object; null restores a "
                          "setting's default, e.g. '{\"integrator\": null}' records an "
                          "expert trained with integrator=euler on the model's RK4 (the "
                          "observation must stay the policy's)")
    rec.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    reo = sub.add_parser("reobserve", help="re-derive a file's observations in another "
                                           "variant of the same physics (from qpos/qvel)")
    reo.add_argument("file", metavar="FILE")
    reo.add_argument("--env", required=True, metavar="NAME", help="registered env name")
    reo.add_argument("--env-kwargs", default="{}", metavar="JSON",
                     help='its settings as a JSON object, e.g. \'{"previous_action": true}\'')
    reo.add_argument("--out", required=True, metavar="FILE", help="output .npz")
    reo.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    inf = sub.add_parser("info", help="describe a demonstration file")
    inf.add_argument("file", metavar="FILE")
    inf.add_argument("--trajectories", action="store_true",
                     help="also print each trajectory's length and return")
    inf.add_argument("--check-env", action="store_true",
                     help="also build the named env and check the file against it")
    return parser


def _check_out(out: str, force: bool) -> None:
    if not out.endswith(".npz"):
        raise DemoError(f"--out={out!r} is invalid; accepted: a file name ending in .npz")
    if os.path.exists(out) and not force:
        raise DemoError(f"--out={out!r} exists; accepted: a new file, or --force to overwrite it")


def _json_object(flag: str, text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise DemoError(f"{flag}={text!r} is not valid JSON ({e.msg}); "
                        f"accepted: a JSON object of env settings") from None
    if not isinstance(value, dict):
        raise DemoError(f"{flag}={text!r} is invalid; accepted: a JSON object")
    return value


def _reobserve_command(args, log) -> str:
    _check_out(args.out, args.force)
    env_kwargs = _json_object("--env-kwargs", args.env_kwargs)
    demos = load(args.file)
    target = make_named_env(dataclasses.replace(demos, env_name=args.env, env_kwargs=env_kwargs,
                                                path=f"--env {args.env}"))
    converted = reobserve(demos, target, args.env, env_kwargs)
    save(converted, args.out)
    log(f"vdx.demos: wrote {args.out}: {converted.num_trajectories} trajectories, obs "
        f"{demos.observation_size} -> {converted.observation_size} "
        f"({converted.env_description()})")
    return args.out


def _record_command(args, log) -> str:
    if args.episodes < 1:
        raise DemoError(f"--episodes={args.episodes} is invalid; accepted: an integer >= 1")
    for name in ("max_steps", "chunk_size"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise DemoError(f"--{name.replace('_', '-')}={value} is invalid; accepted: an "
                            f"integer >= 1")
    _check_out(args.out, args.force)
    extra_kwargs = (None if args.env_kwargs is None
                    else _json_object("--env-kwargs", args.env_kwargs))
    accepted = ("accepted: the workdir of a `python -m vdx.run` training run or of a "
                "`python -m vdx.brax_ppo train` run")
    if not os.path.isdir(args.expert):
        raise DemoError(f"--expert {args.expert}: no such directory; {accepted}")
    is_brax = brax_ppo.is_run(args.expert)
    if not is_brax and not os.path.isfile(os.path.join(args.expert, log_lib.CONFIG_FILE)):
        raise DemoError(f"--expert {args.expert}: not a run directory (no "
                        f"{log_lib.CONFIG_FILE} or {brax_ppo.RUN_FILE}); {accepted}")
    t0 = time.time()
    log(f"vdx.demos: loading the policy of {args.expert}")
    if is_brax:
        if args.seed_index != 0:
            raise DemoError(f"--seed-index={args.seed_index} is invalid for the brax PPO run "
                            f"{args.expert}; accepted: 0 (it has one policy)")
        try:
            env_name, env_kwargs, env, policy_fn = brax_ppo.load_policy(args.expert)
        except ValueError as e:
            raise DemoError(f"--expert {args.expert}: {first_line(e)}") from None
    else:
        config, env, policy_fn = load_policy(args.expert, args.seed_index)
        env_name, env_kwargs = config.env_name, dict(config.env_kwargs)
    overrides, flags = {}, []  # flags: what the error lines name
    if args.physics is not None:
        if not hasattr(env, "physics_backend"):
            raise DemoError(f"--physics {args.physics}: env {env_name} has no physics setting; "
                            f"accepted: a run of a MuJoCo locomotion env")
        if env.physics_backend != args.physics:  # (mjx is the default: the file names none)
            overrides["physics"] = None if args.physics == "mjx" else args.physics
        flags.append(f"--physics {args.physics}")
    if extra_kwargs is not None:
        overrides.update(extra_kwargs)
        flags.append(f"--env-kwargs {args.env_kwargs}")
    flag = " with ".join(flags)
    if overrides:  # the policy recorded in another variant of its env
        env_kwargs = {k: v for k, v in {**env_kwargs, **overrides}.items() if v is not None}
        try:
            target = envs.make(env_name, **env_kwargs)
        except (TypeError, ValueError) as e:
            raise DemoError(f"{flag}: {first_line(e)}") from None
        if (target.observation_size, target.action_size) != (env.observation_size,
                                                             env.action_size):
            raise DemoError(f"{flag}: {env_name} {env_kwargs} observes {target.observation_size}"
                            f"-D and acts {target.action_size}-D, the policy "
                            f"{env.observation_size}-D and {env.action_size}-D; accepted: "
                            f"settings that keep the observation and action")
        env = target
    log(f"vdx.demos: {policy_fn.description}; env {env_name} {env_kwargs or ''}")
    steps = args.max_steps or env.episode_length
    log(f"vdx.demos: recording {args.episodes} episodes of up to {steps} steps "
        f"(compiling first)")
    demos = record(env, policy_fn, args.episodes, jax.random.key(args.seed),
                   env_name=env_name, env_kwargs=env_kwargs,
                   source=f"{policy_fn.description}; reset seed {args.seed}",
                   max_steps=args.max_steps, chunk_size=args.chunk_size,
                   progress=lambda done, total: log(f"vdx.demos: {done}/{total} episodes "
                                                    f"({time.time() - t0:.1f} s)"))
    if args.min_return is not None:
        recorded = demos.num_trajectories
        demos = filter_returns(demos, args.min_return)
        log(f"vdx.demos: {demos.num_trajectories}/{recorded} episodes have return >= "
            f"{args.min_return:g}")
    save(demos, args.out)
    r = demos.returns
    log(f"vdx.demos: wrote {args.out}: {demos.num_trajectories} trajectories, lengths "
        f"{int(demos.lengths.min())}-{int(demos.lengths.max())}, returns min {r.min():.1f} "
        f"mean {r.mean():.1f} max {r.max():.1f} ({time.time() - t0:.1f} s)")
    return args.out


def main(argv: list[str] | None = None) -> int:
    """The command line (without the program name); returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else list(argv))

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    try:
        if args.command == "record":
            print(_record_command(args, log))
        elif args.command == "reobserve":
            print(_reobserve_command(args, log))
        else:
            demos = load(args.file, check_env=args.check_env)
            print(info_text(demos, per_trajectory=args.trajectories))
            if args.check_env:
                print(f"check-env: passed: env {demos.env_description()} takes the file (action and "
                      f"qpos/qvel sizes, stored observations = its observe(qpos, qvel, "
                      f"previous action))")
    except DemoError as e:
        print(f"vdx.demos: error: {' '.join(str(e).split())}", file=sys.stderr, flush=True)
        return loop.EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
