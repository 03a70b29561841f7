"""GAIL (vdx/agents/gail.py): GAE, the PPO losses, the Gaussian policy's log-probability and
entropy, the discriminator loss (cross-entropy, entropy bonus, gradient penalty) and reward
against hand-computed values on tiny batches; the on-policy shape of the learner interface (the
trainer hands an update the train step's rollout, time-major, with the behaviour extras); the
config checks; and the small imitation task of tests/test_vdi.py (the goal-less point mass and
its scripted path, no reward), where GAIL's policy reaches the demonstrated states and an
untrained one does not."""

from __future__ import annotations

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import experiment as _experiment

from vdx import agents, presets, train
from vdx import config as config_lib
from vdx.agents import gail, imitation
from vdx.agents.base import Learner, Sample


# ------------------------------------------------------------------------------ pure functions
def test_gae_bootstraps_through_time_limits_and_cuts_at_episode_ends():
    """gamma 0.9, lambda 0.5 (gamma lambda = 0.45). Env 0 terminates at t = 2: deltas
    1 + 0.9 * 1 - 0.5 = 1.4, 2 + 0.9 * 1.5 - 1 = 2.35, 3 - 1.5 = 1.5; A_2 = 1.5,
    A_1 = 2.35 + 0.45 * 1.5 = 3.025, A_0 = 1.4 + 0.45 * 3.025 = 2.76125. Env 1 hits a time limit
    at t = 1 (done, not terminated: bootstrapped from V(s'_1) = 2, the trace cut): deltas 2.8;
    A = [2.8 + 0.45 * 2.8, 2.8, 2.8]; the rollout's end (t = 2) bootstraps too."""
    rewards = jnp.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])  # (T=3, N=2)
    values = jnp.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    next_values = jnp.array([[1.0, 2.0], [1.5, 2.0], [2.0, 2.0]])
    terminated = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    done = jnp.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    adv, ret = gail.gae(rewards, values, next_values, terminated, done, 0.9, 0.5)
    np.testing.assert_allclose(adv, [[2.76125, 4.06], [3.025, 2.8], [1.5, 2.8]], rtol=1e-6)
    np.testing.assert_allclose(ret, [[3.26125, 4.06], [4.025, 2.8], [3.0, 2.8]], rtol=1e-6)
    # lambda 1: the discounted return to the episode end (Monte Carlo minus V)
    adv1, _ = gail.gae(rewards, values, next_values, terminated, done, 0.9, 1.0)
    np.testing.assert_allclose(adv1[0, 0], 1 + 0.9 * 2 + 0.81 * 3 - 0.5, rtol=1e-6)


def test_ppo_losses_clipped_surrogate_value_and_entropy():
    """ratios [1, 1.5, 0.5], advantages [1, 2, -1], clip 0.2: min(rho A, clip(rho) A) =
    [1, min(3, 2.4), min(-0.5, -0.8)] = [1, 2.4, -0.8] -> policy loss -2.6 / 3; values [1, 2, 3]
    vs returns [1.5, 2, 2]: 0.5 * (0.25 + 0 + 1) / 3; entropy of log std [0, log 2]:
    log 2 + 2 * 0.5 * (log(2 pi) + 1)."""
    log_prob = jnp.log(jnp.array([1.0, 1.5, 0.5]))
    old = jnp.zeros(3)
    adv = jnp.array([1.0, 2.0, -1.0])
    pl, vl, ent = gail.ppo_losses(log_prob, old, adv, jnp.array([1.0, 2.0, 3.0]),
                                  jnp.array([1.5, 2.0, 2.0]), jnp.log(jnp.array([1.0, 2.0])),
                                  0.2)
    assert float(pl) == pytest.approx(-2.6 / 3, rel=1e-6)
    assert float(vl) == pytest.approx(0.5 * 1.25 / 3, rel=1e-6)
    assert float(ent) == pytest.approx(math.log(2) + math.log(2 * math.pi) + 1, rel=1e-6)
    # no advantage, no policy loss; ratio 1 and a positive advantage: -A
    assert float(gail.ppo_losses(log_prob, old, jnp.zeros(3), jnp.zeros(3), jnp.zeros(3),
                                 jnp.zeros(2), 0.2)[0]) == 0.0


def test_gaussian_log_prob_and_entropy():
    x, mean, log_std = jnp.array([1.0, -1.0]), jnp.array([0.0, 0.0]), jnp.log(jnp.array([1., 2.]))
    # log N(1; 0, 1) + log N(-1; 0, 4) = (-0.5 - 0.5 log 2pi) + (-0.125 - log 2 - 0.5 log 2pi)
    want = -0.625 - math.log(2) - math.log(2 * math.pi)
    assert float(gail.gaussian_log_prob(x, mean, log_std)) == pytest.approx(want, rel=1e-6)
    assert float(gail.gaussian_entropy(jnp.zeros(3))) == pytest.approx(
        1.5 * (math.log(2 * math.pi) + 1), rel=1e-6)


def test_discriminator_loss_cross_entropy_entropy_bonus_and_gradient_penalty():
    """A linear discriminator l(x) = 3 x_0 + 4 x_1: demo rows [1, 0], [0, 0] (logits 3, 0,
    label 1), agent rows [0, 1], [0, -0.5] (logits 4, -2, label 0). Cross-entropy
    mean(-log sigmoid(3), -log sigmoid(0)) + mean(-log(1 - sigmoid(4)), -log(1 - sigmoid(-2)));
    entropy the mean Bernoulli entropy of the 4 logits; the gradient is (3, 4) everywhere, so
    the penalty is (5 - 1)^2 = 16."""
    w = jnp.array([3.0, 4.0])
    logit_fn = lambda x: x @ w
    demo = jnp.array([[1.0, 0.0], [0.0, 0.0]])
    agent = jnp.array([[0.0, 1.0], [0.0, -0.5]])
    sig = lambda l: 1.0 / (1.0 + np.exp(-l))
    ce = np.mean([-np.log(sig(3.0)), -np.log(sig(0.0))]) + np.mean(
        [-np.log(1 - sig(4.0)), -np.log(1 - sig(-2.0))])
    p = sig(np.array([3.0, 0.0, 4.0, -2.0]))
    h = np.mean(-p * np.log(p) - (1 - p) * np.log(1 - p))
    total, (got_ce, got_h, pen) = gail.discriminator_losses(logit_fn, demo, agent, 0.1, 10.0,
                                                           jax.random.key(0))
    assert float(got_ce) == pytest.approx(ce, rel=1e-5)
    assert float(got_h) == pytest.approx(h, rel=1e-5)
    assert float(pen) == pytest.approx(16.0, rel=1e-5)
    assert float(total) == pytest.approx(ce - 0.1 * h + 160.0, rel=1e-5)
    # without a penalty weight the penalty is not computed
    _, (_, _, off) = gail.discriminator_losses(logit_fn, demo, agent, 0.0, 0.0, jax.random.key(0))
    assert float(off) == 0.0


def test_discriminator_rewards():
    l = jnp.array([0.0, 2.0])
    s2 = 1.0 / (1.0 + math.exp(-2.0))
    np.testing.assert_allclose(gail.discriminator_reward(l, "positive"),
                               [math.log(2), -math.log(1 - s2)], rtol=1e-6)
    np.testing.assert_allclose(gail.discriminator_reward(l, "negative"),
                               [-math.log(2), math.log(s2)], rtol=1e-5)
    np.testing.assert_allclose(gail.discriminator_reward(l, "logit"), [0.0, 2.0])


# ------------------------------------------------------------------------------ the interface
def _probe_learner(config, env):
    """An on-policy toy: its behaviour returns the observation as an extra; its update reports
    how the rollout it got relates to what the trainer stepped."""
    def init(keys, hparams):
        return {"w": jnp.zeros(())}

    def behaviour(state, obs, goal, key):
        return 2.0 * jax.random.uniform(key, obs.shape[:-1] + (env.action_size,)) - 1.0, {
            "seen": obs}

    def update(state, draw, keys, update_index):
        r = draw("rollout", keys[0])
        tr = r.transitions
        return {"w": state["w"] + 1.0}, {
            "probe_loss": jnp.float32(0.0),
            "extras_match": jnp.max(jnp.abs(r.extras["seen"] - tr.obs)),
            "rows": jnp.float32(tr.obs.shape[0]), "envs": jnp.float32(tr.obs.shape[1]),
            "dones": jnp.sum(r.done),
            "continuity": jnp.max(jnp.abs((tr.obs[1:] - tr.next_obs[:-1]) * (1 - r.done[:-1, :, None])))}

    return Learner(name="probe", samples={"rollout": Sample(batch_size=1, rollout=True)},
                   losses=("probe_loss",), init=init, update=update,
                   act=lambda state, obs, goal, b: jnp.zeros(obs.shape[:-1] + (env.action_size,)),
                   behaviour=behaviour, num_init_keys=1, num_update_keys=1)


def test_an_on_policy_learner_gets_the_train_steps_rollout(monkeypatch):
    monkeypatch.setitem(agents.LEARNERS, "probe", types.SimpleNamespace(
        HYPERPARAMETERS={}, make=_probe_learner))
    c = config_lib.smoke(presets.pointmass_imitation("td3"))
    c.learner, c.num_envs, c.env_steps_per_train_step, c.min_replay_size = "probe", 3, 40, 0
    c.batch_size = 1
    trainer = train.make_train(c)
    state, metrics = trainer.sweep_chunk(2)(train.init_seeds(trainer))
    m = {k: np.asarray(v)[0] for k, v in metrics.items()}
    assert np.all(m["rows"] == 40) and np.all(m["envs"] == 3)  # time-major (k, N)
    assert np.all(m["extras_match"] == 0)  # the behaviour's extras beside the transition
    assert np.all(m["dones"] >= 3)  # 30-step episodes: every env ends once in 40 steps
    assert np.all(m["continuity"] == 0)  # row t + 1 continues row t unless the episode ended
    assert float(np.asarray(state.learner["w"])[0]) == 2.0


def test_gail_declares_the_rollout_and_acts_with_its_own_gaussian():
    c = _experiment("pointmass_gail", "smoke")
    train.validate(c)
    trainer = train.make_train(c)
    learner = trainer.learner
    assert learner.uses_rollout and learner.behaviour is not None
    state = learner.init(tuple(jax.random.split(jax.random.key(0), 2)), train.default_hparams(c))
    obs = jnp.array([[-0.8, 0.0], [0.5, 0.5]])
    action, extras = learner.behaviour(state, obs, jnp.zeros((2, 0)), jax.random.key(3))
    assert np.all(np.abs(np.asarray(action)) <= 1.0)
    np.testing.assert_allclose(action, jnp.clip(extras["raw_action"], -1, 1))
    s = jnp.clip(imitation.normalize(obs, (0, 1), state.norm_low, state.norm_high), -5, 5)
    mean, log_std = gail.GaussianPolicy(2, tuple(c.actor_hidden), c.activation,
                                        c.gail.init_log_std).apply(
        {"params": state.agent["policy"]}, s)
    np.testing.assert_allclose(extras["log_prob"],
                               gail.gaussian_log_prob(extras["raw_action"], mean, log_std),
                               rtol=1e-6)
    np.testing.assert_allclose(learner.act(state, obs, None, False), jnp.clip(mean, -1, 1))


@pytest.mark.parametrize("field, value, accepted", [
    ("gail.reward", "wasserstein", "positive, negative, logit"),
    ("gail.discriminator_input", "action", "state, state_action"),
    ("gail.gae_lambda", 1.5, "[0, 1]"),
    ("gail.epochs", 0, "a positive integer"),
    ("gail.gradient_penalty", -1.0, ">= 0"),
    ("batch_size", 100, "a divisor of num_envs * env_steps_per_train_step = 480"),
    ("updates_per_train_step", 2, "accepted for learner gail: 1"),
])
def test_config_validation_names_the_field(field, value, accepted):
    c = _experiment("pointmass_gail")
    c.update_from_flattened_dict({field: value})
    with pytest.raises(config_lib.ConfigError) as e:
        train.validate(c)
    message = str(e.value)
    assert f"config.{field}=" in message and accepted in message and "\n" not in message


# ------------------------------------------------------------------------------ the task
def test_gail_reaches_the_demonstrated_states_without_reward():
    """3 seeds, 150 iterations of 16 envs x 30 steps (72k env steps): measured 0.012 / 0.019 /
    0.016 from 100 iterations on; untrained 1.05-1.19."""
    c = _experiment("pointmass_gail")
    c.num_seeds = 3
    train.validate(c)
    trainer = train.make_train(c)
    state = train.init_seeds(trainer)
    evaluate = jax.jit(jax.vmap(trainer.evaluate))
    keys = jax.random.split(jax.random.key(1), 3)
    before = {k: np.asarray(v) for k, v in evaluate(state, keys).items()}
    state, metrics = trainer.sweep_chunk(c.num_train_steps)(state)
    assert not np.any(np.asarray(state.diverged))
    after = {k: np.asarray(v) for k, v in evaluate(state, keys).items()}
    assert np.all(before["eval_demo_distance"] > 0.6), before
    assert np.all(after["eval_demo_distance"] < GAIL_DISTANCE), after
    assert np.all(after["eval_return"] == 0)  # the env pays no reward
    # the discriminator is not beaten flat: the agent's states still look partly demonstrated
    assert np.all(np.asarray(metrics["gail_reward"])[:, -10:].mean(axis=1) > 0.3)


GAIL_DISTANCE = 0.05  # mean over demonstrated states of the distance to the nearest visited one
