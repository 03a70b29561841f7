"""VDI and BC (vdx/agents/vdi.py, vdx/agents/bc.py): the critic target, the demo weighting, the
offset sampler, the state normalisation and the closeness metric against hand-computed values;
the demonstration checks of a config; and the small imitation task (the goal-less point mass
and its scripted path, demos/pointmass_path.npz; no reward) where VDI's policy and BC's reach the
demonstrated states and an untrained policy does not."""

from __future__ import annotations

import importlib.util
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REPO, run_cli
from conftest import experiment as _experiment

from vdx import buffers, flows, networks, optim, train
from vdx import config as config_lib
from vdx import demofile
from vdx.agents import imitation, vdi
from vdx.agents.base import Transition
from vdx.presets import locomotion_vdi


def _log_normal_mean(x):
    """Averaged logits of a standard normal (a fresh flow is the identity): mean_d log N(x_d)."""
    return np.mean(-0.5 * np.asarray(x, np.float64) ** 2 - 0.5 * math.log(2 * math.pi), -1)


# ------------------------------------------------------------------------------ pure functions
def test_critic_target_is_max_of_td_and_smoothed_density():
    td = jnp.array([0.5, 0.1, 0.3, -0.2])
    f = jnp.array([0.2, 0.4, 0.3, 0.1])
    np.testing.assert_allclose(vdi.critic_target(td, f, 0.0), [0.5, 0.4, 0.3, 0.1])
    # lambda 0.5: max(td, 0.5 td + 0.5 f) = [max(.5, .35), max(.1, .25), .3, max(-.2, -.05)]
    np.testing.assert_allclose(vdi.critic_target(td, f, 0.5), [0.5, 0.25, 0.3, -0.05],
                               rtol=1e-6)
    # = lambda td + (1 - lambda) max(td, f)
    np.testing.assert_allclose(vdi.critic_target(td, f, 0.98),
                               0.98 * td + 0.02 * jnp.maximum(td, f), rtol=1e-6)


def test_fixed_point_values_are_the_discounted_best_density_ahead():
    """lambda 0: Q*_t = max_k gamma^k f_{t+k}, the bootstrap counted as f_T; lambda > 0: the
    recursion of critic_target, by hand."""
    f = np.array([0.1, 0.5, 0.2, 0.05], np.float32)
    gamma, boot = 0.9, 0.3
    ahead = np.append(f, boot)
    expected = [max(gamma ** (k - t) * ahead[k] for k in range(t, 5)) for t in range(4)]
    np.testing.assert_allclose(vdi.fixed_point_values(jnp.asarray(f), jnp.float32(boot), gamma,
                                                      0.0), expected, rtol=1e-6)
    value, values = boot, []
    for density in f[::-1]:
        value = max(gamma * value, 0.5 * gamma * value + 0.5 * density)
        values.append(value)
    np.testing.assert_allclose(vdi.fixed_point_values(jnp.asarray(f), jnp.float32(boot), gamma,
                                                      0.5), values[::-1], rtol=1e-6)
    # batched: (T, E) densities, (E,) bootstraps
    both = vdi.fixed_point_values(jnp.stack([jnp.asarray(f)] * 2, -1), jnp.full((2,), boot),
                                  gamma, 0.0)
    np.testing.assert_allclose(both, np.stack([expected] * 2, -1), rtol=1e-6)


def test_future_density_is_the_mean_logit_density_of_the_displacement_at_s_a():
    key = jax.random.key(0)
    flow = flows.init(key, 3, 3 + 2, num_layers=2, hidden_sizes=(8,))  # identity at init
    s = jnp.array([[0.1, -0.2, 0.3]])
    goal = jnp.array([[0.5, 0.5, -0.5]])
    a = jnp.array([[0.2, -0.7]])
    want = np.exp(_log_normal_mean(goal - s))
    np.testing.assert_allclose(vdi.future_density(flow, goal, s, a), want, rtol=1e-5)


def test_flows_paired_take_the_steps_of_the_two_flows_and_d_ignores_the_context():
    """`pair_flows`: F and d stepped as one vmapped pair (`paired_log_density`) take the steps
    the two separate flows take under VDI's optimiser (torch's RMSprop with weight decay); d's
    zero context rows get zero gradients and stay zero, and `unpair_flows` gives d back."""
    x_dim, context_dim = 3, 5
    f_key, d_key, data_key = jax.random.split(jax.random.key(0), 3)
    both = {"F": flows.init(f_key, x_dim, context_dim, num_layers=3, hidden_sizes=(8,)),
            "d": flows.init(d_key, x_dim, 0, num_layers=3, hidden_sizes=(8,))}
    optimizer = optim.make_optimizer("rmsprop_torch", 1e-2, 1e-3)
    ky, kc = jax.random.split(data_key)
    ys = jax.random.normal(ky, (6, 16, x_dim))
    contexts = jax.random.normal(kc, (6, 16, context_dim))

    def separate(p, y, ctx):
        log_f = vdi.log_density(p["F"], y, ctx)
        log_d = vdi.log_density(p["d"], y, None)
        return -jnp.mean(log_f) - jnp.mean(log_d), jnp.stack([-jnp.mean(log_f), -jnp.mean(log_d)])

    def paired(p, y, ctx):
        nll = -jnp.mean(vdi.paired_log_density(p, y, ctx, y), axis=-1)
        return jnp.sum(nll), nll

    def train(loss, params):
        opt_state, nlls = optimizer.init(params), []
        for y, ctx in zip(ys, contexts):
            params, opt_state, _, nll = optim.gradient_step(lambda p: loss(p, y, ctx), params,
                                                            opt_state, optimizer)
            nlls.append(nll)
        return params, np.stack(nlls)

    apart, nll_apart = train(separate, both)
    pair, nll_pair = train(paired, vdi.pair_flows(both["F"], both["d"]))
    np.testing.assert_allclose(nll_pair, nll_apart, rtol=1e-5, atol=1e-6)
    assert np.all(np.diff(nll_apart, axis=0) != 0)  # both flows moved
    for mlp in pair.layers:
        np.testing.assert_array_equal(mlp[0]["w"][1, x_dim:], 0.0)  # d's context rows
    back = vdi.unpair_flows(pair)
    for name in ("F", "d"):
        assert jax.tree.structure(back[name]) == jax.tree.structure(apart[name])
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
                     back[name], apart[name])


def test_demo_weights_are_bounded_inverse_relative_densities():
    d = jnp.array([1.0, 2.0, 4.0, 0.1])  # mean 1.775
    w = vdi.demo_weights(d, 4.0)
    np.testing.assert_allclose(w, [1.775, 0.8875, 0.44375, 4.0], rtol=1e-6)
    p = w / jnp.sum(w)
    np.testing.assert_allclose(p, np.array([1.775, 0.8875, 0.44375, 4.0]) / 7.10625, rtol=1e-6)
    np.testing.assert_allclose(vdi.demo_weights(d, 100.0)[3], 17.75, rtol=1e-6)


def test_state_normalisation_drops_constant_features_and_puts_evens_first():
    states = np.array([[0.0, 10.0, 5.0, -1.0, 2.0],
                       [2.0, 20.0, 5.0, 1.0, 4.0],
                       [1.0, 15.0, 5.0, 0.0, 3.0]], np.float32)
    order, low, high = imitation.fit_normalization(states)
    # feature 2 is constant: kept [0, 1, 3, 4] -> evens of the kept [0, 3], then odds [1, 4]
    assert order.tolist() == [0, 3, 1, 4]
    np.testing.assert_array_equal(low, [0.0, -1.0, 10.0, 2.0])
    np.testing.assert_array_equal(high, [2.0, 1.0, 20.0, 4.0])
    x = imitation.normalize(jnp.asarray(states), tuple(order), low, high)
    np.testing.assert_allclose(x, [[-1, -1, -1, -1], [1, 1, 1, 1], [0, 0, 0, 0]], atol=1e-6)


def test_action_diagnostics_count_saturated_components_and_outward_gradients():
    a = jnp.array([[0.999, -0.5, 0.0], [-0.9999, 0.2, 0.995]])
    assert float(vdi.action_saturation(a)) == pytest.approx(2 / 6)  # tanh(3) = 0.99505
    g = jnp.array([[1.0, 1.0, 1.0], [-2.0, -1.0, 0.0]])  # outward: (0, 0) and (1, 0)
    assert float(vdi.outward_fraction(g, a)) == pytest.approx(2 / 6)
    assert float(vdi.outward_fraction(-g, a)) == pytest.approx(2 / 6)  # (0, 1), (1, 1); 0s none


def test_demo_distance_metric():
    visited = jnp.array([[[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]])  # (E=1, T=3, 2)
    mask = jnp.array([[1.0, 1.0, 0.0]])  # the last state does not count
    demo = jnp.array([[0.0, 1.0], [1.0, 0.0], [4.0, 5.0]])
    # nearest counted state: (0,0) at 1, (1,0) at 0, (1,0) at sqrt(9 + 25)
    np.testing.assert_allclose(imitation.demo_distance(visited, mask, demo),
                               [(1.0 + 0.0 + math.sqrt(34.0)) / 3], rtol=1e-6)


def test_offsets_are_truncated_geometric_with_ratio_gamma_to_the_n():
    """The flows' offsets: P(k) = r^k (1 - r) / (1 - r^T), r = gamma^N, k < T = min(4, steps
    left), the target s_{t+k+1}; vdx.buffers.sample_future with gamma = gamma^N."""
    gamma, n = 0.9, 3
    r = vdi.offset_ratio(gamma, n)
    assert r == pytest.approx(0.729)
    assert vdi.offset_ratio(gamma, n, "gamma") == 0.9
    steps = 40
    example = {"obs": jnp.zeros(()), "next_obs": jnp.zeros(())}
    buf = buffers.init(example, num_envs=1, capacity=200, max_episode_length=steps)
    for t in range(steps):  # one episode: obs = t, next_obs = t + 1
        buf = buffers.add(buf, {"obs": jnp.full((1,), float(t)),
                                "next_obs": jnp.full((1,), float(t + 1))},
                          jnp.array([t == steps - 1]))
    sample = buffers.sample_future(buf, jax.random.key(0), 200_000, gamma=r, max_offset=4,
                                   offset_distribution="geometric")
    start, k = np.asarray(sample.now["obs"]), np.asarray(sample.offset)
    np.testing.assert_array_equal(np.asarray(sample.future["next_obs"]), start + k + 1)
    np.testing.assert_array_equal(np.asarray(sample.horizon), np.minimum(4, steps - start))
    full = start < steps - 3  # T = 4
    p = np.array([r ** j for j in range(4)]) * (1 - r) / (1 - r ** 4)
    freq = np.bincount(k[full], minlength=4) / full.sum()
    np.testing.assert_allclose(freq, p, atol=4e-3)
    last = start == steps - 2  # T = 2: P(0) = 1 / (1 + r)
    assert np.mean(k[last] == 0) == pytest.approx(1 / (1 + r), abs=0.03)
    assert np.all(sample.weight == 1.0)


# ------------------------------------------------------------------------------ the learner
def _pointmass_vdi(**overrides):
    c = config_lib.smoke(_experiment("pointmass_vdi"))
    for k, v in overrides.items():
        node = c
        *parents, leaf = k.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = v
    train.validate(c)
    return c


def test_learner_declares_gamma_to_the_n_offsets_and_the_exploration_switch():
    c = _pointmass_vdi(**{"vdi.exploration_decay_updates": 10, "vdi.exploration_decay_noise": 0.05})
    trainer = train.make_train(c)
    density = trainer.learner.samples["density"]
    assert density.future and density.offsets == "geometric" and density.max_offset == 4
    assert density.gamma == pytest.approx(c.gamma ** 2)  # N = 2 features (x, y)
    noise = trainer.learner.exploration_noise
    assert float(noise(jnp.float32(0.3), jnp.int32(9))) == pytest.approx(0.3)
    assert float(noise(jnp.float32(0.3), jnp.int32(10))) == pytest.approx(0.05)


def test_locomotion_presets_use_the_authors_optimizer_and_initial_weights():
    """vdi.py:173-182 steps every network with torch.optim.RMSprop (eps outside the square
    root) and vdi_cheetah.py's networks start from torch.nn.Linear's default init; the learner
    builds its critics' and actor's hidden layers with `config.network_init`."""
    for task in ("halfcheetah", "humanoid"):
        c = locomotion_vdi(task)
        assert (c.optimizer, c.network_init) == ("rmsprop_torch", "torch"), task
        assert c.actor_output_init == "network_init", task
    # the one departure from the authors' code settings: HalfCheetah's policy saturates at +-1
    # without a pre-tanh penalty (benchmarks/RESULTS.md, "First GPU runs"), which from update
    # 250k on spares |x| <= 3 ("The margin from 250k"); Humanoid keeps 0
    v = locomotion_vdi("halfcheetah").vdi
    assert (v.actor_preactivation_l2, v.actor_preactivation_margin,
            v.actor_preactivation_margin_from) == (1e-3, 3.0, 250_000)
    v = locomotion_vdi("humanoid").vdi
    assert (v.actor_preactivation_l2, v.actor_preactivation_margin) == (0.0, 0.0)
    # the smoke variant's 200 updates cross the margin's start; no start stays none
    assert config_lib.smoke(locomotion_vdi("halfcheetah")).vdi.actor_preactivation_margin_from == 100
    assert config_lib.smoke(locomotion_vdi("humanoid")).vdi.actor_preactivation_margin_from == 0
    for init in ("flax", "torch"):
        c = _pointmass_vdi(network_init=init)
        state = train.make_train(c).learner.init(tuple(jax.random.split(jax.random.key(0), 2)),
                                                 train.default_hparams(c))
        for name, tree in (("critic", state.critic), ("actor", state.actor)):
            hidden = [layer for layer in jax.tree_util.tree_leaves_with_path(tree)
                      if "Dense_0" in jax.tree_util.keystr(layer[0])]
            kernel = next(x for path, x in hidden if "kernel" in jax.tree_util.keystr(path))
            bias = next(x for path, x in hidden if "bias" in jax.tree_util.keystr(path))
            bound = 1.0 / math.sqrt(kernel.shape[-2])
            if init == "torch":  # uniform in +-1/sqrt(fan_in), biases too
                assert float(jnp.max(jnp.abs(kernel))) <= bound, name
                assert float(jnp.max(jnp.abs(bias))) > 0.0, name
            else:  # lecun normal (beyond the bound somewhere), zero biases
                assert float(jnp.max(jnp.abs(kernel))) > bound, name
                assert float(jnp.max(jnp.abs(bias))) == 0.0, name


@pytest.mark.parametrize("output_init", ["small", "network_init"])
def test_actor_last_layer_is_small_or_like_the_others(output_init):
    """actor_output_init: "small" = N(0, 0.01^2) kernel and zero bias (the Fetch actors);
    "network_init" = torch.nn.Linear's uniform +-1/sqrt(fan_in), bias too (the authors' VDI
    PolicyNetwork)."""
    c = _pointmass_vdi(network_init="torch", actor_output_init=output_init)
    state = train.make_train(c).learner.init(tuple(jax.random.split(jax.random.key(0), 2)),
                                             train.default_hparams(c))
    last = state.actor["MLP_0"][f"Dense_{len(c.actor_hidden)}"]
    fan_in = last["kernel"].shape[0]
    if output_init == "small":
        assert float(jnp.std(last["kernel"])) == pytest.approx(0.01, rel=0.2)
        assert float(jnp.max(jnp.abs(last["bias"]))) == 0.0
    else:  # uniform in +-b has std b / sqrt(3)
        bound = 1.0 / math.sqrt(fan_in)
        assert float(jnp.max(jnp.abs(last["kernel"]))) <= bound
        assert float(jnp.std(last["kernel"])) == pytest.approx(bound / math.sqrt(3), rel=0.2)
        assert float(jnp.max(jnp.abs(last["bias"]))) > 0.0


def _one_batch(obs, action, next_obs):
    """(batch, draw): one goal-less, reward-less transition batch, and a `draw` that returns it
    for every sample (the density sample: the batch as its own future, offset 0)."""
    b = obs.shape[0]
    batch = Transition(obs=obs, desired_goal=jnp.zeros((b, 0)), action=action,
                       reward=jnp.zeros(b), terminated=jnp.zeros(b), next_obs=next_obs,
                       next_achieved_goal=jnp.zeros((b, 0)))
    future = buffers.FutureSample(now=batch, future=batch, offset=jnp.zeros(b, jnp.int32),
                                  weight=jnp.ones(b), horizon=jnp.ones(b, jnp.int32))
    return batch, lambda name, key: future if name == "density" else batch


@pytest.mark.parametrize("smoothing", [0.0, 0.5])
def test_update_regresses_the_critic_to_the_bound_at_s_a(smoothing):
    """One update at update 0 (F', d' refreshed to the fresh flows, which are standard normals):
    the critic's target is max(td, lambda td + (1 - lambda) f), f the mean-logit normal density of
    s_bar - s in the normalised space, td = gamma min_i Q'_i(s', pi'(s'); s_bar); the demo
    weights are min(mean d' / d', factor) of the standard normal d'."""
    c = _pointmass_vdi(**{"vdi.temporal_smoothing": smoothing, "vdi.density_burnin": 0,
                          "demos.every": 8, "batch_size": 4, "min_replay_size": 64})
    trainer = train.make_train(c)
    learner = trainer.learner
    state = learner.init(tuple(jax.random.split(jax.random.key(1), 2)),
                         train.default_hparams(c))
    order = (0, 1)
    norm = lambda x: imitation.normalize(x, order, state.norm_low, state.norm_high)
    batch, draw = _one_batch(
        obs=jnp.array([[-0.8, -0.5], [-0.5, -0.5], [0.0, 0.0], [0.0, 0.4]]),
        action=jnp.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0], [-1.0, 0.0]]),
        next_obs=jnp.array([[-0.7, -0.5], [-0.45, -0.45], [0.0, 0.1], [-0.1, 0.4]]))
    _, metrics = learner.update(state, draw, tuple(jax.random.split(jax.random.key(2), 3)),
                                jnp.int32(0))
    raw_demos = demofile.load_states(os.path.join(REPO, c.demos.path), trainer.env, (0,),
                                      c.demos.every, c.demos.offset)
    demos = norm(jnp.asarray(raw_demos))  # t = 0, 8, 16, 24
    # every goal is one of the 4 demo states: the mean target over the batch, for each choice
    s, s2 = norm(batch.obs), norm(batch.next_obs)
    actor = networks.Actor(2, tuple(c.actor_hidden), c.activation)
    critic = vdi.TwinGoalCritic(tuple(c.critic_hidden), c.activation, c.vdi.critic_output_bias,
                                c.vdi.critic_output_divisor)
    a2 = actor.apply({"params": state.target_actor}, s2)
    targets = []
    for g in demos:
        goal = jnp.broadcast_to(g, s.shape)
        td = c.gamma * np.min(critic.apply({"params": state.target_critic}, s2, a2, goal), 0)
        f = np.exp(_log_normal_mean(goal - s))
        targets.append(np.maximum(td, smoothing * td + (1 - smoothing) * f))
    targets = np.stack(targets)  # (4 demo states, 4 transitions)
    got = float(metrics["target_mean"])
    # the sampled goals are uniform over the 4 demo states; the mean target lies between the
    # extremes of the per-transition choices and matches one realisation of the choice
    key = jax.random.split(jax.random.split(jax.random.key(2), 3)[1], 3)[1]
    idx = np.asarray(jax.random.randint(key, (4,), 0, 4))
    np.testing.assert_allclose(got, targets[idx, np.arange(4)].mean(), rtol=1e-5)
    assert float(metrics["density_value"]) == pytest.approx(
        np.exp(_log_normal_mean(demos[idx] - s)).mean(), rel=1e-5)
    # demo weights refreshed from d' = N(0, I) at the demo states
    d = np.exp(_log_normal_mean(demos))
    want = np.minimum(d.mean() / d, c.vdi.density_factor)
    p = want / want.sum()
    assert float(metrics["demo_weight_max"]) == pytest.approx(p.max() * 4, rel=1e-5)


@pytest.mark.parametrize("l2,margin", [(0.0, 0.0), (1e-2, 0.0), (1e-2, 3.0)])
def test_a_saturated_actor_comes_back_only_with_the_preactivation_penalty(l2, margin):
    """An actor whose tanh is flat (every action exactly +-1 in float32, the state HalfCheetah's
    VDI policy ends in: RESULTS "Why the HalfCheetah policy saturates") gets no gradient from Q;
    vdi.actor_preactivation_l2 pulls its pre-tanh outputs back, whatever Q says, with or without
    vdi.actor_preactivation_margin."""
    c = _pointmass_vdi(**{"vdi.density_burnin": 0, "actor_burnin": 0, "batch_size": 8,
                          "vdi.actor_preactivation_l2": l2, "actor_lr": 1e-3,
                          "vdi.actor_preactivation_margin": margin})
    learner = train.make_train(c).learner
    state = learner.init(tuple(jax.random.split(jax.random.key(1), 2)), train.default_hparams(c))
    last = f"Dense_{len(c.actor_hidden)}"
    actor = jax.tree.map(jnp.copy, state.actor)
    actor["MLP_0"][last]["bias"] = jnp.array([10.0, -10.0])  # tanh(+-10) == +-1 in float32
    state = state.replace(actor=actor)
    obs = jax.random.uniform(jax.random.key(4), (8, 2), minval=-1.0, maxval=1.0)
    _, draw = _one_batch(obs=obs, action=jnp.zeros((8, 2)), next_obs=obs)
    update = jax.jit(lambda state, keys, i: learner.update(state, draw, keys, i)[0])
    diagnose = jax.jit(lambda state: learner.diagnose(state, draw, jax.random.key(0)))
    metrics = []
    for i in range(100):  # the saturation before each update
        metrics.append(float(diagnose(state)["action_saturation"]))
        state = update(state, tuple(jax.random.split(jax.random.key(i), 3)), jnp.int32(i))
    assert metrics[0] == 1.0
    bias = state.actor["MLP_0"][last]["bias"]
    if l2 == 0.0:  # tanh' == 0: no step at all
        np.testing.assert_array_equal(bias, [10.0, -10.0])
        assert metrics[-1] == 1.0
    else:  # inwards at about lr per step (RMSprop), both components
        assert float(jnp.max(jnp.abs(bias))) < 10.0 - 0.03


def test_the_preactivation_penalty_with_a_margin_leaves_the_unsaturated_range_free():
    """Margin 0 is the plain mean(x^2), value and gradient alike; margin 3 costs nothing and
    pushes nowhere while |x| <= 3 (tanh's slope >= 0.01), and pulls x beyond it back towards
    +-3 as mean((|x| - 3)^2) does."""
    x = jnp.array([[-9.0, -3.0, -1.5, 0.0], [0.5, 2.9, 3.5, 12.0]])
    np.testing.assert_array_equal(vdi.preactivation_penalty(x, jnp.float32(0.0)), jnp.mean(x ** 2))
    np.testing.assert_array_equal(jax.grad(vdi.preactivation_penalty)(x, jnp.float32(0.0)),
                                  jax.grad(lambda x: jnp.mean(x ** 2))(x))
    beyond = jnp.maximum(jnp.abs(x) - 3.0, 0.0)
    np.testing.assert_allclose(vdi.preactivation_penalty(x, jnp.float32(3.0)),
                               jnp.mean(beyond ** 2), rtol=1e-6)
    gradient = np.asarray(jax.grad(vdi.preactivation_penalty)(x, jnp.float32(3.0)))
    free = np.abs(np.asarray(x)) <= 3.0
    assert np.all(gradient[free] == 0.0)
    np.testing.assert_allclose(gradient[~free], (2 / x.size) * np.sign(x[~free]) * beyond[~free],
                               rtol=1e-6)
    for margin, l2 in ((-1.0, 1e-3), (3.0, 0.0)):  # negative; a margin of a zero penalty
        with pytest.raises(config_lib.ConfigError, match="vdi.actor_preactivation_margin"):
            _pointmass_vdi(**{"vdi.actor_preactivation_margin": margin,
                              "vdi.actor_preactivation_l2": l2})


def test_the_margin_applies_from_vdi_actor_preactivation_margin_from_on():
    """Before update vdi.actor_preactivation_margin_from the actor's step is the plain penalty's
    (margin 0), bit for bit; from it on the margin's. Pre-activations at +-2 tell them apart:
    the plain penalty pulls them in, a margin of 3 does not."""
    def actor_after_one_update(margin, margin_from, update_index):
        c = _pointmass_vdi(**{"vdi.density_burnin": 0, "actor_burnin": 0, "batch_size": 8,
                              "vdi.actor_preactivation_l2": 1e-2, "actor_lr": 1e-3,
                              "vdi.actor_preactivation_margin": margin,
                              "vdi.actor_preactivation_margin_from": margin_from})
        learner = train.make_train(c).learner
        state = learner.init(tuple(jax.random.split(jax.random.key(1), 2)),
                             train.default_hparams(c))
        last = f"Dense_{len(c.actor_hidden)}"
        actor = jax.tree.map(jnp.copy, state.actor)
        actor["MLP_0"][last]["bias"] = jnp.array([2.0, -2.0])
        obs = jax.random.uniform(jax.random.key(4), (8, 2), minval=-1.0, maxval=1.0)
        _, draw = _one_batch(obs=obs, action=jnp.zeros((8, 2)), next_obs=obs)
        keys = tuple(jax.random.split(jax.random.key(7), 3))
        state, _ = learner.update(state.replace(actor=actor), draw, keys, jnp.int32(update_index))
        return np.asarray(state.actor["MLP_0"][last]["bias"])

    plain, with_margin = actor_after_one_update(0.0, 0, 5), actor_after_one_update(3.0, 0, 5)
    assert not np.array_equal(plain, with_margin)
    np.testing.assert_array_equal(actor_after_one_update(3.0, 6, 5), plain)  # before: plain
    np.testing.assert_array_equal(actor_after_one_update(3.0, 5, 5), with_margin)  # from it on
    with pytest.raises(config_lib.ConfigError, match="vdi.actor_preactivation_margin_from"):
        _pointmass_vdi(**{"vdi.actor_preactivation_margin_from": -1})


def _train_steps(trainer, steps):
    """The single-seed TrainStates before and after each of `steps` train steps, and the
    metrics of each."""
    step = jax.jit(trainer.train_step)
    states, metrics = [trainer.init(jax.random.key(3))], []
    for _ in range(steps):
        state, m = step(states[-1])
        states.append(state)
        metrics.append(m)
    return states, metrics


def test_refresh_falls_on_the_multiples_of_its_period_once_per_train_step():
    """F', d' and the demo weights are refreshed (`before_updates`) exactly at the train steps
    whose first update index is a multiple of vdi.target_period, to the flows of that moment,
    and stay frozen in between (2 updates per train step, period 4: every second train step)."""
    c = _pointmass_vdi(**{"updates_per_train_step": 2, "vdi.target_period": 4,
                          "vdi.target_period_early": 4, "min_replay_size": 8,
                          "vdi.density_burnin": 0, "actor_burnin": 0, "batch_size": 8})
    states, _ = _train_steps(train.make_train(c), 8)
    refreshed = 0
    for before, after in zip(states[:-1], states[1:]):
        n = int(before.updates)
        if int(after.updates) == n:  # the buffer still filling: no updates
            continue
        want = (vdi.unpair_flows(before.learner.flows) if n % 4 == 0
                else before.learner.target_flows)
        refreshed += n % 4 == 0
        jax.tree.map(np.testing.assert_array_equal, after.learner.target_flows, want)
    assert refreshed >= 2


def test_diagnostics_change_nothing_the_learner_trains_on():
    """`diagnose` (the action diagnostics, once per train step after its updates) draws with a
    key off the trainer's stream: the same train steps without it give bit-identical states;
    its metrics are in every train step's."""
    import dataclasses
    c = _pointmass_vdi(**{"min_replay_size": 8, "vdi.density_burnin": 0, "actor_burnin": 0,
                          "batch_size": 8})
    trainer = train.make_train(c)
    without = dataclasses.replace(trainer, learner=dataclasses.replace(trainer.learner,
                                                                       diagnose=None))
    states, metrics = _train_steps(trainer, 3)
    plain, plain_metrics = _train_steps(without, 3)
    same = lambda x, y: np.testing.assert_array_equal(*(
        jax.random.key_data(v) if jnp.issubdtype(v.dtype, jax.dtypes.prng_key) else v
        for v in (x, y)))
    jax.tree.map(same, states[-1], plain[-1])
    assert set(vdi.DIAGNOSTIC_METRICS) <= set(metrics[-1])
    assert not set(vdi.DIAGNOSTIC_METRICS) & set(plain_metrics[-1])
    assert 0.0 <= float(metrics[-1]["action_saturation"]) <= 1.0


def test_missing_demonstration_file_is_one_line_before_compiling(tmp_path):
    c = _pointmass_vdi(**{"demos.path": str(tmp_path / "nothing.npz")})
    with pytest.raises(imitation.DemonstrationError) as e:
        train.make_train(c)
    message = str(e.value)
    assert "\n" not in message and "nothing.npz" in message
    assert "python -m vdx.demos record" in message
    proc = run_cli("vdx.run", "--config", "experiments/pointmass_vdi.py:smoke",
                   f"--config.demos.path={tmp_path / 'nothing.npz'}",
                   "--workdir", str(tmp_path / "run"), timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("vdx.run: error: config.demos.path=") and "vdx.demos record" in line
    assert not os.path.exists(tmp_path / "run" / "checkpoints")


@pytest.mark.parametrize("field, value, accepted", [
    ("demos.every", 0, "an integer >= 1"),
    ("demos.variant", "actions", "accepted: states, states+previous_action"),
    ("demos.trajectories", (-1,), "trajectory indices"),
    ("vdi.critic_loss", "l1", "huber, squared"),
    ("vdi.temporal_smoothing", 1.0, "[0, 1)"),
    ("vdi.target_period", 0, "a positive integer"),
    ("vdi.target_period_early", 501, "a multiple of updates_per_train_step=2"),
    ("vdi.target_period", 5, "a multiple of updates_per_train_step=2"),
])
def test_config_validation_names_the_field(field, value, accepted):
    c = _experiment("pointmass_vdi")
    group, name = field.split(".")
    c[group][name] = value
    with pytest.raises(config_lib.ConfigError) as e:
        train.validate(c)
    assert f"config.{field}=" in str(e.value) and accepted in str(e.value)


def test_bc_refuses_demonstrations_without_actions():
    c = config_lib.smoke(_experiment("pointmass_bc"))
    c.demos.variant = "states+previous_action"
    with pytest.raises(imitation.DemonstrationError, match="config.demos.variant"):
        train.make_train(c)


def test_shipped_pointmass_demonstrations_are_the_scripted_path():
    spec = importlib.util.spec_from_file_location("record_scripted",
                                                  os.path.join(REPO, "demos", "record_scripted.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    shipped = demofile.load(os.path.join(REPO, "demos", "pointmass_path.npz"))
    fresh = module.record("pointmass")
    np.testing.assert_allclose(shipped.obs, fresh.obs, atol=1e-6)
    np.testing.assert_allclose(shipped.actions, fresh.actions, atol=1e-6)
    assert np.all(shipped.rewards == 0)  # no reward in the imitation task


# ------------------------------------------------------------------------------ the task
def _train_and_evaluate(name: str, seeds: int) -> tuple[dict, dict]:
    c = _experiment(name)
    c.num_seeds = seeds
    train.validate(c)
    trainer = train.make_train(c)
    state = train.init_seeds(trainer)
    evaluate = jax.jit(jax.vmap(trainer.evaluate))
    keys = jax.random.split(jax.random.key(1), seeds)
    before = {k: np.asarray(v) for k, v in evaluate(state, keys).items()}
    state, _ = trainer.sweep_chunk(c.num_train_steps)(state)
    assert not np.any(np.asarray(state.diverged))
    after = {k: np.asarray(v) for k, v in evaluate(state, keys).items()}
    return before, after


def test_vdi_reaches_the_demonstrated_states_without_reward():
    """3 seeds, 2000 train steps (4000 updates): measured 0.016 / 0.727 / 0.015 (one seed
    saturates diagonally into a wall), untrained 0.8-0.9."""
    before, after = _train_and_evaluate("pointmass_vdi", seeds=3)
    assert np.all(before["eval_demo_distance"] > 0.6), before  # untrained: stays near the start
    assert np.sum(after["eval_demo_distance"] < VDI_DISTANCE) >= 2, after  # 2 of 3 seeds
    assert np.all(after["eval_return"] == 0)  # the env pays no reward
    # the value check: Q and its fixed point along the episodes, both finite and positive
    for name in ("eval_q_value", "eval_q_fixed_point"):
        assert np.all(np.isfinite(after[name])) and np.all(after[name] > 0), (name, after)


def test_bc_with_actions_reaches_the_demonstrated_states():
    before, after = _train_and_evaluate("pointmass_bc", seeds=2)
    assert np.all(before["eval_demo_distance"] > 0.6), before
    assert np.all(after["eval_demo_distance"] < BC_DISTANCE), after


VDI_DISTANCE = 0.1  # mean over demonstrated states of the distance to the nearest visited one
BC_DISTANCE = 0.05
