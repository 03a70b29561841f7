"""Checkpoints of a run: the whole seed-stacked TrainState plus the config and the host loop state.

All orbax calls of vdx live in this module. Layout of `<workdir>/checkpoints/<step>/`:

    learner/  every TrainState leaf except the replay buffer: actor, twin critics, their targets
              and optimiser states, flow, target flow and its optimiser state (UVD), env states,
              PRNG keys (stored as `jax.random.key_data`, uint32), iteration / update counters,
              per-seed hyper-parameters and the divergence flags
    replay/   the replay buffer (the bulk of the bytes; `vdx.render` never reads it)
    meta/     json: format, step, wall_seconds, metrics_lines (how many lines of metrics.jsonl
              belong to this checkpoint), the config (dict) and which leaves are PRNG keys

Saves are asynchronous: `Checkpointer.save` blocks only while it copies the state to host memory
(numpy arrays of its own: the runner donates the state to the next chunk as soon as save returns)
and hands the files to a background thread, which writes them with orbax and then writes the
checksums. One save is in flight at most: the next `save` waits for the previous one first, and
so do `wait`, `close`, `steps` and the restores. A save that fails in the background (e.g. a full
disk) is raised as `SaveFailed`, naming its step, at the next of these (or by `check`, which never
waits); the checkpoints written before it are left as they were.

How often the runner saves is the config's `checkpoint_every` (train steps; > 0 overrides) or
`checkpoint_minutes` (wall clock; the default 10 minutes, so a long run does not write its replay
buffer, gigabytes for 8 Fetch seeds, at every evaluation), and always at the last step; with both
0 at every evaluation (vdx.loop.checkpoint_due). A resume restarts from the newest complete
checkpoint and replays the train steps after it exactly; an interrupted run completes the save in
flight before it exits.

Writes are atomic: orbax writes a step into `<step>.orbax-checkpoint-tmp-*` and renames it when
complete, so a kill during a save leaves a tmp directory that is never read. Once the step is
complete, `<step>/checksums.json` (sha256 and size of every file of the step) is written next to
it (atomically); a restore verifies the files it reads against it first. A step directory that
is unreadable, damaged (a file whose bytes differ from its checksum, even at the same size) or
without its checksums although its meta says it has them (a save killed between the two) is
moved to `<workdir>/checkpoints.incomplete/` with a warning, and the previous step is restored
instead. A step whose files match their checksums but do not restore into the code's train state
(written by another version of vdx, e.g. a learner whose state gained a field) is no damage: the
restore stops with CheckpointMismatch, naming the leaves that differ, and nothing is moved.
Checkpoints of format 1 (before checksums) are restored unverified. The last `keep`
checkpoints are kept.

A checkpoint is only restored into a run of the same config: every field must match except
`RESUMABLE_FIELDS` (fields that change how long the run goes, how often it measures or saves,
and where it reports, never what is trained).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import gc
import hashlib
import json
import os
import shutil
import sys
import threading
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

FORMAT = 2  # 2: checksums.json beside every step (1: none)
REPLAY_PREFIX = "buffer"  # TrainState field stored in the `replay` item
CHECKSUMS_FILE = "checksums.json"

# Config fields that may differ between a checkpoint and the run that resumes it. The metric
# stream of the steps both runs share is bit-identical when only num_train_steps,
# checkpoint_every, checkpoint_minutes, keep_checkpoints, wandb, devices or name change;
# eval_every and eval_episodes change what is measured (and where chunks end), never what is
# trained.
RESUMABLE_FIELDS = ("num_train_steps", "eval_every", "eval_episodes", "checkpoint_every",
                    "checkpoint_minutes", "keep_checkpoints", "wandb", "wandb_project",
                    "wandb_entity", "wandb_group", "wandb_tags", "devices", "name")


class CheckpointMismatch(ValueError):
    """A checkpoint written by a different config (message lists the differing fields)."""


class CheckpointDamaged(ValueError):
    """A checkpoint whose files differ from the checksums written with it (or lack them)."""


class SaveFailed(Exception):
    """A save that failed in the background: `step` is the step it was writing, `__cause__` the
    error (its message is the cause's first line, so vdx.loop.io_error finds a full disk)."""

    def __init__(self, step: int, error: BaseException):
        why = str(error).splitlines()[0][:300] if str(error) else type(error).__name__
        super().__init__(f"the checkpoint of step {step} could not be written ({why})")
        self.step = step
        self.__cause__ = error


# ------------------------------------------------------------------------------ checksums
def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(8 << 20), b""):
            h.update(block)  # releases the GIL: files hash in parallel threads
    return h.hexdigest()


def _files(step_dir: str) -> list[str]:
    out = []
    for root, _, names in os.walk(step_dir):
        for name in names:
            rel = os.path.relpath(os.path.join(root, name), step_dir)
            if rel != CHECKSUMS_FILE:
                out.append(rel)
    return sorted(out)


def _hash_all(step_dir: str, rels: list[str]) -> dict[str, str]:
    with concurrent.futures.ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
        digests = pool.map(lambda r: _sha256(os.path.join(step_dir, r)), rels)
        return dict(zip(rels, digests))


def write_checksums(step_dir: str) -> None:
    """`<step_dir>/checksums.json`: {"algorithm": "sha256", "files": {path: [size, sha256]}}."""
    rels = _files(step_dir)
    digests = _hash_all(step_dir, rels)
    files = {r: [os.path.getsize(os.path.join(step_dir, r)), digests[r]] for r in rels}
    tmp = os.path.join(step_dir, CHECKSUMS_FILE + ".tmp")
    with open(tmp, "w") as f:
        json.dump({"algorithm": "sha256", "files": files}, f, indent=0, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, os.path.join(step_dir, CHECKSUMS_FILE))


def verify_checksums(step_dir: str, skip: tuple[str, ...] = ()) -> bool:
    """Checks every file of `step_dir` listed in its checksums.json (except those under a
    `skip` folder) against its size and sha256; CheckpointDamaged naming the first that differs.
    False when the step has no checksums.json (nothing verified)."""
    path = os.path.join(step_dir, CHECKSUMS_FILE)
    if not os.path.exists(path):
        return False
    try:
        with open(path) as f:
            files = json.load(f)["files"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointDamaged(f"its {CHECKSUMS_FILE} is unreadable ({e})") from None
    rels = [r for r in files if not any(r.startswith(s.rstrip("/") + "/") for s in skip)]
    for r in rels:
        full = os.path.join(step_dir, r)
        if not os.path.isfile(full):
            raise CheckpointDamaged(f"{r} is missing")
        if os.path.getsize(full) != files[r][0]:
            raise CheckpointDamaged(f"{r} has {os.path.getsize(full)} bytes, {files[r][0]} were "
                                    f"written")
    digests = _hash_all(step_dir, rels)
    for r in rels:
        if digests[r] != files[r][1]:
            raise CheckpointDamaged(f"the bytes of {r} differ from the sha256 written with it")
    return True


# ------------------------------------------------------------------------------ config helpers
def config_to_dict(config) -> dict:
    """A plain json-normalised dict (tuples become lists) of a ConfigDict or dict."""
    if isinstance(config, ml_collections.ConfigDict):
        return json.loads(config.to_json_best_effort())
    return json.loads(json.dumps(config))


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def config_differences(saved, current, ignore=RESUMABLE_FIELDS) -> list[str]:
    """'field: saved -> current' for every field that differs, except `ignore` fields."""
    a, b = _flatten(config_to_dict(saved)), _flatten(config_to_dict(current))
    diffs = []
    for name in sorted(set(a) | set(b)):
        if name in ignore or name.split(".")[0] in ignore:
            continue
        va, vb = a.get(name, "<absent>"), b.get(name, "<absent>")
        if va != vb:
            diffs.append(f"{name}: {va!r} (checkpoint) vs {vb!r} (now)")
    return diffs


def check_compatible(saved, current, where: str = "the checkpoint") -> None:
    """Raises CheckpointMismatch naming the differing fields."""
    diffs = config_differences(saved, current)
    if diffs:
        shown = "; ".join(diffs[:6]) + (f"; and {len(diffs) - 6} more" if len(diffs) > 6 else "")
        raise CheckpointMismatch(
            f"{where} was written by a different config ({shown}); resume with the same config "
            f"(only {', '.join(RESUMABLE_FIELDS)} may change) or choose another --workdir")


# ------------------------------------------------------------------------------ pytree helpers
def _is_key(x) -> bool:
    return jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _path_parts(path) -> list[str]:
    parts = jax.tree_util.keystr(path, simple=True, separator="/").split("/")
    return [p for p in parts if p != ""]


def _nest(flat: dict[tuple, Any]) -> dict:
    out: dict = {}
    for parts, value in flat.items():
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def _get(nested: dict, parts) -> Any:
    for p in parts:
        nested = nested[p]
    return nested


def _split(tree) -> tuple[dict, dict, dict]:
    """(learner nested dict, replay nested dict, {path: key impl}) of a pytree of arrays or
    ShapeDtypeStructs; PRNG key leaves become their uint32 key data."""
    learner, replay, key_impls = {}, {}, {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        parts = tuple(_path_parts(path))
        if _size(leaf) == 0:  # orbax refuses empty arrays (MJX data has some); rebuilt on restore
            continue
        if _is_key(leaf):
            key_impls["/".join(parts)] = str(jax.random.key_impl(leaf)) if isinstance(
                leaf, jax.Array) else None
            leaf = (jax.random.key_data(leaf) if isinstance(leaf, jax.Array)
                    else jax.eval_shape(jax.random.key_data, leaf))
        (replay if parts[0] == REPLAY_PREFIX else learner)[parts] = leaf
    return _nest(learner), _nest(replay), key_impls


def _first_line(error: Exception) -> str:
    return f"{type(error).__name__}: {(str(error).splitlines() or [''])[0][:200]}"


def _saved_learner_paths(step_dir: str) -> set[str] | None:
    """The leaf paths of a checkpoint's `learner` item from orbax's metadata (no array read);
    None where this orbax cannot read them."""
    try:
        with _quiet():
            metadata = _ocp().StandardCheckpointer().metadata(os.path.join(step_dir, "learner"))
        tree = getattr(metadata, "item_metadata", metadata)
        tree = getattr(tree, "tree", tree)
        flat = jax.tree_util.tree_flatten_with_path(dict(tree))[0]
    except Exception:  # noqa: BLE001 - the difference is a courtesy of the error message
        return None
    return {"/".join(_path_parts(path)) for path, _ in flat} or None


def _structure_difference(step_dir: str, abstract_state) -> str | None:
    """Which train-state leaves the checkpoint has that the code has not, and the reverse,
    e.g. "only the checkpoint has learner/actor/...; only this code has learner/ac/actor/..."
    (None where orbax's metadata is unreadable or names the same leaves)."""
    saved = _saved_learner_paths(step_dir)
    if saved is None:
        return None
    code = {"/".join(_path_parts(path))
            for path, _ in jax.tree_util.tree_flatten_with_path(_split(abstract_state)[0])[0]}
    only_saved, only_code = sorted(saved - code), sorted(code - saved)
    if not only_saved and not only_code:
        return None
    show = lambda paths: ", ".join(paths[:3]) + (f" and {len(paths) - 3} more"
                                                 if len(paths) > 3 else "")
    parts = ([f"only the checkpoint has {show(only_saved)}"] if only_saved else []) + (
        [f"only this code has {show(only_code)}"] if only_code else [])
    return "; ".join(parts)


def _size(leaf) -> int:
    return int(np.prod(leaf.shape, dtype=np.int64))


def _abstract(tree, sharding) -> Any:
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def _join(abstract_state, learner: dict, replay: dict | None, key_impls: dict, sharding):
    """The TrainState (structure of `abstract_state`) from restored nested dicts; leaves of a
    missing `replay` stay as their ShapeDtypeStruct."""
    leaves = []
    flat, treedef = jax.tree_util.tree_flatten_with_path(abstract_state)
    for path, leaf in flat:
        parts = _path_parts(path)
        source = replay if parts[0] == REPLAY_PREFIX else learner
        if source is None:
            leaves.append(leaf)
            continue
        if _size(leaf) == 0:
            value = jnp.zeros(jax.eval_shape(jax.random.key_data, leaf).shape, jnp.uint32) \
                if _is_key(leaf) else jnp.zeros(leaf.shape, leaf.dtype)
            value = jax.device_put(value, sharding)
        else:
            value = _get(source, parts)
        if _is_key(leaf):
            impl = key_impls.get("/".join(parts)) or "threefry2x32"
            value = jax.random.wrap_key_data(jnp.asarray(value), impl=impl)
        leaves.append(value)
    return jax.tree_util.tree_unflatten(treedef, leaves)


# ------------------------------------------------------------------------------ the manager
class _quiet:
    """Silences warnings and orbax's absl-logged errors (its worker threads log every failed
    write, e.g. each file of a save on a full disk); the exception itself still propagates."""

    def __enter__(self):
        import logging
        self._warnings = warnings.catch_warnings()
        self._warnings.__enter__()
        warnings.simplefilter("ignore")
        self._logger = logging.getLogger("absl")
        self._level = self._logger.level
        self._logger.setLevel(logging.CRITICAL)

    def __exit__(self, *exc):
        self._logger.setLevel(self._level)
        self._warnings.__exit__(*exc)
        return False


@contextlib.contextmanager
def _stderr_held():
    """Holds back what is written to file descriptor 2 (also by C++ threads) inside the block:
    written out after a block that succeeds, dropped after one that raises (a save on a full
    disk: tensorstore's threads print a traceback for each file; the caller prints one line)."""
    try:
        sys.stderr.flush()
        r, w = os.pipe()
        saved = os.dup(2)
        os.dup2(w, 2)
        os.close(w)
    except OSError:
        yield
        return
    chunks: list[bytes] = []

    def drain():
        for block in iter(lambda: os.read(r, 1 << 16), b""):
            chunks.append(block)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    unraisable, held = sys.unraisablehook, []
    sys.unraisablehook = held.append  # ("Event loop is closed" of callbacks after a failure)
    ok = False
    try:
        yield
        ok = True
    finally:
        sys.unraisablehook = unraisable
        if ok:
            for args in held:
                unraisable(args)
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(saved, 2)
        os.close(saved)
        reader.join(timeout=5)
        os.close(r)
        if ok and chunks:
            os.write(2, b"".join(chunks))


class _Muted:
    """Mutes orbax for a background save: absl's and asyncio's log records (orbax's worker threads
    log every failed write with its traceback, also after the save itself has raised) and unraisable
    exceptions ("Event loop is closed" of callbacks after a failure), passed on by `end(True)`,
    dropped by `end(False)`. Process-wide, unlike `_quiet` it never touches the warnings filters
    (not thread-safe) or file descriptor 2 (the console's warnings and progress bar go on); begun
    and ended from any thread."""

    def __init__(self):
        import logging
        self._loggers = [logging.getLogger(name) for name in ("absl", "asyncio")]
        self._levels = [logger.level for logger in self._loggers]
        for logger in self._loggers:
            logger.setLevel(logging.CRITICAL)
        self._hook, self._held = sys.unraisablehook, []
        sys.unraisablehook = self._held.append

    def end(self, pass_on: bool) -> None:
        for logger, level in zip(self._loggers, self._levels):
            logger.setLevel(level)
        sys.unraisablehook = self._hook
        for args in self._held if pass_on else ():
            self._hook(args)


def _settle_failure(error: BaseException) -> None:
    """After a failed save, while orbax is muted: waits for orbax's threads (they log the failure
    after the save has raised) and frees the failed save's asyncio tasks now (their frames are
    held by the tracebacks of `error`'s chain, dropped here; freed later they would log "Task
    exception was never retrieved" on stderr)."""
    for thread in threading.enumerate():
        if type(thread).__module__.startswith("orbax."):
            try:
                thread.join(timeout=30)
            except BaseException:  # noqa: BLE001 - orbax's join re-raises the thread's error
                pass
    seen, e = set(), error
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        e.__traceback__ = None
        e = e.__cause__ or e.__context__
    gc.collect()


def _to_host(tree):
    """`tree` with every array copied into host memory of its own, so that no later computation
    can change what is written: the runner donates the state to the next chunk as soon as `save`
    returns. A CPU array's np.asarray is a view of its buffer (copied here); a GPU array's is a
    new host buffer. The device-to-host copies of all leaves are started first, together."""
    leaves = jax.tree.leaves(tree)
    for x in leaves:
        if isinstance(x, jax.Array):
            x.copy_to_host_async()

    def host(x):
        a = np.asarray(x)
        fresh = isinstance(x, jax.Array) and all(d.platform != "cpu" for d in x.devices())
        return a if fresh else a.copy()
    return jax.tree.map(host, tree)


def _ocp():
    import orbax.checkpoint as ocp  # imported lazily: orbax is slow to import
    return ocp


class Checkpointer:
    """Saves and restores the seed-stacked TrainState of one run under `directory`."""

    def __init__(self, directory: str | os.PathLike, keep: int = 3, *, read_only: bool = False):
        """`read_only` (e.g. vdx.render next to a live run): never deletes, moves or writes."""
        ocp = _ocp()
        self.directory = os.path.abspath(os.fspath(directory))
        self.read_only = read_only
        # cleanup_tmp_directories: the tmp dirs of saves killed midway are removed on open.
        # read only: no keeping or save interval (orbax warns through absl when they are set)
        extra = {"save_interval_steps": 0} if read_only else {}
        options = ocp.CheckpointManagerOptions(max_to_keep=None if read_only else keep,
                                               create=not read_only,
                                               enable_async_checkpointing=False,
                                               cleanup_tmp_directories=not read_only,
                                               read_only=read_only, **extra)
        with _quiet():
            self._manager = ocp.CheckpointManager(self.directory, options=options,
                                                  item_names=("learner", "replay", "meta"))
        self.saved_step: int | None = None  # the newest step this Checkpointer wrote completely
        self._thread: threading.Thread | None = None  # the save in flight
        self._error: SaveFailed | None = None  # of the save in flight, raised by `wait`/`check`
        self._muted: _Muted | None = None
        self._failed = False  # a save of this Checkpointer failed (close quietly)

    # ------------------------------------------------------------------ queries
    def steps(self) -> list[int]:
        """Steps of the finished step directories (tmp directories of interrupted saves are
        never listed); waits for the save in flight first."""
        self.wait()
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        steps = self.steps()
        return steps[-1] if steps else None

    # ------------------------------------------------------------------ save
    def save(self, step: int, state, *, config, wall_seconds: float, metrics_lines: int,
             extra: dict | None = None) -> None:
        """Starts saving `state` (seed-stacked TrainState) as step `step`: waits for the save in
        flight (SaveFailed if it failed), copies `state` to host memory and returns, so the caller
        may donate `state` afterwards; a background thread writes the files and the checksums
        (`wait` blocks until they are written)."""
        self.wait()
        learner, replay, key_impls = _split(state)
        background = jax.process_count() == 1
        if background:
            learner, replay = _to_host(learner), _to_host(replay)
        meta = {"format": FORMAT, "step": int(step), "wall_seconds": float(wall_seconds),
                "metrics_lines": int(metrics_lines), "config": config_to_dict(config),
                "key_impls": key_impls, "saved_at": time.time(), **(extra or {})}
        if self._muted is not None:  # left by a failed save (raised by `wait` above)
            self._muted.end(pass_on=False)
        self._muted = _Muted()
        if not background:
            # Several processes: orbax's cross-process barriers must run in step with the
            # processes' other collectives (the metrics' gather), so the save is written here.
            self._write(int(step), learner, replay, meta)
            self.wait()
            return
        self._thread = threading.Thread(target=self._write, args=(int(step), learner, replay, meta),
                                        name=f"vdx-checkpoint-{int(step)}")
        self._thread.start()

    def _write(self, step: int, learner: dict, replay: dict, meta: dict) -> None:
        """The background part of `save`: the orbax write (a tmp directory renamed when complete)
        and the checksums. A failure is kept for `wait` (orbax stays muted until `close`: its
        threads go on logging the failure after the save has raised)."""
        ocp = _ocp()
        args = ocp.args.Composite(learner=ocp.args.StandardSave(learner),
                                  replay=ocp.args.StandardSave(replay),
                                  meta=ocp.args.JsonSave(meta))
        try:
            self._manager.save(step, args=args, force=True)
            self._manager.wait_until_finished()
            if jax.process_index() == 0:  # multi-process: complete once process 0 has it
                write_checksums(os.path.join(self.directory, str(step)))
        except BaseException as e:  # noqa: BLE001 - raised in the caller's thread by `wait`
            self._failed = True
            self._error = SaveFailed(step, e)
            _settle_failure(e)
            return
        self.saved_step = step
        self._muted.end(pass_on=True)
        self._muted = None

    def check(self) -> None:
        """SaveFailed if the save in flight has failed; never waits."""
        if self._thread is not None and not self._thread.is_alive():
            self.wait()

    def wait(self) -> None:
        """Blocks until the save in flight is written; SaveFailed (once) if it failed."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error

    # ------------------------------------------------------------------ restore
    def restore_meta(self, step: int) -> dict:
        self.wait()
        ocp = _ocp()
        with _quiet():
            return dict(self._manager.restore(
                step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta)

    def restore(self, abstract_state, step: int, *, replay: bool = True, sharding=None):
        """(TrainState, meta) of `step`; `abstract_state` is `jax.eval_shape` of the seed-stacked
        init. With `replay=False` the buffer is not read and stays abstract. `sharding`: where
        the leaves go (default: the first device; a run's `vdx.sharding.Layout.sharding`: each
        process reads only its own shards). The leading seed axis may be longer or shorter than
        the checkpoint's (a sweep padded for another device count, vdx/sharding.py): orbax
        truncates its dummy rows or pads zeros (the config check guarantees the other axes)."""
        self.wait()
        ocp = _ocp()
        sharding = sharding or jax.sharding.SingleDeviceSharding(jax.devices()[0])
        learner, replay_tree, _ = _split(abstract_state)
        restore = lambda tree: ocp.args.StandardRestore(_abstract(tree, sharding), strict=False)
        items = {"learner": restore(learner), "meta": ocp.args.JsonRestore()}
        if replay:
            items["replay"] = restore(replay_tree)
        with _quiet():
            out = self._manager.restore(step, args=ocp.args.Composite(**items))
        meta = dict(out.meta)
        if meta.get("step") != step:
            raise ValueError(f"checkpoint {step} holds meta of step {meta.get('step')}")
        state = _join(abstract_state, out.learner, out.replay if replay else None,
                      meta.get("key_impls", {}), sharding)
        return state, meta

    def restore_latest(self, abstract_state, config=None, *, replay: bool = True,
                       log=print, sharding=None):
        """(TrainState, meta) of the newest readable checkpoint, or None if there is none.

        With `config`, the checkpoint's config must match (CheckpointMismatch otherwise).
        Unreadable step directories are moved to `<directory>.incomplete/` with a warning
        (skipped, not moved, when read-only or not process 0). `sharding`: as in `restore`."""
        for step in reversed(self.steps()):
            try:
                step_dir = os.path.join(self.directory, str(step))
                verified = verify_checksums(step_dir, skip=() if replay else ("replay",))
                meta = self.restore_meta(step)
                if not verified and meta.get("format", 1) >= 2:
                    raise CheckpointDamaged(f"it has no {CHECKSUMS_FILE} (its save was "
                                            f"interrupted before they were written)")
            except Exception as e:  # noqa: BLE001 - any failure means an unusable checkpoint
                self._quarantine(step, e, log)
                continue
            if config is not None:
                check_compatible(meta.get("config", {}), config,
                                 where=f"checkpoint {os.path.join(self.directory, str(step))}")
            try:
                return self.restore(abstract_state, step, replay=replay, sharding=sharding)
            except Exception as e:  # noqa: BLE001
                if not verified:
                    self._quarantine(step, e, log)
                    continue
                # its bytes are what was written: not damage but another train state (the code
                # changed); moving it aside and starting over would lose the run
                raise CheckpointMismatch(
                    f"checkpoint {step_dir} is intact (its files match their checksums) but "
                    f"does not fit this code's train state "
                    f"({_structure_difference(step_dir, abstract_state) or _first_line(e)}); "
                    f"resume with the vdx version that wrote it or choose another --workdir"
                ) from None
        return None

    def _quarantine(self, step: int, error: Exception, log) -> None:
        source = os.path.join(self.directory, str(step))
        damaged = isinstance(error, CheckpointDamaged)
        what = "is damaged" if damaged else "is unreadable"
        why = str(error).splitlines()[0][:200] if damaged else _first_line(error)
        if self.read_only or jax.process_index() != 0:  # process 0 moves it (multi-process)
            log(f"warning: checkpoint step {step} {what} ({why}); trying the previous one")
            return
        target_dir = self.directory.rstrip("/") + ".incomplete"
        os.makedirs(target_dir, exist_ok=True)
        target = os.path.join(target_dir, f"{step}-{int(time.time())}")
        shutil.move(source, target)
        log(f"warning: checkpoint step {step} {what} ({why}); moved it to {target} and trying "
            f"the previous one")
        self._manager.reload()

    def close(self) -> None:
        """Waits for the save in flight (SaveFailed if it failed), then closes the manager."""
        try:
            self.wait()
        finally:
            if self._failed:  # after a failed save: its threads' noise
                with _quiet(), _stderr_held():
                    self._manager.close()
            else:
                self._manager.close()
            if self._muted is not None:
                self._muted.end(pass_on=False)
                self._muted = None


def tree_equal(a, b) -> bool:
    """Bitwise equality of two pytrees (PRNG keys compared by their key data)."""
    def data(x):
        return np.asarray(jax.random.key_data(x) if _is_key(x) else x)
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(data(x), data(y), equal_nan=True)
                            for x, y in zip(la, lb))
