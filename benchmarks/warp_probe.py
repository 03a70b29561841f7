"""MuJoCo Warp (`physics="warp"`, MJX's `impl="warp"`) against MJX's JAX physics on a vdx
locomotion env (issue 24, item 1): the env's rollout pattern (vmapped reset, then a scan of
vmapped `step_with_auto_reset`) on both backends from the same keys and actions. Prints, per
env, the time of each rollout and the largest observation and reward differences from the JAX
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
    """(observations, rewards), time-major, of a vmapped reset and a scan of vmapped
    `step_with_auto_reset`."""
    def run(keys, actions):
        state = jax.vmap(env.reset)(keys)

        def body(state, action):
            state = jax.vmap(lambda s, a: core.step_with_auto_reset(env, s, a))(state, action)
            return state, (state.obs, state.reward)
        return jax.lax.scan(body, state, actions)[1]
    out = jax.jit(run)(keys, actions)
    jax.block_until_ready(out)
    return out


def probe(name: str, num_envs: int, steps: int, episode_length: int) -> None:
    reference = envs.make(name, episode_length=episode_length)
    keys = jax.random.split(jax.random.key(0), num_envs)
    actions = jax.random.uniform(jax.random.key(1), (steps, num_envs, reference.action_size),
                                 minval=-1.0, maxval=1.0)
    t0 = time.time()
    obs, rew = rollout(reference, keys, actions)
    print(f"{name}: physics mjx: {steps} steps x {num_envs} envs in {time.time() - t0:.1f} s "
          f"(compile included)")
    for label in ("", ", the plain select"):
        env = envs.make(name, episode_length=episode_length, physics="warp")
        if label:  # the base class's leaf-by-leaf select instead of the env's
            env.select = functools.partial(core.Env.select, env)
        t0 = time.time()
        try:
            w_obs, w_rew = rollout(env, keys, actions)
        except Exception as e:  # noqa: BLE001 - the probe reports what fails
            print(f"{name}: physics warp{label}: {type(e).__name__}: "
                  f"{' '.join(str(e).split())[:160]}")
            continue
        print(f"{name}: physics warp{label}: ran in {time.time() - t0:.1f} s; max |d obs| "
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
