"""Is a run's rate set by its chunk's length or by how far it has trained? One process times a
config's sweep chunks of `--short` and of `--long` train steps: the short chunk just past the
burn-ins (`throughput.warm_up`), then `--legs` times a long chunk followed by the short one again
from the state the long one left (the buffer fuller, the policy further on). The same length
slower later means the phase; the long chunk slower than the short one beside it means the length.
(Issue 24: HalfCheetah VDI made 37 train steps/s in the runner's 2000-step chunks and 50 in
profile_step.py's 20-step chunk just past the burn-ins, 2026-12-24, H200.)

    python benchmarks/chunk_phase.py --config experiments/halfcheetah_vdi.py --seeds 3 \
        --envs 100 --set updates_per_train_step=10 --short 20 --long 2000 --legs 2 \
        --out chunk_phase.json

Rows (JSON, one per timing): the chunk, its leg, each seed's updates and stored transitions
before it (the fewest over the seeds), its seconds (median of `--repeats` for the short chunk,
one long chunk) and the rates, beside throughput.py's header fields.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

import throughput  # benchmarks/throughput.py (this script's directory is on sys.path)
from vdx import buffers, train


def timed(compiled, state, repeats: int):
    """(state after `repeats` chunks, the median seconds of one, updates and stored transitions
    per seed before them: the fewest over the seeds)."""
    updates = int(np.min(np.asarray(state.updates)))
    stored = int(np.min(np.asarray(jax.vmap(buffers.size)(state.buffer))))
    state, seconds, _ = throughput.run_chunks(compiled, state, repeats)
    return state, seconds, updates, stored


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--envs", type=int, default=100)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--short", type=int, default=20)
    parser.add_argument("--long", type=int, default=2000)
    parser.add_argument("--legs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5, help="timed short chunks per leg")
    parser.add_argument("--out", default="chunk_phase.json")
    args = parser.parse_args(argv)
    c, trainer = throughput.build(args.config, args.set, args.seeds, args.envs)
    short, short_compile_s = throughput.compile_chunk(trainer, args.short)
    long, long_compile_s = throughput.compile_chunk(trainer, args.long)
    header = {**throughput.header(args.config), "overrides": args.set, "seeds": args.seeds,
              "envs_per_seed": args.envs, "updates_per_train_step": c.updates_per_train_step,
              "matmul_precision": c.matmul_precision,
              "compile_s": {str(args.short): short_compile_s, str(args.long): long_compile_s}}
    state = throughput.warm_up(short, train.init_seeds(trainer))
    plan = [(0, args.short, short, args.repeats)]
    for leg in range(1, args.legs + 1):
        plan += [(leg, args.long, long, 1), (leg, args.short, short, args.repeats)]
    rows = []
    print(f"{'leg':>3} {'chunk':>6} {'updates/seed':>12} {'stored/seed':>11} {'chunk s':>8} "
          f"{'steps/s':>8} {'upd/s/seed':>10}", flush=True)
    for leg, n, compiled, repeats in plan:
        state, seconds, updates, stored = timed(compiled, state, repeats)
        r = {"leg": leg, "chunk": n, "repeats": repeats, "updates_per_seed_before": updates,
             "stored_per_seed_before": stored, "chunk_s": seconds,
             "train_steps_per_s": n / seconds,
             "updates_per_s_per_seed": n * c.updates_per_train_step / seconds}
        rows.append({**header, **r})
        print(f"{leg:3d} {n:6d} {updates:12d} {stored:11d} {seconds:8.3f} "
              f"{r['train_steps_per_s']:8.1f} {r['updates_per_s_per_seed']:10.0f}", flush=True)
        with open(args.out, "w") as f:  # after every timing: a cut run keeps what it measured
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
