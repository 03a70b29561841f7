"""Training throughput of a config on the device it runs on.

For each variant (a named set of config overrides) x seeds per process x parallel envs per
seed: compile time of the sweep chunk, then the wall-clock of warm chunks -> env steps/s and
gradient updates/s (all seeds together and per seed), and the device's peak memory. Prints a
table and writes JSON, one row per measurement, each row naming its learner, variant, overrides,
seeds and updates_per_s.

    python benchmarks/throughput.py --config experiments/fetch_push_her.py --seeds 1 16 \
        --envs 16 --variant float32:critic_precision=float32,actor_precision=float32 \
        --variant bf16:critic_precision=bf16,actor_precision=bf16 --out throughput.json

`--set key=value` overrides config fields for every variant, exactly as the runner's
`--config.key=value` does (parsed by `vdx.cli.parse_args`); by default
`updates_per_train_step` follows `num_envs * env_steps_per_train_step` (one env step per update,
the authors' ratio) unless set (GAIL takes 1: `--set updates_per_train_step=1`). The config is
validated as the runner validates it, so bad sizes are a one-line error before anything
compiles. `--append` adds the rows to an existing JSON file (one file
gathers the runs of several processes, e.g. under different XLA_FLAGS, which are recorded per
row). `--compile-threads N` compiles the programs N at a time before any is timed (their
compile_s are then concurrent and marked so; leave it at 1 for compile times to report).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np

from vdx import checks, cli, train
from vdx import config as config_lib

PRECISION_FIELDS = ("actor_precision", "critic_precision", "flow_precision", "matmul_precision")


def peak_memory_bytes() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def commit() -> str:
    """The git commit of the code measured ($VDX_COMMIT where the tree is no git checkout)."""
    if os.environ.get("VDX_COMMIT"):
        return os.environ["VDX_COMMIT"]
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def header(config_path: str) -> dict:
    """The fields every row of a measurement shares: device, jax, commit, date, config."""
    return {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "commit": commit(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
            "config": config_path}


def parse_variant(text: str) -> tuple[str, list[str]]:
    """"name:key=value,key=value" -> (name, ["key=value", ...]); "name" alone: no overrides."""
    name, _, rest = text.partition(":")
    return name, [item for item in rest.split(",") if item]


def build(config_path: str, overrides: list[str], seeds: int, envs: int):
    """(config, trainer) for one measurement: `overrides` as `--config.` items. The config is
    parsed and validated as the runner does it (`vdx.cli.parse_args`, `vdx.train.validate`), and
    the trainer made (which loads a demonstration file): each of their user errors (a
    `checks.RunError` or a ConfigError) is one line on stderr and exit status 2, before anything
    compiles. The one place throughput.py, profile_step.py and chunk_phase.py get a trainer."""
    try:
        c, _, _ = cli.parse_args(["--config", config_path] + [f"--config.{o}" for o in overrides])
        c = c.copy_and_resolve_references()
        c.num_seeds, c.num_envs = seeds, envs
        if not any(o.startswith("updates_per_train_step=") for o in overrides):
            c.updates_per_train_step = envs * c.env_steps_per_train_step
        train.validate(c)
        return c, train.make_train(c)
    except (checks.RunError, config_lib.ConfigError) as error:
        print(f"{os.path.basename(sys.argv[0])}: error: {config_path} with --envs {envs}: "
              f"{error}", file=sys.stderr)
        raise SystemExit(2) from None


def compile_chunk(trainer, chunk: int):
    """(compiled sweep chunk, seconds): compiled for the abstract seed-stacked state."""
    abstract = jax.eval_shape(lambda: train.init_seeds(trainer))
    start = time.perf_counter()
    compiled = trainer.sweep_chunk(chunk).lower(abstract).compile()
    return compiled, time.perf_counter() - start


def warm_up(compiled, state):
    """The state from which every timed train step is in the phase a run spends its time in:
    chunks run until every seed has started updating (the buffer past min_replay_size) and
    every `*_updated` flag its learner logs is on in the chunk's last train step (past the
    burn-ins: VDI's critic waits vdi.density_burnin updates, its actor actor_burnin), then one
    chunk more. Under the seed vmap a learner's conds are selects, so a burn-in computes the
    skipped parts all the same; past it, what is timed is also what they produce."""
    while True:
        state, metrics = compiled(state)
        flags = [np.asarray(v)[:, -1] for k, v in metrics.items() if k.endswith("_updated")]
        if int(np.min(np.asarray(state.updates))) > 0 and all(np.all(f > 0) for f in flags):
            break
    state, _ = compiled(state)
    return jax.block_until_ready(state)


def run_chunks(compiled, state, repeats: int):
    """(state after `repeats` chunks, the median seconds of one, the last chunk's metrics)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = compiled(state)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - start)
    return state, float(np.median(times)), metrics


def time_chunks(trainer, compiled, repeats: int) -> tuple[float, bool]:
    """Median seconds of `repeats` chunks after `warm_up` and whether the losses stayed
    finite."""
    state, seconds, metrics = run_chunks(compiled, warm_up(compiled, train.init_seeds(trainer)),
                                         repeats)
    finite = all(bool(np.all(np.isfinite(np.asarray(v)))) for k, v in metrics.items()
                 if k.endswith("_loss") or k.endswith("_nll"))
    del state
    return seconds, finite


def row(c, variant: str, overrides: list[str], chunk: int, compile_s: float, seconds: float,
        finite: bool, concurrent_compile: bool) -> dict:
    seeds, envs = c.num_seeds, c.num_envs
    env_steps = chunk * c.env_steps_per_train_step * envs * seeds
    updates = chunk * c.updates_per_train_step * seeds
    return {"learner": c.learner, "env": c.env_name, "variant": variant, "overrides": overrides,
            "seeds": seeds, "envs_per_seed": envs, "chunk": chunk,
            "updates_per_train_step": c.updates_per_train_step,
            "update_unroll": c.update_unroll,
            **{f: c[f] for f in PRECISION_FIELDS},
            "compile_s": compile_s, "compiled_concurrently": concurrent_compile,
            "chunk_s": seconds, "env_steps_per_s": env_steps / seconds,
            "updates_per_s": updates / seconds, "updates_per_s_per_seed": updates / seconds / seeds,
            "peak_memory_bytes": peak_memory_bytes(), "finite": finite,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 16])
    parser.add_argument("--envs", type=int, nargs="+", default=[16])
    parser.add_argument("--chunk", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME[:key=value,...] (repeatable; default: one variant 'base')")
    parser.add_argument("--compile-threads", type=int, default=1)
    parser.add_argument("--out", default="throughput.json")
    parser.add_argument("--append", action="store_true")
    args = parser.parse_args()
    variants = [parse_variant(v) for v in args.variant] or [("base", [])]
    device = jax.devices()[0].device_kind
    print(f"device: {device}  config: {args.config}  XLA_FLAGS: {os.environ.get('XLA_FLAGS', '')}",
          flush=True)
    plan = [(name, args.set + extra, seeds, envs) for name, extra in variants
            for envs in args.envs for seeds in args.seeds]
    built = [build(args.config, overrides, seeds, envs) for _, overrides, seeds, envs in plan]
    concurrent_compile = args.compile_threads > 1 and len(plan) > 1
    with concurrent.futures.ThreadPoolExecutor(max(args.compile_threads, 1)) as pool:
        futures = [pool.submit(compile_chunk, trainer, args.chunk) for _, trainer in built]
        programs = []
        for (name, _, seeds, envs), future in zip(plan, futures):  # every compile before timing
            programs.append(future.result())
            print(f"compiled {name} ({seeds} seeds, {envs} envs) in {programs[-1][1]:.1f} s",
                  flush=True)  # what a run cut before its timings still tells
        print(f"{'variant':>16} {'seeds':>5} {'envs':>5} {'upd/step':>8} {'compile s':>9} "
              f"{'env steps/s':>12} {'updates/s':>10} {'upd/s/seed':>10} {'peak MiB':>9}",
              flush=True)
        rows = []
        for (name, overrides, _, _), (c, trainer), (compiled, compile_s) in zip(plan, built,
                                                                                 programs):
            seconds, finite = time_chunks(trainer, compiled, args.repeats)
            r = row(c, name, overrides, args.chunk, compile_s, seconds, finite,
                    concurrent_compile)
            rows.append(r)
            print(f"{name:>16} {r['seeds']:5d} {r['envs_per_seed']:5d} "
                  f"{r['updates_per_train_step']:8d} {compile_s:9.1f} "
                  f"{r['env_steps_per_s']:12.0f} {r['updates_per_s']:10.0f} "
                  f"{r['updates_per_s_per_seed']:10.0f} "
                  f"{(r['peak_memory_bytes'] or 0) / 2**20:9.0f}{'' if finite else '  NON-FINITE'}",
                  flush=True)
    rows = [{**header(args.config), **r} for r in rows]
    if args.append and os.path.exists(args.out):
        with open(args.out) as f:
            rows = json.load(f)["rows"] + rows
    with open(args.out, "w") as f:
        json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
