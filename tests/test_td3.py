"""TD3 losses and update against hand-computed values (vdx/agents/td3.py, vdx/networks.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vdx import networks, optim
from vdx.agents import td3


def td_target(ac, params, reward, next_state, terminated, key):
    """y = r + gamma (1 - terminated) min_i Q'_i(s', a'), the td3 learner's critic target."""
    bootstrap, _ = td3.bootstrap_value(ac, params, next_state, terminated, key)
    return reward + bootstrap


def linear_actor_critic(gamma=0.9, policy_delay=2, target_noise=0.0, lr=1e-2, optimizer="adam"):
    """Networks without hidden layers, so every value can be computed by hand."""
    return td3.ActorCritic(
        actor=networks.Actor(action_size=1, hidden_sizes=()),
        critic=networks.TwinCritic(hidden_sizes=(), output="linear"),
        actor_optimizer=optim.make_optimizer(optimizer, lr),
        critic_optimizer=optim.make_optimizer(optimizer, lr),
        gamma=gamma, tau=0.5, policy_delay=policy_delay, target_noise=target_noise)


def hand_params(ac):
    """Actor mu(s) = tanh(s); critics Q1 = s + 2a, Q2 = 0.5 s + a + 1."""
    state = td3.init(ac, jax.random.key(0), state_size=1, action_size=1,
                     actor_lr=1e-2, critic_lr=1e-2)
    actor = jax.tree.map(jnp.zeros_like, state.actor)
    actor["MLP_0"]["Dense_0"]["kernel"] = jnp.ones((1, 1))
    critic = jax.tree.map(jnp.zeros_like, state.critic)
    dense = critic["VmapCritic_0"]["MLP_0"]["Dense_0"]
    dense["kernel"] = jnp.array([[[1.0], [2.0]], [[0.5], [1.0]]])
    dense["bias"] = jnp.array([[0.0], [1.0]])
    return state.replace(actor=actor, critic=critic, target_actor=actor, target_critic=critic)


S = np.array([[0.5], [-1.0]], np.float32)
A = np.array([[0.2], [0.7]], np.float32)
R = np.array([-1.0, 0.0], np.float32)
S2 = np.array([[1.0], [0.3]], np.float32)
TERM = np.array([0.0, 1.0], np.float32)


def test_critic_target_and_loss_match_hand_computation():
    ac = linear_actor_critic(gamma=0.9)
    params = hand_params(ac)
    y = td_target(ac, params, R, S2, TERM, jax.random.key(1))
    a2 = np.tanh(S2[:, 0])
    q1_next, q2_next = S2[:, 0] + 2 * a2, 0.5 * S2[:, 0] + a2 + 1
    expected_y = R + 0.9 * (1 - TERM) * np.minimum(q1_next, q2_next)
    np.testing.assert_allclose(y, expected_y, rtol=1e-6)

    loss, q_stats = td3.critic_loss(ac, params.critic, S, A, y)
    q1, q2 = S[:, 0] + 2 * A[:, 0], 0.5 * S[:, 0] + A[:, 0] + 1
    expected_loss = np.mean((q1 - expected_y) ** 2) + np.mean((q2 - expected_y) ** 2)
    np.testing.assert_allclose(loss, expected_loss, rtol=1e-6)
    np.testing.assert_allclose(q_stats["q_mean"], q1.mean(), rtol=1e-6)
    np.testing.assert_allclose(q_stats["q_max"], q1.max(), rtol=1e-6)

    actor_loss = td3.actor_loss(ac, params.actor, params.critic, S)
    np.testing.assert_allclose(actor_loss, -np.mean(S[:, 0] + 2 * np.tanh(S[:, 0])), rtol=1e-6)


def test_target_policy_noise_is_clipped_and_action_bounded():
    ac = linear_actor_critic(target_noise=10.0)
    params = hand_params(ac)
    a = td3.target_action(ac, params.target_actor, jnp.zeros((1000, 1)), jax.random.key(2))
    # noise is clipped to +-0.5 around mu'(0) = 0, and it is not zero
    assert float(jnp.max(jnp.abs(a))) == pytest.approx(0.5)
    assert float(jnp.std(a)) > 0.3
    ac0 = linear_actor_critic(target_noise=0.0)
    a0 = td3.target_action(ac0, params.target_actor, jnp.asarray(S2), jax.random.key(2))
    np.testing.assert_allclose(a0[:, 0], np.tanh(S2[:, 0]), rtol=1e-6)


def _kernel(tree):
    return np.asarray(jax.tree.leaves(tree)[-1])


@pytest.mark.parametrize("policy_delay,target_delay,actor,targets", [
    (1, 1, [1, 1, 1, 1, 1, 1], [1, 1, 1, 1, 1, 1]),
    (2, 2, [1, 0, 1, 0, 1, 0], [1, 0, 1, 0, 1, 0]),  # vdx's base default (Fujimoto's TD3)
    (3, 3, [1, 0, 0, 1, 0, 0], [1, 0, 0, 1, 0, 0]),
    (1, 2, [1, 1, 1, 1, 1, 1], [1, 0, 1, 0, 1, 0]),  # the authors' Fetch code (presets.fetch)
])
def test_actor_and_targets_follow_their_own_delays(policy_delay, target_delay, actor, targets):
    """Update i steps the actor iff i % policy_delay == 0 and the target actor and critics
    iff i % target_delay == 0, each target exactly (1 - tau) theta' + tau theta (tau 0.5)."""
    ac = td3.ActorCritic(**{**linear_actor_critic().__dict__, "policy_delay": policy_delay,
                            "target_delay": target_delay})
    params = hand_params(ac)
    y = td_target(ac, params, R, S2, TERM, jax.random.key(1))
    update = jax.jit(lambda p, i: td3.update(ac, p, S, A, y, i, jnp.bool_(True)))
    got_actor, got_targets = [], []
    for i in range(6):
        new, metrics = update(params, jnp.int32(i))
        stepped = not np.allclose(_kernel(new.actor), _kernel(params.actor))
        assert stepped == bool(metrics["actor_updated"])
        target_actor_moved = not np.allclose(_kernel(new.target_actor), _kernel(params.target_actor))
        target_critic_moved = not np.allclose(_kernel(new.target_critic),
                                              _kernel(params.target_critic))
        assert target_actor_moved == target_critic_moved
        if target_critic_moved:  # Polyak with the updated online networks
            np.testing.assert_allclose(_kernel(new.target_actor), 0.5 * _kernel(params.target_actor)
                                       + 0.5 * _kernel(new.actor), rtol=1e-6)
            np.testing.assert_allclose(_kernel(new.target_critic),
                                       0.5 * _kernel(params.target_critic)
                                       + 0.5 * _kernel(new.critic), rtol=1e-6)
        got_actor.append(int(stepped))
        got_targets.append(int(target_critic_moved))
        params = new
    assert got_actor == actor and got_targets == targets


def test_authors_schedule_during_burn_in_moves_only_the_critic_target():
    """policy_delay 1, target_delay 2 with the actor burning in: actor and target actor fixed,
    the target critics step at updates 0, 2, 4."""
    ac = td3.ActorCritic(**{**linear_actor_critic().__dict__, "policy_delay": 1,
                            "target_delay": 2})
    params = hand_params(ac)
    y = td_target(ac, params, R, S2, TERM, jax.random.key(1))
    moved = []
    for i in range(4):
        new, metrics = td3.update(ac, params, S, A, y, jnp.int32(i), jnp.bool_(False))
        assert float(metrics["actor_updated"]) == 0.0
        np.testing.assert_array_equal(_kernel(new.actor), _kernel(params.actor))
        np.testing.assert_array_equal(_kernel(new.target_actor), _kernel(params.target_actor))
        moved.append(not np.allclose(_kernel(new.target_critic), _kernel(params.target_critic)))
        params = new
    assert moved == [True, False, True, False]


def test_torch_rmsprop_step_matches_hand_computation_and_differs_from_optax_default():
    """torch.optim.RMSprop(alpha 0.99, eps 1e-8, weight_decay wd): g <- g + wd p,
    v <- 0.99 v + 0.01 g^2, p <- p - lr g / (sqrt(v) + eps); optax's default: / sqrt(v + eps)."""
    lr, wd = 1e-2, 1e-5
    c = np.array([3e-4, -2e-5, 1.0], np.float64)  # loss = c . p: gradient c (small entries)
    p0 = np.array([0.5, -1.0, 2.0], np.float64)

    def run(name, steps=3):
        opt = optim.make_optimizer(name, lr, weight_decay=wd)
        p, state = jnp.asarray(p0, jnp.float32), None
        state = opt.init(p)
        out = []
        for _ in range(steps):
            p, state, _, _ = optim.gradient_step(
                lambda q: (jnp.sum(jnp.asarray(c, jnp.float32) * q), None), p, state, opt)
            out.append(np.asarray(p, np.float64))
        return out

    def hand(eps_in_sqrt, steps=3):
        p, v, out = p0.copy(), np.zeros(3), []
        for _ in range(steps):
            g = c + wd * p
            v = 0.99 * v + 0.01 * g ** 2
            p = p - lr * g / (np.sqrt(v + 1e-8) if eps_in_sqrt else np.sqrt(v) + 1e-8)
            out.append(p.copy())
        return out

    for got, want in zip(run("rmsprop_torch"), hand(eps_in_sqrt=False)):
        np.testing.assert_allclose(got, want, rtol=1e-5)
    for got, want in zip(run("rmsprop"), hand(eps_in_sqrt=True)):
        np.testing.assert_allclose(got, want, rtol=1e-5)
    # first step by hand: torch moves every coordinate by lr |g| / (0.1 |g| + 1e-8) ~ 0.1
    # whatever |g|; optax's default moves the small one (g = -2e-5 - wd = -3e-5) by
    # lr * 3e-5 / sqrt(9e-12 + 1e-8) ~ 0.003, 33 times less
    first_torch, first_optax = run("rmsprop_torch", 1)[0], run("rmsprop", 1)[0]
    np.testing.assert_allclose(np.abs(first_torch - p0), 0.1, rtol=5e-3)
    assert abs(first_optax[1] - p0[1]) == pytest.approx(lr * 3e-5 / np.sqrt(9e-12 + 1e-8), rel=1e-3)


def test_actor_burnin_keeps_actor_fixed_but_critic_target_moves():
    ac = linear_actor_critic(policy_delay=1)
    params = hand_params(ac)
    y = td_target(ac, params, R, S2, TERM, jax.random.key(1))
    new, metrics = td3.update(ac, params, S, A, y, jnp.int32(0), jnp.bool_(False))
    assert float(metrics["actor_updated"]) == 0.0
    np.testing.assert_array_equal(new.actor["MLP_0"]["Dense_0"]["kernel"],
                                  params.actor["MLP_0"]["Dense_0"]["kernel"])
    assert not np.allclose(new.target_critic["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"],
                           params.target_critic["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"])


@pytest.mark.parametrize("optimizer", ["adam", "rmsprop", "rmsprop_torch"])
def test_learning_rate_is_a_leaf_of_the_optimiser_state(optimizer):
    ac = linear_actor_critic(optimizer=optimizer)
    params = hand_params(ac)
    y = td_target(ac, params, R, S2, TERM, jax.random.key(1))
    steps = []
    for lr in (1e-3, 1e-2):
        p = params.replace(critic_opt=optim.set_learning_rate(params.critic_opt, lr))
        new, _ = td3.update(ac, p, S, A, y, jnp.int32(1), jnp.bool_(False))
        delta = jax.tree.map(lambda a, b: jnp.abs(a - b).max(), new.critic, params.critic)
        steps.append(max(jax.tree.leaves(delta)))
    np.testing.assert_allclose(steps[1] / steps[0], 10.0, rtol=1e-3)


def test_unknown_optimizer_and_activation_and_output_are_rejected():
    with pytest.raises(ValueError, match="optimizer='sgd'.*adam, rmsprop, rmsprop_torch"):
        optim.make_optimizer("sgd", 1e-3)
    with pytest.raises(ValueError, match="activation='sigmoid'"):
        networks.activation("sigmoid")
    critic = networks.Critic(hidden_sizes=(), output="softplus")
    with pytest.raises(ValueError, match="output='softplus'"):
        critic.init(jax.random.key(0), jnp.zeros(1), jnp.zeros(1))


def test_networks_shapes_and_initialisation():
    actor = networks.Actor(action_size=4, hidden_sizes=(32, 32))
    params = actor.init(jax.random.key(0), jnp.zeros(28))["params"]
    a = actor.apply({"params": params}, jax.random.normal(jax.random.key(1), (64, 28)))
    assert a.shape == (64, 4) and float(jnp.max(jnp.abs(a))) < 0.2  # small last layer
    last = params["MLP_0"]["Dense_2"]
    assert float(jnp.std(last["kernel"])) == pytest.approx(0.01, rel=0.2)
    assert float(jnp.max(jnp.abs(last["bias"]))) == 0.0
    twin = networks.TwinCritic(hidden_sizes=(16,), output="tanh", output_scale=50.0)
    cp = twin.init(jax.random.key(2), jnp.zeros(28), jnp.zeros(4))["params"]
    q = twin.apply({"params": cp}, jnp.ones((8, 28)) * 10, jnp.ones((8, 4)))
    assert q.shape == (2, 8)
    assert not np.allclose(q[0], q[1])  # two independently initialised heads
    assert float(jnp.max(jnp.abs(q))) <= 50.0
