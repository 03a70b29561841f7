"""The vdx runner: `python -m vdx.run --config experiments/<name>.py[:variant] [overrides]`.

    python -m vdx.run --config experiments/fetch_push_uvd.py:smoke \\
        [--config.<field>=<value> ...] [--workdir DIR]

* `--config FILE[:ARG]` an ml_collections config file whose `get_config(ARG)` returns the config
  (ARG: "" / absent = the full experiment, "smoke" = a CPU run of under two minutes). The config
  is locked: a mistyped `--config.<field>` fails with the nearest valid names. The free-form
  mappings `--config.sweep.<name>=[v1,v2,...]` (per-seed values of a sweepable
  hyper-parameter, one per seed) and `--config.env_kwargs.<name>=<value>` (env constructor
  settings) accept new keys.
* `--config.num_seeds=S` trains S seeds side by side (vmap) in one process; the seed axis is the
  leading axis of the TrainState, seed i's key is `split(key(config.seed), S)[i]`.
* `--workdir DIR` (default `runs/<config.name>/<UTC timestamp>`). Re-running the same command
  on the same workdir resumes from its latest checkpoint; `--workdir DIR` alone (no --config)
  resumes with the config stored in DIR/config.json. See `vdx.checkpoint.RESUMABLE_FIELDS` for
  the fields that may change on resume (e.g. a larger `num_train_steps` extends a run).

Before anything compiles, the config is validated (`vdx.config.validate`, the env name and
settings, the matmul precision) and the device memory of the seed-stacked TrainState (replay
buffers x seeds) is computed exactly with `jax.eval_shape` and compared with what the device
has. Every such error is one line on stderr naming the field, its value and what is accepted;
exit status 2.

Training runs in chunks of `eval_every` train steps (one compiled `trainer.sweep_chunk`), each
followed by an evaluation of every seed (`jit(vmap(trainer.evaluate))`, E deterministic
episodes, keys `split(fold_in(key(seed + 1_000_003), step), S)`, independent of training), one
line in metrics.jsonl and, every `checkpoint_every` steps (0: every evaluation) and at the end, a
checkpoint. A seed whose losses or parameters turn non-finite is frozen by the trainer; the
runner reports it once (seed, step, loss), leaves it out of the means and goes on with the
others.

Files in the workdir: config.json, metrics.jsonl, events.out.tfevents.* (TensorBoard),
checkpoints/<step>/ (see vdx.checkpoint), wandb/ when `config.wandb` and wandb is installed.

Exit status: 0 finished; 2 invalid command line / config / workdir (nothing trained);
3 finished, but at least one seed diverged; 130 interrupted (resume with the same command).

Compilation dominates short runs; set JAX_COMPILATION_CACHE_DIR=<dir> to keep compiled programs
between runs.
"""

from __future__ import annotations

import ast
import datetime
import importlib.util
import os
import re
import signal
import sys
import time

import jax
import ml_collections
import numpy as np

from vdx import checkpoint as ckpt_lib
from vdx import config as config_lib
from vdx import logging as log_lib

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 2, 3, 130
EVAL_SEED_OFFSET = 1_000_003
FREE_FORM = ("sweep", "env_kwargs")  # config mappings that accept new keys on the command line
MATMUL_PRECISIONS = ("default", "high", "highest", "bfloat16", "tensorfloat32", "float32",
                     "bfloat16_3x", "fastest")
MEMORY_HEADROOM = 1.10  # state bytes x this (+64 MiB) must fit: chunk temporaries, evaluation
USAGE = __doc__


class RunError(Exception):
    """A one-line error for the user (exit status 2, no traceback)."""


# ================================================================================ command line
def _load_config_module(spec: str):
    """get_config(arg) of `FILE[:ARG]` (used to explain parse errors)."""
    path, _, arg = spec.partition(":")
    module_spec = importlib.util.spec_from_file_location("_vdx_config_file", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module.get_config(arg) if arg else _call_get_config(module)


def _call_get_config(module):
    try:
        return module.get_config()
    except TypeError:
        return module.get_config(None)


def _unknown_field(config: ml_collections.ConfigDict, path: str) -> str | None:
    """The message for the first component of `path` that `config` lacks, or None."""
    node, prefix = config, ""
    for part in path.split("."):
        if not isinstance(node, (ml_collections.ConfigDict, dict)):
            return f"config.{prefix.rstrip('.')} is not a group of fields (it has no '{part}')"
        if part not in node:
            valid = [prefix + k for k in node.keys()]
            hint = config_lib.nearest(prefix + part, valid)
            if not hint and valid and len(valid) <= 12:
                hint = f" (fields here: {', '.join(valid)})"
            return f"unknown config field '{prefix + part}'{hint}"
        node, prefix = node[part], prefix + part + "."
    return None


def _field_type(config, path: str) -> str:
    node = config
    for part in path.split("."):
        node = node[part]
    return type(node).__name__


_FREE_FORM_RE = re.compile(r"^--config\.(%s)\.([A-Za-z_]\w*)(?:=(.*))?$" % "|".join(FREE_FORM))


def parse_args(argv: list[str]) -> tuple[ml_collections.ConfigDict, str, str]:
    """(config, workdir, config source) from the command line (without the program name)."""
    from absl import flags
    from ml_collections import config_flags

    argv = list(argv)
    free_form, rest, i = [], [], 0
    config_spec = None
    while i < len(argv):
        a = argv[i]
        m = _FREE_FORM_RE.match(a)
        if m:
            value = m.group(3)
            if value is None:
                if i + 1 >= len(argv):
                    raise RunError(f"{a} needs a value")
                value, i = argv[i + 1], i + 1
            free_form.append((m.group(1), m.group(2), value))
        else:
            if a == "--config" and i + 1 < len(argv):
                config_spec = argv[i + 1]
            elif a.startswith("--config="):
                config_spec = a[len("--config="):]
            rest.append(a)
        i += 1

    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", None, "experiment config file FILE[:ARG]",
                                    flag_values=fv, lock_config=True)
    flags.DEFINE_string("workdir", None, "run directory (resumes if it holds a checkpoint)",
                        flag_values=fv)
    if config_spec is not None:
        path = config_spec.partition(":")[0]
        if not os.path.isfile(path):
            raise RunError(f"--config={config_spec!r}: no such config file {path!r}; accepted: "
                           f"a python file with get_config(arg), e.g. experiments/<name>.py:smoke")
    saved_argv = sys.argv
    # config_flags also scans sys.argv for `--config.<field>` overrides: show it only `rest`.
    sys.argv = ["vdx.run"] + rest
    try:
        positional = fv(["vdx.run"] + rest)
    except flags.UnrecognizedFlagError as e:
        raise RunError(str(e).splitlines()[0].replace("Did you mean", "did you mean")) from None
    except flags.IllegalFlagValueError as e:
        raise RunError(_explain_bad_value(str(e), config_spec)) from None
    except (AttributeError, KeyError) as e:
        raise RunError(_explain_unknown(e, rest, config_spec)) from None
    except flags.Error as e:
        raise RunError(str(e).splitlines()[0]) from None
    finally:
        sys.argv = saved_argv
    if len(positional) > 1:
        raise RunError(f"unexpected argument(s) {' '.join(positional[1:])}; see --help")

    workdir = fv.workdir
    if fv.config is None:
        if workdir and os.path.isfile(os.path.join(workdir, log_lib.CONFIG_FILE)):
            config = log_lib.read_config(workdir)
            config.lock()
            source = os.path.join(workdir, log_lib.CONFIG_FILE)
        else:
            raise RunError("--config is required (a config file FILE[:ARG]), unless --workdir "
                           "names a run directory to resume")
    else:
        config = fv.config
        source = config_spec
    for group, name, raw in free_form:
        _set_free_form(config, group, name, raw)
    if not workdir:
        stem = os.path.splitext(os.path.basename(source.partition(":")[0]))[0]
        name = config.get("name") or stem
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
        workdir = os.path.join("runs", name, stamp)
        n = 1
        while os.path.exists(workdir):
            workdir = os.path.join("runs", name, f"{stamp}-{n}")
            n += 1
    return config, workdir, source


def _set_free_form(config, group: str, name: str, raw: str) -> None:
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        if group == "sweep" and "," in raw:
            try:
                value = [float(v) for v in raw.split(",") if v.strip()]
            except ValueError:
                value = raw
        else:
            value = raw
    if group == "sweep":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if (not isinstance(value, (list, tuple))
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise RunError(f"config.sweep.{name}={raw!r} is invalid: accepted: a list of numbers, "
                           f"one per seed, e.g. --config.sweep.{name}=[8e-4,1e-3]")
        value = [float(v) for v in value]
    with config.unlocked(), config[group].unlocked():
        config[group][name] = value


def _explain_bad_value(message: str, config_spec: str | None) -> str:
    if message.startswith("flag --config=") or message.startswith("flag --config "):
        # the config file itself failed (get_config raised): its last traceback line says why
        lines = [line.strip() for line in message.splitlines() if line.strip()]
        last = lines[-1] if lines else message
        for prefix in ("vdx.config.ConfigError: ", "ConfigError: "):
            if last.startswith(prefix):
                return f"--config={config_spec}: {last[len(prefix):]}"
        return f"--config={config_spec}: get_config failed: {last}"
    # absl: "flag --config.num_seeds=abc: invalid literal for int() with base 10: 'abc'"
    m = re.match(r"flag --config\.([\w.]+)=(.*?): (.*)", message)
    if not m:
        return message.splitlines()[0]
    field, value, why = m.groups()
    accepted = "a value of the field's type"
    if config_spec:
        try:
            accepted = f"a value of type {_field_type(_load_config_module(config_spec), field)}"
        except Exception:  # noqa: BLE001 - only improves the message
            pass
    return f"config.{field}={value!r} is invalid: accepted: {accepted} ({why.splitlines()[0]})"


def _explain_unknown(error: Exception, rest: list[str], config_spec: str | None) -> str:
    paths = []
    for i, a in enumerate(rest):
        if a.startswith("--config."):
            paths.append(a[len("--config."):].split("=", 1)[0])
    if config_spec:
        try:
            base = _load_config_module(config_spec)
            for path in paths:
                message = _unknown_field(base, path)
                if message:
                    return message
        except Exception:  # noqa: BLE001
            pass
    text = str(error).strip("'\"").replace("\\n", " ").splitlines()
    return f"unknown config field: {text[0] if text else error!r}"


# ================================================================================ checks
def _make_env(config):
    import inspect

    import envs
    kwargs = dict(config.env_kwargs)
    try:
        return envs.make(config.env_name, **kwargs)
    except TypeError as e:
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


def _set_matmul_precision(value: str) -> None:
    try:
        jax.config.update("jax_default_matmul_precision", value)
    except (ValueError, TypeError):
        raise RunError(f"config.matmul_precision={value!r} is invalid: accepted: "
                       f"{', '.join(MATMUL_PRECISIONS)}") from None


def _nbytes(tree) -> int:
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
        return free, f"{device.platform}:{device.id} has {_fmt_bytes(free)} free"
    try:
        with open("/proc/meminfo") as f:
            info = dict(line.split(":", 1) for line in f)
        free = int(info["MemAvailable"].strip().split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        import psutil
        free = int(psutil.virtual_memory().available)
    return free, f"this machine has {_fmt_bytes(free)} of RAM available"


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def check_memory(abstract_state, config, device=None) -> str:
    """Raises RunError when the seed-stacked TrainState cannot fit; returns a summary line."""
    device = device or jax.devices()[0]
    total = _nbytes(abstract_state)
    replay = _nbytes(abstract_state.buffer)
    need = int(total * MEMORY_HEADROOM) + (64 << 20)
    free, where = available_memory(device)
    summary = (f"train state {_fmt_bytes(total)} for {config.num_seeds} seed(s), of which replay "
               f"buffers {_fmt_bytes(replay)} ({config.replay_size} transitions per seed)")
    if need > free:
        raise RunError(
            f"config.replay_size={config.replay_size} x config.num_seeds={config.num_seeds} needs "
            f"about {_fmt_bytes(need)} of device memory ({summary}), but {where}; accepted: a "
            f"smaller replay_size or num_seeds")
    return f"memory: {summary}; {where}"


# ================================================================================ console
class Console:
    """Info lines (stdout) and warnings (stderr) that do not break the progress bar."""

    def __init__(self, progress: bool = True):
        self.progress = progress
        self.bar = None

    def info(self, message: str) -> None:
        self._write(message, sys.stdout)

    def warn(self, message: str) -> None:
        self._write(message, sys.stderr)

    def _write(self, message, file):
        if self.bar is not None:
            from tqdm import tqdm
            tqdm.write(message, file=file)
        else:
            print(message, file=file, flush=True)

    def start_bar(self, total: int, initial: int):
        if not self.progress:
            return
        from tqdm import tqdm
        self.bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True,
                        file=sys.stderr, smoothing=0.3, desc="train", mininterval=0.5)

    def advance(self, n: int, postfix: str = "") -> None:
        if self.bar is not None:
            if postfix:
                self.bar.set_postfix_str(postfix, refresh=False)
            self.bar.update(n)

    def close_bar(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _headline(rec: dict) -> str:
    parts = []
    for name in ("eval_success_any", "eval_success_final", "eval_return"):
        if rec.get(name) is not None:
            parts.append(f"{name[5:]}={rec[name]:.3g}")
    return " ".join(parts)


def _eval_line(rec: dict, eta: float | None = None) -> str:
    shown = [f"step {rec['step']}", f"env_steps {rec['env_steps']}"]
    evals = [f"{k} {_fmt(v)}" for k, v in rec.items() if k.startswith("eval_") and "/" not in k]
    train = [f"{k} {_fmt(rec[k])}" for k in ("critic_loss", "actor_loss", "flow_nll")
             if k in rec]
    line = " | ".join(shown + [" ".join(evals)] + ([" ".join(train)] if train else []))
    if rec.get("steps_per_second"):
        line += f" | {rec['steps_per_second']:.1f} steps/s"
    if eta is not None:
        line += f" | ETA {_fmt_duration(eta)}"
    return line


def _fmt_duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _fmt(v) -> str:
    return "null" if v is None else f"{v:.4g}"


# ================================================================================ the run
def eval_keys(config, step: int, num_seeds: int) -> jax.Array:
    """Evaluation keys of `step`, one per seed: independent of the training keys, so a resumed
    run evaluates exactly as an uninterrupted one."""
    base = jax.random.key(config.seed + EVAL_SEED_OFFSET)
    return jax.random.split(jax.random.fold_in(base, step), num_seeds)


def _per_seed(tree) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in tree.items()}


def _divergence(state) -> list[tuple[int, int, str]]:
    from vdx import train
    flags_, its, codes = (np.asarray(x) for x in (state.diverged, state.diverged_iteration,
                                                  state.diverged_loss))
    return [(int(i), int(its[i]), train.DIVERGED_LOSSES.get(int(codes[i]), str(int(codes[i]))))
            for i in np.nonzero(flags_)[0]]


def run(config: ml_collections.ConfigDict, workdir: str, *, progress: bool = True,
        console: Console | None = None) -> int:
    """Trains (or resumes) the run of `config` in `workdir`; returns the exit status."""
    from vdx import train
    out = console or Console(progress)
    t_session = time.time()

    # ---- everything that can fail without compiling
    try:
        config_lib.validate(config)
    except config_lib.ConfigError as e:
        raise RunError(str(e)) from None
    env = _make_env(config)
    _set_matmul_precision(config.matmul_precision)
    config_path = os.path.join(workdir, log_lib.CONFIG_FILE)
    if os.path.isfile(config_path):
        try:
            ckpt_lib.check_compatible(log_lib.read_config(workdir), config,
                                      where=f"workdir {workdir}")
        except ckpt_lib.CheckpointMismatch as e:
            raise RunError(str(e)) from None
    trainer = train.make_train(config, env)
    num_seeds = config.num_seeds
    keys = jax.random.split(jax.random.key(config.seed), num_seeds)
    hparams = train.stacked_hparams(config)
    abstract = jax.eval_shape(jax.vmap(trainer.init), keys, hparams)
    device = jax.devices()[0]
    memory_line = check_memory(abstract, config, device)

    # ---- workdir, state
    os.makedirs(workdir, exist_ok=True)
    out.info(f"vdx.run: {config.get('name') or '(unnamed)'} | env {config.env_name} | learner "
             f"{config.learner} | {num_seeds} seed(s) | device {device.platform}:{device.id} "
             f"({device.device_kind}) | matmul precision {jax.config.jax_default_matmul_precision}")
    out.info(f"workdir: {os.path.abspath(workdir)}")
    out.info(memory_line)
    checkpointer = ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints"),
                                         keep=config.keep_checkpoints)
    try:
        restored = checkpointer.restore_latest(abstract, config, log=out.warn)
    except ckpt_lib.CheckpointMismatch as e:
        raise RunError(str(e)) from None
    if restored is not None:
        state, meta = restored
        step, wall_before, lines = meta["step"], meta["wall_seconds"], meta["metrics_lines"]
        out.info(f"resuming from the checkpoint of step {step} ({lines} evaluations logged, "
                 f"{wall_before:.0f} s so far)")
    else:
        # Committed to the device like a restored state, so both compile to the same program.
        state = jax.device_put(jax.jit(jax.vmap(trainer.init))(keys, hparams), device)
        step, wall_before, lines = 0, 0.0, 0
    log_lib.write_config(workdir, config)
    steps_to_env = config.num_envs * config.env_steps_per_train_step
    log = log_lib.RunLog(workdir, config, resume_lines=lines, resume_env_steps=step * steps_to_env,
                         console=out.info)

    reported = set()
    for seed, it, loss in _divergence(state):
        reported.add(seed)
        out.warn(f"seed {seed} diverged at step {it} ({loss}) before this resume; it stays "
                 f"frozen and out of the means")

    evaluate = jax.jit(jax.vmap(trainer.evaluate))
    chunk_fns: dict[int, object] = {}
    total = config.num_train_steps
    last_checkpoint = step if restored is not None else -1
    last_rec = None

    def wall() -> float:
        return wall_before + (time.time() - t_session)

    start_step = step

    def evaluation(train_means: dict, steps_per_second):
        eval_metrics = _per_seed(evaluate(state, eval_keys(config, step, num_seeds)))
        per_seed = {k: v for k, v in train_means.items() if k != "diverged"}
        per_seed.update(eval_metrics)
        rec = log_lib.record(step, step * steps_to_env, per_seed, np.asarray(state.diverged),
                             np.asarray(state.updates), wall(), steps_per_second)
        log.log(rec)
        done, elapsed = step - start_step, time.time() - t_session
        eta = (total - step) * elapsed / done if done > 0 else None
        out.info(_eval_line(rec, eta))
        return rec

    previous_handler = None
    if hasattr(signal, "SIGTERM") and _in_main_thread():
        previous_handler = signal.signal(signal.SIGTERM, _raise_interrupt)
    out.start_bar(total, min(step, total))
    try:
        if step == 0 and log.lines == 0:
            last_rec = evaluation({}, None)
        while step < total:
            n = min(config.eval_every, total - step)
            if n not in chunk_fns:
                chunk_fns[n] = trainer.sweep_chunk(n)
            t0 = time.time()
            state, metrics = chunk_fns[n](state)
            train_means = {k: np.asarray(v).mean(axis=1) for k, v in metrics.items()}
            step += n
            sps = n / max(time.time() - t0, 1e-9)
            for seed, it, loss in _divergence(state):
                if seed not in reported:
                    reported.add(seed)
                    out.warn(f"seed {seed} diverged at step {it} ({loss} became non-finite): "
                             f"frozen, excluded from the means; the other seeds go on")
            last_rec = evaluation(train_means, sps)
            out.advance(n, _headline(last_rec))
            if (config.checkpoint_every == 0 or step >= total
                    or step - max(last_checkpoint, 0) >= config.checkpoint_every):
                checkpointer.save(step, state, config=config, wall_seconds=wall(),
                                  metrics_lines=log.lines)
                last_checkpoint = step
    except KeyboardInterrupt:
        out.close_bar()
        log.close()
        checkpointer.close()
        where = (f"the latest checkpoint is step {last_checkpoint}" if last_checkpoint >= 0
                 else "no checkpoint was written yet")
        print(f"vdx.run: interrupted at step {step}; {where}; re-run the same command to resume "
              f"(--workdir {workdir})", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    out.close_bar()
    log.close()
    checkpointer.close()

    if last_rec is None:
        recs = log_lib.read_metrics(log.path) if os.path.exists(log.path) else []
        last_rec = recs[-1] if recs else {}
    diverged = _divergence(state)
    headline = _headline(last_rec) or "no evaluation"
    summary = (f"{step} train steps ({step * steps_to_env} env steps, "
               f"{int(np.max(np.asarray(state.updates)))} gradient updates) in {wall():.1f} s; "
               f"{headline} (mean of {num_seeds - len(diverged)} seed(s)); workdir {workdir}")
    if diverged:
        which = ", ".join(f"seed {s} at step {it} ({loss})" for s, it, loss in diverged)
        print(f"vdx.run: finished with {len(diverged)} of {num_seeds} seed(s) diverged ({which}; "
              f"excluded from the means): {summary}", flush=True)
        return EXIT_DIVERGED
    print(f"vdx.run: finished: {summary}", flush=True)
    return EXIT_OK


def _in_main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None, *, progress: bool | None = None) -> int:
    """The command line (without the program name); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "--helpfull") for a in argv):
        print(USAGE)
        return EXIT_OK
    try:
        config, workdir, _ = parse_args(argv)
        return run(config, workdir, progress=sys.stderr.isatty() if progress is None else progress)
    except RunError as e:
        print(f"vdx.run: error: {e}", file=sys.stderr, flush=True)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
