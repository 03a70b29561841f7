"""Device-resident trajectory replay buffer for B parallel envs.

UVD (Algorithm 1 of the paper) samples from two replay buffers: a *long* one for the
temporal-difference update of Q and a *short* "density" one (the recent experience) for the
density model F, whose targets are goals achieved `t` steps ahead of the sampled state. Appendix B
explains both: "Using a replay buffer" (the short buffer limits the off-policy mismatch of density
estimation without importance sampling) and "Truncating the time horizon" (the density model only
sees offsets below a fixed horizon T, the TD `max` carries the value beyond it; reference
protocol, "Sequence Truncation": T = 4). Here one buffer serves both: the short buffer is the
`window` most recent transitions of the long one.

Layout (time-major per env slot): every stored field has shape `(rows, B, ...)`, `rows = capacity
// B`. One `add` writes one time row for all B envs, so consecutive transitions of env b are
consecutive rows of column b (modulo `rows`). Each written cell also stores the episode id of its
env slot, so a future is only ever taken from the same column and the same episode id.

All functions are pure, jit- and vmap-safe (vmap the whole buffer for a leading seed axis). `add`
writes one row with `dynamic_update_slice`, so under `jax.jit(add, donate_argnums=0)` the buffer
is updated in place. Shapes and dtypes are checked at trace time (ValueError). Sampling from an
empty buffer is the caller's responsibility (no host-side check inside jit): it returns zeros.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

OFFSET_DISTRIBUTIONS = ("geometric", "uniform", "final")


@struct.dataclass
class ReplayBuffer:
    data: Any  # the example transition's pytree (Transition or dict) of (rows, B, ...) arrays
    episode_id: jax.Array  # (rows, B) int32; -1 = never written
    current_episode: jax.Array  # (B,) int32: episode counter of each env slot
    head: jax.Array  # () int32: next row to write
    rows_filled: jax.Array  # () int32: rows written so far, saturating at `rows`
    max_episode_length: int = struct.field(pytree_node=False, default=1)  # static

    @property
    def rows(self) -> int:
        return self.episode_id.shape[-2]

    @property
    def num_envs(self) -> int:
        return self.episode_id.shape[-1]

    @property
    def capacity(self) -> int:
        """Transitions the buffer holds when full (rows * B, <= the `capacity` given to init)."""
        return self.rows * self.num_envs


@struct.dataclass
class FutureSample:
    now: Any  # the stored pytree, leaves (batch, ...): the transition at t
    future: Any  # the same at t + offset, same env and episode
    offset: jax.Array  # (batch,) int32, in [0, horizon)
    weight: jax.Array  # (batch,) float32: 1 (geometric) or gamma**offset (uniform)
    horizon: jax.Array  # (batch,) int32: T, the number of offsets that were allowed


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {name}={value!r}")
    return int(value)


def _shape_dtype(leaf):
    if not (hasattr(leaf, "shape") and hasattr(leaf, "dtype")):
        leaf = np.asarray(leaf)
    return tuple(leaf.shape), jnp.dtype(leaf.dtype)


def init(example_transition: dict, num_envs: int, capacity: int,
         max_episode_length: int) -> ReplayBuffer:
    """Returns an empty buffer of `capacity // num_envs` rows of `num_envs` transitions.

    `example_transition` is a pytree of arrays (or ShapeDtypeStructs), a `Transition` or a dict
    field -> array, with the per-env shape, no B axis; only shapes and dtypes are used. `capacity` counts transitions over all envs
    (a remainder of `capacity % num_envs` is dropped). `max_episode_length` bounds episode lengths
    (static): it is the future horizon of `sample_future(max_offset=None)`, and the buffer must
    hold at least two episodes per env slot so that a slot's older lap is never mistaken for the
    current episode.
    """
    num_envs = _positive_int("num_envs", num_envs)
    capacity = _positive_int("capacity", capacity)
    max_episode_length = _positive_int("max_episode_length", max_episode_length)
    rows = capacity // num_envs
    if rows < 2 * max_episode_length:
        raise ValueError(
            f"capacity // num_envs must be >= 2 * max_episode_length (two episodes per env slot), "
            f"got capacity={capacity}, num_envs={num_envs} ({rows} rows), "
            f"max_episode_length={max_episode_length}")
    leaves = jax.tree_util.tree_leaves_with_path(example_transition)
    if not leaves:
        raise ValueError(f"example_transition must be a non-empty pytree (a Transition or a dict) "
                         f"of arrays, got example_transition={type(example_transition).__name__}")
    data = jax.tree.map(
        lambda leaf: jnp.zeros((rows, num_envs) + _shape_dtype(leaf)[0], _shape_dtype(leaf)[1]),
        example_transition)
    return ReplayBuffer(
        data=data,
        episode_id=jnp.full((rows, num_envs), -1, jnp.int32),
        current_episode=jnp.zeros((num_envs,), jnp.int32),
        head=jnp.zeros((), jnp.int32),
        rows_filled=jnp.zeros((), jnp.int32),
        max_episode_length=max_episode_length)


def add(buffer: ReplayBuffer, transition: dict, done: jax.Array) -> ReplayBuffer:
    """Writes one time row: transition leaves have shape (B, ...), `done` (B,) float/bool.

    `done[b]` marks this transition as the last of env b's episode: the next `add` starts a new
    episode id for that slot. The buffer stores exactly what it is given (the caller puts the true
    last observation in the transition, e.g. a `next_obs` field). Overwrites the oldest row once
    full. Each leaf is written with `dynamic_update_slice` (in place under donation).
    """
    B = buffer.num_envs
    stored_paths = {_name(p): leaf for p, leaf in jax.tree_util.tree_leaves_with_path(buffer.data)}
    given_paths = {_name(p): leaf for p, leaf in jax.tree_util.tree_leaves_with_path(transition)}
    if (set(stored_paths) != set(given_paths)
            or jax.tree.structure(transition) != jax.tree.structure(buffer.data)):
        missing = sorted(set(stored_paths) - set(given_paths))
        extra = sorted(set(given_paths) - set(stored_paths))
        raise ValueError(f"transition fields differ from the buffer's: missing {missing}, "
                         f"unexpected {extra}")
    for name, stored in stored_paths.items():
        leaf = given_paths[name]
        want = (B,) + stored.shape[2:]
        if tuple(jnp.shape(leaf)) != want or jnp.result_type(leaf) != stored.dtype:
            raise ValueError(
                f"transition field '{name}' must have shape {want} and dtype {stored.dtype}, "
                f"got shape {tuple(jnp.shape(leaf))} and dtype {jnp.result_type(leaf)}")
    if tuple(jnp.shape(done)) != (B,):
        raise ValueError(f"done must have shape ({B},), got shape {tuple(jnp.shape(done))}")
    done = jnp.asarray(done) != 0

    head = buffer.head

    def write(stored, row):
        return jax.lax.dynamic_update_index_in_dim(stored, jnp.asarray(row, stored.dtype), head, 0)

    data = jax.tree.map(write, buffer.data, transition)
    episode_id = write(buffer.episode_id, buffer.current_episode)
    return buffer.replace(
        data=data,
        episode_id=episode_id,
        current_episode=buffer.current_episode + done.astype(jnp.int32),
        head=(head + 1) % buffer.rows,
        rows_filled=jnp.minimum(buffer.rows_filled + 1, buffer.rows))


def size(buffer: ReplayBuffer) -> jax.Array:
    """Number of transitions stored: rows_filled * B (int32)."""
    return buffer.rows_filled * buffer.num_envs


def _sample_start(buffer: ReplayBuffer, key: jax.Array, batch_size: int, window: int | None,
                  extra_draws: int = 0):
    """Uniform (row t, column b) among stored transitions, or among the last window // B rows.

    Returns t, b and `extra_draws` rows of uniform [0, 1) floats, all from one `random.bits` call
    (one threefry: cheaper to compile than several `randint`s). Indices are `bits % n`: the modulo
    bias is below n / 2**32 (< 1e-3 relative for 4M rows).
    """
    batch_size = _positive_int("batch_size", batch_size)
    n = buffer.rows_filled
    if window is not None:
        window = _positive_int("window", window)
        if window > buffer.capacity:
            raise ValueError(f"window must be <= the buffer capacity {buffer.capacity} "
                             f"(rows * num_envs), got window={window}")
        if window < buffer.num_envs:
            raise ValueError(f"window counts transitions over all envs and must be >= num_envs="
                             f"{buffer.num_envs}, got window={window}")
        n = jnp.minimum(window // buffer.num_envs, n)
    bits = jax.random.bits(key, (2 + extra_draws, batch_size), jnp.uint32)
    back = (bits[0] % jnp.maximum(n, 1).astype(jnp.uint32)).astype(jnp.int32)  # 0 = newest row
    t = (buffer.head - 1 - back) % buffer.rows
    b = (bits[1] % jnp.uint32(buffer.num_envs)).astype(jnp.int32)
    u = (bits[2:] >> 8).astype(jnp.float32) * jnp.float32(2.0 ** -24)
    return t, b, u


def _name(path) -> str:
    """A leaf's field name for messages: 'obs' for a dict key or a dataclass attribute."""
    return ".".join(str(getattr(k, "key", getattr(k, "name", k))) for k in path)


def _gather(buffer: ReplayBuffer, t: jax.Array, b: jax.Array):
    return jax.tree.map(lambda stored: stored[t, b], buffer.data)


def sample_transitions(buffer: ReplayBuffer, key: jax.Array, batch_size: int,
                       window: int | None = None):
    """Samples `batch_size` transitions uniformly: the stored pytree with leaves (batch_size, ...).

    Over all stored transitions (the long replay buffer of Algorithm 1, used for TD), or over the
    `window` most recent ones (`window` counts transitions over all envs: the last window // B
    rows; the short "density" replay buffer of Algorithm 1 / appendix B "Using a replay buffer").
    """
    t, b, _ = _sample_start(buffer, key, batch_size, window)
    return _gather(buffer, t, b)


def sample_future(buffer: ReplayBuffer, key: jax.Array, batch_size: int, *, gamma: float,
                  max_offset: int | None, offset_distribution: str = "geometric",
                  window: int | None = None) -> FutureSample:
    """Samples (transition t, transition t + j of the same env and episode) pairs.

    Start transitions are drawn as in `sample_transitions` (uniform, optionally in the recent
    `window`). The horizon T = min(max_offset, transitions from t to the end of t's episode that are
    already stored), T >= 1; `max_offset=None` means the whole episode (at most the static
    `max_episode_length`). j = 0 is t itself, so `future['next_achieved_goal']` at j = 0 is the goal
    achieved right after t. Appendix B, "Truncating the time horizon"; reference protocol,
    "Sequence Truncation":

    - "geometric": P(j) ∝ gamma**j on [0, T), weight 1 (VDI form; the untruncated limit is the
      Geom(1 - gamma) of Algorithm 1). Inverse CDF j = floor(log(1 - u (1 - gamma**T)) / log gamma).
    - "uniform": j uniform on [0, T), weight gamma**j (the authors' UVD form).
    - "final": j = T - 1, the last stored transition of t's episode, weight 1 (HER's "final").

    T is found by gathering the episode ids of rows t .. t + J - 1 (J = min(max_offset,
    max_episode_length), static) and finding the length of the leading run equal to t's id that
    does not pass the newest written row (head - 1): unwritten rows have id -1, an older lap of
    the slot an older id. The head bound also keeps futures valid when an episode outlives the buffer
    (max_episode_length violated); T is then capped by J only.
    """
    if offset_distribution not in OFFSET_DISTRIBUTIONS:
        raise ValueError(f"offset_distribution must be one of {OFFSET_DISTRIBUTIONS}, "
                         f"got offset_distribution={offset_distribution!r}")
    gamma = float(gamma)
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got gamma={gamma}")
    J = buffer.max_episode_length
    if max_offset is not None:
        J = min(_positive_int("max_offset", max_offset), J)

    t, b, (u,) = _sample_start(buffer, key, batch_size, window, extra_draws=1)

    # Leading run of rows t + j (j < J) in t's episode and not beyond the newest written row.
    j = jnp.arange(J, dtype=jnp.int32)
    ids = buffer.episode_id[(t[:, None] + j) % buffer.rows, b[:, None]]  # (batch, J)
    stored_ahead = (buffer.head - 1 - t) % buffer.rows  # rows written after t
    ok = (ids == ids[:, :1]) & (j <= stored_ahead[:, None])
    # the leading run's length: the first j that is not ok (argmin of a bool row), J if none
    # (one reduction; a cumprod is a J-wide reduce_window per row)
    run = jnp.where(jnp.all(ok, axis=1), J, jnp.argmin(ok, axis=1).astype(jnp.int32))
    horizon = jnp.maximum(run, 1)

    T = horizon.astype(jnp.float32)
    if offset_distribution == "geometric":  # inverse CDF of the truncated geometric
        offset = jnp.floor(jnp.log1p(-u * (1.0 - gamma ** T)) / math.log(gamma))
    elif offset_distribution == "uniform":
        offset = jnp.floor(u * T)
    else:
        offset = T - 1.0
    offset = jnp.clip(offset.astype(jnp.int32), 0, horizon - 1)  # float safety
    if offset_distribution == "uniform":
        weight = jnp.float32(gamma) ** offset.astype(jnp.float32)
    else:
        weight = jnp.ones((batch_size,), jnp.float32)

    future_t = (t + offset) % buffer.rows
    return FutureSample(now=_gather(buffer, t, b), future=_gather(buffer, future_t, b),
                        offset=offset, weight=weight, horizon=horizon)
