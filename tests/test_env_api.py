"""The env API contract (envs/core.py), checked for every registered env.

Each env compiles three functions once (vmapped reset, step, step_with_auto_reset over 8 keys),
shared by the tests of that env through a module-scoped cache.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.core import State, step_with_auto_reset

BATCH = 8
SHORT_EPISODE = 3
FIELDS = ("obs", "achieved_goal", "desired_goal", "reward", "done", "terminated", "success",
          "step_count", "next_obs", "next_achieved_goal")


class Compiled:
    """One env with counted, jitted, vmapped reset / step / auto-reset step."""

    def __init__(self, name):
        try:
            self.env = envs.make(name, episode_length=SHORT_EPISODE)
        except TypeError:  # the env does not take episode_length
            self.env = envs.make(name)
        self.traces = {"reset": 0, "step": 0, "auto": 0}
        env = self.env

        def counted(kind, fn):
            def wrapped(*args):
                self.traces[kind] += 1
                return fn(*args)
            return jax.jit(jax.vmap(wrapped))

        self.reset = counted("reset", env.reset)
        self.step = counted("step", env.step)
        self.auto = counted("auto", lambda s, a: step_with_auto_reset(env, s, a))
        self.keys = jax.random.split(jax.random.key(0), BATCH)

    def actions(self, i):
        return jax.random.uniform(jax.random.fold_in(jax.random.key(1), i),
                                  (BATCH, self.env.action_size), jnp.float32, -1.0, 1.0)


@functools.lru_cache(maxsize=None)
def compiled(name):
    return Compiled(name)


# Every env but the MJX locomotion family, whose API (jit, vmap, auto reset, truncation, types) is
# checked by tests/test_locomotion.py from one compiled rollout per env (its Humanoid and Ant
# programs take minutes to compile on a CPU and run there outside the CI command).
LOCOMOTION = {"HalfCheetah", "HalfCheetah-NonExploitable", "Hopper", "Walker2d", "Ant",
              "Humanoid", "Humanoid-NonExploitable"}
NAMES = [name for name in envs.names() if name not in LOCOMOTION]


def _check_types(state: State):
    for path, leaf in jax.tree_util.tree_leaves_with_path(state):
        where = jax.tree_util.keystr(path)
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            continue
        assert not getattr(leaf, "weak_type", False), f"{where} is weakly typed"
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert leaf.dtype == jnp.float32, f"{where} is {leaf.dtype}"
        elif jnp.issubdtype(leaf.dtype, jnp.integer):
            assert leaf.dtype in (jnp.int32, jnp.uint32), f"{where} is {leaf.dtype}"
    for field in FIELDS:
        leaf = getattr(state, field)
        want = jnp.int32 if field == "step_count" else jnp.float32
        assert leaf.dtype == want, f"{field} is {leaf.dtype}"


def test_names_include_the_small_envs():
    assert {"CliffWalk", "PointMass"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_reset_shapes_and_types(name):
    c = compiled(name)
    env = c.env
    s = c.reset(c.keys)
    _check_types(s)
    assert s.obs.shape == (BATCH, env.observation_size)
    assert s.achieved_goal.shape == s.desired_goal.shape == (BATCH, env.goal_size)
    assert s.next_obs.shape == s.obs.shape
    assert s.next_achieved_goal.shape == s.achieved_goal.shape
    for field in ("reward", "done", "terminated", "success", "step_count"):
        assert getattr(s, field).shape == (BATCH,), field
    np.testing.assert_array_equal(s.step_count, 0)
    np.testing.assert_array_equal(s.done, 0.0)
    assert env.action_size > 0
    assert env.density_target_size >= 0
    assert np.all(np.isfinite(np.asarray(s.obs)))


@pytest.mark.parametrize("name", NAMES)
def test_step_strongly_typed_no_retrace(name):
    c = compiled(name)
    env = c.env
    s = c.reset(c.keys)
    for i in range(4):
        prev = s
        s = c.step(s, c.actions(i))
        _check_types(s)
        assert jax.tree.structure(s) == jax.tree.structure(prev)
        assert s.obs.shape == (BATCH, env.observation_size)
        assert s.desired_goal.shape == (BATCH, env.goal_size)
        np.testing.assert_array_equal(s.step_count, i + 1)
        np.testing.assert_array_equal(s.next_obs, s.obs)  # no reset: next_* equal current
        np.testing.assert_array_equal(s.next_achieved_goal, s.achieved_goal)
        assert np.all(np.isfinite(np.asarray(s.obs)))
        if env.goal_size:
            np.testing.assert_array_equal(s.desired_goal, prev.desired_goal)
            np.testing.assert_allclose(
                s.reward, env.compute_reward(s.next_achieved_goal, s.desired_goal))
            np.testing.assert_allclose(
                s.success, env.is_success(s.next_achieved_goal, s.desired_goal))
    assert c.traces["step"] == 1, c.traces
    c.reset(jax.random.split(jax.random.key(5), BATCH))
    assert c.traces["reset"] == 1, c.traces


@pytest.mark.parametrize("name", NAMES)
def test_auto_reset_keeps_true_final_observation(name):
    c = compiled(name)
    env = c.env
    length = env.episode_length
    s = c.reset(c.keys)
    for i in range(length):
        prev = s
        a = c.actions(100 + i)
        s = c.auto(prev, a)
        _check_types(s)
        plain = c.step(prev, a)  # the same step without the reset
        np.testing.assert_array_equal(s.next_obs, plain.obs)
        np.testing.assert_array_equal(s.next_achieved_goal, plain.achieved_goal)
        np.testing.assert_array_equal(s.reward, plain.reward)
        np.testing.assert_array_equal(s.done, plain.done)
        np.testing.assert_array_equal(s.success, plain.success)
        if env.goal_size:  # the reward of the finished step, with that episode's goal
            np.testing.assert_allclose(
                s.reward, env.compute_reward(s.next_achieved_goal, prev.desired_goal))
        if i < length - 1:
            np.testing.assert_array_equal(s.done, 0.0)
            np.testing.assert_array_equal(s.obs, plain.obs)
            np.testing.assert_array_equal(s.step_count, i + 1)
        else:
            np.testing.assert_array_equal(s.done, 1.0)
            np.testing.assert_array_equal(s.step_count, 0)
            # obs is a fresh episode's first observation, drawn with the key core splits off.
            reset_keys = jax.vmap(lambda k: jax.random.split(k)[1])(plain.key)
            fresh = c.reset(reset_keys)
            np.testing.assert_array_equal(s.obs, fresh.obs)
            np.testing.assert_array_equal(s.achieved_goal, fresh.achieved_goal)
            np.testing.assert_array_equal(s.desired_goal, fresh.desired_goal)
    # One more step continues the new episode normally.
    s = c.auto(s, c.actions(999))
    np.testing.assert_array_equal(s.step_count, 1)
    np.testing.assert_array_equal(s.done, 0.0)
    assert c.traces["auto"] == 1, c.traces
    assert c.traces["step"] <= 1 and c.traces["reset"] <= 1, c.traces


def test_pointmass_reachable_in_about_20_steps():
    env = envs.make("PointMass")
    s = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 512))
    d0 = np.linalg.norm(np.asarray(s.obs - s.desired_goal), axis=-1)
    assert np.all(d0 >= env.distance_threshold)
    assert np.all(np.abs(np.asarray(s.obs)) <= 1.0)

    def greedy(s, _):
        a = jnp.clip((s.desired_goal - s.obs) / env.max_step, -1.0, 1.0)
        s = jax.vmap(env.step)(s, a)
        return s, s.success

    _, success = jax.lax.scan(greedy, s, None, 20)
    assert np.all(np.asarray(success).max(0) == 1.0)  # every goal reached within 20 steps
