"""The one environment API of vdx: pure `reset(key) -> State`, `step(State, action) -> State`.

Every env in `envs/` (cliff walk, point mass, MJX Fetch, MJX locomotion) subclasses `Env` and
returns the same strongly typed `State`, so one compiled `train_step` serves all of them:

- `obs` is the observation *without* the goal; learners feed `concat(desired_goal, obs)`
  (the authors' layout, reference protocol) to their networks.
- `achieved_goal` / `desired_goal` are the goal-space vectors (size `goal_size`; 0 for envs
  without goals, such as locomotion).
- `reward`, `done`, `terminated`, `success` describe the step that produced this state.
  `done` = the episode ended (time limit or termination); `terminated` = it ended in a state
  with no future (do not bootstrap). A time-limit end is `done=1, terminated=0`.
- `next_obs` / `next_achieved_goal` are the true observation reached by the last step. Without an
  automatic reset they equal `obs` / `achieved_goal`; `step_with_auto_reset` replaces `obs`
  (and goals) by a fresh episode's first ones but keeps these, so a replay buffer stores the true
  last observation of an episode, never the observation after the reset.

All float fields are float32 and all integer fields int32 (strong types: a jitted function fed
its own output must not compile twice, see ../shared/docs/env-notes.md).
"""

from __future__ import annotations

import abc
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class State:
    data: Any  # env-internal state (grid position, mjx.Data, ...)
    obs: jax.Array  # (observation_size,) float32, no goal
    achieved_goal: jax.Array  # (goal_size,) float32
    desired_goal: jax.Array  # (goal_size,) float32
    reward: jax.Array  # () float32, reward of the step that led here
    done: jax.Array  # () float32, 1.0 if that step ended the episode
    terminated: jax.Array  # () float32, 1.0 if it ended with no future (no bootstrap)
    success: jax.Array  # () float32, is_success(achieved_goal, desired_goal) after that step
    step_count: jax.Array  # () int32, steps taken in the current episode
    key: jax.Array  # PRNG key for stochastic dynamics and the next automatic reset
    next_obs: jax.Array  # (observation_size,) true observation reached by the last step
    next_achieved_goal: jax.Array  # (goal_size,) true achieved goal reached by the last step


def make_state(data, obs, achieved_goal, desired_goal, key, reward=0.0, done=0.0,
               terminated=0.0, success=0.0, step_count=0) -> State:
    """Builds a strongly typed State; `next_*` start equal to the current observation."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    obs, achieved_goal = f32(obs), f32(achieved_goal)
    return State(data=data, obs=obs, achieved_goal=achieved_goal, desired_goal=f32(desired_goal),
                 reward=f32(reward), done=f32(done), terminated=f32(terminated),
                 success=f32(success), step_count=jnp.asarray(step_count, jnp.int32), key=key,
                 next_obs=obs, next_achieved_goal=achieved_goal)


class Env(abc.ABC):
    """Base class: subclasses implement `reset`, `step`, `compute_reward`, `is_success`.

    `step` does not reset; it sets `done=1` once `step_count` reaches `episode_length`.
    Subclasses are immutable after `__init__` (their settings are closed over by jit).
    """

    episode_length: int = 50

    @abc.abstractmethod
    def reset(self, key: jax.Array) -> State: ...

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State: ...

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """Reward for reaching `achieved_goal` when `desired_goal` is asked (batched over leading
        axes); used by HER to recompute relabelled rewards. Default: -1 unless successful."""
        return self.is_success(achieved_goal, desired_goal) - 1.0

    def is_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """1.0 where the goal counts as reached (batched over leading axes)."""
        raise NotImplementedError(f"{type(self).__name__} has no goals")

    def density_target(self, goal: jax.Array, obs: jax.Array) -> jax.Array:
        """The quantity whose discounted future density UVD models, for `goal` (an achieved goal
        when training the flow, the desired goal when evaluating the critic's lower bound) seen
        from observation `obs` (the flow's context state). Default: the goal itself. Fetch
        overrides it with the object's planar displacement `goal_xy - object_xy(obs)`, as the
        authors did (reference protocol)."""
        del obs
        return goal

    def select(self, condition: jax.Array, on_true: State, on_false: State) -> State:
        """`on_true` where `condition` (a scalar), else `on_false`, leaf by leaf: the auto-reset's
        choice of the fresh state where an episode ended (`step_with_auto_reset`). An env whose
        state holds arrays that must not be chosen so overrides it (locomotion's
        physics="warp")."""
        return jax.tree.map(lambda new, old: jnp.where(condition, new, old), on_true, on_false)

    @property
    def action_size(self) -> int:
        raise NotImplementedError

    @property
    def action_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), each (action_size,) float32: the actions `step` accepts (gymnasium's
        action space). Default [-1, 1]; the locomotion envs give their actuators' ctrlrange."""
        ones = np.ones(self.action_size, np.float32)
        return -ones, ones

    @property
    def observation_size(self) -> int:
        return self._shapes().obs.shape[-1]

    @property
    def goal_size(self) -> int:
        return self._shapes().desired_goal.shape[-1]

    @property
    def density_target_size(self) -> int:
        s = self._shapes()
        return jax.eval_shape(self.density_target, s.desired_goal, s.obs).shape[-1]

    def _shapes(self) -> State:
        return jax.eval_shape(self.reset, jax.random.key(0))

    def exact_evaluation(self, policy: Callable[[jax.Array, jax.Array], jax.Array]) -> dict:
        """Metrics computed exactly (not sampled) from the deterministic `policy(obs, goal) ->
        action`, traceable inside the compiled evaluation; the cliff walk's solver uses it.
        Default: none."""
        del policy
        return {}

    def render(self, state: State) -> Any:
        """An RGB frame (H, W, 3) uint8 of one (unbatched) state; optional per env."""
        raise NotImplementedError(f"{type(self).__name__} cannot render")


def scale_action(env: Env, action: jax.Array) -> jax.Array:
    """The action `env.step` is given for a learner's `action` in [-1, 1]^action_size (clipped
    there first), mapped affinely onto `env.action_range`: (high + low) / 2 + (high - low) / 2 *
    a, as gymnasium's RescaleAction does and Fujimoto et al.'s TD3 (max_action * tanh). It is
    exactly the identity on envs whose range is [-1, 1]; Humanoid's is [-0.4, 0.4]."""
    low, high = env.action_range
    center, half = (high + low) / 2, (high - low) / 2  # numpy: exact 0 and 1 for [-1, 1]
    return jnp.asarray(center + half * jnp.clip(action, -1.0, 1.0), jnp.float32)


def step_with_auto_reset(env: Env, state: State, action: jax.Array) -> State:
    """`env.step`, then, where the episode ended, a full `env.reset` with a fresh key.

    A full reset (not brax's restore-the-first-state) so each episode draws a new goal. The
    returned state keeps the finished step's reward, done, terminated, success, next_obs and
    next_achieved_goal, so the transition recorded from it is the true last one.
    """
    stepped = env.step(state, action)
    key, reset_key = jax.random.split(stepped.key)
    fresh = env.reset(reset_key)
    ended = stepped.done > 0
    started = env.select(ended, fresh, stepped)
    return started.replace(reward=stepped.reward, done=stepped.done,
                           terminated=stepped.terminated, success=stepped.success,
                           next_obs=stepped.next_obs,
                           next_achieved_goal=stepped.next_achieved_goal, key=key)


_REGISTRY: dict[str, Callable[..., Env]] = {}


def register(name: str, factory: Callable[..., Env]) -> None:
    """Registers an env constructor under `name` (called at import of its module)."""
    _REGISTRY[name] = factory


def names() -> list[str]:
    """All registered env names."""
    _import_all()
    return sorted(_REGISTRY)


def make(name: str, **kwargs) -> Env:
    """Builds the env `name` with keyword overrides of its settings; unknown names fail with the
    list of accepted ones."""
    _import_all()
    if name not in _REGISTRY:
        raise ValueError(f"env_name={name!r} is not an env; accepted: {', '.join(names())}")
    return _REGISTRY[name](**kwargs)


def _import_all() -> None:
    import importlib
    for module in ("envs.cliffwalk", "envs.pointmass", "envs.fetch", "envs.locomotion"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:  # a room not built yet
            if e.name != module:
                raise


def offscreen_renderer(owner: str, model, renderer, width: int, height: int):
    """`renderer` if it draws `width` x `height` already, else a new `mujoco.Renderer` of `model`
    (its offscreen buffer grown to fit); a RuntimeError naming `owner` (the env class) and the
    fix where this machine can create no OpenGL context."""
    if renderer is not None and (renderer.width, renderer.height) == (width, height):
        return renderer
    import mujoco  # (imported only where an env renders)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # no GL context on this machine
        raise RuntimeError(
            f"{owner}.render needs an OpenGL context, which this machine could not create "
            f"({type(e).__name__}: {e}); on a headless machine set MUJOCO_GL=egl (GPU) or "
            "MUJOCO_GL=osmesa (CPU) before importing mujoco.") from e
