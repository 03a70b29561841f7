"""MuJoCo Warp (`physics="warp"`, MJX's `impl="warp"`) against MJX's JAX physics on a vdx
locomotion env (issue 24, item 1): the env's rollout pattern (vmapped reset, then a scan of
vmapped `step_with_auto_reset`) on both backends from the same keys and actions. Prints, per
env, the phases of each rollout (lower, XLA's compile, the first run, where Warp compiles its
kernels, and a second run) and the largest observation and reward differences from the JAX
physics, and what the auto-reset's plain leaf-by-leaf select (`envs.core.Env.select`, which the
warp env overrides) does on Warp's states.

Needs `warp-lang` beside mujoco-mjx (4.2.0 carries mujoco_warp itself, `pip install -e
'.[warp]'`); runs on a CPU (Warp compiles its kernels for the CPU, slowly) or a GPU:

    JAX_PLATFORMS=cpu python benchmarks/warp_probe.py --env HalfCheetah-NonExploitable \
        --envs 3 --steps 20
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import numpy as np

import envs
from envs import core


def rollout(env, keys, actions):
    """((observations, rewards), time-major, of a vmapped reset and a scan of vmapped
    `step_with_auto_reset`; the seconds of its phases, "lower", "compile" (XLA's), "first run"
    and "second run"). On warp the first run includes compiling Warp's kernels (cached in
    WARP_CACHE_PATH or Warp's default directory, so a later process loads them)."""
    def run(keys, actions):
        state = jax.vmap(env.reset)(keys)

        def body(state, action):
            state = jax.vmap(lambda s, a: core.step_with_auto_reset(env, s, a))(state, action)
            return state, (state.obs, state.reward)
        return jax.lax.scan(body, state, actions)[1]
    seconds, start = {}, time.perf_counter()

    def phase(label, value):
        nonlocal start
        jax.block_until_ready(value)
        seconds[label], start = time.perf_counter() - start, time.perf_counter()
        return value
    compiled = phase("compile", phase("lower", jax.jit(run).lower(keys, actions)).compile())
    out = phase("first run", compiled(keys, actions))
    phase("second run", compiled(keys, actions))
    return out, seconds


def phases(seconds) -> str:
    return ", ".join(f"{label} {s:.1f} s" for label, s in seconds.items())


def probe(name: str, num_envs: int, steps: int, episode_length: int) -> None:
    reference = envs.make(name, episode_length=episode_length)
    keys = jax.random.split(jax.random.key(0), num_envs)
    actions = jax.random.uniform(jax.random.key(1), (steps, num_envs, reference.action_size),
                                 minval=-1.0, maxval=1.0)
    (obs, rew), seconds = rollout(reference, keys, actions)
    print(f"{name}: physics mjx: {steps} steps x {num_envs} envs: {phases(seconds)}")
    for label in ("", ", the plain select"):
        env = envs.make(name, episode_length=episode_length, physics="warp")
        if label:  # the base class's leaf-by-leaf select instead of the env's
            env.select = functools.partial(core.Env.select, env)
        try:
            (w_obs, w_rew), seconds = rollout(env, keys, actions)
        except Exception as e:  # noqa: BLE001 - the probe reports what fails
            print(f"{name}: physics warp{label}: {type(e).__name__}: "
                  f"{' '.join(str(e).split())[:160]}")
            continue
        print(f"{name}: physics warp{label}: {phases(seconds)}; max |d obs| "
              f"{float(np.max(np.abs(w_obs - obs))):.2e}, max |d reward| "
              f"{float(np.max(np.abs(w_rew - rew))):.2e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", action="append", required=True)
    parser.add_argument("--envs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--episode-length", type=int, default=8,
                        help="short episodes, so that the rollout crosses auto-resets")
    args = parser.parse_args()
    for name in args.env:
        probe(name, args.envs, args.steps, args.episode_length)


if __name__ == "__main__":
    main()
