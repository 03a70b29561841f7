"""Raw step rate of the MJX envs (Fetch, locomotion), next to brax's own MJX envs: scanned rollouts
of uniform random actions with automatic reset.

For every env and batch size B: `reset` B envs (vmapped), then a jitted `lax.scan` of `steps`
vmapped `envs.step_with_auto_reset` calls with fresh random actions each step. Env by env, its
programs are compiled ahead of time in parallel threads (XLA compiles release the GIL); each
rollout is run twice to warm up and the third call is timed:
  env-steps/s = B * steps / seconds;  ms/step = seconds / steps (one vmapped step of B envs).
At batch 1 it also times single dispatched `jit(env.step)` calls (latency an interactive loop sees).

    python benchmarks/env_throughput.py                        # all Fetch envs, 1 256 2048 8192
    python benchmarks/env_throughput.py --envs FetchPush FetchSlide --batches 1 8192 --steps 50 \
        --set substeps=10 --set solver_iterations=2 --json out.json
    python benchmarks/env_throughput.py --suite locomotion --batches 1 256 8192 \
        --out-dir results/loco --time-budget 270    # every locomotion env + brax's, < 5 min

Env specs: a registered vdx name, optionally with settings (`Humanoid:integrator=euler,contacts=
floor`), or `brax:NAME` for brax's own MJX env (`brax.envs.get_environment(NAME,
backend="mjx")` under brax's `training.wrap`: EpisodeWrapper(1000) + AutoResetWrapper, which
restores each slot's first state instead of a full reset). `--suite locomotion` is every
locomotion env, a fast variant of each (Euler; Humanoid also floor-only contacts) and brax's five.
With `--compile-all-first` (the default for a suite) every program of every env is lowered, then
compiled at once in threads, then timed env by env; `--time-budget` seconds after start, what is
left is skipped (recorded as skipped) so the run ends in time.

Prints a table and writes JSON (device, versions, settings, per-run numbers), rewritten after every
measurement so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import functools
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
LOCOMOTION = ["HalfCheetah", "Hopper", "Walker2d", "Ant", "Humanoid", "HalfCheetah-NonExploitable",
              "Humanoid-NonExploitable"]
# brax's own MJX env of the same name.
BRAX_NAMES = {"HalfCheetah": "halfcheetah", "Hopper": "hopper", "Walker2d": "walker2d",
              "Ant": "ant", "Humanoid": "humanoid"}
# Faster, less faithful settings (see docs/design.md, "Locomotion envs").
FAST = {"HalfCheetah": "solver_iterations=1,ls_iterations=4", "Hopper": "integrator=euler",
        "Walker2d": "integrator=euler", "Ant": "integrator=euler",
        "Humanoid": "integrator=euler,contacts=floor",
        "Humanoid-NonExploitable": "integrator=euler,contacts=floor"}
SUITES = {"fetch": FETCH,
          "locomotion": ["Humanoid", f"Humanoid:{FAST['Humanoid']}", "brax:humanoid",
                         "Humanoid-NonExploitable",
                         f"Humanoid-NonExploitable:{FAST['Humanoid-NonExploitable']}",
                         "HalfCheetah", f"HalfCheetah:{FAST['HalfCheetah']}", "brax:halfcheetah",
                         "HalfCheetah-NonExploitable", "Ant", f"Ant:{FAST['Ant']}", "brax:ant",
                         "Hopper", f"Hopper:{FAST['Hopper']}", "brax:hopper", "Walker2d",
                         f"Walker2d:{FAST['Walker2d']}", "brax:walker2d"]}


def _value(text: str):
    """A setting's value: int, float, True / False, else the text."""
    if text in ("True", "False", "true", "false"):
        return text.lower() == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


class BraxEnv:
    """brax's own MJX env under brax's `training.wrap` (EpisodeWrapper(1000), VmapWrapper,
    AutoResetWrapper): `batched_reset(keys)`, `batched_step(states, actions)`."""

    def __init__(self, name: str, episode_length: int = 1000):
        from brax import envs as brax_envs
        from brax.envs.wrappers import training
        self.base = brax_envs.get_environment(name, backend="mjx")
        self.wrapped = training.wrap(self.base, episode_length=episode_length)
        self.action_size = self.base.action_size

    def batched_reset(self, keys):
        return self.wrapped.reset(jax.random.key_data(keys))

    def batched_step(self, states, actions):
        return self.wrapped.step(states, actions)


def make_env(spec: str, settings: dict):
    """A vdx env (`NAME` or `NAME:k=v,k=v`, plus the global `settings`) or `brax:NAME`."""
    if spec.startswith("brax:"):
        return BraxEnv(spec[5:])
    name, _, extra = spec.partition(":")
    kw = dict(settings)
    kw.update({k: _value(v) for k, v in (p.split("=", 1) for p in extra.split(",") if p)})
    return envs.make(name, **kw)


def batched_reset(env, keys):
    if isinstance(env, BraxEnv):
        return env.batched_reset(keys)
    return jax.vmap(env_functions(env)[0])(keys)


def traced_once(fn, *example_args):
    """`fn` with its Python traced once (to a jaxpr); every later trace (any vmap, any batch
    size) replays the jaxpr's equations instead of re-running the Python, which for MJX physics
    is most of the lowering time."""
    from jax.extend.core import jaxpr_as_fun
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*example_args)
    out_tree = jax.tree.structure(out_shape)
    replay = jaxpr_as_fun(closed)
    return lambda *args: jax.tree.unflatten(out_tree, replay(*jax.tree.leaves(args)))


_TRACED: dict = {}


def env_functions(env):
    """(reset(key), step_with_auto_reset(state, action)) of a vdx env, each traced once."""
    if id(env) not in _TRACED:
        key = jax.random.key(0)
        state = jax.eval_shape(env.reset, key)
        action = jax.ShapeDtypeStruct((env.action_size,), jnp.float32)
        _TRACED[id(env)] = (traced_once(env.reset, key),
                            traced_once(lambda s, a: envs.step_with_auto_reset(env, s, a),
                                        state, action))
    return _TRACED[id(env)]


def make_rollout(env, batch: int, steps: int):
    """(states, key) -> (states, sum of rewards): `steps` auto-reset steps of random actions."""
    if isinstance(env, BraxEnv):
        step = env.batched_step
    else:
        step = jax.vmap(env_functions(env)[1])

    def rollout(states, key):
        def body(s, k):
            a = jax.random.uniform(k, (batch, env.action_size), jnp.float32, -1.0, 1.0)
            s = step(s, a)
            return s, s.reward.sum()
        states, rewards = jax.lax.scan(body, states, jax.random.split(key, steps))
        return states, rewards.sum()

    return rollout


def _lower(name, batches, steps, settings, log, latency=True):
    """Every program of one env, lowered (tracing is serial Python): (batch, env, reset, program)."""
    env = make_env(name, settings)
    jobs = []
    for batch in batches:
        t = time.perf_counter()
        keys = jax.random.split(jax.random.key(0), batch)
        reset_fn = functools.partial(batched_reset, env)
        reset = jax.jit(reset_fn).lower(keys)
        states = jax.eval_shape(reset_fn, keys)
        rollout = jax.jit(make_rollout(env, batch, steps)).lower(states, jax.random.key(1))
        log(f"lowered {name} batch {batch} in {time.perf_counter() - t:.1f}s")
        jobs.append((batch, env, (reset, keys), rollout))
    if 1 in batches and latency and not isinstance(env, BraxEnv):
        state = jax.eval_shape(env.reset, jax.random.key(0))
        reset = jax.jit(env.reset).lower(jax.random.key(0))
        step = jax.jit(env.step).lower(state, jnp.zeros(env.action_size, jnp.float32))
        jobs.append(("latency", env, (reset, jax.random.key(0)), step))
    return jobs


def bench(names, batches, steps, settings, latency_calls=20, log=print, on_result=None,
          time_budget=None, latency=True):
    """Lower every env's programs (serial Python, each env's physics traced once), compile all of
    them in one thread pool (XLA releases the GIL; env order is priority order), and time env by
    env as soon as its programs are compiled, while later envs still compile. Past
    `time_budget` seconds from the start, envs not yet timed are recorded as skipped.
    `on_result(results)` after each measurement (partial results survive)."""
    t_start = time.perf_counter()
    results = []

    def record(r):
        results.append(r)
        if on_result is not None:
            on_result(results)

    def over_budget():
        return time_budget is not None and time.perf_counter() - t_start > time_budget

    pool = concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    pending = []
    for name in names:
        if over_budget():
            record(dict(env=name, skipped="time budget reached before lowering"))
            continue
        t = time.perf_counter()
        try:
            jobs = _lower(name, batches, steps, settings, log, latency=latency)
        except Exception as e:  # an env that cannot be built here is reported, not fatal
            record(dict(env=name, error=f"{type(e).__name__}: {e}"))
            log(f"{name}: {type(e).__name__}: {e}")
            continue
        lower_s = time.perf_counter() - t
        futures = [pool.submit(p.compile) for j in jobs for p in (j[2][0], j[3])]
        pending.append((name, jobs, futures, lower_s, time.perf_counter()))
    for name, jobs, futures, lower_s, t_submit in pending:
        remaining = None if time_budget is None else max(
            0.0, time_budget - (time.perf_counter() - t_start))
        done, not_done = concurrent.futures.wait(futures, timeout=remaining)
        if not_done:
            record(dict(env=name, skipped="time budget reached while compiling"))
            continue
        compiled = [f.result() for f in futures]
        compile_s = time.perf_counter() - t_submit
        log(f"compiled {len(compiled)} programs of {name} (lowered in {lower_s:.1f}s, compiled "
            f"within {compile_s:.1f}s of submission, in a shared pool)")
        for i, (batch, env, (_, reset_arg), _) in enumerate(jobs):
            if over_budget():
                record(dict(env=name, batch=batch, skipped="time budget reached"))
                continue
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
                            env_steps_per_s=1.0 / dt, lower_s=lower_s, compile_s_all=compile_s))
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
                        lower_s=lower_s, compile_s_all=compile_s))
            log(f"{name:22s} batch {batch:6d}: {batch * steps / dt:12.0f} env-steps/s, "
                f"{1e3 * dt / steps:8.3f} ms/step")
    pool.shutdown(wait=False, cancel_futures=True)
    return results


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", nargs="+", default=None,
                   help="env specs: NAME, NAME:k=v,k=v or brax:NAME (default: the suite)")
    p.add_argument("--suite", choices=sorted(SUITES), default="fetch")
    p.add_argument("--out-dir", default=None,
                   help="write the JSON as OUT_DIR/env_throughput_<suite, or custom with --envs>"
                        ".json (overrides --json)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds after which envs not yet timed are skipped (recorded)")
    p.add_argument("--no-latency", action="store_true",
                   help="skip the dispatched jit(step) latency at batch 1")
    p.add_argument("--batches", nargs="+", type=int, default=[1, 256, 2048, 8192])
    p.add_argument("--steps", type=int, default=50, help="scanned steps per timed call")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="env constructor setting, e.g. substeps=10 (repeatable)")
    p.add_argument("--json", default="env_throughput.json")
    args = p.parse_args(argv)
    names = args.envs or SUITES[args.suite]
    if args.out_dir:
        os.makedirs(args.out_dir, exist_ok=True)
        label = "custom" if args.envs else args.suite
        args.json = os.path.join(args.out_dir, f"env_throughput_{label}.json")
    settings = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}

    dev = jax.devices()[0]
    import mujoco
    try:
        import brax
        brax_version = brax.__version__
    except ImportError:
        brax_version = None
    meta = dict(device=dev.device_kind, platform=dev.platform, jax=jax.__version__,
                mujoco=mujoco.__version__, brax=brax_version, envs=names,
                python=platform.python_version(),
                # JAX_DEFAULT_MATMUL_PRECISION (None: JAX's default, TF32 on an H100's float32)
                matmul_precision=jax.config.jax_default_matmul_precision,
                settings=settings, steps=args.steps, date=time.strftime("%Y-%m-%d %H:%M:%S"),
                command=" ".join([os.path.basename(sys.argv[0])] + (argv or sys.argv[1:])))
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, "
          f"mujoco {mujoco.__version__}, settings {settings or 'defaults'}, matmul precision "
          f"{meta['matmul_precision'] or 'default'}", flush=True)

    def write(results):
        with open(args.json, "w") as f:
            json.dump(dict(meta=meta, results=results), f, indent=1)

    results = bench(names, args.batches, args.steps, settings,
                    log=lambda m: print(m, flush=True), on_result=write,
                    time_budget=args.time_budget, latency=not args.no_latency)

    print(f"\n{'env':22s} {'batch':>6s} {'mode':>20s} {'env-steps/s':>12s} {'ms/step':>9s}")
    for r in results:
        if "env_steps_per_s" not in r:
            print(f"{r['env']:22s} {r.get('skipped') or r.get('error')}")
            continue
        print(f"{r['env']:22s} {r['batch']:6d} {r['mode']:>20s} {r['env_steps_per_s']:12.0f} "
              f"{r['ms_per_step']:9.3f}")
    write(results)
    print(f"wrote {args.json}", flush=True)
    if args.time_budget is not None:
        # Do not wait for compiles still running in the pool's threads (skipped envs).
        os._exit(0)


if __name__ == "__main__":
    main()
