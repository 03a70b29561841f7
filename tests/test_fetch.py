"""MJX Fetch tasks (envs/fetch): API, jit/vmap, scripted solvability, and fidelity against
gymnasium-robotics' FetchReach/Push/Slide-v4 (installed by the `test` extras; tests that need it
skip without it).

MJX compiles slowly on CPU, so every physics program compiles once per module: one scanned,
vmapped, auto-resetting rollout per task (Push, Slide, Reach) serves all of that task's checks, and
each variant (small-goal Push, noisy Slide) compiles one vmapped auto-reset step.
"""

from __future__ import annotations

import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.fetch import FetchEnv
from envs.fetch.reference import patch_gymnasium_robotics
from envs.fetch.scripted import push_policy, reach_policy

T = 50  # episode length: one rollout call is one full episode
# Physics settings under test: the env defaults, or e.g. VDX_FETCH_SETTINGS=substeps=10,
# solver_iterations=2 to measure a faster setting against the same tolerances (benchmarks/RESULTS.md).
SETTINGS = {k: int(v) for k, v in (item.split("=") for item in
                                   os.environ.get("VDX_FETCH_SETTINGS", "").split(",") if item)}
B_PUSH = 100
B_SMALL = 16


# --------------------------------------------------------------------------- reference (gymnasium)
@pytest.fixture(scope="module")
def ref():
    """ref(task) -> the unwrapped gymnasium-robotics Fetch{task}-v4 env (cached)."""
    pytest.importorskip("gymnasium_robotics")
    import gymnasium as gym
    import gymnasium_robotics

    patch_gymnasium_robotics()
    gym.register_envs(gymnasium_robotics)
    return functools.lru_cache(None)(lambda task: gym.make(f"Fetch{task}-v4").unwrapped)


def _ref_place_object(e, xy, quat=(1.0, 0.0, 0.0, 0.0)):
    import mujoco
    q = e._utils.get_joint_qpos(e.model, e.data, "object0:joint")
    q[:2], q[3:] = xy, quat
    e._utils.set_joint_qpos(e.model, e.data, "object0:joint", q)
    e._utils.set_joint_qvel(e.model, e.data, "object0:joint", np.zeros(6))
    mujoco.mj_forward(e.model, e.data)


def _ref_object_state(e):
    import mujoco
    j = mujoco.mj_name2id(e.model, mujoco.mjtObj.mjOBJ_JOINT, "object0:joint")
    qa, va = e.model.jnt_qposadr[j], e.model.jnt_dofadr[j]
    return e.data.qpos[qa:qa + 7].copy(), e.data.qvel[va:va + 6].copy()


# ------------------------------------------------------------------------------------- vdx side
def _make_rollout(env: FetchEnv, policy, batch: int):
    """jit(states, open_actions (B, T, 4), w (B,)) -> (final states, per-step records): T auto-reset
    steps of `w * policy(obs, goal) + (1 - w) * open_action`."""
    step = jax.vmap(functools.partial(envs.step_with_auto_reset, env))

    def run(states, open_actions, w):
        def body(s, a_open):
            a = w[:, None] * policy(s.obs, s.desired_goal) + (1.0 - w[:, None]) * a_open
            s2 = step(s, a)
            rec = dict(obs=s2.next_obs, achieved=s2.next_achieved_goal, reward=s2.reward,
                       success=s2.success, done=s2.done, step_count=s2.step_count)
            return s2, rec
        final, rec = jax.lax.scan(body, states, jnp.swapaxes(open_actions, 0, 1))
        return final, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec)  # (B, T, ...)

    return jax.jit(run)


def _starts(env, resets, objects, goals, grip_vel=None, object_quat=None, object_qvel=None):
    """Start states with the given object xy (B, 2) and goals (B, 3), built from a slice of a
    reset batch (eager ops: no extra compilation)."""
    n = len(goals)
    states = jax.tree.map(lambda x: x[:n], resets)
    grip = jnp.broadcast_to(jnp.asarray(env.initial_gripper_xpos, jnp.float32), (n, 3))
    zeros = lambda k: jnp.zeros((n, k), jnp.float32)
    oq = jnp.concatenate([jnp.asarray(objects, jnp.float32),
                          jnp.full((n, 1), env.height_offset, jnp.float32),
                          jnp.asarray([1.0, 0, 0, 0]) + zeros(4)], -1)
    if object_quat is not None:
        oq = oq.at[:, 3:].set(jnp.asarray(object_quat, jnp.float32))
    states = jax.vmap(env.with_physics)(
        states, grip, zeros(3) if grip_vel is None else jnp.asarray(grip_vel, jnp.float32), oq,
        zeros(6) if object_qvel is None else jnp.asarray(object_qvel, jnp.float32))
    return states.replace(desired_goal=jnp.asarray(goals, jnp.float32))


def _take(states, i):
    return jax.tree.map(lambda b: b[i], states)


RESET_N = 2000


@pytest.fixture(scope="module")
def resets():
    """resets(task) -> (env, RESET_N vmapped resets) (cached: one reset compilation per task)."""
    @functools.lru_cache(None)
    def get(task):
        env = envs.make(f"Fetch{task}", **SETTINGS)
        return env, jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), RESET_N))
    return get


@pytest.fixture(scope="module")
def push():
    env = envs.make("FetchPush", **SETTINGS)
    run = _make_rollout(env, lambda o, g: push_policy(o, g, xp=jnp), B_PUSH)
    return env, run


@pytest.fixture(scope="module")
def slide():
    env = envs.make("FetchSlide", **SETTINGS)
    run = _make_rollout(env, lambda o, g: jnp.zeros(o.shape[:-1] + (4,), jnp.float32), B_SMALL)
    return env, run


@pytest.fixture(scope="module")
def reach():
    env = envs.make("FetchReach", **SETTINGS)
    run = _make_rollout(env, lambda o, g: reach_policy(o, g, xp=jnp), B_SMALL)
    return env, run


@pytest.fixture(scope="module")
def push_own_episodes(push, resets):
    """100 scripted Push episodes from vdx's own resets (vmapped)."""
    env, run = push
    states = jax.tree.map(lambda x: x[:B_PUSH], resets("Push")[1])
    final, rec = run(states, jnp.zeros((B_PUSH, T, 4)), jnp.ones(B_PUSH))
    return states, final, jax.tree.map(np.asarray, rec)


# ---------------------------------------------------------------------------------------- API
def test_registered_names_and_settings():
    for name in ["FetchReach", "FetchPush", "FetchSlide", "FetchPush-small-goal",
                 "FetchSlide-noise"]:
        assert name in envs.names()
    small, noisy = envs.make("FetchPush-small-goal"), envs.make("FetchSlide-noise")
    assert small.distance_threshold == 0.005 and envs.make("FetchPush").distance_threshold == 0.05
    assert noisy.action_noise == pytest.approx(math.exp(-1)) and envs.make("FetchSlide").action_noise == 0
    env = envs.make("FetchPush", substeps=10, solver_iterations=2)
    assert env.substeps == 10 and env.timestep == pytest.approx(0.004)
    assert env.mj_model.opt.iterations == 2
    for name, obs in [("FetchReach", 10), ("FetchPush", 25), ("FetchSlide", 25)]:
        env = envs.make(name)
        assert (env.observation_size, env.goal_size, env.action_size) == (obs, 3, 4)
        assert env.density_target_size == (3 if name == "FetchReach" else 2)
    with pytest.raises(ValueError):
        envs.make("FetchPush", substeps=0)


def test_reward_success_and_density_target_batched():
    env = envs.make("FetchPush")
    ag = jnp.zeros((4, 5, 3))
    dg = ag.at[..., 0].set(jnp.linspace(0.0, 0.1, 5))
    assert env.is_success(ag, dg).shape == (4, 5)
    # d = 0, 0.025, 0.05, 0.075, 0.1: success is d < 0.05, reward -(d > 0.05) (gymnasium's rules;
    # they differ only at d == threshold)
    np.testing.assert_array_equal(env.is_success(ag, dg)[0], [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(env.compute_reward(ag, dg)[0], [0, 0, 0, -1, -1])
    assert env.compute_reward(ag, dg).dtype == jnp.float32
    obs = jnp.arange(25.0)[None].repeat(3, 0)
    goal = jnp.ones((3, 3))
    np.testing.assert_allclose(env.density_target(goal, obs), 1.0 - obs[:, 3:5])


def test_reward_and_success_match_reference(ref):
    rng = np.random.default_rng(0)
    a = rng.uniform(1.0, 1.6, (2000, 3))
    d = a + rng.normal(size=(2000, 3)) * rng.uniform(0.0, 0.08, (2000, 1))
    for task, name in [("Push", "FetchPush"), ("Slide", "FetchSlide"), ("Push", "FetchPush-small-goal")]:
        e, env = ref(task), envs.make(name)
        e.distance_threshold = env.distance_threshold  # small-goal: the reference's own rule
        np.testing.assert_array_equal(np.asarray(env.compute_reward(a, d)),
                                      e.compute_reward(a, d, None))
        np.testing.assert_array_equal(np.asarray(env.is_success(a, d)), e._is_success(a, d))
    ref("Push").distance_threshold = 0.05


# ------------------------------------------------------------------------------ reset semantics
@pytest.mark.parametrize("task", ["Reach", "Push", "Slide"])
def test_reset_distribution_matches_reference(ref, resets, task):
    """Object and goal ranges over many resets: same support and moments as the reference."""
    env, s = resets(task)
    e = ref(task)
    mine_goal, mine_obj = np.asarray(s.desired_goal), np.asarray(s.obs[:, 3:6])
    grip = np.asarray(env.initial_gripper_xpos)
    np.testing.assert_allclose(e.initial_gripper_xpos, grip, atol=1e-3)
    ref_goal, ref_obj, ref_obs = [], [], []
    for seed in range(400):
        o, _ = e.reset(seed=seed)
        ref_goal.append(o["desired_goal"]), ref_obj.append(o["observation"][3:6])
        ref_obs.append(o["observation"])
    ref_goal, ref_obj = np.array(ref_goal), np.array(ref_obj)
    assert s.obs.shape == (RESET_N, env.observation_size) and s.obs.dtype == jnp.float32
    assert len(ref_obs[0]) == env.observation_size
    # every reset starts unsolved (redrawn while achieved)
    assert not np.asarray(env.is_success(s.achieved_goal, s.desired_goal)).any()
    off = np.asarray(env.target_offset)
    lo, hi = grip + off - env.target_range, grip + off + env.target_range
    for g in (mine_goal, ref_goal):
        assert (g[:, :2] >= lo[:2] - 1e-6).all() and (g[:, :2] <= hi[:2] + 1e-6).all()
    if task == "Reach":
        assert (mine_goal[:, 2] >= lo[2] - 1e-6).all() and (mine_goal[:, 2] <= hi[2] + 1e-6).all()
    else:
        np.testing.assert_allclose(mine_goal[:, 2], e.height_offset, atol=2e-4)
        np.testing.assert_allclose(mine_obj[:, 2], e.height_offset, atol=2e-4)
        r = env.obj_range
        for o in (mine_obj, ref_obj):
            dxy = o[:, :2] - grip[:2]
            assert (np.abs(dxy) <= r + 1e-5).all()
            assert (np.linalg.norm(dxy, axis=-1) >= 0.1 - 1e-5).all()
        np.testing.assert_allclose(mine_obj[:, :2].min(0), grip[:2] - r, atol=0.01)
        np.testing.assert_allclose(mine_obj[:, :2].max(0), grip[:2] + r, atol=0.01)
        se = ref_obj[:, :2].std(0) / np.sqrt(len(ref_obj))
        assert (np.abs(mine_obj[:, :2].mean(0) - ref_obj[:, :2].mean(0)) < 5 * se + 1e-3).all()
        np.testing.assert_allclose(mine_obj[:, :2].std(0), ref_obj[:, :2].std(0), rtol=0.15)
    np.testing.assert_allclose(mine_goal.min(0), ref_goal.min(0), atol=0.03)
    np.testing.assert_allclose(mine_goal.max(0), ref_goal.max(0), atol=0.03)
    np.testing.assert_allclose(mine_goal.std(0), ref_goal.std(0), rtol=0.15, atol=1e-4)
    se = ref_goal.std(0) / np.sqrt(len(ref_goal))
    assert (np.abs(mine_goal.mean(0) - ref_goal.mean(0)) < 5 * se + 1e-3).all()


@pytest.mark.parametrize("task", ["Reach", "Push", "Slide"])
def test_reset_observation_layout_matches_reference(ref, resets, task):
    """Same object and goal as a reference reset: same observation, element by element (the
    reference's reset state keeps small settling velocities and finger offsets)."""
    (env, batch), e = resets(task), ref(task)
    o, _ = e.reset(seed=3)
    obj = o["observation"][3:5] if env.has_object else np.zeros(2)
    s = _take(_starts(env, batch, obj[None], o["desired_goal"][None]), 0)
    mine, theirs = np.asarray(s.obs), o["observation"]
    assert mine.shape == theirs.shape
    np.testing.assert_allclose(mine[:3], theirs[:3], atol=1.5e-3)  # grip pos
    np.testing.assert_allclose(mine, theirs, atol=6e-3)  # everything else is ~0 at rest
    np.testing.assert_allclose(np.asarray(s.achieved_goal), o["achieved_goal"], atol=1.5e-3)
    np.testing.assert_allclose(np.asarray(s.desired_goal), o["desired_goal"], atol=1e-6)
    # and vdx's own reset state is the same layout at rest
    first = np.asarray(_take(batch, 0).obs)
    np.testing.assert_allclose(first[:3], theirs[:3], atol=1.5e-3)
    if env.has_object:
        np.testing.assert_allclose(first[9:], 0.0, atol=1e-6)


# ---------------------------------------------------------------------------- Push: solvable
def test_push_scripted_policy_solves_vdx_env(push_own_episodes):
    states, final, rec = push_own_episodes
    success = rec["success"][:, -1]
    assert success.mean() >= 0.9, success.mean()
    # 50-step episodes: done only on the last step, rewards -1/0 consistent with success
    np.testing.assert_array_equal(rec["done"][:, :-1], 0)
    np.testing.assert_array_equal(rec["done"][:, -1], 1)
    np.testing.assert_array_equal(rec["reward"], rec["success"] - 1.0)
    np.testing.assert_array_equal(rec["step_count"][:, -1], 0)  # auto reset after step 50
    assert final.obs.dtype == jnp.float32 and final.step_count.dtype == jnp.int32
    # the auto reset started new episodes (new goals) but kept the true last observation
    assert (np.asarray(final.desired_goal) != np.asarray(states.desired_goal)).any(axis=-1).all()
    np.testing.assert_allclose(np.asarray(final.next_obs), rec["obs"][:, -1])


# ----------------------------------------------------------------------- Push: vs reference
@pytest.fixture(scope="module")
def push_vs_reference(ref, push, resets):
    """One vdx rollout call holding, per slot: closed-loop scripted episodes from reference
    starts (0..39), one-step replays of reference states (40..89), first steps (90..92)."""
    env, run = push
    e = ref("Push")
    rng = np.random.default_rng(0)
    # closed loop from the reference's starts
    starts, finals = [], []
    for ep in range(40):
        o, _ = e.reset(seed=1000 + ep)
        starts.append((o["observation"][3:5].copy(), o["desired_goal"].copy()))
        for _ in range(T):
            o, *_ = e.step(push_policy(o["observation"], o["desired_goal"]))
        finals.append(o["achieved_goal"].copy())
    # one-step replays: states along scripted episodes, half with noisy actions
    replays = []
    for ep in range(12):
        o, _ = e.reset(seed=2000 + ep)
        for t in range(T):
            a = np.clip(push_policy(o["observation"], o["desired_goal"])
                        + (0.3 if ep % 2 else 0.0) * rng.normal(size=4), -1, 1).astype(np.float32)
            oq, ov = _ref_object_state(e)
            before = (o["observation"][:3].copy(), o["observation"][20:23] / e.dt, oq, ov,
                      o["desired_goal"].copy(), a)
            o, *_ = e.step(a)
            moved = np.linalg.norm(o["observation"][3:6] - oq[:3])
            if moved > 0.002:
                replays.append(before + (o["observation"][:3].copy(),
                                         o["observation"][3:6].copy(), moved))
    replays = [replays[i] for i in np.linspace(0, len(replays) - 1, 50).astype(int)]
    # first steps from the reset state
    firsts, ref_first = [np.eye(4)[i] for i in range(3)], []
    for a in firsts:
        o, _ = e.reset(seed=5)
        g0 = o["observation"][:3].copy()
        o, *_ = e.step(a)
        ref_first.append(o["observation"][:3] - g0)
    o5 = e.reset(seed=5)[0]

    objects = np.zeros((B_PUSH, 2)) + np.asarray(env.initial_gripper_xpos[:2]) + [0.12, 0.12]
    goals = np.zeros((B_PUSH, 3)) + np.asarray(env.initial_gripper_xpos) + [-0.1, 0.1, 0.0]
    goals[:, 2] = env.height_offset
    grip = np.zeros((B_PUSH, 3)) + np.asarray(env.initial_gripper_xpos)
    grip_vel, quat, qvel = np.zeros((B_PUSH, 3)), np.zeros((B_PUSH, 4)), np.zeros((B_PUSH, 6))
    quat[:, 0] = 1.0
    for i, (oxy, g) in enumerate(starts):
        objects[i], goals[i] = oxy, g
    for i, r in enumerate(replays):
        grip[40 + i], grip_vel[40 + i], objects[40 + i], quat[40 + i] = r[0], r[1], r[2][:2], r[2][3:]
        qvel[40 + i], goals[40 + i] = r[3], r[4]
    for i in range(3):
        objects[90 + i], goals[90 + i] = o5["observation"][3:5], o5["desired_goal"]
    states = _starts(env, resets("Push")[1], objects, goals, grip_vel, quat, qvel)
    # replayed states: the reference's grip position and object height too
    oq = np.concatenate([objects, np.full((B_PUSH, 1), env.height_offset), quat], -1)
    for i, r in enumerate(replays):
        oq[40 + i] = r[2]
    states = jax.vmap(env.with_physics)(states, jnp.asarray(grip, jnp.float32),
                                        jnp.asarray(grip_vel, jnp.float32),
                                        jnp.asarray(oq, jnp.float32), jnp.asarray(qvel, jnp.float32))
    w = np.zeros(B_PUSH, np.float32)
    w[:40] = 1.0
    open_actions = np.zeros((B_PUSH, T, 4), np.float32)
    for i, r in enumerate(replays):
        open_actions[40 + i, 0] = r[5]
    for i, a in enumerate(firsts):
        open_actions[90 + i, 0] = a
    _, rec = run(states, jnp.asarray(open_actions), jnp.asarray(w))
    rec = jax.tree.map(np.asarray, rec)
    return dict(env=env, rec=rec, finals=np.array(finals), goals=goals, replays=replays,
                ref_first=np.array(ref_first), start_grip=np.asarray(states.obs[90:93, :3]))


def test_push_final_object_position_matches_reference(push_vs_reference):
    """Same scripted policy, same start object and goal: the object ends where the reference's
    ends. Tolerance: median 2 cm, 90th percentile 4 cm (40 episodes). The contact geometry
    (finger boxes, block, table, frictions, weld) is Fetch's and the policy closes the loop, so
    what remains is the arm the model drops: the reference gripper is tilted ~2 deg by its arm
    (finger faces ~1.5 mm off) and carries the arm's inertia, which shift each push by a few mm."""
    r = push_vs_reference
    mine = r["rec"]["achieved"][:40, -1]
    err = np.linalg.norm(mine - r["finals"], axis=-1)
    assert np.median(err) < 0.02 and np.percentile(err, 90) < 0.04, np.sort(err)
    ref_success = np.linalg.norm(r["finals"] - r["goals"][:40], axis=-1) < 0.05
    assert ref_success.mean() >= 0.9 and r["rec"]["success"][:40, -1].mean() >= 0.9


def test_push_one_step_matches_reference(push_vs_reference):
    """Reference states (gripper pushing the block; half under noisy actions) replayed for one
    step with the same action: the block's position after the step agrees to ~1 mm (it moves
    ~15 mm). Tolerance: median 2 mm, mean 3 mm; grip position mean 1.5 mm."""
    r = push_vs_reference
    obj_next = np.array([x[7] for x in r["replays"]])
    grip_next = np.array([x[6] for x in r["replays"]])
    moved = np.array([x[8] for x in r["replays"]])
    e_obj = np.linalg.norm(r["rec"]["obs"][40:90, 0, 3:6] - obj_next, axis=-1)
    e_grip = np.linalg.norm(r["rec"]["obs"][40:90, 0, 0:3] - grip_next, axis=-1)
    assert moved.mean() > 0.008
    assert np.median(e_obj) < 0.002 and e_obj.mean() < 0.003, (np.median(e_obj), e_obj.mean())
    assert e_grip.mean() < 0.0015, e_grip.mean()


def test_push_first_step_lags_like_reference(push_vs_reference):
    """From the start (fingers resting on the table), one unit action moves the grip site
    0.025-0.030 m, not the 0.05 m mocap offset (the weld lags), as the reference's does."""
    r = push_vs_reference
    mine = r["rec"]["obs"][90:93, 0, :3] - r["start_grip"]
    for axis in range(3):
        assert 0.02 < mine[axis, axis] < 0.033, mine
        assert abs(mine[axis, axis] - r["ref_first"][axis, axis]) < 0.003, (mine, r["ref_first"])


# --------------------------------------------------------------------------------- Slide
SLIDE_STRIKES = [(speed, 3, dy) for speed in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0) for dy in (0.0, 0.012)]


def _strike_actions(speed, steps):
    a = np.zeros((T, 4), np.float32)
    a[:steps, 0] = speed
    return a


def test_slide_strike_slides_like_reference(ref, slide, resets):
    """Puck 7 cm ahead of the gripper (centred, or 1.2 cm to the side), the gripper driven at it
    at `speed` for 3 steps, then stopped; the puck slides 0.09-0.62 m in the reference.
    Tolerance: for the strikes that slide it 0.18-0.55 m (speed 0.6-0.9) the distance agrees
    within -15 % / +35 %; the weakest strike slides it at most 5 cm further, the full-speed strike
    0.70-1.0 times as far (the reference's fingers catch the puck a second time there); the puck
    ends upright. The first step from the start lags as the reference's.
    Measured (MJX, 8 / 4 Newton): ratios 1.43 1.34 | 1.26 1.08 0.99 1.07 0.96 1.02 0.90 0.96 |
    0.83 0.78. What is left is where the contact acts on the puck: the reference's cylinder-box
    collision puts the finger contact on the puck's lower or upper rim, the model at mid height."""
    env, run = slide
    e = ref("Slide")
    grip = np.asarray(env.initial_gripper_xpos)
    ref_dist = []
    for speed, steps, dy in SLIDE_STRIKES:
        e.reset(seed=0)
        start = grip[:2] + [0.07, dy]
        _ref_place_object(e, start)
        for a in _strike_actions(speed, steps):
            o, *_ = e.step(a)
        ref_dist.append(np.linalg.norm(o["observation"][3:5] - start))
    o, _ = e.reset(seed=0)
    g0 = o["observation"][:3].copy()
    ref_first = e.step(np.array([1.0, 0, 0, 0]))[0]["observation"][:3] - g0

    n = len(SLIDE_STRIKES)
    objects = np.zeros((B_SMALL, 2)) + grip[:2] + [0.07, 0.0]
    objects[:n] = [grip[:2] + [0.07, dy] for _, _, dy in SLIDE_STRIKES]
    goals = np.zeros((B_SMALL, 3)) + grip + [0.4, 0.0, 0.0]
    open_actions = np.zeros((B_SMALL, T, 4), np.float32)
    for i, (speed, steps, _) in enumerate(SLIDE_STRIKES):
        open_actions[i] = _strike_actions(speed, steps)
    open_actions[n, 0] = [1.0, 0, 0, 0]  # first step
    objects[n] = grip[:2] + [0.1, 0.1]
    rng = np.random.default_rng(0)
    open_actions[n + 1:] = rng.uniform(-1, 1, (B_SMALL - n - 1, T, 4))  # random episodes
    states = _starts(env, resets("Slide")[1], objects, goals)
    _, rec = run(states, jnp.asarray(open_actions), jnp.zeros(B_SMALL))
    rec = jax.tree.map(np.asarray, rec)
    mine_dist = np.linalg.norm(rec["achieved"][:n, -1, :2] - objects[:n], axis=-1)
    ref_dist = np.array(ref_dist)
    ratio = mine_dist / ref_dist
    speed = np.array([c[0] for c in SLIDE_STRIKES])
    mid = (speed > 0.55) & (speed < 0.95)
    assert ((ref_dist[mid] > 0.15) & (ref_dist[mid] < 0.6)).all(), ref_dist
    assert ((ratio[mid] > 0.85) & (ratio[mid] < 1.35)).all(), (ratio, ref_dist, mine_dist)
    assert (np.abs(mine_dist - ref_dist)[speed < 0.55] < 0.05).all(), (ratio, ref_dist)
    assert ((ratio[speed > 0.95] > 0.7) & (ratio[speed > 0.95] < 1.0)).all(), (ratio, ref_dist)
    np.testing.assert_allclose(rec["achieved"][:n, -1, 2], env.height_offset, atol=0.003)
    first = rec["obs"][n, 0, :3] - np.asarray(states.obs[n, :3])
    assert 0.02 < first[0] < 0.033 and abs(first[0] - ref_first[0]) < 0.003, (first, ref_first)
    assert np.isfinite(rec["obs"]).all()


# --------------------------------------------------------------------------------- Reach
def test_reach_scripted_and_first_step(ref, reach, resets):
    env, run = reach
    states = jax.tree.map(lambda x: x[:B_SMALL], resets("Reach")[1])
    w = np.ones(B_SMALL, np.float32)
    w[-3:] = 0.0
    open_actions = np.zeros((B_SMALL, T, 4), np.float32)
    for i in range(3):
        open_actions[B_SMALL - 3 + i, 0, i] = 1.0
    _, rec = run(states, jnp.asarray(open_actions), jnp.asarray(w))
    rec = jax.tree.map(np.asarray, rec)
    assert rec["obs"].shape == (B_SMALL, T, 10)
    assert rec["success"][:-3, -1].mean() >= 0.9
    np.testing.assert_allclose(rec["achieved"], rec["obs"][..., :3])
    e = ref("Reach")
    for i in range(3):
        o, _ = e.reset(seed=0)
        g0 = o["observation"][:3].copy()
        ref_d = e.step(np.eye(4)[i])[0]["observation"][i] - g0[i]
        mine_d = rec["obs"][B_SMALL - 3 + i, 0, i] - np.asarray(states.obs[B_SMALL - 3 + i, i])
        assert 0.025 < mine_d < 0.033 and abs(mine_d - ref_d) < 0.002, (i, mine_d, ref_d)


# ------------------------------------------------------------------------------- variants
@pytest.mark.slow  # two more physics compilations (~40 s each on CPU)
@pytest.mark.parametrize("name", ["FetchPush-small-goal", "FetchSlide-noise"])
def test_variant_jits_vmaps_and_keeps_types(name):
    env = envs.make(name)
    n = 4
    step = jax.jit(jax.vmap(functools.partial(envs.step_with_auto_reset, env)))
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    # same state in every slot, different keys: only the noise differs
    s = jax.tree.map(lambda x: jnp.broadcast_to(x[0], x.shape), s0)
    s = s.replace(key=jax.random.split(jax.random.key(1), n))
    a = jnp.array([[0.8, -0.5, 0.3, 0.0]] * (n - 1) + [[0.0, 0.0, 0.0, 0.0]], jnp.float32)
    s1 = step(s, a)
    s2 = step(s1, a)
    s3 = step(s2, jnp.zeros((n, 4)))
    assert step._cache_size() == 1  # fed its own output: no second compilation
    for x, y in zip(jax.tree.leaves(s0), jax.tree.leaves(s3)):
        assert x.dtype == y.dtype and x.shape == y.shape
    grip = np.asarray(s1.obs[:, :3])
    if name == "FetchSlide-noise":
        assert np.abs(grip[0] - grip[1]).max() > 1e-4  # noise drawn from the state's key
    else:
        np.testing.assert_allclose(grip[0], grip[1], atol=1e-6)
        d = jnp.linalg.norm(s1.achieved_goal - s1.desired_goal, axis=-1)
        np.testing.assert_array_equal(np.asarray(s1.success), np.asarray(d < 0.005))
    assert np.isfinite(np.asarray(s3.obs)).all()


def test_slide_noise_scale_follows_action_energy():
    """The executed action is a + exp(-1) * mean(a**2) * N(0, I): no noise for a = 0."""
    env = envs.make("FetchSlide-noise")
    a = jnp.array([0.5, -0.5, 0.5, -0.5])
    key = jax.random.key(4)
    expected = a + math.exp(-1) * 0.25 * jax.random.normal(key, (4,), jnp.float32)
    np.testing.assert_allclose(env._executed_action(key, a), expected, rtol=1e-6)
    np.testing.assert_allclose(env._executed_action(key, jnp.zeros(4)), 0.0)


# -------------------------------------------------------------------------------- render
def test_render_or_clear_error(resets):
    env, batch = resets("Push")
    state = _take(batch, 0)
    try:
        frame = env.render(state, width=64, height=48)
    except RuntimeError as e:
        assert "MUJOCO_GL" in str(e)
        pytest.skip(f"no OpenGL here: {e}")
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
