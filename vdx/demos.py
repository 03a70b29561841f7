"""Demonstrations: record them from a policy, store, validate, describe and select them.

    python -m vdx.demos record --expert RUN_DIR --episodes N --out FILE.npz [--seed S]
                               (RUN_DIR: a vdx.run workdir or a vdx.brax_ppo run)
                               [--seed-index I] [--max-steps T] [--chunk-size K]
                               [--min-return R] [--force]
    python -m vdx.demos info FILE.npz [--trajectories] [--check-env]
    python -m vdx.demos reobserve FILE.npz --env NAME [--env-kwargs JSON] --out FILE.npz [--force]

File format (`FORMAT_VERSION` 1): one `np.savez_compressed` archive, read with
`allow_pickle=False`. B trajectories padded to a common T steps; step t of trajectory b
is valid for t < lengths[b], everything after it is zero padding (written as zeros, ignored on
read).

    field           shape          dtype    meaning
    obs             (B, T, Do)     float32  observation s_t seen before action t (the recording
                                            env's own variant, e.g. with the previous action)
    actions         (B, T, Da)     float32  action a_t passed to env.step (the policy's output)
    rewards         (B, T)         float32  reward of step t (s_t, a_t -> s_{t+1})
    lengths         (B,)           int32    steps in the episode, 1 <= lengths[b] <= T
    qpos            (B, T+1, nq)   float32  physical state (env.physics) before each step, plus
    qvel            (B, T+1, nv)   float32  the final one at index lengths[b]; nq = nv = 0 for
                                            an env without `physics` (it then cannot derive
                                            other observation variants)
    returns         (B,)           float32  sum of rewards[b, :lengths[b]]
    format          ()             str      "vdx.demos"
    format_version  ()             int32    1
    env_name        ()             str      registered env name (envs.make) it was recorded in
    env_kwargs      ()             str      JSON object: the env's constructor settings
    source          ()             str      where the actions came from (run dir, step, seed)
    created         ()             str      ISO 8601 UTC time of recording

float64 float fields and any integer dtype of `lengths` are accepted on load and converted to
float32 / int32; other keys in the archive are ignored. An episode ends at the first step with
`done` (termination or the env's time limit) or after `max_steps`. Goals (`desired_goal` of
goal-conditioned envs) are not stored: locomotion demonstrations have none.

Why npz and not HDF5 in the GAIL layout (`obs_B_T_Do`, `a_B_T_Da`, `r_B_T`, `len_B`): numpy
reads and writes it with no extra dependency (h5py is not one of vdx's), it loads without pickle,
one compressed file is small enough to ship in the repository, and it holds the metadata (env,
settings, source, version) beside the arrays. Interchange with GAIL-style tools is a rename of
four arrays (obs <-> obs_B_T_Do, actions <-> a_B_T_Da, rewards <-> r_B_T, lengths <-> len_B);
their files lack qpos/qvel, so they could only be used in their own observation variant.

Selection (`select`, `select_pairs`) is pure and takes its settings as plain arguments, so a
config can hold them (`AUTHORS_HALFCHEETAH`, `AUTHORS_HUMANOID`). With an `env`, observations are
derived from qpos/qvel through `env.observe(qpos, qvel, previous_action)`, so any observation
variant of the same physics (e.g. HalfCheetah-NonExploitable from a HalfCheetah file) comes from
one file. `load_states(path, env, **selection)` is what a config resolves to: load, check
against the named env and the config's env, select, each failure a DemoError before anything
trains.

Every malformed file or argument raises `DemoError`, one line naming the file, the field and
what is accepted; the CLI prints it and exits with status 2, writing nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import logging
import os
import sys
import time
import zipfile
import zlib
from typing import Any, Callable, Sequence

import numpy as np

FORMAT = "vdx.demos"
FORMAT_VERSION = 1
ARRAY_FIELDS = ("obs", "actions", "rewards", "lengths", "qpos", "qvel", "returns")
META_FIELDS = ("env_name", "env_kwargs", "source", "created")
VARIANTS = ("states", "states+previous_action")
OBSERVE_TOLERANCE = 1e-3  # stored vs re-derived observations, relative to each feature's scale

# The authors' selections (../shared/docs/vdi-spec.md section 3): trajectory 0, every 20th state
# from index 10 (50 states of a 1000-step episode); Humanoid: pairs (s_{t+1}, a_t), t = 10..990.
AUTHORS_HALFCHEETAH = dict(trajectories=(0,), every=20, offset=10, variant="states")
AUTHORS_HUMANOID = dict(trajectories=(0,), every=20, offset=10, variant="states+previous_action")

EXIT_USAGE = 2


class DemoError(ValueError):
    """A malformed demonstration file or an invalid selection: one line, naming the file (or
    `demonstrations` for in-memory ones), the field and what is accepted."""


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """B trajectories padded to T steps (see the module docstring for every field); `path` is
    the file it was loaded from ("" when recorded in memory) and is not stored."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    returns: np.ndarray
    env_name: str
    env_kwargs: dict
    source: str
    created: str
    format_version: int = FORMAT_VERSION
    path: str = ""

    @property
    def num_trajectories(self) -> int:
        return int(self.obs.shape[0])

    @property
    def max_length(self) -> int:
        """T, the padded number of steps."""
        return int(self.obs.shape[1])

    @property
    def observation_size(self) -> int:
        return int(self.obs.shape[2])

    @property
    def action_size(self) -> int:
        return int(self.actions.shape[2])

    @property
    def nq(self) -> int:
        return int(self.qpos.shape[2])

    @property
    def nv(self) -> int:
        return int(self.qvel.shape[2])

    @property
    def name(self) -> str:
        """How errors name these demonstrations: the file, or `demonstrations`."""
        return self.path or "demonstrations"

    def env_description(self) -> str:
        """`Name` or `Name(key=value, ...)`."""
        if not self.env_kwargs:
            return self.env_name
        return f"{self.env_name}({', '.join(f'{k}={v!r}' for k, v in self.env_kwargs.items())})"


def equal(a: Demonstrations, b: Demonstrations) -> bool:
    """Bit-identical arrays (dtype, shape, bytes) and equal metadata; `path` is ignored."""
    arrays = all(x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
                 for x, y in ((getattr(a, f), getattr(b, f)) for f in ARRAY_FIELDS))
    meta = all(getattr(a, f) == getattr(b, f) for f in META_FIELDS + ("format_version",))
    return arrays and meta


# ================================================================================ physics hooks
def has_physics(env) -> bool:
    """Whether `env` exposes `physics(state) -> (qpos, qvel)` and `observe(qpos, qvel,
    previous_action) -> obs` (the MJX locomotion envs do)."""
    return callable(getattr(env, "physics", None)) and callable(getattr(env, "observe", None))


def env_nq_nv(env) -> tuple[int, int]:
    """(nq, nv) of `env`; (0, 0) for an env without physics hooks."""
    if not has_physics(env):
        return 0, 0
    return int(env.nq), int(env.nv)


def appends_previous_action(env) -> bool:
    """Whether the env's observation already ends with the previous action (the locomotion envs'
    `previous_action=True` keyword, read from the attribute of that name)."""
    return bool(getattr(env, "previous_action", False))


# ================================================================================ recording
def record(env, policy_fn: Callable, episodes: int, key, *, env_name: str | None = None,
           env_kwargs: dict | None = None, source: str = "", max_steps: int | None = None,
           chunk_size: int | None = None,
           progress: Callable[[int, int], None] | None = None) -> Demonstrations:
    """Rolls out the deterministic `policy_fn(obs, desired_goal) -> action` for `episodes` full
    episodes of `env` and returns them as Demonstrations.

    Episode b starts from `env.reset(jax.random.split(key, episodes)[b])` and ends at the first
    `done` or after `max_steps` (default `env.episode_length`) steps. The rollout is one jitted
    `lax.scan` over steps, vmapped over episodes; `chunk_size` episodes run per call (default
    all; the result does not depend on it) and `progress(done, total)` is called after each.
    `env_name` / `env_kwargs` are stored as the metadata (default: the class name, {}).
    """
    import jax

    episodes = _positive_int(episodes, "episodes")
    steps = _positive_int(env.episode_length if max_steps is None else max_steps, "max_steps")
    chunk = episodes if chunk_size is None else min(_positive_int(chunk_size, "chunk_size"),
                                                    episodes)
    keys = jax.random.split(key, episodes)
    episode = _episode_fn(env, policy_fn, steps)
    first = jax.eval_shape(env.reset, keys[0])
    action = jax.eval_shape(policy_fn, first.obs, first.desired_goal)
    if getattr(action, "shape", None) != (env.action_size,):
        raise DemoError(f"policy_fn returns {getattr(action, 'shape', type(action).__name__)} "
                        f"for one observation; accepted: policy_fn(obs, desired_goal) -> action "
                        f"of shape ({env.action_size},), the action size of env "
                        f"{type(env).__name__}")
    rollout = jax.jit(jax.vmap(episode))
    parts = []
    for start in range(0, episodes, chunk):
        chunk_keys = keys[start:start + chunk]
        real = chunk_keys.shape[0]
        if real < chunk:  # pad the last chunk with copies so it reuses the compiled program
            chunk_keys = jax.numpy.concatenate([chunk_keys, keys[:chunk - real]])
        out = jax.tree.map(lambda x: np.asarray(x)[:real], rollout(chunk_keys))
        parts.append(out)
        if progress is not None:
            progress(start + real, episodes)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    demos = Demonstrations(
        obs=arrays["obs"], actions=arrays["actions"], rewards=arrays["rewards"],
        lengths=arrays["lengths"], qpos=arrays["qpos"], qvel=arrays["qvel"],
        returns=arrays["returns"], env_name=env_name or type(env).__name__,
        env_kwargs=dict(env_kwargs or {}), source=str(source),
        created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    _check_arrays(_fields(demos), demos.name)
    return demos


def _episode_fn(env, policy_fn: Callable, steps: int) -> Callable:
    """key -> dict of one episode's padded arrays (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    nq, nv = env_nq_nv(env)

    def physics(state):
        if nq == 0 and nv == 0:
            return jnp.zeros((0,), jnp.float32), jnp.zeros((0,), jnp.float32)
        qpos, qvel = env.physics(state)
        return jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)

    def episode(key):
        first = env.reset(key)

        def step(carry, _):
            state, alive = carry
            qpos, qvel = physics(state)
            action = jnp.asarray(policy_fn(state.obs, state.desired_goal), jnp.float32)
            stepped = env.step(state, action)
            out = {"obs": jnp.asarray(state.obs, jnp.float32), "actions": action,
                   "rewards": jnp.asarray(stepped.reward, jnp.float32), "qpos": qpos,
                   "qvel": qvel}
            out = jax.tree.map(lambda x: jnp.where(alive, x, jnp.zeros_like(x)), out)
            out["alive"] = alive
            # an ended episode stays frozen in its last state (the step's output is discarded)
            state = jax.tree.map(lambda new, old: jnp.where(alive, new, old), stepped, state)
            alive = jnp.logical_and(alive, stepped.done <= 0)
            return (state, alive), out

        (last, _), traj = jax.lax.scan(step, (first, jnp.asarray(True)), None, length=steps)
        length = jnp.sum(traj.pop("alive").astype(jnp.int32))
        final_qpos, final_qvel = physics(last)
        qpos = jnp.concatenate([traj.pop("qpos"), jnp.zeros((1, nq), jnp.float32)])
        qvel = jnp.concatenate([traj.pop("qvel"), jnp.zeros((1, nv), jnp.float32)])
        traj["qpos"] = qpos.at[length].set(final_qpos)
        traj["qvel"] = qvel.at[length].set(final_qvel)
        traj["lengths"] = length
        traj["returns"] = jnp.sum(traj["rewards"])
        return traj

    return episode


# ================================================================================ save / load
def _fields(demos: Demonstrations) -> dict[str, Any]:
    return {f: getattr(demos, f) for f in ARRAY_FIELDS}


def save(demos: Demonstrations, path: str | os.PathLike) -> str:
    """Validates `demos` and writes them to `path` (atomically: a temporary file in the same
    directory, then a rename); returns the path. Loading it gives bit-identical arrays."""
    path = os.fspath(path)
    _check_arrays(_fields(demos), path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    payload = {f: np.asarray(getattr(demos, f)) for f in ARRAY_FIELDS}
    payload.update(format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION, np.int32),
                   env_name=np.array(demos.env_name),
                   env_kwargs=np.array(json.dumps(demos.env_kwargs, sort_keys=True)),
                   source=np.array(demos.source), created=np.array(demos.created))
    tmp = os.path.join(directory, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **payload)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def load(path: str | os.PathLike, *, check_env: bool = True) -> Demonstrations:
    """Reads and validates a demonstration file.

    Structure (fields, shapes, dtypes, lengths, finiteness, returns, format version) is always
    checked; with `check_env` the named env is built (`envs.make(env_name, **env_kwargs)`) and the
    file must match it (`check_against_env(..., same_variant=True)`). Raises DemoError.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DemoError(f"{path}: no such file; accepted: a .npz written by "
                        f"`python -m vdx.demos record`")
    if os.path.isdir(path):
        raise DemoError(f"{path}: is a directory; accepted: a .npz demonstration file")
    raw = _read_npz(path)
    if "format" not in raw:
        raise DemoError(f"{path}: not a vdx demonstration file (no field 'format'; it has: "
                        f"{', '.join(sorted(raw)) or 'nothing'}); accepted: a .npz written by "
                        f"`python -m vdx.demos record`")
    fmt = _scalar_str(raw, "format", path)
    if fmt != FORMAT:
        raise DemoError(f"{path}: field 'format'={fmt!r} is not a vdx demonstration file; "
                        f"accepted: {FORMAT!r}")
    if "format_version" not in raw:
        raise DemoError(f"{path}: missing field 'format_version'; accepted: {FORMAT_VERSION}")
    version = raw["format_version"]
    if version.shape != () or version.dtype.kind not in "iu":
        raise DemoError(f"{path}: field 'format_version' is {_describe(version)}; accepted: "
                        f"the integer {FORMAT_VERSION}")
    if int(version) != FORMAT_VERSION:
        raise DemoError(f"{path}: field 'format_version'={int(version)} is not supported; "
                        f"accepted: {FORMAT_VERSION}")
    missing = [f for f in ARRAY_FIELDS + META_FIELDS if f not in raw]
    if missing:
        raise DemoError(f"{path}: missing field '{missing[0]}' (the file has: "
                        f"{', '.join(sorted(raw))}); accepted: a file with fields "
                        f"{', '.join(ARRAY_FIELDS + META_FIELDS)}")
    arrays = {f: raw[f] for f in ARRAY_FIELDS}
    _check_arrays(arrays, path)
    meta = {f: _scalar_str(raw, f, path) for f in META_FIELDS}
    try:
        env_kwargs = json.loads(meta["env_kwargs"])
    except json.JSONDecodeError as e:
        raise DemoError(f"{path}: field 'env_kwargs' is not valid JSON ({e.msg}); accepted: a "
                        f"JSON object of env settings") from None
    if not isinstance(env_kwargs, dict):
        raise DemoError(f"{path}: field 'env_kwargs' is a JSON {type(env_kwargs).__name__}; "
                        f"accepted: a JSON object of env settings")
    floats = {f: np.asarray(arrays[f], np.float32) for f in ARRAY_FIELDS if f != "lengths"}
    demos = Demonstrations(**floats, lengths=np.asarray(arrays["lengths"], np.int32),
                           env_name=meta["env_name"], env_kwargs=env_kwargs,
                           source=meta["source"], created=meta["created"],
                           format_version=int(version), path=path)
    if check_env:
        check_against_env(demos, make_named_env(demos), same_variant=True,
                          env_label=f"env {demos.env_description()}")
    return demos


def _read_npz(path: str) -> dict[str, np.ndarray]:
    """Every member of the archive as an array; DemoError for anything that is not a readable,
    pickle-free npz."""
    accepted = "accepted: a .npz written by `python -m vdx.demos record`"
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        raise DemoError(f"{path}: cannot be read ({e.strerror}); {accepted}") from None
    if magic != b"PK\x03\x04":
        kind = "a .npy array" if magic == b"\x93NUM" else "not an npz archive"
        raise DemoError(f"{path}: {kind} (not a zip file); {accepted}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise DemoError(f"{path}: holds pickled objects; {accepted}") from None
        raise DemoError(f"{path}: damaged npz archive ({_first_line(e)}); {accepted}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as e:
        raise DemoError(f"{path}: truncated or damaged npz archive ({type(e).__name__}: "
                        f"{_first_line(e)}); {accepted}") from None


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0][:200] if text else type(e).__name__


def _describe(a: np.ndarray) -> str:
    return f"{a.dtype} of shape {tuple(a.shape)}"


def _scalar_str(raw: dict, field: str, path: str) -> str:
    value = raw[field]
    if value.shape != () or value.dtype.kind != "U":
        raise DemoError(f"{path}: field '{field}' is {_describe(value)}; accepted: a string "
                        f"(0-d unicode array)")
    return str(value)


def _check_arrays(arrays: dict[str, np.ndarray], path: str) -> None:
    """Shapes, dtypes, lengths, finiteness of the valid steps and returns; DemoError."""
    shapes = {"obs": "(B, T, Do)", "actions": "(B, T, Da)", "rewards": "(B, T)",
              "lengths": "(B,)", "qpos": "(B, T+1, nq)", "qvel": "(B, T+1, nv)",
              "returns": "(B,)"}
    ndims = {"obs": 3, "actions": 3, "rewards": 2, "lengths": 1, "qpos": 3, "qvel": 3,
             "returns": 1}
    a = {f: np.asarray(v) for f, v in arrays.items()}
    for f in ARRAY_FIELDS:
        if f == "lengths":
            if a[f].dtype.kind not in "iu":
                raise DemoError(f"{path}: field 'lengths' is {_describe(a[f])}; accepted: "
                                f"integers of shape (B,)")
        elif a[f].dtype not in (np.float32, np.float64):
            raise DemoError(f"{path}: field '{f}' is {_describe(a[f])}; accepted: float32 (or "
                            f"float64) of shape {shapes[f]}")
        if a[f].ndim != ndims[f]:
            raise DemoError(f"{path}: field '{f}' has shape {tuple(a[f].shape)}; accepted: "
                            f"shape {shapes[f]}")
    B, T, _ = a["obs"].shape
    expected = {"obs": (B, T), "actions": (B, T), "rewards": (B, T), "lengths": (B,),
                "qpos": (B, T + 1), "qvel": (B, T + 1), "returns": (B,)}
    if B < 1 or T < 1 or a["obs"].shape[2] < 1:
        raise DemoError(f"{path}: field 'obs' has shape {tuple(a['obs'].shape)}; accepted: "
                        f"(B, T, Do) with B, T, Do >= 1")
    for f, lead in expected.items():
        if a[f].shape[:len(lead)] != lead:
            raise DemoError(f"{path}: field '{f}' has shape {tuple(a[f].shape)}; accepted: "
                            f"{shapes[f]} with B={B}, T={T} (from 'obs')")
    if a["actions"].shape[2] < 1:
        raise DemoError(f"{path}: field 'actions' has shape {tuple(a['actions'].shape)}; "
                        f"accepted: (B, T, Da) with Da >= 1")
    lengths = a["lengths"]
    bad = np.flatnonzero((lengths < 1) | (lengths > T))
    if bad.size:
        b = int(bad[0])
        raise DemoError(f"{path}: field 'lengths' has lengths[{b}]={int(lengths[b])}; accepted: "
                        f"1 <= length <= T={T}")
    steps = np.arange(T)[None, :] < lengths[:, None]              # (B, T) valid steps
    states = np.arange(T + 1)[None, :] <= lengths[:, None]        # (B, T+1) valid states
    for f, mask in (("obs", steps), ("actions", steps), ("rewards", steps), ("qpos", states),
                    ("qvel", states), ("returns", np.ones(B, bool))):
        finite = np.isfinite(a[f])
        if finite.ndim == 3:
            finite = finite.all(axis=2)
        where = np.argwhere(mask & ~finite)
        if where.size:
            idx = ", ".join(str(int(i)) for i in where[0])
            raise DemoError(f"{path}: field '{f}' is not finite (NaN or inf) at [{idx}]; "
                            f"accepted: finite values in every valid step")
    sums = np.where(steps, a["rewards"], 0.0).astype(np.float64).sum(axis=1)
    tolerance = 1e-4 * np.abs(sums) + 1e-5 * T * (1.0 + np.abs(a["rewards"]).max())
    off = np.flatnonzero(np.abs(sums - a["returns"]) > tolerance)
    if off.size:
        b = int(off[0])
        raise DemoError(f"{path}: field 'returns' has returns[{b}]={float(a['returns'][b]):.6g} "
                        f"but its rewards sum to {sums[b]:.6g}; accepted: returns[b] = "
                        f"sum(rewards[b, :lengths[b]])")


# ================================================================================ env checks
def make_named_env(demos: Demonstrations):
    """`envs.make(env_name, **env_kwargs)` of the file; DemoError when that env cannot be built."""
    import envs
    from vdx import checks
    checks.import_mjx_quietly()  # (mujoco-mjx's "Failed to import warp" lines are not the user's)
    try:
        return envs.make(demos.env_name, **demos.env_kwargs)
    except ValueError as e:
        message = _first_line(e)
        if message.startswith("env_name="):
            raise DemoError(f"{demos.name}: field 'env_name'={demos.env_name!r} is not a "
                            f"registered env; accepted: {', '.join(envs.names())}") from None
        raise DemoError(f"{demos.name}: field 'env_kwargs'={demos.env_kwargs!r} is invalid for "
                        f"env {demos.env_name!r} ({message})") from None
    except TypeError as e:
        raise DemoError(f"{demos.name}: field 'env_kwargs'={demos.env_kwargs!r} is invalid for "
                        f"env {demos.env_name!r} ({_first_line(e)}); accepted: that env's "
                        f"constructor settings") from None


def check_against_env(demos: Demonstrations, env, *, same_variant: bool = False,
                      env_label: str | None = None) -> None:
    """DemoError unless `env` can use `demos`: the action size and the physical state sizes
    (nq, nv) must match. With `same_variant` (the env the file names), the observation size must
    match too, and where the env has `observe`, the stored observations must equal
    `env.observe(qpos[t], qvel[t], actions[t-1])` (zeros before the first step) to within
    `OBSERVE_TOLERANCE` of each feature's largest magnitude (at least 1)."""
    label = env_label or f"env {type(env).__name__}"
    if int(env.action_size) != demos.action_size:
        raise DemoError(f"{demos.name}: field 'actions' has size {demos.action_size} but {label} "
                        f"takes actions of size {env.action_size}; accepted: demonstrations "
                        f"recorded with that env's action space")
    nq, nv = env_nq_nv(env)
    for field, have, want in (("qpos", demos.nq, nq), ("qvel", demos.nv, nv)):
        if have != want:
            raise DemoError(f"{demos.name}: field '{field}' has size {have} but {label} has "
                            f"{field} of size {want}; accepted: demonstrations of the same "
                            f"physical model")
    if not same_variant:
        return
    if int(env.observation_size) != demos.observation_size:
        raise DemoError(f"{demos.name}: field 'obs' has size {demos.observation_size} but {label} "
                        f"observes {env.observation_size}; accepted: observations of that env "
                        f"(env_name / env_kwargs must name the recording env)")
    if has_physics(env) and nq + nv > 0:
        b, t = np.nonzero(np.arange(demos.max_length)[None, :] < demos.lengths[:, None])
        derived = derive_observations(demos, env, b, t)
        stored = demos.obs[b, t]
        # relative to each feature's scale: derived quantities behind a constraint solve (the
        # standard Humanoid's contact forces) differ in float32 by ~1e-4 of their range between
        # the env's step and a recomputation; another variant or env differs by O(1)
        scale = np.maximum(1.0, np.abs(stored).max(axis=0))
        close = (np.abs(derived - stored) <= OBSERVE_TOLERANCE * scale).all(axis=1)
        if not close.all():
            i = int(np.flatnonzero(~close)[0])
            raise DemoError(f"{demos.name}: field 'obs' at [{int(b[i])}, {int(t[i])}] differs "
                            f"from what {label} observes in the stored qpos/qvel; accepted: "
                            f"observations recorded in the env the file names")


def derive_observations(demos: Demonstrations, env, trajectory: np.ndarray,
                        t: np.ndarray) -> np.ndarray:
    """(N, obs size of env): `env.observe(qpos[b, t], qvel[b, t], actions[b, t-1])` for each pair
    (b, t) (zeros as the previous action at t = 0); one jitted, vmapped call."""
    import jax
    import jax.numpy as jnp

    trajectory, t = np.asarray(trajectory, np.int64), np.asarray(t, np.int64)
    qpos = demos.qpos[trajectory, t]
    qvel = demos.qvel[trajectory, t]
    previous = np.where((t > 0)[:, None], demos.actions[trajectory, np.maximum(t - 1, 0)], 0.0)
    observe = jax.jit(jax.vmap(lambda q, v, a: jnp.asarray(env.observe(q, v, a), jnp.float32)))
    return np.asarray(observe(qpos, qvel, previous.astype(np.float32)))


# ================================================================================ selection
def selection_indices(demos: Demonstrations, trajectories: Sequence[int] | None = (0,),
                      every: int = 20, offset: int = 10,
                      variant: str = "states") -> np.ndarray:
    """(N, 2) int64 pairs (trajectory b, step t), trajectory by trajectory, t = offset, offset +
    every, ... with t < lengths[b] ("states": state s_t) or t + 1 < lengths[b]
    ("states+previous_action": the pair (s_{t+1}, a_t), the authors' `obs[b, t+1]` with
    `a[b, t]`, which keeps s_{t+1} among the stored observations). `trajectories=None`: all.
    DemoError for an unknown variant, every < 1, offset < 0, a trajectory out of range or one
    from which nothing is selected."""
    if variant not in VARIANTS:
        raise DemoError(f"{demos.name}: variant={variant!r} is invalid; accepted: "
                        f"{', '.join(repr(v) for v in VARIANTS)}")
    every = _int_arg(every, "every", demos, minimum=1)
    offset = _int_arg(offset, "offset", demos, minimum=0)
    B = demos.num_trajectories
    if trajectories is None:
        trajectories = range(B)
    if isinstance(trajectories, (int, np.integer)):
        trajectories = (trajectories,)
    trajectories = list(trajectories)
    if not trajectories:
        raise DemoError(f"{demos.name}: trajectories=() selects nothing; accepted: indices "
                        f"0 .. {B - 1}")
    rows = []
    for b in trajectories:
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 0 <= b < B:
            raise DemoError(f"{demos.name}: trajectories={tuple(trajectories)!r} is out of "
                            f"range at {b!r}; accepted: indices 0 .. {B - 1} (the file has "
                            f"{B} trajectories)")
        end = int(demos.lengths[b]) - (1 if variant == "states+previous_action" else 0)
        ts = np.arange(offset, end, every, dtype=np.int64)
        if ts.size == 0:
            raise DemoError(f"{demos.name}: offset={offset} selects no step of trajectory {b} "
                            f"(length {int(demos.lengths[b])}, variant {variant!r}); accepted: "
                            f"offset < {max(end, 0)}")
        rows.append(np.stack([np.full_like(ts, int(b)), ts], axis=1))
    return np.concatenate(rows)


def select(demos: Demonstrations, trajectories: Sequence[int] | None = (0,), every: int = 20,
           offset: int = 10, variant: str = "states", env=None) -> np.ndarray:
    """(N, D) float32 demonstration states at `selection_indices(...)`.

    "states": s_t. "states+previous_action": concat(s_{t+1}, a_t). Without `env`, s is the stored
    observation (the recording env's variant): the authors' HalfCheetah setting
    (`AUTHORS_HALFCHEETAH`) is `obs[0, 10::20]`, Humanoid (`AUTHORS_HUMANOID`)
    `concat(obs[0, 11::20], a[0, 10:-1:20])`. With `env`, s_i is derived from the physical state,
    `env.observe(qpos[b, i], qvel[b, i], a[b, i-1])`, so the result is in that env's observation
    space; an env whose observation already ends with the previous action
    (`previous_action=True`) gives exactly `env.observe(s_{t+1}, a_t)` for the second variant
    (no second copy of a_t), and with "states" its own s_t with a_{t-1}.
    """
    idx = selection_indices(demos, trajectories, every, offset, variant)
    b, t = idx[:, 0], idx[:, 1]
    previous = variant == "states+previous_action"
    i = t + 1 if previous else t
    if env is None:
        states = demos.obs[b, i]
    else:
        _check_derivable(demos, env)
        states = derive_observations(demos, env, b, i)
        if previous and appends_previous_action(env):
            return states.astype(np.float32)
    if previous:
        states = np.concatenate([states, demos.actions[b, t]], axis=1)
    return np.asarray(states, np.float32)


def select_pairs(demos: Demonstrations, trajectories: Sequence[int] | None = None,
                 every: int = 1, offset: int = 0, env=None) -> tuple[np.ndarray, np.ndarray]:
    """State-action pairs for behaviour cloning: ((N, D) states s_t, (N, Da) actions a_t) at the
    "states" selection (default: every step of every trajectory). s_t is the stored observation,
    or with `env` `env.observe(qpos[b, t], qvel[b, t], a[b, t-1])`."""
    idx = selection_indices(demos, trajectories, every, offset, "states")
    b, t = idx[:, 0], idx[:, 1]
    if env is None:
        states = demos.obs[b, t]
    else:
        _check_derivable(demos, env)
        states = derive_observations(demos, env, b, t)
    return np.asarray(states, np.float32), np.asarray(demos.actions[b, t], np.float32)


def load_states(path: str | os.PathLike, env, trajectories: Sequence[int] | None = (0,),
                every: int = 20, offset: int = 10, variant: str = "states") -> np.ndarray:
    """What a config's demonstration settings resolve to, checked before anything trains: loads
    and validates `path` against the env it names, then selects (`select`) in the observation
    space of `env` (the config's env; derived from qpos/qvel where the file has them, else the
    stored observations, which must then be of `env`'s size). DemoError when the file, the env
    or the selection does not fit; the result has `env.observation_size` columns (+ the action
    size for "states+previous_action" where `env` does not append the previous action)."""
    demos = load(path)
    derive = has_physics(env) and demos.nq + demos.nv > 0
    check_against_env(demos, env, same_variant=not derive,
                      env_label=f"the config's env {type(env).__name__}")
    states = select(demos, trajectories, every, offset, variant, env=env if derive else None)
    width = int(env.observation_size)
    if variant == "states+previous_action" and not (derive and appends_previous_action(env)):
        width += int(env.action_size)
    if states.shape[1] != width:
        raise DemoError(f"{demos.name}: the selection has states of size {states.shape[1]} but "
                        f"the config's env {type(env).__name__} needs {width} (variant "
                        f"{variant!r}); accepted: a variant matching the env's observation")
    return states


def _check_derivable(demos: Demonstrations, env) -> None:
    if not has_physics(env):
        raise DemoError(f"{demos.name}: env {type(env).__name__} has no physics/observe hooks, "
                        f"so observations cannot be derived from qpos/qvel; accepted: env=None "
                        f"(the stored observations) or an env with observe(qpos, qvel, "
                        f"previous_action)")
    if demos.nq + demos.nv == 0:
        raise DemoError(f"{demos.name}: field 'qpos' is empty (recorded in an env without "
                        f"physics hooks); accepted: env=None (the stored observations)")
    check_against_env(demos, env)


def _int_arg(value, name: str, demos: Demonstrations, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise DemoError(f"{demos.name}: {name}={value!r} is invalid; accepted: an integer >= "
                        f"{minimum}")
    return int(value)


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise DemoError(f"{name}={value!r} is invalid; accepted: an integer >= 1")
    return int(value)


def subset(demos: Demonstrations, trajectories: Sequence[int]) -> Demonstrations:
    """The given trajectories (in that order) as new Demonstrations, T unchanged."""
    idx = np.asarray(list(trajectories), np.int64)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= demos.num_trajectories:
        raise DemoError(f"{demos.name}: trajectories={tuple(int(i) for i in idx)!r} is out of "
                        f"range; accepted: a non-empty list of indices 0 .. "
                        f"{demos.num_trajectories - 1}")
    return dataclasses.replace(demos, **{f: getattr(demos, f)[idx] for f in ARRAY_FIELDS})


def filter_returns(demos: Demonstrations, min_return: float) -> Demonstrations:
    """The trajectories whose return is >= `min_return` (the authors' `min_reward` filter of
    generate_demonstrations.py); DemoError if none is."""
    keep = np.flatnonzero(demos.returns >= min_return)
    if keep.size == 0:
        raise DemoError(f"{demos.name}: min_return={min_return:g} keeps no trajectory (returns "
                        f"{demos.returns.min():.1f} .. {demos.returns.max():.1f}); accepted: a "
                        f"threshold <= {demos.returns.max():.1f}")
    return subset(demos, keep)


def reobserve(demos: Demonstrations, env, env_name: str, env_kwargs: dict | None = None,
              ) -> Demonstrations:
    """The same trajectories with `obs` re-derived in another observation variant of the same
    physics, `env` (built as `envs.make(env_name, **env_kwargs)`): obs[b, t] =
    `env.observe(qpos[b, t], qvel[b, t], actions[b, t-1])`. Actions, rewards, returns, lengths
    and qpos/qvel are kept (rewards stay the recording env's; `source` says so). E.g. a Humanoid
    recording (348-D observations) becomes a Humanoid-NonExploitable file (43-D, + 17 with the
    previous action), about 40% of its size. DemoError when the physics does not match."""
    _check_derivable(demos, env)
    b, t = np.nonzero(np.arange(demos.max_length)[None, :] < demos.lengths[:, None])
    derived = derive_observations(demos, env, b, t)
    obs = np.zeros(demos.obs.shape[:2] + (derived.shape[1],), np.float32)
    obs[b, t] = derived
    source = (f"{demos.source}; observations re-derived from {demos.env_description()} "
              f"(rewards are its)")
    return dataclasses.replace(demos, obs=obs, env_name=env_name,
                               env_kwargs=dict(env_kwargs or {}), source=source, path="")


# ================================================================================ info
def info_text(demos: Demonstrations, per_trajectory: bool = False) -> str:
    """What `python -m vdx.demos info` prints: source, trajectories, lengths, returns
    (min/mean/max), observation, action and physical-state sizes."""
    lengths, returns = demos.lengths, demos.returns.astype(np.float64)
    lines = [
        f"file: {demos.name}",
        f"env: {demos.env_description()}",
        f"source: {demos.source or '(not stated)'}",
        f"created: {demos.created} (format version {demos.format_version})",
        f"trajectories: {demos.num_trajectories} (padded to T={demos.max_length} steps, "
        f"{int(lengths.sum())} steps in all)",
        f"lengths: min {int(lengths.min())} mean {lengths.mean():.1f} max {int(lengths.max())}",
        f"returns: min {returns.min():.1f} mean {returns.mean():.1f} max {returns.max():.1f}",
        f"sizes: obs {demos.observation_size}, action {demos.action_size}, qpos {demos.nq}, "
        f"qvel {demos.nv}",
    ]
    if per_trajectory:
        lines.extend(f"  trajectory {b}: length {int(lengths[b])}, return {returns[b]:.1f}"
                     for b in range(demos.num_trajectories))
    return "\n".join(lines)


# ================================================================================ experts
def load_policy(run_dir: str, seed_index: int = 0):
    """(config, env, policy_fn) of a vdx training run: the config of RUN_DIR/config.json, its env
    and the deterministic policy of seed `seed_index` from the latest checkpoint (learner only,
    read-only), as `policy_fn(obs, desired_goal) -> action` (pure, traceable).
    `policy_fn.description` names the run, learner, step and seed. DemoError when RUN_DIR is not
    a run, has no checkpoint, or the seed index is out of range.

    This is the one place that knows how a run stores its policy (the learner interface:
    `train.make_train`, `train.init_seeds` for the state's shapes, `train.seed_policy`; as
    vdx.render does).
    """
    import jax

    from vdx import checkpoint as ckpt_lib
    from vdx import checks, train
    from vdx import logging as log_lib

    if not os.path.isfile(os.path.join(run_dir, log_lib.CONFIG_FILE)):
        raise DemoError(f"--expert {run_dir}: not a run directory (no {log_lib.CONFIG_FILE}); "
                        f"accepted: the workdir of a `python -m vdx.run` training run")
    config = log_lib.read_config(run_dir)
    if isinstance(seed_index, bool) or not 0 <= seed_index < config.num_seeds:
        raise DemoError(f"--seed-index={seed_index} is invalid for {run_dir}; accepted: 0 .. "
                        f"{config.num_seeds - 1} (the run has {config.num_seeds} seeds)")
    try:
        env = checks.make_env(config)
        checks.set_matmul_precision(config.matmul_precision)
    except checks.RunError as e:
        raise DemoError(f"--expert {run_dir}: {_first_line(e)}") from None
    if not os.path.isdir(os.path.join(run_dir, "checkpoints")):
        raise DemoError(f"--expert {run_dir}: no checkpoint yet; accepted: a run with at least "
                        f"one checkpoint")
    trainer = train.make_train(config, env)
    abstract = jax.eval_shape(lambda: train.init_seeds(trainer))
    absl_logger = logging.getLogger("absl")  # orbax's notes about read-only options
    absl_level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        checkpointer = ckpt_lib.Checkpointer(os.path.join(run_dir, "checkpoints"),
                                             keep=config.keep_checkpoints, read_only=True)
        try:
            restored = checkpointer.restore_latest(abstract, config, replay=False,
                                                   log=lambda m: print(m, file=sys.stderr))
        finally:
            checkpointer.close()
    except ckpt_lib.CheckpointMismatch as e:
        raise DemoError(f"--expert {run_dir}: {_first_line(e)}") from None
    finally:
        absl_logger.setLevel(absl_level)
    if restored is None:
        raise DemoError(f"--expert {run_dir}: no readable checkpoint; accepted: a run with at "
                        f"least one checkpoint")
    state, meta = restored
    policy = train.seed_policy(trainer, state, seed_index)

    def policy_fn(obs, desired_goal):
        return policy(obs, desired_goal)

    policy_fn.description = (f"vdx run {os.path.abspath(run_dir)} (learner {config.learner}, "
                             f"step {meta['step']}, seed index {seed_index})")
    return config, env, policy_fn


# ================================================================================ CLI
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + message."""

    def error(self, message):
        print(f"vdx.demos: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m vdx.demos",
                     description="Record and inspect demonstration files (vdx/demos.py).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    rec = sub.add_parser("record", help="roll out a trained run's deterministic policy")
    rec.add_argument("--expert", required=True, metavar="RUN_DIR",
                     help="workdir of a vdx.run training run or a vdx.brax_ppo run (its "
                          "latest checkpoint)")
    rec.add_argument("--episodes", required=True, type=int, metavar="N")
    rec.add_argument("--out", required=True, metavar="FILE", help="output .npz")
    rec.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes' resets")
    rec.add_argument("--seed-index", type=int, default=0, help="which seed of the run")
    rec.add_argument("--max-steps", type=int, default=None,
                     help="cut episodes after this many steps (default: the env's limit)")
    rec.add_argument("--chunk-size", type=int, default=None,
                     help="episodes per compiled call (default: all at once)")
    rec.add_argument("--min-return", type=float, default=None,
                     help="keep only episodes with at least this return (error if none)")
    rec.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    reo = sub.add_parser("reobserve", help="re-derive a file's observations in another "
                                           "variant of the same physics (from qpos/qvel)")
    reo.add_argument("file", metavar="FILE")
    reo.add_argument("--env", required=True, metavar="NAME", help="registered env name")
    reo.add_argument("--env-kwargs", default="{}", metavar="JSON",
                     help='its settings as a JSON object, e.g. \'{"previous_action": true}\'')
    reo.add_argument("--out", required=True, metavar="FILE", help="output .npz")
    reo.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    inf = sub.add_parser("info", help="describe a demonstration file")
    inf.add_argument("file", metavar="FILE")
    inf.add_argument("--trajectories", action="store_true",
                     help="also print each trajectory's length and return")
    inf.add_argument("--check-env", action="store_true",
                     help="also build the named env and check the file against it")
    return parser


def _check_out(out: str, force: bool) -> None:
    if not out.endswith(".npz"):
        raise DemoError(f"--out={out!r} is invalid; accepted: a file name ending in .npz")
    if os.path.exists(out) and not force:
        raise DemoError(f"--out={out!r} exists; accepted: a new file, or --force to overwrite it")


def _reobserve_command(args, log) -> str:
    _check_out(args.out, args.force)
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as e:
        raise DemoError(f"--env-kwargs={args.env_kwargs!r} is not valid JSON ({e.msg}); "
                        f"accepted: a JSON object of env settings") from None
    if not isinstance(env_kwargs, dict):
        raise DemoError(f"--env-kwargs={args.env_kwargs!r} is invalid; accepted: a JSON object")
    demos = load(args.file)
    target = make_named_env(dataclasses.replace(demos, env_name=args.env, env_kwargs=env_kwargs,
                                                path=f"--env {args.env}"))
    converted = reobserve(demos, target, args.env, env_kwargs)
    save(converted, args.out)
    log(f"vdx.demos: wrote {args.out}: {converted.num_trajectories} trajectories, obs "
        f"{demos.observation_size} -> {converted.observation_size} "
        f"({converted.env_description()})")
    return args.out


def _record_command(args, log) -> str:
    if args.episodes < 1:
        raise DemoError(f"--episodes={args.episodes} is invalid; accepted: an integer >= 1")
    for name in ("max_steps", "chunk_size"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise DemoError(f"--{name.replace('_', '-')}={value} is invalid; accepted: an "
                            f"integer >= 1")
    _check_out(args.out, args.force)
    accepted = ("accepted: the workdir of a `python -m vdx.run` training run or of a "
                "`python -m vdx.brax_ppo train` run")
    if not os.path.isdir(args.expert):
        raise DemoError(f"--expert {args.expert}: no such directory; {accepted}")
    from vdx import brax_ppo
    from vdx import logging as log_lib
    is_brax = brax_ppo.is_run(args.expert)
    if not is_brax and not os.path.isfile(os.path.join(args.expert, log_lib.CONFIG_FILE)):
        raise DemoError(f"--expert {args.expert}: not a run directory (no "
                        f"{log_lib.CONFIG_FILE} or {brax_ppo.RUN_FILE}); {accepted}")
    import jax

    t0 = time.time()
    log(f"vdx.demos: loading the policy of {args.expert}")
    if is_brax:
        if args.seed_index != 0:
            raise DemoError(f"--seed-index={args.seed_index} is invalid for the brax PPO run "
                            f"{args.expert}; accepted: 0 (it has one policy)")
        try:
            env_name, env_kwargs, env, policy_fn = brax_ppo.load_policy(args.expert)
        except ValueError as e:
            raise DemoError(f"--expert {args.expert}: {_first_line(e)}") from None
    else:
        config, env, policy_fn = load_policy(args.expert, args.seed_index)
        env_name, env_kwargs = config.env_name, dict(config.env_kwargs)
    log(f"vdx.demos: {policy_fn.description}; env {env_name}")
    steps = args.max_steps or env.episode_length
    log(f"vdx.demos: recording {args.episodes} episodes of up to {steps} steps "
        f"(compiling first)")
    demos = record(env, policy_fn, args.episodes, jax.random.key(args.seed),
                   env_name=env_name, env_kwargs=env_kwargs,
                   source=f"{policy_fn.description}; reset seed {args.seed}",
                   max_steps=args.max_steps, chunk_size=args.chunk_size,
                   progress=lambda done, total: log(f"vdx.demos: {done}/{total} episodes "
                                                    f"({time.time() - t0:.1f} s)"))
    if args.min_return is not None:
        recorded = demos.num_trajectories
        demos = filter_returns(demos, args.min_return)
        log(f"vdx.demos: {demos.num_trajectories}/{recorded} episodes have return >= "
            f"{args.min_return:g}")
    save(demos, args.out)
    r = demos.returns
    log(f"vdx.demos: wrote {args.out}: {demos.num_trajectories} trajectories, lengths "
        f"{int(demos.lengths.min())}-{int(demos.lengths.max())}, returns min {r.min():.1f} "
        f"mean {r.mean():.1f} max {r.max():.1f} ({time.time() - t0:.1f} s)")
    return args.out


def main(argv: list[str] | None = None) -> int:
    """The command line (without the program name); returns the exit status."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else list(argv))

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    try:
        if args.command == "record":
            print(_record_command(args, log))
        elif args.command == "reobserve":
            print(_reobserve_command(args, log))
        else:
            demos = load(args.file, check_env=args.check_env)
            print(info_text(demos, per_trajectory=args.trajectories))
            if args.check_env:
                print(f"check-env: passed: env {demos.env_description()} takes the file (action and "
                      f"qpos/qvel sizes, stored observations = its observe(qpos, qvel, "
                      f"previous action))")
    except DemoError as e:
        print(f"vdx.demos: error: {' '.join(str(e).split())}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
