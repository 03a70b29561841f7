"""The authors' Figure 2 protocol (issue 16; docs/design.md "Deviations from the authors' code"):
HER's reward and relabelling probability, goal shuffling for UVD only, the Slide observation
normaliser, evaluation of the target actor, and the Fetch preset that sets them. The actor /
target schedule and torch's RMSprop are tested in tests/test_td3.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from vdx import buffers, config as config_lib, presets, train
from vdx.agents import her, td3, uvd
from vdx.agents.base import Transition

B = 4
# PointMass: 2-D positions, reward -(d > 0.1)
NEXT_AG = np.array([[0.0, 0.0], [0.5, 0.5], [0.9, -0.9], [0.2, 0.0]], np.float32)
FUTURE_AG = np.array([[0.05, 0.0], [0.5, 0.55], [0.0, 0.0], [-0.8, 0.3]], np.float32)
GOAL = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.02], [0.2, 0.05]], np.float32)


def _pointmass(learner, **settings):
    c = config_lib.smoke(presets.pointmass(learner))
    c.batch_size = B
    for path, value in settings.items():
        node, *rest = path.split("__")
        if rest:
            c[node][rest[0]] = value
        else:
            c[node] = value
    train.validate(c)
    return c, envs.make("PointMass")


def _batch(goal=GOAL, next_ag=NEXT_AG):
    obs = np.array([[0.1, 0.1], [0.4, 0.5], [0.8, -0.8], [0.2, 0.1]], np.float32)
    return Transition(obs=jnp.asarray(obs), desired_goal=jnp.asarray(goal),
                      action=jnp.full((B, 2), 0.3), reward=jnp.full((B,), -1.0),
                      terminated=jnp.zeros((B,)), next_obs=jnp.asarray(next_ag),
                      next_achieved_goal=jnp.asarray(next_ag))


def _learner_update(c, env, module, batch, future, update_index=20_000):
    learner = module.make(c, env)
    state = learner.init(tuple(jax.random.split(jax.random.key(0), learner.num_init_keys)),
                         {**train.default_hparams(c),  # the config's; learning rates 0.01
                          **{k: jnp.float32(0.01) for k in module.HYPERPARAMETERS
                             if k.endswith("_lr")}})
    fut = batch.replace(next_achieved_goal=jnp.asarray(FUTURE_AG))
    pair = buffers.FutureSample(now=batch, future=fut, offset=jnp.zeros((B,), jnp.int32),
                                weight=jnp.ones((B,)), horizon=jnp.ones((B,), jnp.int32))
    draw = lambda name, key: pair if (name == "density" or future) else batch
    keys = tuple(jax.random.split(jax.random.key(1), learner.num_update_keys))
    new, metrics = learner.update(state, draw, keys, jnp.int32(update_index))
    return learner, state, new, metrics


def test_authors_her_reward_is_zero_for_every_relabelled_sample():
    """fetch.py:98-100: compute_reward(AG_future, goal after replacement)."""
    env = envs.make("PointMass")
    replaced = np.array([True, False, True, False])
    goal = np.where(replaced[:, None], FUTURE_AG, GOAL)
    authors = her.relabelled_reward(env, "future_achieved", NEXT_AG, FUTURE_AG, goal)
    standard = her.relabelled_reward(env, "recomputed", NEXT_AG, FUTURE_AG, goal)
    # by hand: rows 0, 2 relabelled -> 0; row 1 kept: |(0.5,0.55) - 0| > 0.1 -> -1; row 3 kept:
    # |(-0.8,0.3) - (0.2,0.05)| > 0.1 -> -1 (although step t itself reached the goal: d = 0.05)
    np.testing.assert_array_equal(authors, [0.0, -1.0, 0.0, -1.0])
    # standard HER: |NEXT_AG - goal| = 0.05, 0.71, 1.27, 0.05 -> 0, -1, -1, 0
    np.testing.assert_array_equal(standard, [0.0, -1.0, -1.0, 0.0])


@pytest.mark.parametrize("mode,expected", [("future_achieved", 0.0), ("recomputed", -0.5)])
def test_her_update_regresses_to_the_configured_reward(mode, expected):
    """Every goal relabelled (p = 1), gamma ~ 0 so the critic target is the reward: the authors'
    reward is 0 for all rows; the standard one -(|NEXT_AG - FUTURE_AG| > 0.1) = 0, -1, -1, 0."""
    c, env = _pointmass("her", gamma=1e-6, her__relabel_probability=1.0, her__reward=mode)
    _, _, _, metrics = _learner_update(c, env, her, _batch(), future=True)
    assert float(metrics["target_mean"]) == pytest.approx(expected, abs=1e-4)


def test_relabel_probability_is_the_authors_one_minus_one_over_her_k():
    assert presets.fetch("push", "her").her.relabel_probability == 0.75
    replaced = her.relabel(jax.random.key(0), jnp.zeros((200_000, 2)), jnp.ones((200_000, 2)),
                           0.75)
    assert float(jnp.mean(replaced[:, 0])) == pytest.approx(0.75, abs=0.005)


@pytest.mark.parametrize("module", [td3, her])
def test_shuffle_goals_is_ignored_by_td3_and_her(module):
    """The authors' TD3 and HER parameters have no shuffle_goals (workflow/util.py:11 drops it):
    their updates do not depend on uvd.shuffle_goals, HER's not after relabelling either."""
    name = module.__name__.rsplit(".", 1)[-1]
    outs = []
    for shuffle in (False, True):
        c, env = _pointmass(name, uvd__shuffle_goals=shuffle)
        outs.append(_learner_update(c, env, module, _batch(), future=module is her)[2])
    for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1])):
        np.testing.assert_array_equal(a, b)


def test_uvd_shuffles_the_critics_goals_and_not_the_actors():
    """uvd.py:100-103 permutes the critic batch's goals; the actor loss (uvd.py:246) takes the
    unshuffled batch. The reported actor loss is -mean Q_1(s, mu(s)) under the stepped critic,
    so it can be recomputed with the original goals."""
    goal = np.array([[0.9, 0.9], [-0.9, 0.9], [0.9, -0.9], [-0.9, -0.9]], np.float32)
    res = {}
    for shuffle in (False, True):
        c, env = _pointmass("uvd", uvd__shuffle_goals=shuffle)
        res[shuffle] = _learner_update(c, env, uvd, _batch(goal=goal), future=False)
    _, old, new, metrics = res[True]
    assert float(metrics["critic_loss"]) != pytest.approx(float(res[False][3]["critic_loss"]))
    ac = td3.make_actor_critic(c, env, default_critic_output=uvd.CRITIC_OUTPUT)
    batch = _batch(goal=goal)
    own = td3.actor_loss(ac, old.ac.actor, new.ac.critic, td3.goal_state(batch.obs, goal))
    perm = jax.random.permutation(
        jax.random.split(jax.random.split(jax.random.key(1), 3)[1], 3)[2], goal, axis=0)
    assert not np.array_equal(perm, goal)  # (the permutation the update drew moves goals)
    shuffled = td3.actor_loss(ac, old.ac.actor, new.ac.critic, td3.goal_state(batch.obs, perm))
    assert float(metrics["actor_loss"]) == pytest.approx(float(own), rel=1e-5)
    assert float(metrics["actor_loss"]) != pytest.approx(float(shuffled), rel=1e-3)


def test_slide_normaliser_by_hand_and_the_flows_target_in_its_coordinates():
    """fetch.py:41-61: positions - (0.75, 0.5, 0.45) then / (1.25, 0.5, 0.45), rotations / pi,
    linear velocities / 0.08, finger velocities / 0.025."""
    from envs.fetch import slide_normalize
    obs = np.arange(25, dtype=np.float32) / 10
    goal = np.array([1.5, 0.75, 0.42], np.float32)
    n_obs, n_goal = slide_normalize(jnp.asarray(obs), jnp.asarray(goal))
    np.testing.assert_allclose(n_goal, [(1.5 - 0.75) / 1.25, (0.75 - 0.5) / 0.5,
                                        (0.42 - 0.45) / 0.45], rtol=1e-6)
    want = obs.astype(np.float64).copy()
    want[:6] -= [0.75, 0.5, 0.45, 0.75, 0.5, 0.45]
    want[:9] /= [1.25, 0.5, 0.45] * 3
    want[11:14] /= np.pi
    want[14:17] /= 0.08
    want[20:23] /= 0.08
    want[23:25] /= 0.025
    np.testing.assert_allclose(n_obs, want, rtol=1e-5, atol=1e-6)

    c = presets.fetch("slide", "uvd")
    assert c.observation_normalizer == "fetch_slide"
    env = envs.make("FetchSlide")
    ac = td3.make_actor_critic(c, env)
    x = uvd.network_density_target(ac, env, jnp.asarray(goal), jnp.asarray(obs))
    np.testing.assert_allclose(x, [(1.5 - obs[3]) / 1.25, (0.75 - obs[4]) / 0.5], rtol=1e-5)
    np.testing.assert_allclose(ac.state(jnp.asarray(obs), jnp.asarray(goal)),
                               np.concatenate([n_goal, n_obs]), rtol=1e-6)


@pytest.mark.parametrize("eval_policy", ["online", "target"])
def test_evaluation_acts_with_the_configured_actor(eval_policy):
    c, env = _pointmass("td3", eval_policy=eval_policy)
    learner = td3.make(c, env)
    state = learner.init(tuple(jax.random.split(jax.random.key(0), 2)),
                         {"actor_lr": 1e-3, "critic_lr": 1e-3})
    other = jax.tree.map(lambda x: x + 0.3, state.actor)
    state = state.replace(actor=other)  # now mu != mu'
    obs, goal = jnp.asarray([[0.1, -0.2]]), jnp.asarray([[0.5, 0.5]])
    ac = td3.make_actor_critic(c, env)
    s = td3.goal_state(obs, goal)
    expected = ac.policy(state.target_actor if eval_policy == "target" else state.actor, s)
    np.testing.assert_allclose(learner.act(state, obs, goal, False), expected, rtol=1e-6)
    np.testing.assert_allclose(learner.act(state, obs, goal, True),  # behaviour: mu' always
                               ac.policy(state.target_actor, s), rtol=1e-6)


def test_fetch_preset_holds_the_corrections_and_figure_1_configs_keep_theirs():
    for task, (lr, factor, normalizer) in {
            "push": (8e-4, 0.02, ""), "slide": (8e-4, 0.1, "fetch_slide"),
            "slide_noise": (8e-4, 0.1, "fetch_slide"),
            "push_small_goal": (2e-4, 0.02, "")}.items():
        for learner in ("td3", "her", "uvd"):
            c = presets.fetch(task, learner)
            # UVD: the code's rate; TD3 and HER: the paper's Table 1 rate on every task (issue 23)
            want = lr if learner == "uvd" else 2e-4
            assert (c.actor_lr, c.critic_lr, c.uvd.reward_factor) == (want, want, factor)
            assert c.observation_normalizer == normalizer
            assert c.uvd.shuffle_goals == (task == "slide")
            assert (c.policy_delay, c.target_delay, c.optimizer) == (1, 2, "rmsprop_torch")
            assert (c.critic_hidden, c.actor_hidden) == ((500, 500), (400, 400))
            assert (c.her.reward, c.eval_policy) == ("future_achieved", "target")
    for c in (presets.pointmass("her"), presets.cliffwalk("uvd")):
        assert (c.policy_delay, c.target_delay, c.her.relabel_probability) == (2, 2, 0.8)
        assert (c.her.reward, c.eval_policy, c.observation_normalizer) == ("recomputed",
                                                                           "online", "")
        assert not c.uvd.shuffle_goals


@pytest.mark.parametrize("field,value", [("her.reward", "zero"), ("eval_policy", "mean"),
                                         ("observation_normalizer", "slide"),
                                         ("optimizer", "torch"), ("target_delay", 0)])
def test_new_options_fail_in_one_line(field, value):
    c = presets.fetch("push", "her")
    c.update_from_flattened_dict({field: value})
    with pytest.raises(config_lib.ConfigError) as err:
        train.validate(c)
    assert f"config.{field}=" in str(err.value) and "\n" not in str(err.value)


def test_her_at_relabel_probability_0_is_td3_and_one_sweep_holds_both():
    """Figure 2's TD3 and TD3+HER in one compiled program (issue 24, item 2): swept over
    `relabel_probability`, the p = 0 seed (the "recomputed" reward) is TD3 update for update
    (the same batches, target noise and rewards) while the p = 0.8 seed learns otherwise."""
    def run(learner, relabel=None):
        c = config_lib.smoke(presets.pointmass(learner))
        c.update_from_flattened_dict({"learner": learner, "num_seeds": 2, "min_replay_size": 32,
                                      "actor_burnin": 0, "policy_delay": 1})
        if relabel is not None:
            c.sweep.relabel_probability = relabel
        train.validate(c)
        trainer = train.make_train(c)
        state, metrics = trainer.sweep_chunk(30)(train.init_seeds(trainer))
        learner_state = state.learner.ac if learner == "her" else state.learner
        return jax.tree.map(np.asarray, (learner_state, metrics["critic_loss"]))

    (swept, swept_loss), (plain, plain_loss) = run("her", [0.0, 0.8]), run("td3")
    assert float(np.abs(swept_loss[1] - swept_loss[0]).max()) > 1e-3  # the two seeds differ
    for a, b in zip(jax.tree.leaves(swept), jax.tree.leaves(plain)):
        np.testing.assert_allclose(a[0], b[0], rtol=1e-5, atol=1e-6)  # p = 0: TD3's seed 0
    np.testing.assert_allclose(swept_loss[0], plain_loss[0], rtol=1e-5, atol=1e-7)
    # (the p = 0.8 seed is HER's own: seeds of a sweep are independent, tests/test_train.py)
