"""Evaluate a run's latest checkpoint with the current code's evaluation: every seed, the run's own
evaluation keys of that step (`vdx.loop.eval_keys`, so with unchanged code it repeats the run's
logged evaluation), and the metrics the code computes now (e.g. VDI's value check,
`eval_q_value` / `eval_q_fixed_point`, on a run made before it existed). Read-only: a live run
may hold the workdir. Prints one JSON line, {"step", metric: [per seed]}; appends it to --out.

    JAX_PLATFORMS=cpu python benchmarks/evaluate_checkpoint.py RUN_DIR [--episodes N] [--out F]

Exit 2 with one line when RUN_DIR is not a run or has no readable checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import numpy as np

from vdx import checks, loop


def evaluate_latest(run_dir: str, episodes: int | None = None) -> dict:
    """{"step": int, metric: [one float per seed]} of RUN_DIR's latest checkpoint."""
    if episodes is not None and episodes < 1:
        raise checks.RunError(f"--episodes={episodes}; accepted: an integer >= 1")
    try:
        config = loop.read_run_config(run_dir)
        if episodes is not None:
            config.eval_episodes = episodes
        env = checks.make_env(config)
        trainer, state, step = loop.restore_run(run_dir, config, env,
                                                log=lambda m: print(m, file=sys.stderr))
    except checks.RunError as e:
        raise checks.RunError(f"{run_dir}: {e}") from None
    keys = loop.eval_keys(config, step, config.num_seeds)
    metrics = jax.jit(jax.vmap(trainer.evaluate))(state, keys)
    return {"step": step, **{k: np.asarray(v, np.float64).round(6).tolist()
                             for k, v in sorted(metrics.items())}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/evaluate_checkpoint.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=None,
                        help="evaluation episodes per seed (default: the run's eval_episodes)")
    parser.add_argument("--out", default=None, metavar="FILE", help="append the line to FILE")
    args = parser.parse_args(argv)
    try:
        record = evaluate_latest(args.run_dir, args.episodes)
    except checks.RunError as e:
        print(f"evaluate_checkpoint: error: {e}", file=sys.stderr)
        return 2
    line = json.dumps(record)
    print(line)
    if args.out:
        with open(args.out, "a") as f:
            f.write(line + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
