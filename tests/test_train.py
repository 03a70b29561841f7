"""The scanned train_step: seeds vmapped independently, one compile, divergence freeze, counters."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.pointmass import PointMass
from vdx import config as vconfig
from vdx import presets, train


def small_config(learner="uvd", env="PointMass"):
    c = vconfig.smoke(presets.pointmass(learner))
    c.env_name = env
    c.min_replay_size = 32
    c.actor_burnin = 0
    c.policy_delay = 1
    return c


@pytest.fixture(scope="module", params=["her", "uvd"])
def trainer_and_sweep(request):
    c = small_config(request.param)
    c.num_seeds = 2
    trainer = train.make_train(c)
    c.seed = 7
    keys = train.seed_keys(c)
    state = train.init_seeds(trainer)
    chunk = trainer.sweep_chunk(40)
    state, metrics = chunk(state)
    traces_after_first_call = dict(trainer.trace_counts)
    state, metrics2 = chunk(state)
    assert trainer.trace_counts == traces_after_first_call  # the second call did not retrace
    return trainer, c, keys, state, (metrics, metrics2), traces_after_first_call


def test_seed_sweep_equals_each_seed_alone(trainer_and_sweep):
    trainer, c, keys, swept, _, _ = trainer_and_sweep
    one = jax.jit(lambda s: trainer.train_chunk(s, 40))
    for i in range(2):
        state = jax.jit(trainer.init)(keys[i])
        state, _ = one(state)
        state, _ = one(state)
        alone = jax.tree.leaves(state.learner)  # every parameter, target and optimiser state
        in_sweep = jax.tree.leaves(jax.tree.map(lambda x: x[i], swept.learner))
        assert len(alone) == len(in_sweep)
        # (float reassociation of the batched program moves the Adam-normalised flow weights by
        # up to 2e-4 over 80 steps; different seeds differ by O(0.1))
        for a, b in zip(alone, in_sweep):
            np.testing.assert_allclose(a, b, rtol=1e-2, atol=1e-3)
    # different seeds learned different parameters (the last weight matrix; scalar leaves such
    # as HER's relabel probability are the same hyper-parameter in both)
    leaf = [x for x in jax.tree.leaves(swept.learner) if x.ndim == 3][-1]
    assert not np.allclose(leaf[0], leaf[1])


def test_chunk_compiles_once_and_counts(trainer_and_sweep):
    _, c, _, state, (metrics, _), traces = trainer_and_sweep
    # train_step was traced once for the whole sweep chunk (scan body), and the second call of
    # the chunk neither retraced nor recompiled (checked in the fixture)
    assert traces["train_step"] == 1
    assert metrics["critic_loss"].shape == (2, 40)  # one device call returned all 40 steps
    np.testing.assert_array_equal(state.iteration, [80, 80])
    # updates start once the buffer holds min_replay_size transitions (4 envs x 8 steps = 32)
    first_update_step = c.min_replay_size // c.num_envs
    assert int(state.updates[0]) == 80 - first_update_step + 1
    assert np.all(np.isfinite(np.asarray(metrics["critic_loss"])))


def test_learning_rate_and_noise_are_sweepable_leaves():
    c = small_config("uvd")
    c.num_seeds = 3
    c.sweep.critic_lr = [1e-4, 1e-3, 1e-2]
    c.sweep.exploration_noise = [0.0, 0.1, 1.0]
    train.validate(c)
    trainer = train.make_train(c)
    state = train.init_seeds(trainer)
    np.testing.assert_allclose(state.hparams["critic_lr"], [1e-4, 1e-3, 1e-2], rtol=1e-6)
    np.testing.assert_allclose(state.learner.ac.critic_opt.hyperparams["learning_rate"],
                               [1e-4, 1e-3, 1e-2], rtol=1e-6)
    state, _ = trainer.sweep_chunk(20)(state)
    # noise 0 explores with the deterministic policy: actions in the buffer equal the policy's
    actions = np.asarray(state.buffer.data.action[:, :20])
    spread = [np.std(actions[i]) for i in range(3)]
    assert spread[0] < spread[1] < spread[2]


def test_divergent_seed_is_frozen_and_reported_while_the_other_learns():
    c = small_config("td3")
    c.num_seeds = 2
    c.sweep.critic_lr = [1e-3, 1e30]
    trainer = train.make_train(c)
    c.seed = 1
    state, metrics = trainer.sweep_chunk(60)(train.init_seeds(trainer))
    assert int(state.diverged[1]) == 1 and int(state.diverged[0]) == 0
    assert trainer.diverged_loss_names[int(state.diverged_loss[1])] in (
        "critic_loss", "actor_loss", "parameters")
    assert 0 < int(state.diverged_iteration[1]) < 60
    for leaf in jax.tree.leaves(state.learner):  # the frozen seed's learner stays finite
        assert np.all(np.isfinite(np.asarray(leaf[1])))
    assert np.all(np.isfinite(np.asarray(metrics["critic_loss"][0])))
    # the healthy seed kept updating; the frozen one stopped counting updates
    assert int(state.updates[0]) > int(state.updates[1])


def test_evaluation_reports_both_success_definitions():
    c = small_config("her")
    trainer = train.make_train(c)
    state = jax.jit(trainer.init)(jax.random.key(0))
    metrics = jax.jit(trainer.evaluate)(state, jax.random.key(1))
    assert set(metrics) >= {"eval_return", "eval_success_any", "eval_success_final"}
    assert float(metrics["eval_success_any"]) >= float(metrics["eval_success_final"])


@pytest.mark.parametrize("learner", ["her", "uvd"])
def test_compiled_chunk_never_copies_the_replay_buffer(learner):
    """A train step writes its transitions into the donated buffer in place and samples from it:
    no copy in the compiled sweep chunk is as large as one of the buffer's fields (issue 14: no
    whole-buffer copies per step). The copies XLA keeps are of parameters and small batches."""
    import re

    c = vconfig.smoke(presets.pointmass(learner))
    c.num_envs, c.updates_per_train_step, c.num_seeds = 4, 4, 2
    trainer = train.make_train(c)
    abstract = jax.eval_shape(lambda: train.init_seeds(trainer))
    text = trainer.sweep_chunk(3).lower(abstract).compile().as_text()
    copies = [int(np.prod([int(d) for d in dims.split(",") if d]))
              for dims in re.findall(r"= \w+\[([\d,]*)\]\S* copy\(", text)]
    field_sizes = [int(np.prod(x.shape)) for x in jax.tree.leaves(abstract.buffer)
                   if x.ndim >= 3]  # (seeds, envs, slots, ...) data fields
    assert copies and field_sizes and min(field_sizes) >= c.num_seeds * c.replay_size
    assert max(copies) < min(field_sizes), (max(copies), min(field_sizes))


def test_unclipped_behaviour_action_is_stored_while_the_env_gets_it_clipped():
    """store_unclipped_action (the authors' replay): the buffer keeps policy + noise as drawn,
    beyond [-1, 1]; the env steps with the clipped action either way (same states, same seed)."""
    def rollout(store_unclipped):
        c = small_config("td3")
        c.min_replay_size = 10_000  # acting only: no update changes the policy
        c.exploration_noise = 2.0
        c.store_unclipped_action = store_unclipped
        trainer = train.make_train(c)
        state = trainer.init(jax.random.key(3))
        state, _ = trainer.train_chunk(state, 20)
        rows = int(state.buffer.rows_filled)
        return jax.tree.map(lambda x: np.asarray(x[:rows]), state.buffer.data)

    clipped, unclipped = rollout(False), rollout(True)
    assert np.abs(clipped.action).max() == 1.0
    assert np.abs(unclipped.action).max() > 1.5  # sigma 2: most components are beyond the range
    np.testing.assert_array_equal(np.clip(unclipped.action, -1.0, 1.0), clipped.action)
    np.testing.assert_array_equal(unclipped.next_obs, clipped.next_obs)


class _NarrowPointMass(PointMass):
    """A point mass whose action space is [-0.25, 0.25]^2 and whose reward is the largest
    |action| component the env was given (what the trainer hands it, made visible)."""

    @property
    def action_range(self):
        return -0.25 * np.ones(2, np.float32), 0.25 * np.ones(2, np.float32)

    def step(self, state, action):
        return super().step(state, action).replace(reward=jnp.max(jnp.abs(action)))


@pytest.mark.parametrize("scale_actions", [True, False])
def test_the_env_gets_the_learners_actions_on_its_own_action_range(scale_actions):
    """scale_actions (Fujimoto's max_action * tanh, gymnasium's RescaleAction): the env is given
    the learner's [-1, 1] action mapped onto its range, in training, evaluation and the recorded
    policy, while the replay keeps the learner's own action; False passes it as is."""
    c = small_config("td3")
    c.min_replay_size = 10_000  # acting only
    c.random_action_steps = 10_000  # uniform in [-1, 1]: |a| > 0.25 in most steps
    c.scale_actions = scale_actions
    trainer = train.make_train(c, _NarrowPointMass(goals=False))
    state = trainer.init(jax.random.key(3))
    state, metrics = trainer.train_chunk(state, 20)
    given = np.asarray(metrics["train_reward"])  # per step, mean over envs: max |action| given
    stored = np.abs(np.asarray(state.buffer.data.action[:int(state.buffer.rows_filled)]))
    assert stored.max() > 0.9  # the learner's actions, unscaled
    if scale_actions:
        assert given.max() <= 0.25 + 1e-6 and given.mean() > 0.1
    else:
        assert given.mean() > 0.5  # uniform in [-1, 1]^2: E max |a_i| = 2/3
    ret = trainer.evaluate(state, jax.random.key(0))["eval_return"]  # sum over 50 steps
    policy = train.seed_policy(trainer, jax.tree.map(lambda x: x[None], state))
    action = policy(state.env_state.obs, state.env_state.desired_goal)
    expected = trainer.act(state, state.env_state.obs, state.env_state.desired_goal)
    np.testing.assert_allclose(action, 0.25 * expected if scale_actions else expected,
                               rtol=1e-6)
    assert float(ret) <= (0.25 + 1e-6) * 50 or not scale_actions


def test_imitation_learners_refuse_scaled_actions_on_a_narrow_action_range():
    """Their demonstrations hold the env's own actions (Humanoid's in [-0.4, 0.4]): scaling the
    learner's actions would compare two spaces. A one-line error before anything compiles."""
    c = vconfig.smoke(presets.pointmass_imitation("bc"))
    with pytest.raises(vconfig.ConfigError, match=r"config.scale_actions=True is invalid: "
                                                  r"accepted: False for learner bc"):
        train.make_train(c, _NarrowPointMass(goals=False))
