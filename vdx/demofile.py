"""The demonstration file: its format, its validation and the selection of what a learner
reads from it. A leaf below the learners (numpy, jax, the env API and `vdx.checks` only), so every
tool and learner can read a file; recording, re-observing and the command line are `vdx.demos`.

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
what is accepted.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
import zlib
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from vdx import checks

FORMAT = "vdx.demos"
FORMAT_VERSION = 1
ARRAY_FIELDS = ("obs", "actions", "rewards", "lengths", "qpos", "qvel", "returns")
META_FIELDS = ("env_name", "env_kwargs", "source", "created")
VARIANTS = ("states", "states+previous_action")
OBSERVE_TOLERANCE = 1e-3  # stored vs re-derived observations, relative to each feature's scale
# ... for the features an env reads from its constraint solve (`constraint_observation`: contact
# forces, warm-started Newton): the walking PPO Humanoid expert's 20 episodes differ by up to
# 4.5e-2 of their range, a wrong variant by O(1)
CONSTRAINT_OBSERVE_TOLERANCE = 0.2

# The authors' selections (../shared/docs/vdi-spec.md section 3): trajectory 0, every 20th state
# from index 10 (50 states of a 1000-step episode); Humanoid: pairs (s_{t+1}, a_t), t = 10..990.
AUTHORS_HALFCHEETAH = dict(trajectories=(0,), every=20, offset=10, variant="states")
AUTHORS_HUMANOID = dict(trajectories=(0,), every=20, offset=10, variant="states+previous_action")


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


# ================================================================================ save / load
def fields(demos: Demonstrations) -> dict[str, Any]:
    return {f: getattr(demos, f) for f in ARRAY_FIELDS}


def save(demos: Demonstrations, path: str | os.PathLike) -> str:
    """Validates `demos` and writes them to `path` (atomically: a temporary file in the same
    directory, then a rename); returns the path. Loading it gives bit-identical arrays."""
    path = os.fspath(path)
    check_arrays(fields(demos), path)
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
    check_arrays(arrays, path)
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
        raise DemoError(f"{path}: damaged npz archive ({first_line(e)}); {accepted}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as e:
        raise DemoError(f"{path}: truncated or damaged npz archive ({type(e).__name__}: "
                        f"{first_line(e)}); {accepted}") from None


def first_line(e: Exception) -> str:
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


def check_arrays(arrays: dict[str, np.ndarray], path: str) -> None:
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
    checks.import_mjx_quietly()  # (mujoco-mjx's "Failed to import warp" lines are not the user's)
    try:
        return envs.make(demos.env_name, **demos.env_kwargs)
    except ValueError as e:
        message = first_line(e)
        if message.startswith("env_name="):
            raise DemoError(f"{demos.name}: field 'env_name'={demos.env_name!r} is not a "
                            f"registered env; accepted: {', '.join(envs.names())}") from None
        raise DemoError(f"{demos.name}: field 'env_kwargs'={demos.env_kwargs!r} is invalid for "
                        f"env {demos.env_name!r} ({message})") from None
    except TypeError as e:
        raise DemoError(f"{demos.name}: field 'env_kwargs'={demos.env_kwargs!r} is invalid for "
                        f"env {demos.env_name!r} ({first_line(e)}); accepted: that env's "
                        f"constructor settings") from None


def check_against_env(demos: Demonstrations, env, *, same_variant: bool = False,
                      env_label: str | None = None) -> None:
    """DemoError unless `env` can use `demos`: the action size and the physical state sizes
    (nq, nv) must match. With `same_variant` (the env the file names), the observation size must
    match too, and where the env has `observe`, the stored observations must equal
    `env.observe(qpos[t], qvel[t], actions[t-1])` (zeros before the first step) to within
    `OBSERVE_TOLERANCE` of each feature's largest magnitude (at least 1), or to within
    `CONSTRAINT_OBSERVE_TOLERANCE` for the features the env reads from its constraint solve
    (`env.constraint_observation`)."""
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
        # relative to each feature's scale: quantities behind the constraint solve (contact
        # forces) differ between the env's step and a recomputation by up to ~5e-2 of their
        # range (the solver's warm start), the rest by float32 rounding; another variant or env
        # differs by O(1)
        scale = np.maximum(1.0, np.abs(stored).max(axis=0))
        tolerance = np.full(scale.shape, OBSERVE_TOLERANCE)
        span = getattr(env, "constraint_observation", None)
        if span is not None:
            tolerance[span[0]:span[1]] = CONSTRAINT_OBSERVE_TOLERANCE
        close = (np.abs(derived - stored) <= tolerance * scale).all(axis=1)
        if not close.all():
            i = int(np.flatnonzero(~close)[0])
            raise DemoError(f"{demos.name}: field 'obs' at [{int(b[i])}, {int(t[i])}] differs "
                            f"from what {label} observes in the stored qpos/qvel; accepted: "
                            f"observations recorded in the env the file names")


def derive_observations(demos: Demonstrations, env, trajectory: np.ndarray,
                        t: np.ndarray) -> np.ndarray:
    """(N, obs size of env): `env.observe(qpos[b, t], qvel[b, t], actions[b, t-1])` for each pair
    (b, t) (zeros as the previous action at t = 0); one jitted, vmapped call."""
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
        check_derivable(demos, env)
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
        check_derivable(demos, env)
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


def check_derivable(demos: Demonstrations, env) -> None:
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
