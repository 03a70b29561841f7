"""A point mass in the plane: a small continuous goal-reaching env for fast learner tests.

Position in [-1, 1]^2 (clipped); an action in [-1, 1]^2 (clipped) moves it by `action *
max_step`. Start and goal are uniform in the box, the goal redrawn while it lies within
`distance_threshold` of the start. obs = achieved_goal = position; success = distance to the goal
< `distance_threshold`; reward -1 / 0; no termination, `episode_length` steps per episode. The
farthest goal (the box diagonal, 2.83) takes 20 steps at full diagonal speed (0.141 a step).

`goals=False` makes it goal-less (goal_size 0, reward 0, success 0): the small imitation task of
the `vdi` / `bc` learners, whose only signal is demonstrated states. `start=(x, y)` starts every
episode there (plus uniform noise of +-`start_noise` per coordinate) instead of uniformly in the box.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.core import Env, State, make_state, register


class PointMass(Env):
    """`data` is the position (2,) float32."""

    def __init__(self, max_step: float = 0.1, distance_threshold: float = 0.1,
                 episode_length: int = 50, goals: bool = True, start=None,
                 start_noise: float = 0.0):
        self.max_step = float(max_step)
        self.distance_threshold = float(distance_threshold)
        self.episode_length = int(episode_length)
        self.goals = bool(goals)
        if start is not None:
            start = tuple(float(v) for v in start)
            if len(start) != 2:
                raise ValueError(f"start={start!r}; accepted: None or a pair (x, y)")
        self.start = start
        self.start_noise = float(start_noise)

    @property
    def action_size(self) -> int:
        return 2

    def reset(self, key: jax.Array) -> State:
        key, start_key, goal_key = jax.random.split(key, 3)
        if self.start is None:
            pos = jax.random.uniform(start_key, (2,), jnp.float32, -1.0, 1.0)
        else:
            noise = jax.random.uniform(start_key, (2,), jnp.float32, -1.0, 1.0)
            pos = jnp.clip(jnp.asarray(self.start, jnp.float32) + self.start_noise * noise,
                           -1.0, 1.0)
        if not self.goals:
            none = jnp.zeros((0,), jnp.float32)
            return make_state(pos, pos, none, none, key)

        def too_close(carry):
            _, goal = carry
            return jnp.linalg.norm(goal - pos) < self.distance_threshold

        def redraw(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, jax.random.uniform(sub, (2,), jnp.float32, -1.0, 1.0)

        _, goal = jax.lax.while_loop(too_close, redraw, redraw((goal_key, pos)))
        return make_state(pos, pos, pos, goal, key)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        pos = jnp.clip(state.data + self.max_step * action, -1.0, 1.0).astype(jnp.float32)
        step_count = state.step_count + 1
        done = (step_count >= self.episode_length).astype(jnp.float32)
        if not self.goals:
            return make_state(pos, pos, state.achieved_goal, state.desired_goal, state.key,
                              done=done, step_count=step_count)
        return make_state(pos, pos, pos, state.desired_goal, state.key,
                          reward=self.compute_reward(pos, state.desired_goal), done=done,
                          success=self.is_success(pos, state.desired_goal),
                          step_count=step_count)

    def is_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(desired_goal), axis=-1)
        return (d < self.distance_threshold).astype(jnp.float32)

    def density_target(self, goal: jax.Array, obs: jax.Array) -> jax.Array:
        """The goal's displacement from the current position, `goal - obs` (translation
        invariant, as the authors' Fetch target `goal_xy - object_xy`)."""
        return goal - obs if self.goals else goal


register("PointMass", PointMass)
