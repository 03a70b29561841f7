"""Evaluate a run's latest checkpoint with the current code's evaluation: every seed, the run's own
evaluation keys of that step (`vdx.loop.eval_keys`, so with unchanged code it repeats the run's
logged evaluation), and the metrics the code computes now (e.g. VDI's value check,
`eval_q_value` / `eval_q_fixed_point`, on a run made before it existed). Read-only: a live run
may hold the workdir. Prints one JSON line, {"step", metric: [per seed]}; appends it to --out.

    JAX_PLATFORMS=cpu python benchmarks/evaluate_checkpoint.py RUN_DIR [--episodes N] [--out F]

`--along FILE.npz --trajectories 0,1 [--skip S]`: instead of the run's own episodes, the
learner's evaluation metrics (an imitation learner's demo distance, VDI's value check) along the
states of a demonstration file's trajectories (from step S on), one line per trajectory with its
"along" and "trajectory": is an expert's trajectory worth more to the learned critic than the
imitator's own (a `vdx.demos record` of it)? The return fraction there is the file's own.

Exit 2 with one line when RUN_DIR is not a run or has no readable checkpoint, or FILE is not a
demonstration file of the run's observation size.
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import numpy as np

from vdx import checks, demofile, loop, train


def _restore(run_dir: str, episodes: int | None = None):
    """(config, trainer, state, step) of RUN_DIR's latest checkpoint; RunError naming RUN_DIR."""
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
    return config, trainer, state, step


def _per_seed(metrics: dict) -> dict:
    return {k: np.asarray(v, np.float64).round(6).tolist() for k, v in sorted(metrics.items())}


def evaluate_latest(run_dir: str, episodes: int | None = None) -> dict:
    """{"step": int, metric: [one float per seed]} of RUN_DIR's latest checkpoint."""
    config, trainer, state, step = _restore(run_dir, episodes)
    keys = loop.eval_keys(config, step, config.num_seeds)
    metrics = jax.jit(jax.vmap(trainer.evaluate))(state, keys)
    return {"step": step, **_per_seed(metrics)}


def evaluate_along(run_dir: str, path: str, trajectories: list[int], skip: int = 0) -> list[dict]:
    """Per trajectory of the demonstration file `path`, {"step", "along", "trajectory", metric:
    [one float per seed]}: RUN_DIR's learner's evaluation metrics along its states from `skip`."""
    config, trainer, state, step = _restore(run_dir)
    if trainer.learner.evaluate is None:
        raise checks.RunError(f"--along: {run_dir} is a {config.learner} run, whose learner has "
                              f"no evaluation of its own; accepted: a run of vdi, bc or gail")
    try:
        demos = demofile.load(path, check_env=False)
    except (demofile.DemoError, OSError) as e:
        raise checks.RunError(f"--along {path}: {demofile.first_line(e)}") from None
    n = trainer.env.observation_size
    if demos.obs.shape[-1] != n:
        raise checks.RunError(f"--along {path}: observations of size {demos.obs.shape[-1]}; "
                              f"accepted: a file of the run's env, observation size {n}")
    bad = [i for i in trajectories if not 0 <= i < demos.num_trajectories]
    if bad or skip < 0:
        raise checks.RunError(f"--trajectories {bad or trajectories} --skip {skip}; accepted: "
                              f"0 .. {demos.num_trajectories - 1} and skip >= 0")
    evaluate = jax.jit(jax.vmap(trainer.learner.evaluate, in_axes=(0, None)))
    rows = []
    for i in trajectories:
        length = int(demos.lengths[i])
        if length <= skip + 1:
            raise checks.RunError(f"--skip {skip}: trajectory {i} has {length} steps; accepted: "
                                  f"skip < its length - 1")
        obs = np.asarray(demos.obs[i, skip:length], np.float32)[None]
        episodes = train.episode_record(obs, np.ones(obs.shape[:2], np.float32),
                                        np.asarray([demos.rewards[i, skip:length].sum()]))
        rows.append({"step": step, "along": path, "trajectory": i,
                     **_per_seed(evaluate(state.learner, episodes))})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/evaluate_checkpoint.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=None,
                        help="evaluation episodes per seed (default: the run's eval_episodes)")
    parser.add_argument("--out", default=None, metavar="FILE", help="append the line to FILE")
    parser.add_argument("--along", default=None, metavar="FILE.npz",
                        help="evaluate along a demonstration file's trajectories instead")
    parser.add_argument("--trajectories", default=None, metavar="I,J",
                        help="with --along: which trajectories (default 0)")
    parser.add_argument("--skip", type=int, default=None,
                        help="with --along: steps left out at each trajectory's start")
    args = parser.parse_args(argv)
    try:
        if args.along is not None and args.episodes is not None:
            raise checks.RunError("--episodes with --along; accepted: one of them (--along "
                                  "evaluates the file's trajectories, not new episodes)")
        if args.along is None and (args.trajectories is not None or args.skip is not None):
            raise checks.RunError("--trajectories/--skip without --along; accepted: them with "
                                  "--along FILE.npz")
        if args.along is None:
            records = [evaluate_latest(args.run_dir, args.episodes)]
        else:
            try:
                trajectories = [int(t) for t in (args.trajectories or "0").split(",")]
            except ValueError:
                raise checks.RunError(f"--trajectories {args.trajectories}; accepted: "
                                      f"comma-separated integers, e.g. 0,1") from None
            records = evaluate_along(args.run_dir, args.along, trajectories, args.skip or 0)
    except checks.RunError as e:
        print(f"evaluate_checkpoint: error: {e}", file=sys.stderr)
        return 2
    lines = [json.dumps(r) for r in records]
    print("\n".join(lines))
    if args.out:
        with open(args.out, "a") as f:
            f.write("".join(line + "\n" for line in lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
