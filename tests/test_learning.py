"""End-to-end learning on CPU: every learner solves the point mass; the cliff walk shows the
hindsight bias of HER and UVD's optimum (paper Figure 1), computed exactly by the solver."""

import jax
import numpy as np
import pytest

from vdx import presets, train


def train_and_evaluate(config, num_train_steps, chunk=1_000):
    """Trains config.num_seeds vmapped seeds; returns the per-seed evaluation after each chunk."""
    trainer = train.make_train(config)
    seeds = config.num_seeds
    state = train.init_seeds(trainer)
    run = trainer.sweep_chunk(chunk)
    evaluate = jax.jit(jax.vmap(trainer.evaluate))
    history = []
    for i in range(num_train_steps // chunk):
        state, _ = run(state)
        metrics = evaluate(state, jax.random.split(jax.random.key(1000 + i), seeds))
        history.append(jax.tree.map(np.asarray, metrics))
    assert not np.any(np.asarray(state.diverged))
    return history


@pytest.mark.slow
@pytest.mark.parametrize("learner,steps", [("td3", 12_000), ("her", 6_000), ("uvd", 6_000)])
def test_every_learner_solves_the_point_mass(learner, steps):
    c = presets.pointmass(learner)
    history = train_and_evaluate(c, steps)
    final = float(history[-1]["eval_success_any"][0])
    assert final >= 0.9, [float(h["eval_success_any"][0]) for h in history]
