"""Scripted demonstration files shipped in demos/ (not experts): the point-mass path of the CPU
imitation task, and short recordings for the locomotion VDI configs' smoke variants.

    JAX_PLATFORMS=cpu python demos/record_scripted.py [pointmass] [halfcheetah] [humanoid]

Each file is written by `vdx.demos.record` + `vdx.demofile.save` from a deterministic
state-feedback policy; `source` says so. The real HalfCheetah / Humanoid demonstrations come from trained experts
(`python -m vdx.demos record --expert RUN_DIR ...`).
"""
from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import envs  # noqa: E402
from vdx import demofile as F  # noqa: E402
from vdx import demos as D  # noqa: E402
from vdx import presets  # noqa: E402


def pointmass_path_policy(obs, goal):
    """Right at full speed, holding y = 0, into the wall at x = 1, and pressing on there."""
    del goal
    return jnp.array([1.0, jnp.clip(-10.0 * obs[1], -1.0, 1.0)], jnp.float32)


def feedback_policy(action_size: int, observation_size: int, scale: float):
    """a = scale * tanh(W obs) with a fixed random W (a smooth deterministic gait-ish motion)."""
    w = jax.random.normal(jax.random.key(7), (action_size, observation_size)) / observation_size
    return lambda obs, goal: (scale * jnp.tanh(w @ obs + 0.5)).astype(jnp.float32)


FILES = {
    "pointmass": ("PointMass", presets.POINTMASS_PATH_ENV, "pointmass_path.npz", None),
    "halfcheetah": ("HalfCheetah-NonExploitable", {}, "halfcheetah_nonexploitable_smoke.npz", 200),
    "humanoid": ("Humanoid-NonExploitable", {}, "humanoid_nonexploitable_smoke.npz", 200),
}


def record(name: str) -> F.Demonstrations:
    env_name, kwargs, _, steps = FILES[name]
    env = envs.make(env_name, **kwargs)
    policy = (pointmass_path_policy if name == "pointmass" else
              feedback_policy(env.action_size, env.observation_size, 0.3))
    return D.record(env, policy, 1, jax.random.key(0), env_name=env_name,
                    env_kwargs={k: list(v) if isinstance(v, tuple) else v
                                for k, v in kwargs.items()},
                    source=f"scripted policy demos/record_scripted.py:{name} (not an expert)",
                    max_steps=steps)


def main(names):
    for name in names or FILES:
        out = os.path.join(HERE, FILES[name][2])
        demos = record(name)
        F.save(demos, out)
        print(f"wrote {out}: {demos.num_trajectories} trajectory, {int(demos.lengths[0])} steps")


if __name__ == "__main__":
    main(sys.argv[1:])
