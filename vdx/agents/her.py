"""Hindsight experience replay (Andrychowicz et al., 2017) as a goal relabelling of critic batches.

"future" strategy: with probability p (default 0.8; the authors' her_k = 4 gives 0.8) the desired
goal of a sampled transition t is replaced by an achieved goal drawn uniformly from the rest of
the same episode (offsets j in [0, T), j = 0 being the goal achieved right after t). "final": by
the last achieved goal of the episode stored so far. The reward is recomputed by the env's own
reward function r = env.compute_reward(achieved_goal_{t+1}, relabelled goal). The paper's
section 3.1 explains why this is biased in stochastic domains (hindsight bias).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

STRATEGIES = ("future", "final")


def relabel(key: jax.Array, desired_goal: jax.Array, future_achieved_goal: jax.Array,
            probability: jax.Array) -> jax.Array:
    """Each row's goal replaced by `future_achieved_goal` with probability `probability`."""
    replace = jax.random.uniform(key, desired_goal.shape[:-1]) < probability
    return jnp.where(replace[..., None], future_achieved_goal, desired_goal)
