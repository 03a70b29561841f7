"""MJX locomotion envs (envs/locomotion) against gymnasium's MuJoCo -v5 envs (gymnasium 1.4.0, in
the `test` extra), plus the env API: jit, vmap, automatic reset, time-limit truncation.

MJX compiles slowly on CPU, so each registered env compiles exactly one program: a jitted,
vmapped (2 slots), scanned 100-step rollout with `step_with_auto_reset`. Slot 0 starts at the
state gymnasium's `reset(seed=0)` draws and replays a fixed open-loop action sequence (uniform in
the action space, seed 1000) next to gymnasium; slot 1 starts a few steps before the time limit,
so truncation and the automatic reset happen within the rollout.

Tolerances (float32 MJX, Newton with the env's default iterations, vs float64 C MuJoCo with
gymnasium's solver) were set from the measured errors, written next to each:
- reward per step before the first termination, |r_mjx - r_gym|;
- the termination step (first `terminated`), equal unless stated;
- the observation from the same (qpos, qvel, previous action): `env.observe` vs gymnasium's
  `_get_obs()` after `set_state`, `ctrl = action`, `mj_forward`, `mj_rnePostConstraint`.
HalfCheetah and Ant are chaotic at float32 level (a 1e-6 perturbation of gymnasium's own start
state moves HalfCheetah's reward by up to 1.4 within 100 steps), so their later steps get a loose
bound on the mean error only; see docs/design.md, "Locomotion envs".
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

T = 100
B = 2
GYM = {"HalfCheetah": "HalfCheetah-v5", "Hopper": "Hopper-v5", "Walker2d": "Walker2d-v5",
       "Ant": "Ant-v5", "Humanoid": "Humanoid-v5", "HalfCheetah-NonExploitable": "HalfCheetah-v5",
       "Humanoid-NonExploitable": "Humanoid-v5"}
# The gymnasium env each vdx env is compared with (make kwargs).
GYM_KWARGS = {"Humanoid-NonExploitable": dict(terminate_when_unhealthy=False)}

# name -> (max |dr| over the first `early` steps, early, max mean |dr| over all compared steps,
#          whether the termination step must match). Measured values in the comments.
REWARD_TOL = {
    "HalfCheetah": (1e-3, 10, 0.6, True),  # measured: 2e-5 first 10, mean 0.26, never terminates
    "HalfCheetah-NonExploitable": (1e-3, 10, 0.6, True),
    "Hopper": (1e-3, T, 1e-3, True),  # measured: 0 (< 1e-5) until termination at step 13 (both)
    "Walker2d": (1e-3, T, 1e-3, True),  # measured: 0 (< 1e-5), termination step 12 (both)
    "Humanoid": (1e-3, T, 1e-3, True),  # measured: 1e-4, termination step 24 (both)
    "Humanoid-NonExploitable": (1e-3, 20, 2.0, True),  # never terminates; see its test
    "Ant": (1e-2, 2, 1.5, False),  # measured: 8e-4 over steps 1-2, mean 0.79; ends 35 vs 67
}


def _ref_env(name):
    import gymnasium as gym
    return gym.make(GYM[name], **GYM_KWARGS.get(name, {})).unwrapped


@functools.lru_cache(None)
def reference(name: str):
    """gymnasium's trajectory from reset(seed=0) under the fixed actions: (qpos0, qvel0, actions,
    rewards, termination step or None)."""
    pytest.importorskip("gymnasium.envs.mujoco")
    e = _ref_env(name)
    e.reset(seed=0)
    qpos0, qvel0 = e.data.qpos.copy(), e.data.qvel.copy()
    rng = np.random.default_rng(1000)
    acts = rng.uniform(e.action_space.low, e.action_space.high, (T,) + e.action_space.shape)
    rewards, term = [], None
    for t in range(T):
        _, r, terminated, _, _ = e.step(acts[t])
        rewards.append(r)
        if terminated:
            term = t + 1
            break
    return qpos0, qvel0, acts.astype(np.float32), np.array(rewards), term


def _ref_obs(name, qpos, qvel, action):
    """gymnasium's observation at (qpos, qvel) with `ctrl = action`, derived quantities
    (cinert, cvel, qfrc_actuator, cfrc_ext) evaluated at that state."""
    import mujoco
    e = _ref_env(name)
    e.reset(seed=0)
    e.set_state(np.asarray(qpos, np.float64), np.asarray(qvel, np.float64))
    e.data.ctrl[:] = np.asarray(action, np.float64)
    mujoco.mj_forward(e.model, e.data)
    mujoco.mj_rnePostConstraint(e.model, e.data)
    return e._get_obs()


@functools.lru_cache(None)
def rollout(name: str, physics: str = "mjx"):
    """The one compiled program of env `name`, run once: per-step (B, ...) outputs as numpy.
    The B = 2 starts are made in one vmap (physics="warp" takes no states stacked after)."""
    env = envs.make(name, physics=physics, **({"warp_max_envs": B} if physics == "warp" else {}))
    qpos0, qvel0, acts, _, _ = reference(name)

    def start(slot):  # slot 0: gymnasium's reset; slot 1: a reset 3 steps before the limit
        gym_start = env.reset_to(jnp.asarray(qpos0), jnp.asarray(qvel0), jax.random.key(0))
        near_limit = env.reset(jax.random.key(1))
        near_limit = near_limit.replace(step_count=jnp.asarray(env.episode_length - 3,
                                                               jnp.int32))
        return env.select(slot == 0, gym_start, near_limit)

    states = jax.vmap(start)(jnp.arange(B))
    actions = jnp.stack([jnp.asarray(acts), jnp.asarray(acts[::-1])], axis=1)  # (T, B, nu)
    step = jax.vmap(lambda s, a: envs.step_with_auto_reset(env, s, a))

    def run(states, actions):
        def body(s, a):
            s = step(s, a)
            qpos, qvel = jax.vmap(env.physics)(s)
            return s, dict(reward=s.reward, done=s.done, terminated=s.terminated,
                           obs=s.obs, next_obs=s.next_obs, step_count=s.step_count,
                           qpos=qpos, qvel=qvel, prev=s.data.previous_action,
                           metrics=s.data.metrics)
        return jax.lax.scan(body, states, actions)

    final, out = jax.jit(run)(states, actions)
    out = jax.tree.map(np.asarray, out)
    return env, states, final, out


def _first(flags):
    hits = np.flatnonzero(flags > 0)
    return int(hits[0]) + 1 if hits.size else None


NAMES = ["Humanoid", "Humanoid-NonExploitable", "Ant", "Hopper", "Walker2d", "HalfCheetah",
         "HalfCheetah-NonExploitable"]  # slowest compiles first (pytest-xdist balance)
assert sorted(NAMES) == sorted(REWARD_TOL)


# Humanoid's and Ant's MJX programs take minutes to compile on a 2-core CPU: outside the CI
# command (`-m heavy`); the three planar envs and both HalfCheetah variants run in CI.
HEAVY = ("Humanoid", "Humanoid-NonExploitable", "Ant")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.heavy) if n in HEAVY else n
                                  for n in NAMES])
def test_env(name):
    """One compiled rollout per env (so pytest-xdist never compiles an env twice) checks both
    the fidelity against gymnasium and the env API."""
    _check_fidelity(name)
    _check_api_vmap_auto_reset_truncation(name)
    if name == "Humanoid-NonExploitable":
        _check_fall_penalty()


def _check_fidelity(name, physics="mjx"):
    """Reward per step and termination step of slot 0 agree with gymnasium within REWARD_TOL;
    the observation at MJX's own states equals gymnasium's from the same (qpos, qvel, action)."""
    env, states, final, out = rollout(name, physics)
    _, _, acts, ref_r, ref_term = reference(name)
    tol_early, early, tol_mean, check_term = REWARD_TOL[name]
    term = _first(out["terminated"][:, 0])
    n = min(len(ref_r), term or T)
    err = np.abs(out["reward"][:n, 0] - ref_r[:n])
    print(f"{name}: termination gym {ref_term} {physics} {term}; max |dr| first {early}: "
          f"{err[:early].max():.2e}, mean |dr| over {n} steps: {err.mean():.3f}")
    assert err[:early].max() <= tol_early
    assert err.mean() <= tol_mean
    if check_term:
        assert term == ref_term
    # Observation from the same state: MJX's states after step 1 and after the last step that
    # did not end the episode (an ended one's physics is the next episode's start).
    live = np.flatnonzero(out["done"][:n, 0] == 0)
    for t in sorted({0, int(live[-1])}):
        obs = out["next_obs"][t, 0]
        ref = _ref_obs(name, out["qpos"][t, 0], out["qvel"][t, 0], acts[t])
        ref = _variant_obs(name, ref, acts[t])
        assert obs.shape == ref.shape
        scale = np.maximum(1.0, np.abs(ref))
        # measured: <= 2e-5 relative (Humanoid's and Ant's contact forces: <= 1e-3)
        assert np.max(np.abs(obs - ref) / scale) <= 2e-3, (t, np.argmax(np.abs(obs - ref)))
        np.testing.assert_allclose(obs, np.asarray(jax.jit(env.observe)(
            out["qpos"][t, 0], out["qvel"][t, 0], acts[t])), rtol=1e-5, atol=1e-5)


def _variant_obs(name, gym_obs, action):
    """gymnasium's observation turned into the paper's variant (the authors' transform)."""
    if name == "HalfCheetah-NonExploitable":
        return np.concatenate([gym_obs[:8], gym_obs[9:]])  # drop index 8, the root x-velocity
    if name == "Humanoid-NonExploitable":
        nq = 24
        return np.concatenate([gym_obs[:nq - 2], gym_obs[nq - 2 + 2:nq - 2 + 23], action])
    return gym_obs


def _check_api_vmap_auto_reset_truncation(name):
    """Strong types, goal-less fields, time-limit truncation (done=1, terminated=0) and the
    automatic reset (step count back to 0, next_obs kept as the true last observation)."""
    env, states, final, out = rollout(name)
    assert env.goal_size == 0 and states.achieved_goal.shape == (B, 0)
    assert final.obs.dtype == jnp.float32 and final.step_count.dtype == jnp.int32
    assert final.obs.shape == (B, env.observation_size)
    # slot 1 starts 3 steps before the limit: done at step 3, not terminated, then reset
    done, term, count = out["done"][:, 1], out["terminated"][:, 1], out["step_count"][:, 1]
    first_done = _first(done)
    assert first_done is not None and first_done <= 3
    if first_done == 3:
        assert term[2] == 0.0  # a time-limit end is a truncation
    assert count[first_done - 1] == 0  # the auto-reset started a fresh episode
    assert not np.array_equal(out["obs"][first_done - 1, 1], out["next_obs"][first_done - 1, 1])
    # slot 0: an unhealthy termination ends the episode with terminated=1 and resets it
    t0 = _first(out["terminated"][:, 0])
    if t0 is not None:
        assert out["done"][t0 - 1, 0] == 1.0 and out["step_count"][t0 - 1, 0] == 0
    # the previous action in the state is the executed one; metrics are finite
    _, _, acts, _, _ = reference(name)
    expected = np.where(out["done"][:, 0, None] > 0, 0.0, acts)  # zeros after an auto-reset
    np.testing.assert_array_equal(out["prev"][:, 0], expected)
    for k, v in out["metrics"].items():
        assert np.isfinite(v).all(), k


def test_observation_sizes():
    """HalfCheetah-NonExploitable is 16-D, Humanoid-NonExploitable 43 + 17 = 60-D (no compile)."""
    cheetah = envs.make("HalfCheetah-NonExploitable")
    humanoid = envs.make("Humanoid-NonExploitable")
    assert cheetah.observation_size == 16 and envs.make("HalfCheetah").observation_size == 17
    assert humanoid.observation_size == 60 and humanoid.action_size == 17
    assert envs.make("Humanoid").observation_size == 348
    assert envs.make("Ant").observation_size == 105
    assert envs.make("Hopper").observation_size == 11
    assert envs.make("Walker2d", previous_action=True).observation_size == 17 + 6
    assert envs.make("HalfCheetah-NonExploitable", previous_action=True).observation_size == 22


def test_constraint_observation_spans_the_contact_forces():
    """`constraint_observation`: the features read from the constraint solve (cfrc_ext[1:], 13
    bodies x 6 for Humanoid and Ant), which vdx.demofile checks more loosely; None where the
    observation has none (no compile)."""
    assert envs.make("Humanoid").constraint_observation == (270, 348)
    assert envs.make("Humanoid", previous_action=True).constraint_observation == (270, 348)
    assert envs.make("Humanoid", include_cinert_in_observation=False,
                     include_cvel_in_observation=False).constraint_observation == (62, 140)
    assert envs.make("Ant").constraint_observation == (27, 105)
    for name, kwargs in (("Humanoid", {"include_cfrc_ext_in_observation": False}),
                         ("Humanoid-NonExploitable", {}), ("HalfCheetah", {}),
                         ("Ant", {"include_cfrc_ext_in_observation": False})):
        assert envs.make(name, **kwargs).constraint_observation is None, name
    # the span and the observation come from one list of parts, whose sizes are what is read
    for name, kwargs in (("Humanoid", {}), ("Humanoid", {"include_cvel_in_observation": False}),
                         ("Humanoid-NonExploitable", {}), ("Ant", {}),
                         ("Ant", {"include_cfrc_ext_in_observation": False})):
        env = envs.make(name, **kwargs)
        observed = sum(size for _, size in env._observation_parts())
        assert observed + env.action_size * env.previous_action == env.observation_size, name


def test_action_ranges_and_scaling_onto_them():
    """`action_range` is the actuators' ctrlrange, gymnasium's action space: Humanoid's
    [-0.4, 0.4], the others' [-1, 1]. `envs.scale_action` maps a learner's [-1, 1] onto it
    (clipped first); the TD3 experts scale, the imitation presets pass actions as is (their
    demonstrations hold the env's own actions). No compile."""
    from vdx import presets
    humanoid = envs.make("Humanoid")
    low, high = humanoid.action_range
    np.testing.assert_array_equal(low, np.full(17, -0.4, np.float32))
    np.testing.assert_array_equal(high, np.full(17, 0.4, np.float32))
    a = jnp.linspace(-2.0, 2.0, 17)
    np.testing.assert_allclose(envs.scale_action(humanoid, a), 0.4 * np.clip(a, -1, 1),
                               rtol=1e-6, atol=1e-7)
    for name in ("HalfCheetah", "Hopper", "Walker2d", "Ant", "HalfCheetah-NonExploitable"):
        env = envs.make(name)
        low, high = env.action_range
        assert (low == -1).all() and (high == 1).all(), name
        a = jnp.linspace(-1.0, 1.0, env.action_size)
        np.testing.assert_array_equal(envs.scale_action(env, a), a)
    assert presets.locomotion_expert("Humanoid").scale_actions
    for make in (presets.locomotion_vdi, presets.locomotion_bc, presets.locomotion_gail):
        assert not make("humanoid").scale_actions


def _check_fall_penalty():
    """Humanoid-NonExploitable never terminates and pays -5 on exactly the steps with qpos[2]
    outside (1, 2), on an alive bonus of 5 paid every step."""
    _, _, _, out = rollout("Humanoid-NonExploitable")
    z = out["qpos"][:, 0, 2]
    fallen = ~((z > 1.0) & (z < 2.0))
    assert fallen.any() and not fallen.all()  # random actions topple it within 100 steps
    assert not out["terminated"].any()
    np.testing.assert_array_equal(out["metrics"]["reward_fall"][:, 0], np.where(fallen, -5.0, 0.0))
    np.testing.assert_array_equal(out["metrics"]["reward_survive"][:, 0], 5.0)


def test_bad_settings_fail_with_one_line():
    for kwargs, field in [(dict(integrator="rk5"), "integrator"), (dict(contacts="none"),
                                                                    "contacts"),
                          (dict(observation="pixels"), "observation"),
                          (dict(forward_weight=1.0), "forward_weight")]:
        with pytest.raises(ValueError, match=field) as e:
            envs.make("Humanoid", **kwargs)
        assert "\n" not in str(e.value)


def test_halfcheetah_loads_without_the_settotalmass_warning(tmp_path):
    """The HalfCheetah model is gymnasium's with settotalmass="14" applied after loading: the
    same model, bit for bit, and no MuJoCo deprecation warning (or blank lines) before a run's
    one error line."""
    import os

    import mujoco
    from conftest import run_cli
    env = envs.make("HalfCheetah")
    with open(os.path.join(os.path.dirname(envs.__file__), "assets",
                           "locomotion_half_cheetah.xml")) as f:
        source = f.read()
    gymnasium_style = mujoco.MjModel.from_xml_string(
        source.replace('inertiafromgeom="true"', 'inertiafromgeom="true" settotalmass="14"'))
    for field in ("body_mass", "body_inertia", "body_subtreemass", "dof_invweight0",
                  "body_invweight0", "actuator_acc0"):
        np.testing.assert_array_equal(getattr(env.mj_model, field),
                                      getattr(gymnasium_style, field), err_msg=field)
    proc = run_cli("vdx.run", "--config", "halfcheetah_vdi:smoke", "--workdir",
                   str(tmp_path / "run"), "--config.demos.variant=states+previous_action",
                   timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [proc.stderr.strip()], proc.stderr  # one line
    assert proc.stderr.startswith("vdx.run: error: config.demos.variant=")
    assert "settotalmass" not in proc.stdout + proc.stderr


@pytest.mark.parametrize("name", ["Ant", pytest.param("Humanoid", marks=pytest.mark.heavy),
                                  pytest.param("Humanoid-NonExploitable",
                                               marks=pytest.mark.heavy)])
def test_reset_observation_carries_the_sampled_qpos_qvel(name):
    """The reset observation's qpos / qvel terms are the sampled init_qpos + noise and
    init_qvel + noise, as gymnasium returns them, not mjx.forward's normalised root quaternion
    (Ant: quaternion w 0.9932 vs 0.9033 before); qpos[2:] then qvel (Humanoid-NonExploitable:
    qvel[2:]) lead the observation."""
    env = envs.make(name)
    keys = jax.random.split(jax.random.key(3), 4)
    states = jax.jit(jax.vmap(env.reset))(keys)
    s = env.reset_noise_scale
    for key, obs in zip(keys, np.asarray(states.obs)):
        _, kq, kv = jax.random.split(key, 3)  # as LocomotionEnv.reset draws them
        qpos = np.asarray(env._init_qpos + jax.random.uniform(kq, (env.nq,), jnp.float32, -s, s))
        qvel = np.asarray(env._init_qvel + jax.random.uniform(kv, (env.nv,), jnp.float32, -s, s)
                          if env.qvel_noise == "uniform"
                          else env._init_qvel + s * jax.random.normal(kv, (env.nv,), jnp.float32))
        assert abs(np.linalg.norm(qpos[3:7]) - 1.0) > 1e-5  # the sample is not a unit quaternion
        velocities = qvel[2:] if name == "Humanoid-NonExploitable" else qvel
        # equal up to float32 rounding of the fused noise (1 ulp); the quaternion was off by 0.1
        np.testing.assert_allclose(obs[:env.nq - 2], qpos[2:], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(obs[env.nq - 2:env.nq - 2 + velocities.size], velocities,
                                   rtol=1e-6, atol=1e-7)


def test_reset_without_derived_observation_evaluates_kinematics_only_and_steps_the_same():
    """Where the observation reads no derived quantity, reset evaluates only the position
    kinematics (the auto-reset runs a reset in every step): its body positions are the full
    forward pass's (the first step's velocity reads them: Ant's xpos, Humanoid's xipos) and the
    step from it is the step from the fully forwarded state, bit for bit."""
    env = envs.make("HalfCheetah-NonExploitable")
    assert not env.needs_forward
    state = jax.jit(env.reset)(jax.random.key(5))
    qpos, qvel = state.data.physics.qpos, state.data.physics.qvel
    full = jax.jit(env._forwarded)(qpos, qvel, jnp.zeros(env.action_size))
    full = full.replace(qpos=qpos, qvel=qvel, qacc_warmstart=jnp.zeros_like(full.qacc_warmstart))
    # not forwarded: gravity's bias force is the full pass's, zeros here
    assert np.any(full.qfrc_bias) and not np.any(state.data.physics.qfrc_bias)
    for field in ("xpos", "xipos", "xquat"):
        np.testing.assert_allclose(getattr(state.data.physics, field), getattr(full, field),
                                   rtol=0, atol=1e-6, err_msg=field)
    forwarded = state.replace(data=state.data.replace(physics=full))
    action = jnp.linspace(-1.0, 1.0, env.action_size)
    a, b = jax.jit(env.step)(state, action), jax.jit(env.step)(forwarded, action)
    for field in ("obs", "reward", "done"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    np.testing.assert_array_equal(a.data.physics.qpos, b.data.physics.qpos)


# ------------------------------------------------------------------ physics="mujoco" (C, host)
def _c_physics_steps(name, steps, **settings):
    """The two envs, their resets, and per step t of a fixed random-action rollout on MJX: (MJX's
    next state, the C step taken from MJX's state at t) — the one-step difference of the two
    physics, not a divergence."""
    mjx_env = envs.make(name, **settings)
    c_env = envs.make(name, physics="mujoco", **settings)
    rng = np.random.default_rng(0)
    actions = jnp.asarray(rng.uniform(-1, 1, (steps, mjx_env.action_size)), jnp.float32)
    mjx_step, c_step = jax.jit(mjx_env.step), jax.jit(c_env.step)
    state = jax.jit(mjx_env.reset)(jax.random.key(0))
    c_reset = jax.jit(c_env.reset)(jax.random.key(0))
    pairs = []
    for a in actions:
        nxt = mjx_step(state, a)
        pairs.append((nxt, c_step(state, a)))
        state = nxt
    return mjx_env, c_env, c_reset, jax.jit(mjx_env.reset)(jax.random.key(0)), pairs


@pytest.mark.parametrize("name, settings", [
    ("Hopper", {}),
    pytest.param("Humanoid-NonExploitable", {}, marks=pytest.mark.heavy),
    pytest.param("Humanoid", dict(include_cinert_in_observation=False,
                                  include_cvel_in_observation=False,
                                  include_qfrc_actuator_in_observation=False,
                                  include_cfrc_ext_in_observation=False),
                 marks=pytest.mark.heavy)])
def test_c_physics_takes_the_same_step_as_mjx(name, settings):
    """physics="mujoco" (MuJoCo's C library through jax.pure_callback, float64) from MJX's own
    state: the same reset and, step for step over 20 random actions, the same observation and
    reward terms. Measured (2026-12-21): obs within 3e-5, rewards within 1e-4."""
    mjx_env, c_env, c_reset, mjx_reset, pairs = _c_physics_steps(name, 20, **settings)
    np.testing.assert_allclose(c_reset.obs, mjx_reset.obs, atol=1e-6)
    for t, (m, c) in enumerate(pairs):
        np.testing.assert_allclose(c.obs, m.obs, atol=1e-3, err_msg=f"step {t}")
        for k, v in mjx_env.metrics(m).items():
            np.testing.assert_allclose(c_env.metrics(c)[k], v, atol=1e-3, err_msg=f"{k} step {t}")
        assert float(c.done) == float(m.done) and float(c.terminated) == float(m.terminated)


def test_c_physics_runs_vmapped_scanned_with_auto_reset():
    """Under jit, vmap (2 envs) and scan with `step_with_auto_reset`: the episode limit (4
    steps) ends each episode (done=1, terminated=0 where healthy), the reset starts a new one,
    and a rollout is a pure function of its inputs (the same twice)."""
    env = envs.make("HalfCheetah", physics="mujoco", episode_length=4)
    keys = jax.random.split(jax.random.key(1), 2)
    actions = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (9, 2, 6)), jnp.float32)

    @jax.jit
    def run(keys):
        def body(s, a):
            s = jax.vmap(lambda x, y: envs.step_with_auto_reset(env, x, y))(s, a)
            return s, (s.done, s.terminated, s.step_count, s.reward)
        return jax.lax.scan(body, jax.vmap(env.reset)(keys), actions)[1]

    done, terminated, count, reward = (np.asarray(x) for x in run(keys))
    np.testing.assert_array_equal(done[:, 0], [0, 0, 0, 1, 0, 0, 0, 1, 0])
    assert not terminated.any() and count[3, 0] == 0 and count[4, 0] == 1
    assert np.isfinite(reward).all() and not np.array_equal(reward[:, 0], reward[:, 1])
    np.testing.assert_array_equal(run(keys)[3], reward)


def test_c_physics_refuses_what_it_cannot_compute():
    """A physics other than mjx / mujoco, and physics="mujoco" with an observation that needs
    derived quantities (Humanoid's default cinert, cvel, ...), are one-line errors naming the
    setting."""
    with pytest.raises(ValueError, match="physics='gpu'; accepted: mjx, mujoco, warp") as e:
        envs.make("Hopper", physics="gpu")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="physics='mujoco'.*include_\\*_in_observation") as e:
        envs.make("Humanoid", physics="mujoco")
    assert "\n" not in str(e.value)
    assert envs.make("Humanoid-NonExploitable", physics="mujoco").observation_size == 60


# ------------------------------------------------------------------ physics="warp" (MuJoCo Warp)
def test_warp_physics_is_refused_in_one_line_without_warp_lang(monkeypatch):
    """physics="warp" without the warp-lang package (with any observation: Warp's forward pass
    gives Humanoid's cinert, cvel, qfrc_actuator and cfrc_ext), and with a `warp_max_envs` that
    is no whole number >= 1, are one-line errors naming the setting and what is accepted,
    before any model is put on a device."""
    from mujoco.mjx import warp as mjx_warp
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(ValueError, match="physics='warp' needs the warp-lang package \\(pip "
                       "install -e '.\\[warp\\]'\\); accepted without it: physics='mjx' or "
                       "'mujoco'") as e:
        envs.make("HalfCheetah", physics="warp")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="physics='warp' needs the warp-lang package"):
        envs.make("Humanoid", physics="warp")
    for bad in (0, 1.5):  # the size of Warp's contact arrays, in envs
        with pytest.raises(ValueError, match=f"warp_max_envs={bad}; accepted: a whole number >= 1"):
            envs.make("Hopper", physics="warp", warp_max_envs=bad)


def _warp_and_mjx_rollouts(name, num_envs, steps, episode_length, warp_max_envs=None,
                           constant_action=None):
    """{physics: {"obs", "reward", "done", "metrics"}} (per step, numpy) of physics "mjx" and
    "warp" (sized for `warp_max_envs`, default `num_envs`) from the same keys and actions
    (random in [-1, 1], or `constant_action` in every component): a vmapped reset, then a scan
    of vmapped `step_with_auto_reset`."""
    pytest.importorskip("warp")
    keys = jax.random.split(jax.random.key(0), num_envs)
    action_size = envs.make(name).action_size
    shape = (steps, num_envs, action_size)
    actions = jnp.asarray(np.random.default_rng(3).uniform(-1, 1, shape) if constant_action is None
                          else np.full(shape, constant_action), jnp.float32)
    out = {}
    for physics in ("mjx", "warp"):
        sizes = {"warp_max_envs": warp_max_envs or num_envs} if physics == "warp" else {}
        env = envs.make(name, physics=physics, episode_length=episode_length, **sizes)

        @jax.jit
        def run(keys, actions):
            def body(s, a):
                s = jax.vmap(lambda x, y: envs.step_with_auto_reset(env, x, y))(s, a)
                return s, dict(obs=s.obs, reward=s.reward, done=s.done, metrics=env.metrics(s))
            return jax.lax.scan(body, jax.vmap(env.reset)(keys), actions)[1]

        out[physics] = jax.tree.map(np.asarray, run(keys, actions))
    return out


@pytest.mark.parametrize("name, obs_tol", [("Hopper", 1e-4), ("HalfCheetah-NonExploitable", 1e-2)])
def test_warp_physics_steps_as_mjx_across_auto_resets(name, obs_tol):
    """physics="warp" under jit, vmap (3 envs) and scan with `step_with_auto_reset`, across two
    auto-resets (episodes of 8 steps): the same episode boundaries, and the observations and
    rewards of MJX's JAX physics to float32 drift (measured on a CPU, 2026-12-25: Hopper obs
    within 4e-6, HalfCheetah's within 2.4e-3, rewards within 5e-5). With the base class's
    leaf-by-leaf select the same rollout raises UnexpectedTracerError
    (benchmarks/warp_probe.py), which the env's `select` avoids."""
    out = _warp_and_mjx_rollouts(name, 3, 20, 8)
    mjx_out, warp_out = out["mjx"], out["warp"]
    done = mjx_out["done"]
    np.testing.assert_array_equal(warp_out["done"], done)
    assert done[7].all() and done[15].all() and done.sum() == 2 * 3
    np.testing.assert_allclose(warp_out["obs"], mjx_out["obs"], atol=obs_tol)
    np.testing.assert_allclose(warp_out["reward"], mjx_out["reward"], atol=1e-3)


def test_warp_contacts_are_sized_for_warp_max_envs():
    """MuJoCo Warp's contact arrays are one for every env of a call (`warp_max_envs` times its
    per-env default of 48). 64 HalfCheetah envs on the arrays of one env drop contacts (on the
    GPU such a batch printed "broadphase overflow", 2026-12-25) and leave MJX's trajectory within
    4 steps; sized for 64 they stay on it (16 envs on one env's arrays did not overflow).
    Against mjx, measured on a CPU: max |d obs| 11.9 on the short arrays, 5.1e-3 sized."""
    pytest.importorskip("warp")
    assert envs.make("Hopper", physics="warp", warp_max_envs=5)._data0._impl.naconmax == 5 * 48
    short = _warp_and_mjx_rollouts("HalfCheetah", 64, 4, 1000, 1)
    obs, short_obs = short["mjx"]["obs"], short["warp"]["obs"]
    sized_obs = _warp_and_mjx_rollouts("HalfCheetah", 64, 4, 1000)["warp"]["obs"]
    np.testing.assert_allclose(sized_obs, obs, atol=2e-2)
    assert np.abs(short_obs - obs).max() > 1.0


def test_warp_contact_cost_is_warps_own_cfrc_ext():
    """On warp, Humanoid's contact cost reads the `cfrc_ext` Warp's step computes
    (`run_rne_postconstraint`), since MJX's `rne_postconstraint` is JAX-only: over 40 steps of
    action 0.3, from none before the body touches the floor to a fall's impact, it is MJX's
    (measured on a CPU: within 3.3e-5, the largest cost 3.48; random actions reach the cost's
    clip, 10)."""
    pytest.importorskip("warp")
    assert envs.make("Humanoid-NonExploitable", physics="warp",
                     warp_max_envs=2).mjx_model.opt._impl.run_rne_postconstraint
    out = _warp_and_mjx_rollouts("Humanoid-NonExploitable", 2, 40, 1000, constant_action=0.3)
    cost, warp_cost = (out[p]["metrics"]["reward_contact"] for p in ("mjx", "warp"))
    print(f"contact cost: first nonzero step {np.flatnonzero(np.abs(cost).max(1))[0] + 1}, largest "
          f"{np.abs(cost).max():.3g}, warp off it by {np.abs(warp_cost - cost).max():.2g}")
    assert np.abs(cost[0]).max() == 0 and np.abs(cost).max() > 1.0
    np.testing.assert_allclose(warp_cost, cost, atol=1e-3)


@pytest.mark.parametrize("name", ["Humanoid-NonExploitable", "HalfCheetah",
                                  "HalfCheetah-NonExploitable", "Hopper", "Walker2d", "Humanoid",
                                  "Ant"])
def test_warp_physics_matches_gymnasium(name):
    """The gymnasium fidelity check of `test_env` (rewards per step and termination against C
    MuJoCo's gymnasium env, observations from the same states) on physics="warp". The Humanoids'
    and Ant's contact cost reads Warp's own cfrc_ext; gymnasium's Humanoid and Ant observations
    (cinert, cvel, qfrc_actuator, cfrc_ext) come from Warp's forward pass, which ends with its
    rne_postconstraint. Measured on a CPU (2026-12-25, mujoco-mjx 3.17.0, warp-lang 1.18.0):
    Humanoid terminates at gymnasium's step 24, max |dr| 1.03e-4; Ant departs as MJX does, within
    its looser bound (termination 46 against gymnasium's 35, mean |dr| 0.607; MJX on the same
    versions: no termination within the 100 steps, mean 0.794)."""
    pytest.importorskip("warp")
    _check_fidelity(name, "warp")


def test_ant_departs_from_gymnasium_on_warp_as_on_mjx():
    """Ant's open defect (docs/design.md, "Locomotion envs") is not in MJX's JAX code: MuJoCo
    Warp, whose contact code is its own, departs from gymnasium's rewards at the first foot
    contact exactly as MJX does, and the two stay together. Measured on a CPU (2026-12-25,
    mujoco-mjx 3.17.0, warp-lang 1.18.0): |dr| 1.7e-8, 8.1e-4, 0.033, 0.20 over steps 1-4 on
    both, warp within 8.6e-6 of MJX over the first 10 steps."""
    pytest.importorskip("warp")
    _, _, _, ref_r, _ = reference("Ant")
    mjx_r, warp_r = (rollout("Ant", physics)[3]["reward"][:10, 0] for physics in ("mjx", "warp"))
    departure = np.abs(warp_r - ref_r[:10])
    print("Ant |dr| against gymnasium, steps 1-10:", " ".join(f"{e:.1e}" for e in departure),
          f"; warp off mjx by {np.abs(warp_r - mjx_r).max():.1e}")
    assert departure[:2].max() < 1e-2 and departure[2:].max() > 1e-2
    np.testing.assert_allclose(warp_r, mjx_r, atol=1e-4)
