"""What a run writes into its workdir, and how to read it back.

    config.json      the full config (json) of the run, as it started (never rewritten)
    resumes.jsonl    one json object per resume: time, step, command, and `overrides` (the
                     fields whose value differs from config.json, e.g. a longer num_train_steps)
    vdx.lock         held (flock) by the process running in the workdir: its pid, host, command
    metrics.jsonl    one json object per evaluation (see `record`), appended and flushed at once
    events.out.tfevents.*   TensorBoard scalars of the means (tensorboardX), x axis = env steps
    (wandb)          the same scalars, only when `config.wandb` and wandb is installed

A `metrics.jsonl` line holds `step` (train steps done), `env_steps` (= step * num_envs *
env_steps_per_train_step, per seed), `gradient_updates` (the most of any seed) and
`gradient_updates/seeds`, `wall_seconds` (since the run started, over resumes),
`steps_per_second` (train steps per second of the last chunk), `diverged/seeds` (0/1), `seeds`
(how many seeds enter the means) and, for every metric M, `M` (the mean over non-diverged seeds)
and `M/seeds` (one value per seed; training metrics averaged over the chunk). Non-finite values
are written as null.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
from typing import Iterable

import numpy as np

from vdx.checkpoint import config_to_dict

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
LOCK_FILE = "vdx.lock"
TIMING_FIELDS = ("wall_seconds", "steps_per_second")  # differ between otherwise equal runs


def _finite(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def record(step: int, env_steps: int, per_seed: dict, diverged: np.ndarray, updates: np.ndarray,
           wall_seconds: float, steps_per_second: float | None) -> dict:
    """One metrics.jsonl object. `per_seed`: metric name -> (num_seeds,) values."""
    diverged = np.asarray(diverged).astype(bool)
    alive = ~diverged
    out = {"step": int(step), "env_steps": int(env_steps),
           "gradient_updates": int(np.max(updates)) if len(updates) else 0,
           "gradient_updates/seeds": [int(u) for u in updates],
           "wall_seconds": round(float(wall_seconds), 3),
           "steps_per_second": None if steps_per_second is None else round(steps_per_second, 3),
           "seeds": int(alive.sum()), "diverged/seeds": [int(d) for d in diverged]}
    for name in sorted(per_seed):
        values = np.asarray(per_seed[name], np.float64)
        kept = values[alive]
        mean = float(np.mean(kept)) if kept.size else float("nan")
        out[name] = _finite(mean)
        out[f"{name}/seeds"] = [_finite(v) for v in values]
    return out


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The objects of a metrics.jsonl file (or of `<run dir>/metrics.jsonl`)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, METRICS_FILE)
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def count_lines(path: str) -> int:
    if not os.path.exists(path):
        return 0
    with open(path) as f:
        return sum(1 for line in f if line.strip())


def truncate_lines(path: str, keep: int) -> int:
    """Keeps the first `keep` lines of `path` (drops lines written after the checkpoint being
    resumed, and a torn last line); returns how many lines were dropped."""
    if not os.path.exists(path):
        return 0
    with open(path) as f:
        lines = [line for line in f.read().splitlines(keepends=True) if line.strip()]
    if len(lines) <= keep and all(line.endswith("\n") for line in lines):
        return 0
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        for line in lines[:keep]:
            f.write(line if line.endswith("\n") else line + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return max(len(lines) - keep, 0)


def write_config(workdir: str, config) -> None:
    tmp = os.path.join(workdir, CONFIG_FILE + ".tmp")
    with open(tmp, "w") as f:
        json.dump(config_to_dict(config), f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, os.path.join(workdir, CONFIG_FILE))


def read_config(workdir: str):
    import ml_collections
    with open(os.path.join(workdir, CONFIG_FILE)) as f:
        return ml_collections.ConfigDict(json.load(f))


RESUMES_FILE = "resumes.jsonl"


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, prefix + k + "."))
        else:
            out[prefix + k] = v
    return out


def config_overrides(saved, current) -> dict:
    """field -> value of `current` for every field whose value differs from `saved`."""
    before, after = _flat(config_to_dict(saved)), _flat(config_to_dict(current))
    return {k: v for k, v in after.items() if before.get(k, object()) != v}


def record_resume(workdir: str, step: int, command, saved, current) -> dict:
    """Appends one line to resumes.jsonl (time, step, command, overrides of config.json)."""
    import sys
    import time as time_lib
    argv = list(command) if command is not None else list(sys.argv[1:])
    rec = {"time": time_lib.strftime("%Y-%m-%dT%H:%M:%SZ", time_lib.gmtime()), "step": int(step),
           "command": " ".join(["python -m vdx.run"] + argv),
           "overrides": config_overrides(saved, current)}
    with open(os.path.join(workdir, RESUMES_FILE), "a") as f:
        f.write(json.dumps(rec) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return rec


def read_resumes(workdir: str) -> list[dict]:
    path = os.path.join(workdir, RESUMES_FILE)
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except ValueError:
                pass  # a torn last line
    return out


def read_run_config(workdir: str):
    """The config the run in `workdir` last ran with: config.json with the overrides of its
    latest resume (resumes.jsonl) applied."""
    config = read_config(workdir)
    resumes = read_resumes(workdir)
    for field, value in (resumes[-1].get("overrides", {}) if resumes else {}).items():
        node, parts = config, field.split(".")
        for p in parts[:-1]:
            node = node[p]
        with node.unlocked() if hasattr(node, "unlocked") else _null():
            node[parts[-1]] = value
    return config


def _null():
    import contextlib
    return contextlib.nullcontext()


def sweep_groups(config) -> list[tuple[str, list[int]]]:
    """The settings of a grid sweep: (label, seed indices) per distinct combination of
    `config.sweep` values, in the order of their first seed, e.g. ("critic_lr=0.0003", [1, 4]);
    [] without a sweep (all seeds are one setting)."""
    sweep = dict(config.get("sweep") or {}) if hasattr(config, "get") else {}
    if not sweep:
        return []
    names = sorted(sweep)
    num_seeds = len(next(iter(sweep.values())))
    groups: dict[tuple, list[int]] = {}
    for i in range(num_seeds):
        groups.setdefault(tuple(float(sweep[n][i]) for n in names), []).append(i)
    return [(" ".join(f"{n}={v:g}" for n, v in zip(names, key)), seeds)
            for key, seeds in groups.items()]


class WorkdirBusy(RuntimeError):
    """Another live process holds the workdir's lock (the message names it)."""


class WorkdirLock:
    """One process per workdir: an exclusive `flock` on `<workdir>/vdx.lock`, which also holds
    the owner's pid, host, command and start time (json) for the message a second process gets.

    The kernel drops a flock when its process dies (also on SIGKILL), so the lock of a killed
    run is free; its file still names the dead process, and `acquire` returns that description
    (a stale lock taken over). A clean `release` empties the file. Where the file system has no
    flock, a lock whose pid is alive on this host counts as held."""

    def __init__(self, workdir: str):
        self.path = os.path.join(workdir, LOCK_FILE)
        self._fd = None

    def acquire(self) -> dict | None:
        """Takes the lock; WorkdirBusy if another process holds it. Returns the owner recorded
        in a stale lock (a process that died without releasing it), else None."""
        import fcntl
        import socket
        import sys
        import time as time_lib
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            flocked = True
        except BlockingIOError:
            holder = _read_lock(fd)
            os.close(fd)
            raise WorkdirBusy(self._busy(holder)) from None
        except OSError:  # no flock on this file system: fall back to the recorded pid
            flocked = False
        previous = _read_lock(fd)
        if (not flocked and previous and previous.get("host") == socket.gethostname()
                and previous.get("pid") != os.getpid() and _alive(previous.get("pid"))):
            os.close(fd)
            raise WorkdirBusy(self._busy(previous))
        argv = list(sys.argv) or ["python"]
        if argv[0].endswith(os.path.join("vdx", "run.py")):
            argv[0] = "python -m vdx.run"
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(argv)[:200],
              "started": time_lib.strftime("%Y-%m-%dT%H:%M:%SZ", time_lib.gmtime())}
        try:
            data = (json.dumps(me) + "\n").encode()
            os.pwrite(fd, data, 0)
            os.ftruncate(fd, len(data))
            os.fsync(fd)
        except OSError:
            os.close(fd)
            raise
        self._fd = fd
        return previous or None

    def _busy(self, holder: dict | None) -> str:
        if not holder:
            return (f"workdir {os.path.dirname(self.path)} is in use by another process (its "
                    f"lock {self.path} is held); wait for it to finish or choose another --workdir")
        return (f"workdir {os.path.dirname(self.path)} is in use by process {holder.get('pid')} "
                f"on {holder.get('host')} (started {holder.get('started')}: "
                f"{holder.get('command')}); wait for it to finish, stop it, or choose another "
                f"--workdir")

    def release(self) -> None:
        if self._fd is None:
            return
        import fcntl
        try:
            os.ftruncate(self._fd, 0)  # a released lock names nobody
        except OSError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None


def _read_lock(fd: int) -> dict | None:
    try:
        data = os.pread(fd, 4096, 0).decode(errors="replace").strip()
        return json.loads(data) if data else None
    except (OSError, ValueError):
        return {"pid": "?", "host": "?", "started": "?", "command": "(unreadable lock file)"}


def _alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError, TypeError):
        return False
    return True


class RunLog:
    """Appends evaluation records to metrics.jsonl, TensorBoard and (optionally) wandb.

    `resume_lines`: the number of metrics.jsonl lines that belong to the state being resumed
    (later lines are dropped); `resume_env_steps`: TensorBoard discards its own events from that
    x value on (purge_step), so a resumed run does not draw the dropped part twice."""

    def __init__(self, workdir: str, config, *, resume_lines: int = 0,
                 resume_env_steps: int = 0, console=print, tensorboard: bool = True):
        self.workdir = workdir
        self.path = os.path.join(workdir, METRICS_FILE)
        dropped = truncate_lines(self.path, resume_lines)
        if dropped:  # resume_lines 0: no checkpoint (every checkpoint follows a logged line)
            console(f"dropped {dropped} line(s) of {METRICS_FILE} "
                    + ("written after the checkpoint" if resume_lines
                       else "of the attempt that wrote no checkpoint"))
        self.lines = count_lines(self.path)
        self._file = open(self.path, "a")
        self._tb = None
        self._tensorboard = tensorboard
        self._resume_env_steps = resume_env_steps
        self._config, self._console = config, console
        self._wandb = None
        self._started = False

    def _start(self) -> None:
        """Opens the event file (and wandb) at the first record, so re-running a finished run
        adds no empty event files."""
        self._started = True
        if self._tensorboard:
            from tensorboardX import SummaryWriter
            had_events = any(n.startswith("events.out.tfevents")
                             for n in os.listdir(self.workdir))
            purge = self._resume_env_steps if (self._resume_env_steps or had_events) else None
            self._tb = SummaryWriter(logdir=self.workdir, purge_step=purge, flush_secs=30)
        if self._config.get("wandb", False):
            self._wandb = _start_wandb(self.workdir, self._config, self._console)

    def log(self, rec: dict) -> None:
        if not self._started:
            self._start()
        self._file.write(json.dumps(rec, sort_keys=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self.lines += 1
        scalars = {k: v for k, v in rec.items()
                   if "/" not in k and k not in ("step", "env_steps")
                   and isinstance(v, (int, float)) and not isinstance(v, bool)}
        x = rec["env_steps"]
        if self._tb is not None:
            for name, value in scalars.items():
                self._tb.add_scalar(_tb_tag(name), value, global_step=x)
            self._tb.flush()
        if self._wandb is not None:
            self._wandb.log({**{_tb_tag(k): v for k, v in scalars.items()},
                             "step": rec["step"], "env_steps": x}, step=x)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()


def _tb_tag(name: str) -> str:
    if name.startswith("eval_"):
        return "eval/" + name[len("eval_"):]
    if name in ("wall_seconds", "steps_per_second", "gradient_updates", "seeds"):
        return "run/" + name
    return "train/" + name


def _start_wandb(workdir: str, config, console):
    if importlib.util.find_spec("wandb") is None:
        console("warning: config.wandb is set but wandb is not installed; logging without it")
        return None
    import wandb
    id_file = os.path.join(workdir, "wandb_id")
    if os.path.exists(id_file):
        with open(id_file) as f:
            run_id = f.read().strip()
    else:
        run_id = wandb.util.generate_id()
        with open(id_file, "w") as f:
            f.write(run_id)
    return wandb.init(**wandb_settings(config), id=run_id, resume="allow", dir=workdir,
                      config=config_to_dict(config))


def wandb_settings(config) -> dict:
    """wandb.init's project, entity, group, tags and name from the config's wandb_* fields
    (empty entity / group: wandb's defaults; the run name: config.name)."""
    tags = config.get("wandb_tags") or ()
    if isinstance(tags, str):
        tags = [t.strip() for t in tags.split(",") if t.strip()]
    return {"project": config.get("wandb_project") or "vdx",
            "entity": config.get("wandb_entity") or None,
            "group": config.get("wandb_group") or None,
            "tags": list(tags) or None,
            "name": config.get("name") or None}


# ------------------------------------------------------------------------------ event files
def read_event_scalars(path_or_dir: str) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] of the TensorBoard event files in a directory (or one file),
    parsed from the TFRecord framing with tensorboardX's Event protobuf (no tensorflow or
    tensorboard needed)."""
    import struct

    from tensorboardX.proto import event_pb2

    if os.path.isdir(path_or_dir):
        files = sorted(os.path.join(path_or_dir, n) for n in os.listdir(path_or_dir)
                       if n.startswith("events.out.tfevents"))
    else:
        files = [path_or_dir]
    out: dict[str, list[tuple[int, float]]] = {}
    for name in files:
        for payload in _tfrecords(name, struct):
            event = event_pb2.Event()
            event.ParseFromString(payload)
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    out.setdefault(value.tag, []).append((event.step, value.simple_value))
    return out


def _tfrecords(path: str, struct) -> Iterable[bytes]:
    """Payloads of a TFRecord file: uint64 length, uint32 masked crc, data, uint32 crc."""
    with open(path, "rb") as f:
        while True:
            header = f.read(8)
            if len(header) < 8:
                return
            (length,) = struct.unpack("<Q", header)
            f.read(4)
            data = f.read(length)
            f.read(4)
            if len(data) < length:
                return
            yield data
