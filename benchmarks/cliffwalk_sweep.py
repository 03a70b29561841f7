"""Cliff-walk learning curves of several settings, each a vmapped sweep of seeds (Figure 1).

Prints, per setting and evaluation, the exact success probability of every seed's greedy policy
(the solver's first-passage probability, not sampled) next to the optimum and the cliff path's,
and writes all of it as JSON. Used to choose the settings of experiments/cliffwalk_*.py.

    python benchmarks/cliffwalk_sweep.py --out cliff.json --steps 8000 \
        --variant her:observation=onehot --variant uvd:observation=onehot,slip=0.0
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from vdx import presets, train


def parse_variant(text: str):
    """'learner:key=value,key=value' -> (learner, env overrides, config overrides)."""
    learner, _, rest = text.partition(":")
    env_kwargs, overrides = {}, {}
    for item in filter(None, rest.split(",")):
        key, value = item.split("=")
        value = value if value.isalpha() else float(value) if "." in value or "e" in value else int(value)
        (env_kwargs if key in ("observation", "slip", "width", "height", "episode_length")
         else overrides)[key] = value
    return learner, env_kwargs, overrides


def run(text: str, seeds: int, steps: int, chunk: int) -> dict:
    learner, env_kwargs, overrides = parse_variant(text)
    c = presets.cliffwalk(learner)
    c.env_kwargs.update(env_kwargs)
    c.num_seeds = seeds
    for key, value in overrides.items():
        node, leaf = c, key
        if "." in key:
            group, leaf = key.split(".")
            node = c[group]
        node[leaf] = type(node[leaf])(value)
    trainer = train.make_train(c)
    state = train.init_seeds(trainer)
    step = trainer.sweep_chunk(chunk)
    evaluate = jax.jit(jax.vmap(trainer.evaluate))
    curve, start = [], time.time()
    for i in range(steps // chunk):
        state, _ = step(state)
        m = jax.device_get(evaluate(state, jax.random.split(jax.random.key(10_000 + i), seeds)))
        curve.append({"step": (i + 1) * chunk, "exact_success": m["eval_exact_success"].tolist(),
                      "cliff_path_moves": m["eval_cliff_path_moves"].tolist()})
        print(f"{text:45s} {(i + 1) * chunk:6d} {time.time() - start:6.0f}s exact "
              f"{np.round(m['eval_exact_success'], 3).tolist()} mean "
              f"{m['eval_exact_success'].mean():.3f}", flush=True)
    return {"variant": text, "optimum": float(m["eval_exact_optimum"][0]),
            "cliff_path": float(m["eval_exact_cliff_path"][0]), "curve": curve,
            "seconds": time.time() - start}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variant", action="append", required=True)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--chunk", type=int, default=1000)
    parser.add_argument("--out", default="cliffwalk_sweep.json")
    args = parser.parse_args()
    print("device:", jax.devices()[0].device_kind, flush=True)
    results = [run(v, args.seeds, args.steps, args.chunk) for v in args.variant]
    with open(args.out, "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
