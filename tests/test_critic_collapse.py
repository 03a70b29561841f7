"""Issue 23: the critic diagnostics (saturated fraction of a tanh head, Q's max) and the options
measured against the FetchPush collapse: torch-style initial weights and the TD-target clip."""
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import experiment

from vdx import config as config_lib
from vdx import networks, optim, train
from vdx.agents import td3


def _ac(output="tanh", target_clip=(), initializer="flax", hidden=(8,)):
    return td3.ActorCritic(
        actor=networks.Actor(action_size=1, hidden_sizes=hidden, initializer=initializer),
        critic=networks.TwinCritic(hidden_sizes=hidden, output=output, initializer=initializer),
        actor_optimizer=optim.make_optimizer("adam", 1e-3),
        critic_optimizer=optim.make_optimizer("adam", 1e-3),
        gamma=0.98, target_clip=target_clip)


def test_saturated_marks_tanh_preactivations_beyond_3_and_never_a_linear_head():
    critic = networks.TwinCritic(output="tanh", output_scale=50.0)
    x = jnp.array([-5.0, -3.01, -2.99, 0.0, 2.99, 3.01, 20.0])
    np.testing.assert_array_equal(critic.saturated(50.0 * jnp.tanh(x)), [1, 1, 0, 0, 0, 1, 1])
    linear = networks.TwinCritic(output="linear")
    np.testing.assert_array_equal(linear.saturated(jnp.array([-1e6, 0.0, 1e6])), [0, 0, 0])


def test_critic_loss_reports_q_max_and_saturation():
    ac = _ac()
    params = td3.init(ac, jax.random.key(0), 3, 1, 1e-3, 1e-3)
    s, a = jnp.ones((4, 3)), jnp.zeros((4, 1))
    q = ac.q_values(params.critic, s, a)
    _, stats = td3.critic_loss(ac, params.critic, s, a, jnp.zeros(4))
    assert set(stats) == {"q_mean", "q_max", "critic_saturation"}
    np.testing.assert_allclose(stats["q_max"], jnp.max(q[0]), rtol=1e-6)
    assert float(stats["critic_saturation"]) == 0.0  # a fresh head is far from its asymptote


def test_torch_init_is_uniform_in_inverse_sqrt_fan_in_kernels_and_biases():
    mlp = networks.MLP((256,), 1, "relu", initializer="torch")
    p = mlp.init(jax.random.key(0), jnp.zeros(100))["params"]
    for layer, fan_in in (("Dense_0", 100), ("Dense_1", 256)):
        bound = 1 / np.sqrt(fan_in)
        for name in ("kernel", "bias"):
            w = np.asarray(p[layer][name])
            assert np.abs(w).max() <= bound, (layer, name)
            if w.size >= 100:
                assert np.abs(w).max() > 0.95 * bound, (layer, name)
    kernel = np.asarray(p["Dense_0"]["kernel"])
    np.testing.assert_allclose(kernel.std(), 1 / np.sqrt(3 * 100), rtol=0.05)
    flax_kernel = np.asarray(networks.MLP((256,), 1, "relu").init(
        jax.random.key(0), jnp.zeros(100))["params"]["Dense_0"]["kernel"])
    assert np.all(np.asarray(networks.MLP((256,), 1).init(
        jax.random.key(0), jnp.zeros(100))["params"]["Dense_0"]["bias"]) == 0)
    # flax's lecun normal (truncated) has about sqrt(3) the standard deviation of torch's
    assert 1.5 < flax_kernel.std() / kernel.std() < 1.8


def test_clip_target_bounds_y_and_is_the_identity_without_a_range():
    y = jnp.array([-60.0, -50.0, -1.0, 0.0, 3.0])
    np.testing.assert_array_equal(td3.clip_target(_ac(), y), y)
    np.testing.assert_array_equal(td3.clip_target(_ac(target_clip=(-50.0, 0.0)), y),
                                  [-50.0, -50.0, -1.0, 0.0, 0.0])


@pytest.mark.parametrize("value", [(0.0,), (0.0, -1.0), (-50.0, float("inf")), ("a", 0.0)])
def test_invalid_target_clip_is_one_line_naming_the_field(value):
    c = experiment("pointmass_her", "smoke")
    c.critic_target_clip = value
    with pytest.raises(config_lib.ConfigError, match="critic_target_clip") as e:
        train.validate(c)
    assert "\n" not in str(e.value)


def test_invalid_network_init_is_refused_with_the_choices():
    c = experiment("pointmass_her", "smoke")
    c.network_init = "xavier"
    with pytest.raises(config_lib.ConfigError, match="network_init.*flax, torch"):
        train.validate(c)


# ---------------------------------------------------------------- the collapse mechanism
# In float32, tanh(x) rounds to +-1 for |x| > ~8, and jax's tanh gradient (1 - tanh^2) is then
# exactly 0: a `50 tanh` head regressed onto targets that reach -50 (the bootstrapped return
# -1 + 0.98 (-50) = -50 of a never-rewarded goal, the fixed point of the sparse Fetch reward at
# gamma 0.98) is driven there and receives no gradient again, whatever its later targets.


def test_tanh_gradient_is_exactly_zero_once_the_head_rounds_to_its_asymptote():
    grad = jax.vmap(jax.grad(lambda x: 50.0 * jnp.tanh(x)))
    g = grad(jnp.array([-3.0, -6.0, -8.0, -9.0, -20.0]))
    assert float(g[0]) > 0.4 and float(g[1]) > 0
    np.testing.assert_array_equal(g[2:], 0.0)


def _bellman_regression(target_clip, updates=3000, seed=0):
    """A twin tanh-50 critic trained with the Fetch preset's optimiser (torch RMSprop) at the
    code's 8e-4 for `updates` on the bootstrapped target of never-rewarded transitions,
    y = -1 + 0.98 min Q(s') (hard target: the critic itself, held fixed in each step); returns
    the saturated fraction of its Q values and its gradient norm for the target of a
    now-reached goal, 0 + 0.98 Q(s')."""
    ac = _ac(target_clip=target_clip, hidden=(32, 32))
    opt = optim.make_optimizer("rmsprop_torch", 8e-4)
    key = jax.random.key(seed)
    s, s2 = jax.random.normal(key, (2, 256, 4))
    a = jnp.zeros((256, 1))
    critic = ac.critic.init(jax.random.key(seed + 1), s, a)["params"]

    def target(params, reward):
        return td3.clip_target(ac, reward + 0.98 * jnp.min(ac.q_values(params, s2, a), axis=0))

    def step(c, _):
        params, o = c
        y = jax.lax.stop_gradient(target(params, -1.0))
        params, o, _, _ = optim.gradient_step(lambda p: td3.critic_loss(ac, p, s, a, y), params,
                                              o, opt)
        return (params, o), None

    critic, _ = jax.jit(lambda c: jax.lax.scan(step, c, None, length=updates)[0])(
        (critic, opt.init(critic)))
    saturated = float(jnp.mean(ac.critic.saturated(ac.q_values(critic, s, a))))
    y_reached = target(critic, 0.0)
    grads = jax.grad(lambda p: td3.critic_loss(ac, p, s, a, y_reached)[0])(critic)
    return saturated, float(optax.global_norm(grads))


def test_unclipped_bootstrapped_target_drives_the_tanh_head_into_saturation():
    saturated, grad_norm = _bellman_regression(())
    clipped_saturated, clipped_grad_norm = _bellman_regression((-49.0, 0.0))
    assert saturated == 1.0 and clipped_saturated == 0.0
    # what is left of the gradient towards a reached goal's value: a thousandth or less
    assert grad_norm < 1e-3 * clipped_grad_norm


# ------------------------------------------ what collapsed the GPU seeds: the first RMSprop step
# torch's RMSprop starts from nu = 0 with no bias correction, so its first step is
# lr g / sqrt(0.01 g^2) = 10 lr sign(g) on every weight at once. Summed over the 500-wide layers
# of the Fetch critic, that moves the tanh head's pre-activation by about 7-8 with flax's lecun
# init (the head is then at Q = -50 and past 8 on part of its inputs, with no gradient), and by
# about 3 with torch's init, the authors' (benchmarks/RESULTS.md, "the first RMSprop step";
# benchmarks/critic_overshoot.py measures it on FetchPush data).


def _fetch_like_batch(key, size):
    """(state, reward) of FetchPush-like HER batches: raw positions in metres (not centred, as
    the env gives them), small velocities, 3 of 4 goals relabelled to the object's position."""
    k = jax.random.split(key, 5)
    uniform = lambda key: jax.random.uniform(key, (size, 3), minval=-1.0, maxval=1.0)
    table, spread = jnp.array([1.34, 0.75, 0.42]), jnp.array([0.15, 0.15, 0.0])
    grip = table + jnp.array([0.0, 0.0, 0.11]) + 0.1 * uniform(k[0])
    obj = table + spread * uniform(k[1])
    obs = jnp.concatenate([grip, obj, obj - grip, 0.02 * jax.random.normal(k[2], (size, 16))], -1)
    goal = table + spread * uniform(k[3])
    goal = jnp.where((jax.random.uniform(k[4], (size,)) < 0.75)[:, None], obj, goal)
    reward = -(jnp.linalg.norm(goal - obj, axis=-1) > 0.05).astype(jnp.float32)
    return td3.goal_state(obs, goal), reward


def _first_updates(config, seed, updates):
    """The Fetch critic trained alone (the actor burns in) on TD targets of fetch-like batches:
    per update, the head's mean |pre-activation|, the fraction of Q values past 8 (no gradient)
    and the saturated fraction."""
    ac = td3.make_actor_critic(config, types.SimpleNamespace(action_size=4))
    params = td3.init(ac, jax.random.fold_in(jax.random.key(1), seed), 28, 4, config.actor_lr,
                      config.critic_lr)
    action = jnp.zeros((config.batch_size, 4))

    def body(p, x):
        key, index = x
        s, r = _fetch_like_batch(key, config.batch_size)
        next_q = ac.q_values(p.target_critic, s, ac.policy(p.target_actor, s))
        p, m = td3.update(ac, p, s, action, r + config.gamma * jnp.min(next_q, axis=0), index,
                          jnp.bool_(False))
        pre = jnp.abs(jnp.arctanh(jnp.clip(ac.q_values(p.critic, s, action) / 50, -1 + 1e-7,
                                           1 - 1e-7)))
        return p, (jnp.mean(pre), jnp.mean(pre >= 8.0), m["critic_saturation"])

    keys = jax.random.split(jax.random.fold_in(jax.random.key(2), seed), updates)
    return jax.lax.scan(body, params, (keys, jnp.arange(updates)))[1]


def test_fetch_preset_critic_is_not_thrown_past_tanh_range_by_its_first_rmsprop_step():
    preset = experiment("fetch_push_her")
    assert (preset.optimizer, preset.critic_lr, preset.critic_hidden, preset.network_init) == (
        "rmsprop_torch", 2e-4, (500, 500), "torch")
    code_rate = experiment("fetch_push_her")
    code_rate.actor_lr = code_rate.critic_lr = 8e-4  # the authors' json (the preset's till 2e-4)
    flax_init = experiment("fetch_push_her")
    flax_init.actor_lr = flax_init.critic_lr = 8e-4
    flax_init.network_init = "flax"  # vdx's preset before issue 23
    run = lambda c: [np.asarray(v) for v in jax.jit(jax.vmap(
        lambda s: _first_updates(c, s, updates=10)))(jnp.arange(2))]
    for c in (preset, code_rate):  # torch's init, the fix, holds the head at either rate
        pre, dead, saturated = run(c)
        assert pre[:, 0].max() < 5.0, pre[:, 0]  # one step moves the head, not out of range
        assert dead.max() == 0.0 and saturated[:, -1].max() == 0.0, (dead.max(),
                                                                     saturated[:, -1])
    pre, dead, saturated = run(flax_init)
    assert pre[:, 0].min() > 6.5, pre[:, 0]  # the mechanism: one step throws it to Q = -50
    assert dead.max(axis=1).min() > 0.0 and saturated[:, -1].min() >= 0.5, saturated[:, -1]
