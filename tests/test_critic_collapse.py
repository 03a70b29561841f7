"""Issue 23: the critic diagnostics (saturated fraction of a tanh head, Q's max) and the options
measured against the FetchPush collapse: torch-style initial weights and the TD-target clip."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import experiment

from vdx import config as config_lib
from vdx import networks, optim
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
        config_lib.validate(c)
    assert "\n" not in str(e.value)


def test_invalid_network_init_is_refused_with_the_choices():
    c = experiment("pointmass_her", "smoke")
    c.network_init = "xavier"
    with pytest.raises(config_lib.ConfigError, match="network_init.*flax, torch"):
        config_lib.validate(c)
