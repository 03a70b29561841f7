"""Issue 23: the critic diagnostics (saturated fraction of a tanh head, Q's max) and the options
measured against the FetchPush collapse: torch-style initial weights and the TD-target clip."""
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
    """A twin tanh-50 critic trained with the Fetch preset's optimiser (torch RMSprop, 8e-4) for
    `updates` on the bootstrapped target of never-rewarded transitions, y = -1 + 0.98 min Q(s')
    (hard target: the critic itself, held fixed in each step); returns the saturated fraction
    of its Q values and its gradient norm for the target of a now-reached goal, 0 + 0.98 Q(s')."""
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
