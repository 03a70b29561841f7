"""OpenAI's Fetch tasks (gymnasium-robotics FetchReach/Push/Slide-v4) on MuJoCo MJX.

The model (`envs/assets/fetch_{reach,push,slide}.xml`) drops the 7-DoF arm: the gripper link, with
Fetch's mass and its fixed orientation, moves on three slide joints and is welded to the mocap body
with Fetch's weld, exactly the way gymnasium's Fetch drives its end effector. Fingers are fixed
(every task here blocks the gripper). See the XML headers and ../shared/docs/env-notes.md.

Semantics follow gymnasium-robotics' `fetch_env.py` and task files:

- action in [-1, 1]^4 (clipped); each step the mocap is put on the gripper link's current position
  and offset by `0.05 * a[:3]` (then clamped to the task's `workspace` box, which stands in for the
  arm's reach); `a[3]` (the gripper) is ignored: the gripper is blocked. Then `substeps` physics
  steps of `control_dt / substeps` seconds (20 x 2 ms by default).
- observation (25-D; Reach 10-D), dt = control_dt = 0.04:
  grip_pos (3), object_pos (3), object_pos - grip_pos (3), finger qpos (2, always 0: blocked),
  object rotation as gymnasium's `mat2euler` (3), (v_object - v_grip) * dt (3),
  w_object * dt (3, world frame), v_grip * dt (3), finger qvel * dt (2, always 0).
  Reach: grip_pos, finger qpos, v_grip * dt, finger qvel * dt. The goal is not part of `obs`.
- achieved_goal: object position (Reach: grip position); desired_goal sampled at reset as
  `initial_gripper_xpos + U(-target_range, target_range)^3 + target_offset`, z set to the object's
  resting height for Push and Slide (goals on the table).
- object start: `initial_gripper_xpos[:2] + U(-obj_range, obj_range)^2`, redrawn while within
  0.1 m of the gripper; the whole reset is redrawn while the goal is already achieved (HER paper,
  the authors' practice).
- reward `-(d > distance_threshold)`, success `d < distance_threshold`; never terminates;
  `done` once `episode_length` (50) steps are taken. `step` never resets
  (`envs.core.step_with_auto_reset` does).

Redraws use a fixed number of candidates (first valid one is taken) instead of a `while_loop`, so a
reset costs the same every time inside a compiled, vmapped train step; the candidate counts make
the chance that all fail below 1e-12.
"""

from __future__ import annotations

import functools
import math
import os
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.core import Env, State, make_state, offscreen_renderer

ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets")

# Grip site below the gripper link's origin (site pos 0.02 along the link's x, which points down).
_GRIP_OFFSET = np.array([0.0, 0.0, -0.02], np.float32)

# gymnasium's DEFAULT_CAMERA_CONFIG for Fetch.
_CAMERA = dict(distance=2.5, azimuth=132.0, elevation=-14.0, lookat=(1.3, 0.75, 0.55))


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix (..., 3, 3) of a unit quaternion (..., 4) in MuJoCo's (w, x, y, z) order."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def mat2euler(mat: jax.Array) -> jax.Array:
    """gymnasium_robotics.utils.rotations.mat2euler in JAX (same branches and signs)."""
    cy = jnp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    cond = cy > 4 * np.finfo(np.float32).eps
    ez = jnp.where(cond, -jnp.arctan2(mat[..., 0, 1], mat[..., 0, 0]),
                   -jnp.arctan2(-mat[..., 1, 0], mat[..., 1, 1]))
    ey = -jnp.arctan2(-mat[..., 0, 2], cy)
    ex = jnp.where(cond, -jnp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return jnp.stack([ex, ey, ez], -1)


def _first_valid(valid: jax.Array, values: jax.Array) -> jax.Array:
    """values[i] for the first i with valid[i] (the last one if none is)."""
    idx = jnp.where(valid.any(), jnp.argmax(valid), valid.shape[0] - 1)
    return values[idx]


# The authors' SlideNormalizer (their paper_experiments/experiments/hindsight/fetch.py:41-61,
# applied on FetchSlide-v1 with and without action noise, for every learner; "slightly improves
# performance (~0.1)"): positions shifted by -(0.75, 0.5, 0.45) and scaled by (1/1.25, 1/0.5,
# 1/0.45) (gripper and object position; the relative position scaled only), rotations by 1/pi,
# linear velocities (object, gripper; already * dt) by 1/0.08, finger velocities by 1/0.025;
# finger positions and angular velocities unchanged. Goals: the position transform. vdx stores
# raw values and applies it where networks read observations and goals (vdx/agents/td3.py), so
# rewards and success stay in world coordinates as the authors' denormalised compute_reward.
SLIDE_POSITION_SHIFT = (-0.75, -0.5, -0.45)
SLIDE_POSITION_SCALE = (1 / 1.25, 1 / 0.5, 1 / 0.45)
SLIDE_OBSERVATION_SCALE = (SLIDE_POSITION_SCALE * 3 + (1.0, 1.0) + (1 / math.pi,) * 3
                           + (1 / 0.08,) * 3 + (1.0,) * 3 + (1 / 0.08,) * 3 + (1 / 0.025,) * 2)


def slide_normalize(obs: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(obs, goal) of a Fetch object task (25-D obs, 3-D goal) in the authors' Slide
    coordinates; leading batch axes allowed."""
    shift = jnp.asarray(SLIDE_POSITION_SHIFT * 2 + (0.0,) * 19, jnp.float32)
    obs = (obs + shift) * jnp.asarray(SLIDE_OBSERVATION_SCALE, jnp.float32)
    goal = ((goal + jnp.asarray(SLIDE_POSITION_SHIFT, jnp.float32))
            * jnp.asarray(SLIDE_POSITION_SCALE, jnp.float32))
    return obs, goal


class FetchEnv(Env):
    """One Fetch task on MJX. Subclasses (`FetchReach`, `FetchPush`, `FetchSlide`) fix the task.

    `State.data` is the `mjx.Data`. The settings are closed over by jit (the env is immutable).
    """

    # Task constants (gymnasium-robotics), set by subclasses.
    xml: str
    has_object: bool
    initial_gripper_xpos: tuple[float, float, float]  # grip site after gymnasium's setup steps
    height_offset: float  # object's resting height (goal z for Push and Slide)
    obj_range: float
    target_range: float
    target_offset: tuple[float, float, float]
    default_workspace: tuple[tuple[float, float, float], tuple[float, float, float]]
    default_solver: tuple[int, int] = (4, 4)  # Newton (iterations, line-search iterations)

    def __init__(self, *, distance_threshold: float = 0.05, episode_length: int = 50,
                 substeps: int = 20, control_dt: float = 0.04,
                 solver_iterations: int | None = None, ls_iterations: int | None = None,
                 action_noise: float = 0.0,
                 workspace: Sequence[Sequence[float]] | None = None,
                 max_reset_draws: int = 16):
        """Settings (defaults are the original's where it has them):

        distance_threshold: success radius, 0.05 m (FetchPush-small-goal: 0.005).
        episode_length: steps per episode, 50.
        substeps: physics steps per env step, 20; the physics timestep is
            `control_dt / substeps`, so the control rate (25 Hz) and the velocity scaling of the
            observation stay the original's whatever the substeps.
        control_dt: seconds per env step, 0.04 (20 x 2 ms).
        solver_iterations / ls_iterations: MuJoCo Newton solver iterations and line-search
            iterations; default per task (`default_solver`): Reach and Push 4 / 4 (the block's
            one-step error is within 7 % of what 30 / 30 gives; 2 / 4 nearly triples it), Slide
            8 / 4 (with 4 or 6 a struck puck hops off the table and slides up to 3x as far). The
            original uses 100 / 50 on the full arm. Measured against it in tests/test_fetch.py.
        action_noise: c in the executed action `a + c * mean(a**2) * N(0, I)` (noise drawn from
            `state.key`), then clipped to [-1, 1]. 0 (off); FetchSlide-noise uses exp(-1).
        workspace: ((xlo, ylo, zlo), (xhi, yhi, zhi)) box the mocap target (gripper link origin)
            is clamped to, standing in for the arm's reach; default per task.
        max_reset_draws: candidate (object, goal) draws per reset for the redraw-while-achieved
            rule (the first valid one is used).
        """
        self.distance_threshold = float(distance_threshold)
        self.episode_length = int(episode_length)
        self.substeps = int(substeps)
        self.control_dt = float(control_dt)
        it, ls = self.default_solver
        self.solver_iterations = int(it if solver_iterations is None else solver_iterations)
        self.ls_iterations = int(ls if ls_iterations is None else ls_iterations)
        self.action_noise = float(action_noise)
        ws = self.default_workspace if workspace is None else workspace
        self.workspace = (tuple(float(v) for v in ws[0]), tuple(float(v) for v in ws[1]))
        self.max_reset_draws = int(max_reset_draws)
        if self.substeps < 1 or self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError("substeps, solver_iterations and ls_iterations must be >= 1")

        self.timestep = self.control_dt / self.substeps
        mj_model = mujoco.MjModel.from_xml_path(os.path.join(ASSETS, self.xml))
        mj_model.opt.timestep = self.timestep
        mj_model.opt.iterations = self.solver_iterations
        mj_model.opt.ls_iterations = self.ls_iterations
        self.mj_model = mj_model
        self.mjx_model = mjx.put_model(mj_model)
        self._data0 = mjx.make_data(self.mjx_model)

        body = functools.partial(mujoco.mj_name2id, mj_model, mujoco.mjtObj.mjOBJ_BODY)
        self._gripper_body0 = np.asarray(mj_model.body_pos[body("robot0:gripper_link")], np.float32)
        self._qpos0 = np.asarray(mj_model.qpos0, np.float32)
        self._target_site = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "target0")
        # Object candidates needed so that all fail with probability < 1e-12.
        if self.has_object:
            p_fail = min(math.pi * 0.1 ** 2 / (2 * self.obj_range) ** 2, 1 - 1e-6)
            self._obj_draws = int(math.ceil(math.log(1e-12) / math.log(p_fail)))
        self._renderer = None

    # ----------------------------------------------------------------------------------- sizes
    @property
    def action_size(self) -> int:
        return 4

    @property
    def dt(self) -> float:
        return self.control_dt

    # ------------------------------------------------------------------------------ goal maths
    def is_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(desired_goal), axis=-1)
        return (d < self.distance_threshold).astype(jnp.float32)

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """Sparse reward `-(d > distance_threshold)`, as gymnasium's `compute_reward`."""
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(desired_goal), axis=-1)
        return -(d > self.distance_threshold).astype(jnp.float32)

    def density_target(self, goal: jax.Array, obs: jax.Array) -> jax.Array:
        """The object's planar displacement to the goal, `goal_xy - object_xy` (the authors' UVD
        target on Fetch; obs[3:6] is the object's position)."""
        return goal[..., :2] - obs[..., 3:5]

    # ----------------------------------------------------------------------------- simulation
    def _gripper_pos(self, qpos: jax.Array) -> jax.Array:
        """World position of the gripper link's origin (slide joints are world-aligned)."""
        return self._gripper_body0 + qpos[..., :3]

    def _observe(self, data) -> tuple[jax.Array, jax.Array]:
        """(obs, achieved_goal) from qpos / qvel, i.e. consistent with the state after the last
        integration (gymnasium recomputes kinematics after stepping, too)."""
        dt = self.control_dt
        grip_pos = self._gripper_pos(data.qpos) + _GRIP_OFFSET
        grip_velp = data.qvel[:3] * dt  # no rotation: the site moves with the link
        zeros2 = jnp.zeros(2, jnp.float32)
        if not self.has_object:
            obs = jnp.concatenate([grip_pos, zeros2, grip_velp, zeros2])
            return obs, grip_pos
        obj_pos = data.qpos[3:6]
        rot = quat_to_mat(data.qpos[6:10])
        obj_velp = data.qvel[3:6] * dt - grip_velp  # free joint: world-frame linear velocity
        obj_velr = rot @ data.qvel[6:9] * dt  # free joint: body-frame angular velocity
        obs = jnp.concatenate([grip_pos, obj_pos, obj_pos - grip_pos, zeros2, mat2euler(rot),
                               obj_velp, obj_velr, grip_velp, zeros2])
        return obs, obj_pos

    def _physics(self, data, action: jax.Array):
        """gymnasium's `_set_action` + `_mujoco_step`: mocap to the gripper's current position
        plus 0.05 * action (clamped to the workspace), then the substeps."""
        lo, hi = (jnp.asarray(v, jnp.float32) for v in self.workspace)
        target = jnp.clip(self._gripper_pos(data.qpos) + 0.05 * action[:3], lo, hi)
        data = data.replace(mocap_pos=target[None].astype(jnp.float32))
        return jax.lax.fori_loop(0, self.substeps, lambda _, d: mjx.step(self.mjx_model, d), data)

    # ------------------------------------------------------------------------------ reset/step
    def _sample(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One (object_xy, goal) draw with gymnasium's distributions."""
        grip = jnp.asarray(self.initial_gripper_xpos, jnp.float32)
        obj_key, goal_key = jax.random.split(key)
        goal = grip + jax.random.uniform(goal_key, (3,), jnp.float32, -self.target_range,
                                         self.target_range)
        goal = goal + jnp.asarray(self.target_offset, jnp.float32)
        if not self.has_object:
            return jnp.zeros(2, jnp.float32), goal
        goal = goal.at[2].set(self.height_offset)
        cand = grip[:2] + jax.random.uniform(obj_key, (self._obj_draws, 2), jnp.float32,
                                             -self.obj_range, self.obj_range)
        far = jnp.linalg.norm(cand - grip[:2], axis=-1) >= 0.1
        return _first_valid(far, cand), goal

    def reset(self, key: jax.Array) -> State:
        key, sample_key = jax.random.split(key)
        objs, goals = jax.vmap(self._sample)(jax.random.split(sample_key, self.max_reset_draws))
        if self.has_object:
            achieved = jnp.concatenate(
                [objs, jnp.full((self.max_reset_draws, 1), self.height_offset, jnp.float32)], -1)
        else:
            achieved = jnp.broadcast_to(jnp.asarray(self.initial_gripper_xpos, jnp.float32),
                                        goals.shape)
        fresh = self.is_success(achieved, goals) == 0
        return self.reset_to(_first_valid(fresh, objs), _first_valid(fresh, goals), key)

    def reset_to(self, object_xy: jax.Array, goal: jax.Array, key: jax.Array) -> State:
        """The start state with the object at `object_xy` (ignored by Reach) and `goal`: the
        gripper at its start, everything at rest, the mocap on the gripper."""
        qpos = jnp.asarray(self._qpos0)
        if self.has_object:
            qpos = qpos.at[3:5].set(jnp.asarray(object_xy, jnp.float32))
            qpos = qpos.at[5].set(self.height_offset).at[6:10].set(jnp.array([1.0, 0, 0, 0]))
        data = self._data0.replace(
            qpos=qpos, qvel=jnp.zeros_like(self._data0.qvel),
            mocap_pos=self._gripper_pos(qpos)[None],
            qacc_warmstart=jnp.zeros_like(self._data0.qacc_warmstart))
        obs, achieved = self._observe(data)
        return make_state(data, obs, achieved, jnp.asarray(goal, jnp.float32), key)

    def _executed_action(self, key: jax.Array, action: jax.Array) -> jax.Array:
        """The action the simulator executes: with `action_noise` c,
        `a + c * mean(a**2) * N(0, I)` (noise from `key`), clipped to [-1, 1]."""
        action = jnp.asarray(action, jnp.float32)
        if self.action_noise:
            noise = jax.random.normal(key, action.shape, jnp.float32)
            action = action + self.action_noise * jnp.mean(action ** 2) * noise
        return jnp.clip(action, -1.0, 1.0)

    def with_physics(self, state: State, grip_pos: jax.Array, grip_vel: jax.Array | None = None,
                     object_qpos: jax.Array | None = None,
                     object_qvel: jax.Array | None = None) -> State:
        """`state` with the grip site at `grip_pos` moving at `grip_vel` (world frame, m/s) and,
        for object tasks, the object's free joint at `object_qpos` (pos, quat wxyz) /
        `object_qvel` (world linear, body-frame angular velocity); obs recomputed. For replaying
        another simulator's states (the fidelity tests)."""
        d = state.data
        qpos = d.qpos.at[:3].set(jnp.asarray(grip_pos, jnp.float32) - _GRIP_OFFSET
                                 - self._gripper_body0)
        qvel = d.qvel
        if grip_vel is not None:
            qvel = qvel.at[:3].set(jnp.asarray(grip_vel, jnp.float32))
        if self.has_object and object_qpos is not None:
            qpos = qpos.at[3:10].set(jnp.asarray(object_qpos, jnp.float32))
        if self.has_object and object_qvel is not None:
            qvel = qvel.at[3:9].set(jnp.asarray(object_qvel, jnp.float32))
        data = d.replace(qpos=qpos, qvel=qvel, qacc_warmstart=jnp.zeros_like(d.qacc_warmstart))
        obs, achieved = self._observe(data)
        return state.replace(data=data, obs=obs, achieved_goal=achieved, next_obs=obs,
                             next_achieved_goal=achieved)

    def step(self, state: State, action: jax.Array) -> State:
        key, noise_key = jax.random.split(state.key)
        data = self._physics(state.data, self._executed_action(noise_key, action))
        obs, achieved = self._observe(data)
        step_count = state.step_count + 1
        return make_state(data, obs, achieved, state.desired_goal, key,
                          reward=self.compute_reward(achieved, state.desired_goal),
                          done=(step_count >= self.episode_length).astype(jnp.float32),
                          success=self.is_success(achieved, state.desired_goal),
                          step_count=step_count)

    # ---------------------------------------------------------------------------------- render
    def render(self, state: State, width: int = 480, height: int = 480,
               camera: str | int | None = None) -> np.ndarray:
        """An RGB frame (height, width, 3) uint8 of one unbatched state, from gymnasium's default
        Fetch camera unless `camera` names one; the target site is drawn at the desired goal.
        Needs an OpenGL context (set MUJOCO_GL=egl or osmesa on a machine without a display)."""
        model = self.mj_model
        data = mujoco.MjData(model)
        d = state.data
        data.qpos[:] = np.asarray(d.qpos, np.float64)
        data.qvel[:] = np.asarray(d.qvel, np.float64)
        data.mocap_pos[:] = np.asarray(d.mocap_pos, np.float64)
        site_pos = model.site_pos[self._target_site].copy()
        model.site_pos[self._target_site] = np.asarray(state.desired_goal, np.float64)
        try:
            mujoco.mj_forward(model, data)
            self._renderer = offscreen_renderer(type(self).__name__, model, self._renderer,
                                                width, height)
            if camera is None:
                cam = mujoco.MjvCamera()
                cam.distance, cam.azimuth = _CAMERA["distance"], _CAMERA["azimuth"]
                cam.elevation, cam.lookat[:] = _CAMERA["elevation"], _CAMERA["lookat"]
            else:
                cam = camera
            self._renderer.update_scene(data, camera=cam)
            return self._renderer.render()
        finally:
            model.site_pos[self._target_site] = site_pos


class FetchReach(FetchEnv):
    """FetchReach-v4: move the grip site to a goal in the air (observation 10-D)."""
    xml = "fetch_reach.xml"
    has_object = False
    initial_gripper_xpos = (1.3418, 0.7491, 0.5347)
    height_offset = 0.0
    obj_range = 0.15
    target_range = 0.15
    target_offset = (0.0, 0.0, 0.0)
    default_workspace = ((1.0, 0.35, 0.40), (1.65, 1.15, 0.90))

    def density_target(self, goal: jax.Array, obs: jax.Array) -> jax.Array:
        """Reach has no object: the grip site's displacement to the goal, `goal - grip_pos`."""
        return goal - obs[..., 0:3]


class FetchPush(FetchEnv):
    """FetchPush-v4: push a 5 cm box to a goal on the table."""
    xml = "fetch_push.xml"
    has_object = True
    initial_gripper_xpos = (1.36285, 0.7491, 0.41601)
    height_offset = 0.42489
    obj_range = 0.15
    target_range = 0.15
    target_offset = (0.0, 0.0, 0.0)
    default_workspace = ((1.0, 0.35, 0.40), (1.65, 1.15, 0.90))


class FetchSlide(FetchEnv):
    """FetchSlide-v4: strike a low-friction puck so it slides to a goal out of reach."""
    xml = "fetch_slide.xml"
    has_object = True
    initial_gripper_xpos = (1.013, 0.74915, 0.4155)
    height_offset = 0.42
    obj_range = 0.1
    target_range = 0.3
    target_offset = (0.4, 0.0, 0.0)
    default_workspace = ((0.70, 0.35, 0.40), (1.40, 1.15, 0.90))
    default_solver = (8, 4)
