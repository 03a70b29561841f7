"""Records per-seed metrics of smoke runs (2 seeds) with the pre-refactor trainer."""
import json, sys, time
import jax, numpy as np
from vdx import train
import importlib.util

CASES = [("pointmass", "td3"), ("pointmass", "her"), ("pointmass", "uvd"),
         ("cliffwalk", "her"), ("cliffwalk", "uvd")]
STEPS = 120

def load(domain, learner):
    spec = importlib.util.spec_from_file_location("c", f"experiments/{domain}_{learner}.py")
    m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
    c = m.get_config("smoke")
    c.num_seeds = 2
    return c

out = {}
for domain, learner in CASES:
    t = time.time()
    c = load(domain, learner)
    trainer = train.make_train(c)
    keys = jax.random.split(jax.random.key(c.seed), c.num_seeds)
    state = jax.jit(jax.vmap(trainer.init))(keys, train.stacked_hparams(c))
    state, metrics = trainer.sweep_chunk(STEPS)(state)
    ev = jax.jit(jax.vmap(trainer.evaluate))(state, jax.random.split(jax.random.key(1), 2))
    rec = {k: np.asarray(v)[:, -20:].mean(axis=1).tolist() for k, v in metrics.items()}
    rec.update({k: np.asarray(v).tolist() for k, v in ev.items()})
    rec["updates"] = np.asarray(state.updates).tolist()
    out[f"{domain}_{learner}"] = rec
    print(domain, learner, time.time() - t, {k: v for k, v in rec.items() if 'eval' in k or 'loss' in k}, flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1, sort_keys=True)
