"""Raw step rate of the Fetch envs: scanned rollouts of uniform random actions with automatic reset.

For every env and batch size B: `reset` B envs (vmapped), then a jitted `lax.scan` of `steps`
vmapped `envs.step_with_auto_reset` calls with fresh random actions each step. Env by env, its
programs are compiled ahead of time in parallel threads (XLA compiles release the GIL); each
rollout is run twice to warm up and the third call is timed:
  env-steps/s = B * steps / seconds;  ms/step = seconds / steps (one vmapped step of B envs).
At batch 1 it also times single dispatched `jit(env.step)` calls (latency an interactive loop sees).

    python benchmarks/env_throughput.py                        # all Fetch envs, 1 256 2048 8192
    python benchmarks/env_throughput.py --envs FetchPush FetchSlide --batches 1 8192 --steps 50 \
        --set substeps=10 --set solver_iterations=2 --json out.json

Prints a table and writes JSON (device, versions, settings, per-run numbers), rewritten after every
measurement so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import envs  # noqa: E402

FETCH = ["FetchReach", "FetchPush", "FetchSlide", "FetchPush-small-goal", "FetchSlide-noise"]


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def make_rollout(env, batch: int, steps: int):
    """(states, key) -> (states, sum of rewards): `steps` auto-reset steps of random actions."""
    step = jax.vmap(lambda s, a: envs.step_with_auto_reset(env, s, a))

    def rollout(states, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, env.action_size), jnp.float32, -1.0, 1.0)
            s = step(s, a)
            return s, s.reward.sum()
        states, rewards = jax.lax.scan(body, states, jax.random.split(key, steps))
        return states, rewards.sum()

    return rollout


def _lower(name, batches, steps, settings, log):
    """Every program of one env, lowered (tracing is serial Python): (batch, env, reset, program)."""
    env = envs.make(name, **settings)
    jobs = []
    for batch in batches:
        t = time.perf_counter()
        keys = jax.random.split(jax.random.key(0), batch)
        reset = jax.jit(jax.vmap(env.reset)).lower(keys)
        states = jax.eval_shape(jax.vmap(env.reset), keys)
        rollout = jax.jit(make_rollout(env, batch, steps)).lower(states, jax.random.key(1))
        log(f"lowered {name} batch {batch} in {time.perf_counter() - t:.1f}s")
        jobs.append((batch, env, (reset, keys), rollout))
    if 1 in batches:
        state = jax.eval_shape(env.reset, jax.random.key(0))
        reset = jax.jit(env.reset).lower(jax.random.key(0))
        step = jax.jit(env.step).lower(state, jnp.zeros(env.action_size, jnp.float32))
        jobs.append(("latency", env, (reset, jax.random.key(0)), step))
    return jobs


def bench(names, batches, steps, settings, latency_calls=20, log=print, on_result=None):
    """Env by env: lower its programs, compile them at once in threads (XLA releases the GIL),
    then time them; `on_result(results)` after each measurement (partial results survive)."""
    results = []

    def record(r):
        results.append(r)
        if on_result is not None:
            on_result(results)

    for name in names:
        jobs = _lower(name, batches, steps, settings, log)
        t = time.perf_counter()
        programs = [p for j in jobs for p in (j[2][0], j[3])]
        workers = min(len(programs), os.cpu_count() or 1)
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as ex:
            compiled = list(ex.map(lambda p: p.compile(), programs))
        compile_s = time.perf_counter() - t
        log(f"compiled {len(programs)} programs of {name} in parallel in {compile_s:.1f}s")
        for i, (batch, env, (_, reset_arg), _) in enumerate(jobs):
            reset, fn = compiled[2 * i], compiled[2 * i + 1]
            states = reset(reset_arg)
            if batch == "latency":
                a = jnp.zeros(env.action_size, jnp.float32)
                s = fn(fn(states, a), a)
                jax.block_until_ready(s)
                t = time.perf_counter()
                for _ in range(latency_calls):
                    s = fn(s, a)
                    jax.block_until_ready(s.obs)
                dt = (time.perf_counter() - t) / latency_calls
                record(dict(env=name, batch=1, mode="dispatched jit(step)", ms_per_step=1e3 * dt,
                            env_steps_per_s=1.0 / dt, compile_s_all=compile_s))
                log(f"{name:22s} batch      1: {1e3 * dt:8.3f} ms per dispatched jit(step) call")
                continue
            key = jax.random.key(2)
            out = fn(states, key)  # first run
            out = fn(out[0], key)  # second (warm)
            jax.block_until_ready(out)
            t = time.perf_counter()
            out = fn(out[0], key)  # third, timed
            jax.block_until_ready(out)
            dt = time.perf_counter() - t
            record(dict(env=name, batch=batch, mode="scan", steps=steps, seconds=dt,
                        ms_per_step=1e3 * dt / steps, env_steps_per_s=batch * steps / dt,
                        compile_s_all=compile_s))
            log(f"{name:22s} batch {batch:6d}: {batch * steps / dt:12.0f} env-steps/s, "
                f"{1e3 * dt / steps:8.3f} ms/step")
    return results


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", nargs="+", default=FETCH)
    p.add_argument("--batches", nargs="+", type=int, default=[1, 256, 2048, 8192])
    p.add_argument("--steps", type=int, default=50, help="scanned steps per timed call")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="env constructor setting, e.g. substeps=10 (repeatable)")
    p.add_argument("--json", default="env_throughput.json")
    args = p.parse_args(argv)
    settings = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}

    dev = jax.devices()[0]
    import mujoco
    meta = dict(device=dev.device_kind, platform=dev.platform, jax=jax.__version__,
                mujoco=mujoco.__version__, python=platform.python_version(),
                settings=settings, steps=args.steps, date=time.strftime("%Y-%m-%d %H:%M:%S"),
                command=" ".join([os.path.basename(sys.argv[0])] + (argv or sys.argv[1:])))
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, "
          f"mujoco {mujoco.__version__}, settings {settings or 'defaults'}", flush=True)
    def write(results):
        with open(args.json, "w") as f:
            json.dump(dict(meta=meta, results=results), f, indent=1)

    results = bench(args.envs, args.batches, args.steps, settings,
                    log=lambda m: print(m, flush=True), on_result=write)

    print(f"\n{'env':22s} {'batch':>6s} {'mode':>20s} {'env-steps/s':>12s} {'ms/step':>9s}")
    for r in results:
        print(f"{r['env']:22s} {r['batch']:6d} {r['mode']:>20s} {r['env_steps_per_s']:12.0f} "
              f"{r['ms_per_step']:9.3f}")
    write(results)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
