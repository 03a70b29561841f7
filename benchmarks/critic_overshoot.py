"""Issue 23's collapse mechanism, measured without the trainer: how far the Fetch preset's first
critic updates throw its `50 tanh` head (benchmarks/RESULTS.md, "Critic collapse ... the first
RMSprop step").

The data are FetchPush transitions under uniform random actions (the 1k warm-up steps), relabelled
as the authors' HER does (p = 0.75, a future achieved goal of the same episode, reward
`future_achieved`); the critic is trained alone, as in the preset's first 10k updates (the actor
burns in, fixed at its init): y = r + gamma min_i Q'_i(s', mu'(s')), the preset's critic
(500-500 leaky ReLU, torch RMSprop, Polyak 0.01 every second update) for each network init and
learning rate, 8 seeds vmapped. Per seed: the mean |pre-activation| of the head after its first
update, the fraction of Q values whose pre-activation reached 8 (float32 tanh's gradient there is
exactly 0), and the saturated fraction (|pre-activation| > 3) after the last update.

    python benchmarks/critic_overshoot.py --updates 60 --out benchmarks/results/critic_overshoot_cpu.json
"""

from __future__ import annotations

import argparse
import json
import types

import jax
import jax.numpy as jnp
import numpy as np

import envs
from vdx import presets
from vdx.agents import her, td3

DEAD_PREACTIVATION = 8.0  # float32 tanh rounds to +-1 here: its gradient is exactly 0


def random_action_transitions(num_envs: int, steps: int):
    """(obs, desired goal, action, next obs, next achieved goal), each (steps, num_envs, ...)."""
    env = envs.make("FetchPush")

    def run(key):
        reset_key, action_key = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))
        actions = jax.random.uniform(action_key, (steps, num_envs, env.action_size), minval=-1,
                                     maxval=1)

        def body(s, a):
            n = jax.vmap(env.step)(s, a)
            return n, (s.obs, s.desired_goal, a, n.obs, n.achieved_goal)

        return jax.lax.scan(body, states, actions)[1]

    return env, jax.jit(run)(jax.random.key(0))


def her_batch(env, data, key, size: int):
    """A critic batch (state, action, next state, reward) relabelled as the authors' HER."""
    obs, goal, action, next_obs, next_achieved = data
    steps, num_envs = obs.shape[:2]
    kt, ke, kj, kr = jax.random.split(key, 4)
    t = jax.random.randint(kt, (size,), 0, steps)
    e = jax.random.randint(ke, (size,), 0, num_envs)
    future = next_achieved[t + jax.random.randint(kj, (size,), 0, steps - t), e]
    g = her.relabel(kr, goal[t, e], future, 0.75)
    reward = her.relabelled_reward(env, "future_achieved", next_achieved[t, e], future, g)
    return (td3.goal_state(obs[t, e], g), action[t, e], td3.goal_state(next_obs[t, e], g), reward)


def critic_alone(env, data, network_init: str, lr: float, seed: jax.Array, updates: int):
    """Per update: the head's mean |pre-activation|, the fraction at or beyond 8, saturation."""
    c = presets.fetch("push", "her")
    c.network_init, c.actor_lr, c.critic_lr = network_init, lr, lr
    ac = td3.make_actor_critic(c, types.SimpleNamespace(action_size=env.action_size))
    state_size = data[0].shape[-1] + data[1].shape[-1]
    params = td3.init(ac, jax.random.fold_in(jax.random.key(1), seed), state_size,
                      env.action_size, lr, lr)

    def body(p, x):
        key, index = x
        s, a, s2, r = her_batch(env, data, key, c.batch_size)
        next_q = ac.q_values(p.target_critic, s2, jnp.clip(ac.policy(p.target_actor, s2), -1, 1))
        p, metrics = td3.update(ac, p, s, a, r + c.gamma * jnp.min(next_q, axis=0), index,
                                jnp.bool_(False))
        q = ac.q_values(p.critic, s, a) / ac.critic.output_scale
        pre = jnp.abs(jnp.arctanh(jnp.clip(q, -1 + 1e-7, 1 - 1e-7)))
        return p, (jnp.mean(pre), jnp.mean(pre >= DEAD_PREACTIVATION),
                   metrics["critic_saturation"])

    keys = jax.random.split(jax.random.fold_in(jax.random.key(2), seed), updates)
    return jax.lax.scan(body, params, (keys, jnp.arange(updates)))[1]


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--inits", nargs="+", default=["flax", "torch"])
    parser.add_argument("--lrs", type=float, nargs="+", default=[8e-4, 2e-4])
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    env, data = random_action_transitions(num_envs=64, steps=50)
    rows = []
    for init in args.inits:
        for lr in args.lrs:
            run = jax.jit(jax.vmap(lambda s: critic_alone(env, data, init, lr, s, args.updates)))
            pre, dead, saturated = map(np.asarray, run(jnp.arange(args.seeds)))
            row = {"network_init": init, "lr": lr, "updates": args.updates,
                   "preactivation_after_update_1": np.round(pre[:, 0].astype(float), 2).tolist(),
                   "dead_fraction_max": np.round(dead.max(axis=1).astype(float), 3).tolist(),
                   "saturated_final": np.round(saturated[:, -1].astype(float), 3).tolist()}
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
