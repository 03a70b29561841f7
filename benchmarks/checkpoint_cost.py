"""What a checkpoint costs a run: the seed-stacked TrainState of one config, saved as the runner
saves it.

For `--repeats` saves of the state (steps 1, 2, ...; `keep_checkpoints=2`, so at most two on disk):
  sync_blocking_s   the save as the runner did it before asynchronous saves (vdx 7240119:
                    orbax write of the device arrays, wait, checksums; all of it blocking)
  async_blocking_s  `Checkpointer.save` now: the copy of the state to host memory, then returns
                    (what the training loop waits for; the next chunk runs during the write)
  async_total_s     from `save` until `wait` returns: host copy + background write + checksums
  bytes_written     of the step directory (learner / replay / all), as written (orbax
                    compresses with zstd: a state of zeros writes almost nothing, so the floats of
                    the state are filled with uniform random numbers first, unless --zeros)
The medians are printed as a table and written as JSON (`--out`) with every repeat.

    python benchmarks/checkpoint_cost.py --config experiments/fetch_push_her.py --seeds 8 \\
        --dir /tmp/ckpt_cost --out checkpoint_cost.json

`--set key=value` overrides config fields as the runner's `--config.key=value` does. The
directory (`--dir`, default a temporary one) should be on the disk the runs write to; it is
removed at the end unless --keep.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from vdx import checkpoint as ckpt_lib
from vdx import checks, cli, train


def filled(state, seed: int = 0):
    """`state` with every floating-point leaf replaced by uniform random numbers (as
    incompressible as a trained state's floats); integer leaves and PRNG keys as they are."""
    leaves, treedef = jax.tree_util.tree_flatten(state)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    out = [jax.random.uniform(k, x.shape, x.dtype) if jnp.issubdtype(x.dtype, jnp.floating)
           else x for k, x in zip(keys, leaves)]
    return jax.tree_util.tree_unflatten(treedef, out)


def sync_save(checkpointer: ckpt_lib.Checkpointer, step: int, state, config) -> None:
    """The save of vdx before asynchronous saves (7240119), reproduced: orbax writes the device
    arrays, then the checksums, all before it returns."""
    ocp = ckpt_lib._ocp()
    learner, replay, key_impls = ckpt_lib._split(state)
    meta = {"format": ckpt_lib.FORMAT, "step": step, "wall_seconds": 0.0, "metrics_lines": 0,
            "config": ckpt_lib.config_to_dict(config), "key_impls": key_impls,
            "saved_at": time.time()}
    args = ocp.args.Composite(learner=ocp.args.StandardSave(learner),
                              replay=ocp.args.StandardSave(replay), meta=ocp.args.JsonSave(meta))
    checkpointer._manager.save(step, args=args, force=True)
    checkpointer._manager.wait_until_finished()
    ckpt_lib.write_checksums(os.path.join(checkpointer.directory, str(step)))


def dir_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(root, n)) for root, _, names in os.walk(path)
               for n in names)


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--dir", default=None, help="where to write (default: a temporary dir)")
    parser.add_argument("--keep", action="store_true", help="leave the checkpoints in --dir")
    parser.add_argument("--zeros", action="store_true",
                        help="save the initial state as it is (zeros compress to almost nothing)")
    parser.add_argument("--out", default="checkpoint_cost.json")
    args = parser.parse_args()
    config, _, _ = cli.parse_args(["--config", args.config, f"--config.num_seeds={args.seeds}"]
                                  + [f"--config.{item}" for item in args.set])
    device = jax.devices()[0]
    trainer = train.make_train(config)
    state = jax.device_put(train.init_seeds(trainer), device)
    if not args.zeros:
        state = filled(state)
    jax.block_until_ready(state)
    total_bytes, replay_bytes = checks.nbytes(state), checks.nbytes(state.buffer)
    print(f"device: {device.platform}:{device.id} ({device.device_kind})  config: {args.config}  "
          f"seeds: {args.seeds}  state: {checks.fmt_bytes(total_bytes)} (replay buffers "
          f"{checks.fmt_bytes(replay_bytes)}; {'zeros' if args.zeros else 'random floats'})",
          flush=True)
    directory = args.dir or tempfile.mkdtemp(prefix="vdx_ckpt_cost_")
    rows = []
    try:
        for mode in ("sync", "async"):
            path = os.path.join(directory, mode)
            shutil.rmtree(path, ignore_errors=True)
            checkpointer = ckpt_lib.Checkpointer(path, keep=2)
            for step in range(1, args.repeats + 1):
                start = time.perf_counter()
                if mode == "sync":
                    sync_save(checkpointer, step, state, config)
                    blocking = total = time.perf_counter() - start
                else:
                    checkpointer.save(step, state, config=config, wall_seconds=0.0,
                                      metrics_lines=0)
                    blocking = time.perf_counter() - start
                    checkpointer.wait()
                    total = time.perf_counter() - start
                step_dir = os.path.join(path, str(step))
                rows.append({"mode": mode, "step": step, "blocking_s": blocking,
                             "total_s": total,
                             "bytes_learner": dir_bytes(os.path.join(step_dir, "learner")),
                             "bytes_replay": dir_bytes(os.path.join(step_dir, "replay")),
                             "bytes_written": dir_bytes(step_dir)})
                r = rows[-1]
                print(f"  {mode:>5} save {step}: blocking {r['blocking_s']:7.2f} s  total "
                      f"{r['total_s']:7.2f} s  written {checks.fmt_bytes(r['bytes_written'])}",
                      flush=True)
            checkpointer.close()
    finally:
        if not args.keep:
            shutil.rmtree(directory, ignore_errors=True)

    def median(mode, key):
        return float(np.median([r[key] for r in rows if r["mode"] == mode]))
    summary = {"sync_blocking_s": median("sync", "blocking_s"),
               "async_blocking_s": median("async", "blocking_s"),
               "async_total_s": median("async", "total_s"),
               "bytes_written": int(median("async", "bytes_written")),
               "bytes_learner": int(median("async", "bytes_learner")),
               "bytes_replay": int(median("async", "bytes_replay"))}
    print(f"\n{'sync blocking s':>16} {'async blocking s':>17} {'async total s':>14} "
          f"{'written':>10} {'of it replay':>13}")
    print(f"{summary['sync_blocking_s']:>16.2f} {summary['async_blocking_s']:>17.2f} "
          f"{summary['async_total_s']:>14.2f} {checks.fmt_bytes(summary['bytes_written']):>10} "
          f"{checks.fmt_bytes(summary['bytes_replay']):>13}")
    result = {"device": device.device_kind, "platform": device.platform, "config": args.config,
              "seeds": args.seeds, "set": args.set, "zeros": args.zeros,
              "state_bytes": total_bytes, "replay_bytes": replay_bytes, "directory": directory,
              "summary": summary, "repeats": rows}
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
