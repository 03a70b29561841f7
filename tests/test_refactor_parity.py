"""The learner-interface refactor preserves behaviour: smoke runs of 2 seeds give the per-seed
metrics recorded with the pre-refactor trainer (tests/data/refactor_baseline.json, written by
tests/data/record_refactor_baseline_pre_fbb2a27.py at commit 2514064's parent fbb2a27)."""
import json
import os

import jax
import numpy as np
import pytest
from conftest import experiment

from vdx import train

BASELINE = os.path.join(os.path.dirname(__file__), "data", "refactor_baseline.json")
STEPS = 120  # as recorded
ADDED_LATER = {"q_max", "critic_saturation", "eval_length"}


def _config(domain, learner):
    c = experiment(f"{domain}_{learner}", "smoke")
    c.num_seeds = 2
    return c


@pytest.mark.parametrize("case", ["pointmass_td3", "pointmass_her", "pointmass_uvd",
                                  "cliffwalk_her", "cliffwalk_uvd"])
def test_smoke_metrics_match_pre_refactor_recording(case):
    expected = json.load(open(BASELINE))[case]
    c = _config(*case.split("_"))
    trainer = train.make_train(c)
    state, metrics = trainer.sweep_chunk(STEPS)(train.init_seeds(trainer))
    ev = jax.jit(jax.vmap(trainer.evaluate))(state, jax.random.split(jax.random.key(1), 2))
    got = {k: np.asarray(v)[:, -20:].mean(axis=1) for k, v in metrics.items()}
    got.update({k: np.asarray(v) for k, v in ev.items()})
    got["updates"] = np.asarray(state.updates)
    # the critic diagnostics (issue 23) and the evaluation's episode length (f3c37c4), added after
    # the recording, are the only new metrics
    assert set(expected) <= set(got) and set(got) - set(expected) <= ADDED_LATER
    for name, want in expected.items():
        np.testing.assert_allclose(got[name], want, rtol=2e-4, atol=2e-5, err_msg=name)
