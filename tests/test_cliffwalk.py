"""The Figure 1 cliff walk: dynamics and the exact solver against Monte-Carlo in the JAX env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import cliffwalk as cw


def _at(env, state, x, y):
    pos = jnp.asarray([x, y], jnp.int32)
    obs = env.cell_to_coords(pos)
    return state.replace(data=pos, obs=obs, achieved_goal=obs, next_obs=obs,
                         next_achieved_goal=obs)


def test_registered_and_defaults():
    env = envs.make("CliffWalk")
    assert isinstance(env, cw.CliffWalk)
    assert (env.width, env.height, env.slip, env.episode_length) == (6, 3, 0.25, 27)
    assert env.action_size == 2 and env.observation_size == 2 and env.goal_size == 2
    s = env.reset(jax.random.key(0))
    np.testing.assert_allclose(s.obs, [0.0, 0.0])
    np.testing.assert_allclose(s.desired_goal, [1.0, 0.0])


def test_move_mapping():
    actions = jnp.asarray([[1, 0], [-1, 0], [0, 1], [0, -1], [0.5, 0.5], [-0.5, 0.5],
                           [0.5, -0.5], [0, 0], [0.3, -0.9], [-0.2, 0.1], [0.1, 0.7]],
                          jnp.float32)
    expected = [cw.RIGHT, cw.LEFT, cw.UP, cw.DOWN, cw.RIGHT, cw.LEFT, cw.RIGHT, cw.RIGHT,
                cw.DOWN, cw.LEFT, cw.UP]
    np.testing.assert_array_equal(cw.action_to_move(actions), expected)
    np.testing.assert_array_equal(cw.action_to_move(jnp.asarray(cw.MOVE_ACTIONS)), range(4))
    # The table helper uses the same mapping on actions evaluated at every cell.
    env = cw.CliffWalk()
    obs = cw.all_cell_observations(env)
    assert obs.shape == (env.height, env.width, 2)
    np.testing.assert_allclose(obs[2, 5], [1.0, 1.0])
    np.testing.assert_allclose(obs[0, 0], [0.0, 0.0])
    table = np.random.default_rng(0).integers(0, 4, (env.height, env.width))
    moves = cw.policy_moves_from_actions(env, 0.7 * cw.MOVE_ACTIONS[table])
    np.testing.assert_array_equal(moves, table)
    # Without slip the env executes exactly the mapped move from an interior cell.
    env = cw.CliffWalk(width=5, height=3, slip=0.0)
    s = _at(env, env.reset(jax.random.key(1)), 2, 1)
    for a, cell in [([0.9, 0.1], (3, 1)), ([-0.9, 0.1], (1, 1)), ([0.1, 0.9], (2, 2)),
                    ([0.1, -0.9], (2, 0))]:
        np.testing.assert_array_equal(env.step(s, jnp.asarray(a)).data, cell)


def test_walls_keep_position():
    env = cw.CliffWalk(slip=0.0)
    s = env.reset(jax.random.key(0))
    w, h = env.width, env.height
    for (x, y), move in [((0, 0), cw.LEFT), ((0, 0), cw.DOWN), ((w - 1, h - 1), cw.UP),
                         ((w - 1, h - 1), cw.RIGHT), ((2, h - 1), cw.UP), ((0, 1), cw.LEFT)]:
        out = env.step(_at(env, s, x, y), jnp.asarray(cw.MOVE_ACTIONS[move]))
        np.testing.assert_array_equal(out.data, [x, y])
    # The goal is not absorbing: pushing into the wall stays, moving left leaves.
    at_goal = _at(env, s, w - 1, 0)
    stay = env.step(at_goal, jnp.asarray(cw.MOVE_ACTIONS[cw.RIGHT]))
    assert stay.success == 1.0 and stay.reward == 0.0
    leave = env.step(at_goal, jnp.asarray(cw.MOVE_ACTIONS[cw.UP]))
    np.testing.assert_array_equal(leave.data, [w - 1, 1])
    assert leave.success == 0.0 and leave.reward == -1.0


def test_cliff_is_absorbing():
    env = cw.CliffWalk(slip=1.0)  # every move random
    s = _at(env, env.reset(jax.random.key(0)), 2, 0)
    step = jax.jit(env.step)
    actions = jax.random.uniform(jax.random.key(1), (60, 2), minval=-1, maxval=1)
    for i, a in enumerate(actions):
        s = step(s, a)
        np.testing.assert_array_equal(s.data, [2, 0])
        assert s.terminated == 0.0 and s.done == float(i + 1 >= env.episode_length)
    # Walking off row 1 into the cliff, then staying there.
    env = cw.CliffWalk(slip=0.0)
    s = env.step(_at(env, env.reset(jax.random.key(0)), 3, 1), jnp.asarray([0.0, -1.0]))
    np.testing.assert_array_equal(s.data, [3, 0])
    s = env.step(s, jnp.asarray([0.0, 1.0]))
    np.testing.assert_array_equal(s.data, [3, 0])
    assert s.reward == -1.0 and s.terminated == 0.0


def test_slip_statistics():
    slip, n = 0.3, 40_000
    env = cw.CliffWalk(width=5, height=3, slip=slip)
    keys = jax.random.split(jax.random.key(0), n)
    start = jax.vmap(lambda k: _at(env, env.reset(k), 2, 1))(keys)
    act = jnp.broadcast_to(jnp.asarray([0.8, -0.3]), (n, 2))  # intends right
    step = jax.jit(jax.vmap(env.step))
    first = step(start, act)
    # Map the displacement back to the executed move.
    delta = np.asarray(first.data - start.data)
    moves = np.argmax((delta[:, None, :] == cw.MOVE_DELTAS[None]).all(-1), -1)
    freq = np.bincount(moves, minlength=4) / n
    p = np.array([1 - slip + slip / 4, slip / 4, slip / 4, slip / 4])
    se = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(freq - p) < 4 * se), (freq, p)
    # The key is split each step: a second step from the successor draws fresh noise.
    second = step(jax.vmap(lambda s: _at(env, s, 2, 1))(first), act)
    same = np.mean(np.all(np.asarray(second.data) == np.asarray(first.data), -1))
    assert abs(same - np.sum(p ** 2)) < 0.02  # independent draws agree with prob sum p^2


def test_random_goal_mode():
    env = cw.CliffWalk(goal_mode="random")
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 4000))
    cells = {tuple(c) for c in np.asarray(env.coords_to_cell(states.desired_goal)).tolist()}
    expected = {(x, y) for y in range(env.height) for x in range(env.width)
                if not env.is_cliff_cell(x, y) and (x, y) != (0, 0)}
    assert cells == expected
    assert np.all(np.asarray(states.success) == 0.0)


def test_transition_matrix_rows():
    env = cw.CliffWalk()
    P = cw.transition_matrix(env)
    assert P.shape == (env.width * env.height, 4, env.width * env.height)
    np.testing.assert_allclose(P.sum(-1), 1.0)
    # From the start, "up": up w.p. 1 - slip + slip/4, right (into the cliff) slip/4.
    np.testing.assert_allclose(P[0, cw.UP, env.width], 1 - env.slip + env.slip / 4)
    np.testing.assert_allclose(P[0, cw.UP, 1], env.slip / 4)
    np.testing.assert_allclose(P[0, cw.UP, 0], env.slip / 2)  # left and down hit walls


def _monte_carlo(env, moves, n, seed):
    table = jnp.asarray(cw.MOVE_ACTIONS)[jnp.asarray(moves)]  # (height, width, 2)

    @jax.jit
    def run(keys):
        def one(key):
            def body(carry, _):
                s, reached = carry
                s = env.step(s, table[s.data[1], s.data[0]])
                return (s, jnp.maximum(reached, s.success)), None

            s0 = env.reset(key)
            (_, reached), _ = jax.lax.scan(body, (s0, s0.success), None, env.episode_length)
            return reached
        return jax.vmap(one)(keys)

    return float(np.mean(run(jax.random.split(jax.random.key(seed), n))))


@pytest.mark.parametrize("which", ["optimal", "cliff", "random"])
def test_solver_matches_monte_carlo(which):
    env = cw.CliffWalk()
    if which == "optimal":
        moves, exact = cw.optimal_policy(env, 0.98)
    elif which == "cliff":
        moves, exact = cw.cliff_path_policy(env)
    else:
        # An arbitrary table with loops and detours (exact success 0.394).
        moves = np.random.default_rng(27).choice(
            [cw.RIGHT, cw.UP, cw.DOWN, cw.LEFT], (env.height, env.width), p=[0.5, 0.2, 0.2, 0.1])
        moves[:, -1], moves[0, 0] = cw.DOWN, cw.UP
        exact = cw.success_probability(env, moves)
        assert 0.3 < exact < 0.5
    n = 20_000
    mc = _monte_carlo(env, moves, n, seed={"optimal": 0, "cliff": 1, "random": 2}[which])
    se = np.sqrt(max(exact * (1 - exact), 1e-4) / n)
    assert abs(mc - exact) < 3 * se, (which, mc, exact, se)


def test_optimal_takes_detour_and_beats_cliff_path():
    env = cw.CliffWalk()
    moves, opt = cw.optimal_policy(env, 0.98)
    _, cliff = cw.cliff_path_policy(env)
    fh, _ = cw.finite_horizon_optimum(env)
    assert opt - cliff >= 0.15, (opt, cliff)
    assert fh >= opt - 1e-9 and fh >= cliff
    np.testing.assert_allclose([opt, cliff], [0.8932, 0.6716], atol=1e-3)
    # The noiseless path of the optimal policy never walks along the cliff's edge (row 1).
    x, y, path = 0, 0, []
    while (x, y) != env.default_goal and len(path) < 50:
        dx, dy = cw.MOVE_DELTAS[moves[y, x]]
        x = min(max(x + dx, 0), env.width - 1)
        y = min(max(y + dy, 0), env.height - 1)
        path.append((x, y))
    assert path[-1] == env.default_goal
    assert not any(cy == 1 and 0 < cx < env.width - 1 for cx, cy in path), path
    assert any(cy == env.height - 1 for _, cy in path)
    # Short-sighted discounting prefers the cliff path (the detour is two steps longer).
    short, _ = cw.optimal_policy(env, 0.9)
    assert short[1, 0] == cw.RIGHT


def test_without_slip_both_certain():
    env = cw.CliffWalk(slip=0.0)
    assert cw.optimal_policy(env, 0.98)[1] == pytest.approx(1.0)
    assert cw.cliff_path_policy(env)[1] == pytest.approx(1.0)
    # Horizon shorter than the cliff path (width + 1 steps): unreachable.
    assert cw.success_probability(env, cw.cliff_path_policy(env)[0],
                                  horizon=env.width) == 0.0


def test_render():
    env = cw.CliffWalk()
    s = env.reset(jax.random.key(0))
    img = env.render(s)
    assert img.shape == (env.height * 16, env.width * 16, 3) and img.dtype == np.uint8
    assert np.all(img[-8, 16 + 8] == 0)  # a cliff cell (bottom row, x = 1) is black
    assert tuple(img[-8, 8]) == (220, 40, 40)  # the agent at the start
