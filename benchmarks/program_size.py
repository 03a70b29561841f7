"""Size and compile cost of the programs a run compiles: an env's `step`, `reset` and
`step_with_auto_reset` (vmapped over a batch), and a config's train chunk (one seed).

Issue 24's target is a compile of at most 60 s per program; this says which part of a program
is large. For each: the seconds to lower (trace to StableHLO), the seconds to compile, and the
StableHLO text's size in characters (a device-independent measure of the program).

    python benchmarks/program_size.py --env HalfCheetah-NonExploitable --batch 100 \
        --env Humanoid:include_cinert_in_observation=false
    python benchmarks/program_size.py --config experiments/halfcheetah_vdi.py --no-compile

Prints one line per program and writes JSON rows with --out.
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import jax
import jax.numpy as jnp

import envs
from env_throughput import make_env  # NAME or NAME:key=value,... as env_throughput.py takes
from vdx import cli, train


def measure(name: str, fn, args, compile_too: bool) -> dict:
    start = time.perf_counter()
    lowered = fn.lower(*args)
    lower_s = time.perf_counter() - start
    compile_s = None
    if compile_too:
        start = time.perf_counter()
        lowered.compile()
        compile_s = time.perf_counter() - start
    row = {"program": name, "lower_s": lower_s, "compile_s": compile_s,
           "hlo_chars": len(lowered.as_text()), "device": jax.devices()[0].device_kind}
    compiled = "" if compile_s is None else f"  compile {compile_s:6.1f} s"
    print(f"{name:40s} lower {lower_s:5.1f} s{compiled}  {row['hlo_chars'] / 1e6:5.2f}M chars",
          flush=True)
    return row


def env_programs(name: str, batch: int, compile_too: bool) -> list[dict]:
    env = make_env(name, {})
    keys = jax.ShapeDtypeStruct((batch, 2), jnp.uint32)
    states = jax.eval_shape(jax.vmap(env.reset), keys)
    actions = jax.ShapeDtypeStruct((batch, env.action_size), jnp.float32)
    auto = functools.partial(envs.step_with_auto_reset, env)
    return [measure(f"{name} step x{batch}", jax.jit(jax.vmap(env.step)), (states, actions),
                    compile_too),
            measure(f"{name} reset x{batch}", jax.jit(jax.vmap(env.reset)), (keys,), compile_too),
            measure(f"{name} step_with_auto_reset x{batch}", jax.jit(jax.vmap(auto)),
                    (states, actions), compile_too)]


def chunk_program(config_path: str, compile_too: bool) -> list[dict]:
    c, _, _ = cli.parse_args(["--config", config_path])
    c = c.copy_and_resolve_references()
    c.num_seeds = 1
    trainer = train.make_train(c)
    abstract = jax.eval_shape(lambda: train.init_seeds(trainer))
    return [measure(f"{config_path} train chunk", trainer.sweep_chunk(1), (abstract,),
                    compile_too)]


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", action="append", default=[],
                        help="a registered env name, optionally NAME:key=value,key=value")
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--config", action="append", default=[], help="a config path[:variant]")
    parser.add_argument("--no-compile", action="store_true", help="lower only (size, no compile)")
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    if not args.env and not args.config:
        parser.error("give at least one --env or --config")
    rows = []
    for name in args.env:
        rows += env_programs(name, args.batch, not args.no_compile)
    for path in args.config:
        rows += chunk_program(path, not args.no_compile)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
