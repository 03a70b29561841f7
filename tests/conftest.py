"""Shared test setup: CPU only, and a persistent XLA compilation cache.

Compilation dominates the runner's tests (a tiny seed-stacked train chunk takes ~30-60 s to
compile on a loaded 2-core CPU, ~5 s to load from the cache), so the tests share one on-disk
cache across processes and sessions: `$VDX_TEST_JAX_CACHE` (default
`<tmp>/vdx-jax-test-cache`); `VDX_TEST_JAX_CACHE=0` turns it off. The environment variables
are set before jax is imported, so they apply to in-process tests and to the subprocesses of
`cli_env()` alike. The cache only changes how fast programs load, never what they compute.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import tempfile
import textwrap

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_CACHE = os.environ.get("VDX_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(),
                                                           "vdx-jax-test-cache"))
if _CACHE not in ("", "0"):
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# XLA:CPU backend optimisation off: compiles ~3x faster, runs slower; for subprocesses whose
# numbers are not compared with an in-process run (e.g. the experiments' smoke runs).
FAST_COMPILE = "--xla_backend_optimization_level=0"


def experiment(name: str, arg: str = ""):
    """The config of experiments/NAME.py[:ARG], loaded as the runner loads it."""
    from vdx import cli
    path = os.path.join(REPO, "experiments", f"{name}.py")
    return cli.load_config_file(f"{path}:{arg}" if arg else path)


def cli_env(fast_compile: bool = False) -> dict:
    """Environment of a CLI subprocess: CPU, the shared compilation cache, the repo importable."""
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = REPO + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if fast_compile:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + FAST_COMPILE).strip()
    return env


def run_cli(module: str, *args: str, timeout: float = 600,
            fast_compile: bool = False) -> subprocess.CompletedProcess:
    """`python -m <module> <args>` from the repo root; returns the finished process."""
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO,
                          env=cli_env(fast_compile), capture_output=True, text=True,
                          timeout=timeout)


def shared_once(tmp_path_factory, name: str, make) -> dict:
    """`make(directory) -> json-able dict`, computed once per test session even under
    pytest-xdist (whose workers each get their own module fixtures): the first worker computes it
    in a shared directory under a file lock, the others wait and reuse it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # shared by all workers of this session
    directory = root / name
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / f"{name}.json"
        if done.exists():
            return json.loads(done.read_text())
        directory.mkdir(parents=True, exist_ok=True)
        result = make(str(directory))
        done.write_text(json.dumps(result))
        return result


def tiny_config(seeds: int = 2, steps: int = 100) -> str:
    """The source of a tiny CliffWalk TD3 config file (a checkpoint at every one of its
    evaluations, every 25 steps) for runner, checkpoint and sharding tests."""
    return textwrap.dedent("""
    from vdx import config as C

    def get_config(arg=None):
        c = C.base_config()
        c.name = "tiny"
        c.env_name = "CliffWalk"
        c.learner = "td3"
        c.num_seeds = {seeds}
        c.num_envs = 2
        c.replay_size = 2000
        c.min_replay_size = 64
        c.batch_size = 32
        c.actor_hidden = (32, 32)
        c.critic_hidden = (32, 32)
        c.actor_burnin = 10
        c.uvd.density_window = 500
        c.vdi.density_window = 500
        c.eval_every = 25
        c.num_train_steps = {steps}
        c.eval_episodes = 4
        c.checkpoint_minutes = 0.0  # a checkpoint at every evaluation: the tests use several
        return c
    """).format(seeds=seeds, steps=steps)
