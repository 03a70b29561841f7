"""Seed sweeps over devices and hosts: the seed axis of the TrainState sharded over a 1-D mesh.

Seeds never interact, so a sweep's state is placed with `NamedSharding(mesh, P("seeds"))` over a
1-D mesh of the run's devices (`config.devices`) and the compiled train chunk and evaluation
partition with no collectives; only the reported metrics are gathered (`gather`).

    layout = select(config)                    # the mesh, the real and the padded seed count
    state = init_seeds(trainer, layout)        # `train.init_seeds`, padded, sharded
    chunk = trainer.sweep_chunk(n, sharding=layout.sharding)
    metrics = gather(metrics, layout)          # numpy, the real seeds only, on every process

Padding: a seed count that the devices do not divide is padded to the next multiple with dummy
seeds at the end of the seed axis (copies of seed 0 created with `diverged=1`, so the trainer
keeps their learners frozen). They are never reported: `gather` drops them, and a checkpoint of
a padded state restores on another device count by truncating or zero-padding the seed axis
(`freeze_padding` then marks the new dummy rows), so seed i is seed i on any device count.

Several processes (`jax.distributed.initialize`, one per host or per GPU; `initialize_distributed`)
run the same program: the mesh is every process's selected local devices in process order, so
process p owns a contiguous slice of the seed axis (its devices' shards), computes only those
seeds and writes only those shards of a checkpoint; `gather` all-gathers metrics to every process
and process 0 writes the logs.
"""

from __future__ import annotations

import ast
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from vdx import train
from vdx.config import ConfigError, fail

AXIS = "seeds"
DEVICES_ACCEPTED = ('"all" (every local device), a count 1..N of local devices, or a list of '
                    'local device ids, e.g. "0,2"')


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where a sweep's seeds live: `mesh` (1-D, axis "seeds"), `num_seeds` real seeds and
    `padded` rows of the seed axis (a multiple of the mesh size; rows >= num_seeds are dummies)."""
    mesh: jax.sharding.Mesh
    num_seeds: int
    padded: int

    @property
    def sharding(self) -> jax.sharding.NamedSharding:
        return jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec(AXIS))

    @property
    def num_devices(self) -> int:
        return self.mesh.devices.size

    @property
    def seeds_per_device(self) -> int:
        return self.padded // self.num_devices

    def describe(self) -> str:
        """e.g. '4 device(s) cpu:0,1,2,3 (cpu), 2 seed rows each, 2 dummy seed(s)'."""
        devices = list(self.mesh.devices.flat)
        ids = ",".join(str(d.id) for d in devices)
        procs = len({d.process_index for d in devices})
        text = (f"{len(devices)} device(s) {devices[0].platform}:{ids} ({devices[0].device_kind})"
                f"{f' on {procs} processes' if procs > 1 else ''}, {self.seeds_per_device} seed "
                f"row(s) each")
        pad = self.padded - self.num_seeds
        return text + (f", {pad} frozen dummy seed(s) pad the seed axis" if pad else "")


def parse_devices(value) -> str | int | tuple[int, ...]:
    """"all", a count or a tuple of ids from `config.devices` (a string from the command line:
    "all", "4", "0,2", "[0, 2]"; or an int / list); ValueError for anything else."""
    if isinstance(value, str):
        text = value.strip()
        if text == "all":
            return "all"
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise ValueError(value) from None
    if isinstance(value, int) and not isinstance(value, bool) and value > 0:
        return value
    if (isinstance(value, (list, tuple)) and value
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
            and len(set(value)) == len(value)):
        return tuple(value)
    raise ValueError(value)


def _fail(value, why: str):
    raise ConfigError(f"config.devices={value!r} is invalid: {why}accepted: {DEVICES_ACCEPTED}")


def local_selection(value, local: list) -> list:
    """The devices of `local` (one process's devices, by id) that `config.devices` selects."""
    try:
        spec = parse_devices(value)
    except ValueError:
        _fail(value, "")
    n = len(local)
    if spec == "all":
        return list(local)
    if isinstance(spec, int):
        if spec > n:
            _fail(value, f"this process has {n} device(s); ")
        return list(local[:spec])
    by_id = {i: d for i, d in enumerate(local)}
    missing = [i for i in spec if i not in by_id]
    if missing:
        _fail(value, f"this process has device ids 0..{n - 1}; ")
    return [by_id[i] for i in spec]


def select(config) -> Layout:
    """The Layout of `config`: the devices `config.devices` selects on every process (ids count
    from 0 on each process: the local device index), in process order; the seed axis padded to
    a multiple of their number. ConfigError (one line) for an impossible `devices`."""
    by_process: dict[int, list] = {}
    for d in sorted(jax.devices(), key=lambda d: (d.process_index, d.id)):
        by_process.setdefault(d.process_index, []).append(d)
    devices = [d for p in sorted(by_process) for d in local_selection(config.devices,
                                                                      by_process[p])]
    mesh = jax.sharding.Mesh(np.array(devices), (AXIS,))
    n = len(devices)
    return Layout(mesh=mesh, num_seeds=config.num_seeds, padded=-(-config.num_seeds // n) * n)


def _padding_index(layout: Layout) -> np.ndarray:
    """Source row of each padded row: the real seeds, then seed 0 for every dummy."""
    return np.concatenate([np.arange(layout.num_seeds),
                           np.zeros(layout.padded - layout.num_seeds, np.int64)])


def pad(tree, layout: Layout):
    """A host tree with a leading (num_seeds,) axis padded to (padded,) with copies of seed 0."""
    index = _padding_index(layout)
    return jax.tree.map(lambda x: x[index], tree)


def put(tree, layout: Layout):
    """Global arrays sharded over the seed axis from host values with a leading (padded,) axis
    (the same values on every process; each process places only its own shards). PRNG keys
    stay typed keys."""
    def one(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            data = one(jax.random.key_data(x))
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, layout.sharding, lambda index: x[index])
    return jax.tree.map(one, tree)


def freeze_padding(state, layout: Layout):
    """`state` with its dummy rows (>= num_seeds) flagged diverged, so the trainer freezes them."""
    def freeze(state):
        dummy = jnp.arange(layout.padded) >= layout.num_seeds
        return state.replace(diverged=jnp.where(dummy, 1, state.diverged).astype(jnp.int32))
    return jax.jit(freeze, out_shardings=layout.sharding, donate_argnums=0)(state)


def init_seeds(trainer, layout: Layout):
    """`train.init_seeds(trainer)` on the devices of `layout`: seed i's key and hyper-parameters
    as there (`train.seed_keys`, `train.stacked_hparams`), every seed initialised on the device
    that owns it, the dummy seeds frozen."""
    c = trainer.config
    keys, hparams = put(pad((train.seed_keys(c), train.stacked_hparams(c)), layout), layout)
    state = jax.jit(jax.vmap(trainer.init), out_shardings=layout.sharding)(keys, hparams)
    return freeze_padding(state, layout)


def abstract_state(trainer, layout: Layout):
    """`jax.eval_shape` of `init_seeds(trainer, layout)`: (padded, ...) leaves with the seed
    sharding (what a checkpoint is restored into); a leaf without the seed axis (an array every
    env shares, `train.seed_stacked`: MuJoCo Warp's contacts) keeps its shape. ConfigError (one
    line) where such a state is to be split over more than one device."""
    shapes = jax.eval_shape(lambda: train.init_seeds(trainer))
    stacked = train.seed_stacked(trainer, shapes)
    shared = [jax.tree_util.keystr(path) for path, s in
              jax.tree_util.tree_flatten_with_path(stacked)[0] if not s]
    if shared and layout.num_devices > 1:
        fail("devices", trainer.config.devices,
             f"{layout.num_devices} devices, and this env's state has arrays that all its envs "
             f"share, which are not split by seed ({shared[0]} and {len(shared) - 1} more: "
             f"MuJoCo Warp's contacts, env_kwargs.physics='warp'); accepted: devices=1, or "
             f"physics='mjx'")
    return jax.tree.map(
        lambda x, s: jax.ShapeDtypeStruct((layout.padded, *x.shape[1:]) if s else x.shape,
                                          x.dtype, sharding=layout.sharding), shapes, stacked)


def gather(tree, layout: Layout):
    """Numpy values of the real seeds of a seed-sharded tree, on every process (an all-gather
    across processes: the only collective of a sweep); PRNG keys as their key data."""
    tree = jax.tree.map(lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(
        x.dtype, jax.dtypes.prng_key) else x, tree)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(lambda x: np.asarray(x)[:layout.num_seeds], tree)


def is_primary() -> bool:
    """Process 0: the one that writes logs, config and console output."""
    return jax.process_index() == 0


def initialize_distributed() -> None:
    """`jax.distributed.initialize` for a run of several processes: auto-detected under SLURM
    (`srun`) and the other clusters JAX knows; elsewhere from JAX_COORDINATOR_ADDRESS (host:port
    of process 0), JAX_NUM_PROCESSES and JAX_PROCESS_ID."""
    env = os.environ
    count, index = env.get("JAX_NUM_PROCESSES"), env.get("JAX_PROCESS_ID")
    jax.distributed.initialize(coordinator_address=env.get("JAX_COORDINATOR_ADDRESS"),
                               num_processes=int(count) if count else None,
                               process_id=int(index) if index else None)
