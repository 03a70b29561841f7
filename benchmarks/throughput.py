"""Training throughput of one config on the device it runs on.

For each (seeds per process, parallel envs per seed): compile time of the sweep chunk, then the
wall-clock of warm chunks -> train steps/s, env steps/s, gradient updates/s (all seeds together
and per seed), and the device's peak memory. Prints a table and writes JSON.

    python benchmarks/throughput.py --config experiments/fetch_push_uvd.py \
        --seeds 1 4 16 64 --envs 1 16 --chunk 200 --out throughput.json

`--set key=value` overrides config fields exactly as the runner's `--config.key=value` does
(parsed by `vdx.cli.parse_args`; e.g. `--set updates_per_train_step=16`); by default
`updates_per_train_step` follows `num_envs * env_steps_per_train_step` (one env step per update,
the authors' ratio) unless set.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from vdx import cli, train


def peak_memory_bytes() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def measure(c, seeds: int, envs: int, chunk: int, repeats: int) -> dict:
    c = c.copy_and_resolve_references()
    c.num_seeds, c.num_envs = seeds, envs
    trainer = train.make_train(c)
    state = train.init_seeds(trainer)
    run = trainer.sweep_chunk(chunk)
    start = time.perf_counter()
    compiled = run.lower(state).compile()
    compile_s = time.perf_counter() - start
    state, _ = compiled(state)  # first call (warm-up; the buffer may still be below min replay)
    jax.block_until_ready(state)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = compiled(state)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - start)
    seconds = float(np.median(times))
    env_steps = chunk * c.env_steps_per_train_step * envs * seeds
    updates = chunk * c.updates_per_train_step * seeds
    return {"seeds": seeds, "envs_per_seed": envs, "chunk": chunk,
            "updates_per_train_step": c.updates_per_train_step, "compile_s": compile_s,
            "chunk_s": seconds, "train_steps_per_s_per_seed": chunk / seconds,
            "env_steps_per_s": env_steps / seconds, "updates_per_s": updates / seconds,
            "updates_per_s_per_seed": updates / seconds / seeds,
            "peak_memory_bytes": peak_memory_bytes(),
            "finite": bool(np.all(np.isfinite(np.asarray(metrics["critic_loss"]))))}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--envs", type=int, nargs="+", default=[1])
    parser.add_argument("--chunk", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--out", default="throughput.json")
    args = parser.parse_args()
    base, _, _ = cli.parse_args(["--config", args.config]
                                + [f"--config.{item}" for item in args.set])
    fixed_updates = any(item.startswith("updates_per_train_step=") for item in args.set)
    device = jax.devices()[0].device_kind
    print(f"device: {device}  config: {args.config}  matmul precision: "
          f"{jax.config.jax_default_matmul_precision}", flush=True)
    print(f"{'seeds':>5} {'envs':>5} {'upd/step':>8} {'compile s':>9} {'env steps/s':>12} "
          f"{'updates/s':>10} {'upd/s/seed':>10} {'peak MiB':>9}", flush=True)
    rows = []
    for envs in args.envs:
        for seeds in args.seeds:
            c = base.copy_and_resolve_references()
            if not fixed_updates:
                c.updates_per_train_step = envs * c.env_steps_per_train_step
            row = measure(c, seeds, envs, args.chunk, args.repeats)
            rows.append(row)
            mem = row["peak_memory_bytes"]
            print(f"{seeds:5d} {envs:5d} {row['updates_per_train_step']:8d} "
                  f"{row['compile_s']:9.1f} {row['env_steps_per_s']:12.0f} "
                  f"{row['updates_per_s']:10.0f} {row['updates_per_s_per_seed']:10.0f} "
                  f"{(mem or 0) / 2**20:9.0f}", flush=True)
    with open(args.out, "w") as f:
        json.dump({"device": device, "config": args.config, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
