"""What a run writes into its workdir, and how to read it back.

    config.json      the full config (json) of the run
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

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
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
    from vdx.checkpoint import config_to_dict
    tmp = os.path.join(workdir, CONFIG_FILE + ".tmp")
    with open(tmp, "w") as f:
        json.dump(config_to_dict(config), f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, os.path.join(workdir, CONFIG_FILE))


def read_config(workdir: str):
    import ml_collections
    with open(os.path.join(workdir, CONFIG_FILE)) as f:
        return ml_collections.ConfigDict(json.load(f))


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
        if dropped:
            console(f"dropped {dropped} line(s) of {METRICS_FILE} written after the checkpoint")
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
    from vdx.checkpoint import config_to_dict
    id_file = os.path.join(workdir, "wandb_id")
    if os.path.exists(id_file):
        with open(id_file) as f:
            run_id = f.read().strip()
    else:
        run_id = wandb.util.generate_id()
        with open(id_file, "w") as f:
            f.write(run_id)
    return wandb.init(project="vdx", name=config.get("name") or None, id=run_id, resume="allow",
                      dir=workdir, config=config_to_dict(config))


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
