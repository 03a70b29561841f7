"""Checks that run before anything compiles: the env and its settings, the matmul precision, the
device memory a seed-stacked TrainState needs. Each failure is a `RunError`: one line naming the
field, its value and what is accepted (the command line prints it and exits with status 2)."""

from __future__ import annotations

import shutil

import jax
import numpy as np

from vdx import config as config_lib

MEMORY_HEADROOM = 1.10  # state bytes x this (+64 MiB) must fit: chunk temporaries, evaluation


class RunError(Exception):
    """A one-line error for the user (exit status 2, no traceback)."""


# Lines mujoco-mjx prints (stdout) when importing its optional warp backend, which vdx never uses.
_MJX_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx_quietly() -> None:
    """Imports mujoco.mjx's warp module with its "Failed to import warp / mujoco_warp" lines
    dropped (vdx does not use warp); any other output of that import is passed through. Only
    this import is filtered: later output, and other loggers, are untouched."""
    import contextlib
    import io
    import sys
    if "mujoco.mjx.warp" in sys.modules:
        return
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            import mujoco.mjx.warp  # noqa: F401
    except Exception:  # noqa: BLE001 - no mujoco: the envs that need it say so when made
        pass
    finally:
        kept = [line for line in captured.getvalue().splitlines(keepends=True)
                if not line.startswith(_MJX_NOISE)]
        if kept:
            sys.stdout.write("".join(kept))


def env_names() -> list[str]:
    import_mjx_quietly()
    import envs
    return envs.names()


def make_env(config):
    """The env of `config` (name and env_kwargs); RunError naming the setting otherwise."""
    import inspect

    import_mjx_quietly()
    import envs
    kwargs = dict(config.env_kwargs)
    try:
        return envs.make(config.env_name, **kwargs)
    except TypeError:
        try:
            factory = type(envs.make(config.env_name))
            accepted = [p for p in inspect.signature(factory.__init__).parameters if p != "self"]
        except Exception:  # noqa: BLE001
            accepted = []
        bad = [k for k in kwargs if k not in accepted] or list(kwargs)
        hint = config_lib.nearest(bad[0], accepted) if bad else ""
        raise RunError(f"config.env_kwargs.{bad[0] if bad else ''}={kwargs.get(bad[0]) if bad else ''!r} "
                       f"is invalid for env {config.env_name!r}: accepted settings: "
                       f"{', '.join(accepted) or 'none'}{hint}") from None
    except ValueError as e:
        message = str(e).splitlines()[0]
        if message.startswith("env_name="):
            raise RunError(f"config.{message}{config_lib.nearest(config.env_name, envs.names())}"
                           ) from None
        raise RunError(f"config.env_kwargs={kwargs!r} is invalid for env {config.env_name!r}: "
                       f"{message}") from None


def set_matmul_precision(value: str) -> None:
    """Sets JAX's default matmul precision; RunError for an unknown value."""
    try:
        jax.config.update("jax_default_matmul_precision", value)
    except (ValueError, TypeError):
        raise RunError(f"config.matmul_precision={value!r} is invalid: accepted: "
                       f"{', '.join(config_lib.CHOICES['matmul_precision'])}") from None


def nbytes(tree) -> int:
    total = 0
    for leaf in jax.tree.leaves(tree):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.eval_shape(jax.random.key_data, leaf)
        total += int(np.prod(leaf.shape, dtype=np.int64)) * np.dtype(leaf.dtype).itemsize
    return total


def available_memory(device) -> tuple[int, str]:
    """(bytes free, description) of `device`: its allocator limit on an accelerator, the
    available RAM on a CPU."""
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001
        pass
    if device.platform != "cpu" and stats and "bytes_limit" in stats:
        free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        return free, f"{device.platform}:{device.id} has {fmt_bytes(free)} free"
    try:
        with open("/proc/meminfo") as f:
            info = dict(line.split(":", 1) for line in f)
        free = int(info["MemAvailable"].strip().split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        import psutil
        free = int(psutil.virtual_memory().available)
    return free, f"this machine has {fmt_bytes(free)} of RAM available"


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def check_memory(abstract_state, config, device=None, layout=None,
                 reads_replay: bool = True) -> str:
    """Raises RunError when the seed-stacked TrainState cannot fit; returns a summary line.
    With `layout` (`vdx.sharding.Layout`; `abstract_state` then has its padded seed axis), the
    estimate is per device: the state's bytes / the mesh's devices, checked against each device
    (on a CPU, whose devices share the RAM, this process's devices together)."""
    device = device or jax.devices()[0]
    total = nbytes(abstract_state)
    replay = nbytes(abstract_state.buffer)
    devices = layout.num_devices if layout is not None else 1
    per_device = total // devices
    local = sum(d.process_index == jax.process_index() for d in layout.mesh.devices.flat) \
        if layout is not None else 1
    need = int(per_device * (local if device.platform == "cpu" else 1) * MEMORY_HEADROOM) \
        + (64 << 20)
    free, where = available_memory(device)
    stored = replay_transitions(abstract_state)
    summary = (f"train state {fmt_bytes(total)} for {config.num_seeds} seed(s), of which replay "
               f"buffers {fmt_bytes(replay)} ({stored} transitions per seed)" if reads_replay else
               f"train state {fmt_bytes(total)} for {config.num_seeds} seed(s), of which "
               f"{fmt_bytes(replay)} the smallest transition buffer ({stored} per seed: learner "
               f"{config.learner} trains on its rollouts, no replay; replay_size unused)")
    if layout is not None:
        dummies = layout.padded - layout.num_seeds
        summary += (f"; {fmt_bytes(per_device)} per device ({layout.seeds_per_device} seed(s) "
                    f"on each of {devices} device(s)"
                    + (f", {dummies} of them frozen padding)" if dummies else ")"))
    if need > free:
        raise RunError(
            f"config.replay_size={config.replay_size} x config.num_seeds={config.num_seeds} needs "
            f"about {fmt_bytes(need)} of device memory ({summary}), but {where}; accepted: a "
            f"smaller replay_size or num_seeds, or more devices (config.devices)")
    return f"memory: {summary}; {where}"


def replay_transitions(abstract_state) -> int:
    """Transitions per seed the (seed-stacked) state's replay buffer holds: rows x envs."""
    leaf = jax.tree.leaves(abstract_state.buffer.data)[0]
    return int(leaf.shape[1]) * int(leaf.shape[2])


def check_disk(workdir: str, abstract_state, config, warn=None) -> None:
    """RunError when the workdir's disk cannot hold one checkpoint (about the bytes of the
    seed-stacked TrainState); a warning (`warn`) when it cannot hold `keep_checkpoints` + 1."""
    need = nbytes(abstract_state)
    free = shutil.disk_usage(workdir).free
    what = (f"a checkpoint of this run takes about {fmt_bytes(need)} (config.num_seeds="
            f"{config.num_seeds} x config.replay_size={config.replay_size} transitions)")
    if free < need + (16 << 20):
        raise RunError(f"the disk of workdir {workdir} has {fmt_bytes(free)} free, but {what}; "
                       f"accepted: a workdir on a disk with room for a checkpoint, or a smaller "
                       f"replay_size or num_seeds")
    keep = config.keep_checkpoints + 1
    if warn is not None and free < keep * need:
        warn(f"warning: the disk of workdir {workdir} has {fmt_bytes(free)} free; {what}, and "
             f"keep_checkpoints={config.keep_checkpoints} needs room for {keep} while saving")
