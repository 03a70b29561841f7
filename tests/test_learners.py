"""The learner interface: a learner is one module plus a registry entry; the trainer knows it
only through `vdx.agents.base.Learner`."""

import os
import re
import types

import jax
import jax.numpy as jnp
import numpy as np

from vdx import agents, optim, presets, train
from vdx import config as config_lib
from vdx.agents.base import Learner, Sample

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_trainer_has_no_branch_on_a_learner_name():
    for module in ("vdx/train.py", "vdx/loop.py"):
        source = open(os.path.join(REPO, module)).read()
        assert not re.search(r"learner\s*==|learner\s+in\s+\(", source), module
        for name in agents.LEARNERS:
            assert f'"{name}"' not in source, (module, name)


def _still_learner(config, env):
    """A toy learner: a linear policy pushed towards the zero action on uniform transitions."""
    optimizer = optim.make_optimizer("adam", 1e-2)

    def init(keys, hparams):
        w = 0.5 * jax.random.normal(keys[0], (env.observation_size + env.goal_size,
                                              env.action_size))
        return {"w": w, "opt": optim.set_learning_rate(optimizer.init(w), hparams["still_lr"])}

    def act(state, obs, goal, behaviour):
        return jnp.tanh(jnp.concatenate([goal, obs], -1) @ state["w"])

    def update(state, draw, keys, update_index):
        batch = draw("batch", keys[0])
        loss_fn = lambda w: (jnp.mean(act({"w": w}, batch.obs, batch.desired_goal, False) ** 2),
                             None)
        w, opt, loss, _ = optim.gradient_step(loss_fn, state["w"], state["opt"], optimizer)
        return {"w": w, "opt": opt}, {"still_loss": loss}

    return Learner(name="still", samples={"batch": Sample(batch_size=config.batch_size)},
                   losses=("still_loss",), init=init, update=update, act=act,
                   num_init_keys=1, num_update_keys=1)


def test_a_new_learner_is_one_module_and_a_registry_entry(monkeypatch):
    module = types.SimpleNamespace(HYPERPARAMETERS={"still_lr": "actor_lr"}, make=_still_learner)
    monkeypatch.setitem(agents.LEARNERS, "still", module)
    c = config_lib.smoke(presets.pointmass("td3"))
    c.learner, c.num_seeds = "still", 2
    c.sweep.still_lr = [1e-2, 1e-7]  # its own hyper-parameter is sweepable per seed
    train.validate(c)
    trainer = train.make_train(c)
    assert trainer.diverged_loss_names == ("none", "still_loss", "parameters")
    initial_w = np.asarray(train.init_seeds(trainer).learner["w"])
    state, metrics = trainer.sweep_chunk(100)(train.init_seeds(trainer))
    assert np.asarray(state.updates).tolist() == [100 - 64 // 4 + 1] * 2
    norm = np.asarray(metrics["action_norm"])
    assert norm[0, -1] < 0.5 * norm[0, 0]  # learning rate 1e-2: the policy goes still
    np.testing.assert_allclose(state.learner["w"][1], initial_w[1], atol=1e-4)  # lr 1e-7
    assert not np.allclose(state.learner["w"][0], initial_w[0], atol=1e-2)
    ev = jax.jit(jax.vmap(trainer.evaluate))(state, jax.random.split(jax.random.key(0), 2))
    assert ev["eval_return"].shape == (2,)


def test_registry_modules_declare_the_interface():
    for name, module in agents.LEARNERS.items():
        assert callable(module.make), name
        for field in module.HYPERPARAMETERS.values():  # each default names a real config field
            node = config_lib.base_config()
            for part in field.split("."):
                node = node[part]
            assert isinstance(node, float), (name, field)
        learner = module.make(config_lib.smoke(presets.pointmass(name)), train.make_train(
            config_lib.smoke(presets.pointmass(name))).env)
        assert learner.name == name and learner.losses and learner.samples
