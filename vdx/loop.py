"""The training loop of a run: validate, build or resume the seed-stacked state, train in chunks of
`eval_every` train steps, evaluate, log and checkpoint (see vdx/cli.py for the command line)."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import logging
import os
import sys
import time

import jax
from jax.experimental import multihost_utils
import ml_collections
import numpy as np

from vdx import checkpoint as ckpt_lib
from vdx import checks
from vdx import config as config_lib
from vdx import agents
from vdx import console as console_lib
from vdx import interrupt
from vdx import logging as log_lib
from vdx import precision
from vdx import sharding
from vdx import train

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED, EXIT_IO, EXIT_INTERRUPTED = 0, 2, 3, 4, 130
EVAL_SEED_OFFSET = 1_000_003


def eval_keys(config, step: int, num_seeds: int) -> jax.Array:
    """Evaluation keys of `step`, one per seed: independent of the training keys, so a resumed
    run evaluates exactly as an uninterrupted one."""
    base = jax.random.key(config.seed + EVAL_SEED_OFFSET)
    return jax.random.split(jax.random.fold_in(base, step), num_seeds)


def read_run_config(run_dir: str) -> ml_collections.ConfigDict:
    """RUN_DIR's config.json; checks.RunError, one line not naming RUN_DIR, when there is none."""
    if not os.path.isfile(os.path.join(run_dir, log_lib.CONFIG_FILE)):
        raise checks.RunError(f"not a run directory (no {log_lib.CONFIG_FILE}); accepted: the "
                              f"workdir of a `python -m vdx.run` training run")
    return log_lib.read_config(run_dir)


def restore_run(run_dir: str, config: ml_collections.ConfigDict, env, log=print):
    """(trainer, state, step) of RUN_DIR's latest checkpoint for `config` (`read_run_config`) and
    `env`: read-only (a live run may hold the workdir), without the replay buffers. The one way
    the tools read a run (vdx.render, vdx.demos record, benchmarks/evaluate_checkpoint.py).
    checks.RunError, one line not naming RUN_DIR, before anything compiles when there is no
    checkpoint, and when none is readable or the checkpoint does not fit the config."""
    if not os.path.isdir(os.path.join(run_dir, "checkpoints")):
        raise checks.RunError("no checkpoint yet; accepted: a run with at least one checkpoint")
    checks.set_matmul_precision(config.matmul_precision)
    trainer = train.make_train(config, env)
    abstract = jax.eval_shape(lambda: train.init_seeds(trainer))
    absl_logger = logging.getLogger("absl")  # orbax's notes about read-only options
    absl_level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        checkpointer = ckpt_lib.Checkpointer(os.path.join(run_dir, "checkpoints"),
                                             keep=config.keep_checkpoints, read_only=True)
        try:
            restored = checkpointer.restore_latest(abstract, config, replay=False, log=log)
        finally:
            checkpointer.close()
    except ckpt_lib.CheckpointMismatch as e:
        raise checks.RunError(str(e).strip().splitlines()[0]) from None
    finally:
        absl_logger.setLevel(absl_level)
    if restored is None:
        raise checks.RunError("no readable checkpoint; accepted: a run with at least one "
                              "checkpoint")
    state, meta = restored
    return trainer, state, int(meta["step"])


def checkpoint_due(config, step: int, last_step: int, seconds_since: float) -> bool:
    """Whether the evaluation of `step` is followed by a checkpoint: always at the last step;
    else after `checkpoint_every` train steps (when > 0) or `checkpoint_minutes` of wall clock
    since the previous save (`last_step`, -1 for none; `seconds_since` it began, or since this
    session began training); at every evaluation when both are 0."""
    if step >= config.num_train_steps:
        return True
    if config.checkpoint_every > 0:
        return step - max(last_step, 0) >= config.checkpoint_every
    if config.checkpoint_minutes > 0:
        return seconds_since >= 60 * config.checkpoint_minutes
    return True


def per_seed(tree) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in tree.items()}


def seed_status(state, layout: sharding.Layout) -> dict[str, np.ndarray]:
    """The real seeds' divergence fields and update counts (numpy, gathered to every process)."""
    return sharding.gather({"diverged": state.diverged,
                            "diverged_iteration": state.diverged_iteration,
                            "diverged_loss": state.diverged_loss, "updates": state.updates},
                           layout)


def divergence(status: dict, loss_names: tuple[str, ...]) -> list[tuple[int, int, str]]:
    """(seed, iteration, loss name) of every diverged seed of a `seed_status`."""
    flags_, its, codes = (status[k] for k in ("diverged", "diverged_iteration", "diverged_loss"))
    name = lambda code: loss_names[code] if 0 <= code < len(loss_names) else str(code)
    return [(int(i), int(its[i]), name(int(codes[i]))) for i in np.nonzero(flags_)[0]]


def run(config: ml_collections.ConfigDict, workdir: str, *, progress: bool = True,
        console: console_lib.Console | None = None, overrides: dict | None = None,
        dry_run: bool = False, command: list[str] | None = None) -> int:
    """Trains (or resumes) the run of `config` in `workdir`; returns the exit status.
    `overrides`: the fields the command line changed (printed at start, recorded on resume);
    `dry_run`: print the config, the overrides and the memory estimate, train nothing.

    The order: the cheap checks (config values, devices, matmul precision, the workdir: created,
    locked, writable, its config.json compatible) and the header, then each expensive phase
    (the env, the learner: its demonstrations first, then its state normalisation's rollouts;
    the train state, the compiles, the first evaluation) announced by a line (`phase`), with
    the disk and memory checks as soon as the state's shapes are known. A Ctrl-C in a phase is
    one line and status 130 at once (vdx/interrupt.py)."""
    out = console or console_lib.Console(progress)
    t_session = time.time()

    # ---- the cheap checks, before anything slow
    try:
        train.validate(config)
    except config_lib.ConfigError as e:
        raise checks.RunError(str(e)) from None
    try:
        layout = sharding.select(config)
    except config_lib.ConfigError as e:
        raise checks.RunError(str(e)) from None
    primary = sharding.is_primary()  # process 0 prints and writes the logs (vdx/sharding.py)
    if not primary:
        out = console_lib.Console(progress=False, quiet=True)
    checks.set_matmul_precision(config.matmul_precision)
    agents.check_files(config)  # e.g. the demonstration file
    config_path = os.path.join(workdir, log_lib.CONFIG_FILE)
    if os.path.isfile(config_path):
        try:
            ckpt_lib.check_compatible(log_lib.read_config(workdir), config,
                                      where=f"workdir {workdir}")
        except ckpt_lib.CheckpointMismatch as e:
            raise checks.RunError(str(e)) from None
    out.info(f"vdx.run: {config.get('name') or '(unnamed)'} | env {config.env_name} | learner "
             f"{config.learner} | {config.num_seeds} seed(s) | {layout.describe()} "
             f"| matmul precision {jax.config.jax_default_matmul_precision}"
             f"{precision.header(config)}")
    out.info("overrides: " + (", ".join(f"{k}={v!r}" for k, v in overrides.items())
                              if overrides else "none (the config file's values)"))
    # ---- workdir: writable and ours alone (its disk's room: once the state's size is known)
    claim, had_config = None, os.path.isfile(config_path)
    if dry_run:
        out.info(f"workdir: {os.path.abspath(workdir)} (not created: --dry-run)")
    elif primary:
        claim = _claim_workdir(workdir, out)
        if not had_config:  # at once: `--resume` finds the run (and its lock) while it compiles
            try:
                log_lib.write_config(workdir, config)
                claim.wrote_config = True
            except OSError as e:
                claim.release()
                claim.remove_if_unused()
                raise checks.RunError(io_problem(workdir, e) + "; accepted: a directory this "
                                      "user can write, on a disk with free space") from None
    if not dry_run:
        out.info(f"workdir: {os.path.abspath(workdir)} (resume: the same command with "
                 f"{resume_hint(workdir)})")
    where = {"step": lambda: 0, "saved": lambda: -1}  # what the interruption line reports

    def interrupted(phase: str) -> str:  # process 0's line; the others exit silently
        return interrupted_line(where["step"](), where["saved"](), None, workdir,
                                phase) if primary else ""

    guard = interrupt.Guard(interrupted)
    if claim is not None:
        guard.on_exit.append(claim.release)
    try:
        with guard:
            return _run_claimed(config, workdir, out, t_session, layout, overrides or {},
                                command, dry_run, guard, where, had_config)
    except checks.RunError:
        if claim is not None:
            claim.release()
            claim.remove_if_unused()
            claim = None
        raise
    finally:
        if claim is not None:
            claim.release()


class _Claim:
    """The workdir's lock, and whether this run created the directory (an error before
    anything is written removes it again, so a refused command leaves nothing behind)."""

    def __init__(self, workdir: str, lock: log_lib.WorkdirLock, created: bool):
        self.workdir, self.lock, self.created = workdir, lock, created
        self.wrote_config = False

    def release(self) -> None:
        self.lock.release()

    def remove_if_unused(self) -> None:
        names = [log_lib.CONFIG_FILE] if self.wrote_config else []
        for name in names + ([log_lib.LOCK_FILE] if self.created else []):
            try:
                os.remove(os.path.join(self.workdir, name))
            except OSError:
                pass
        if not self.created:
            return
        try:
            os.rmdir(self.workdir)  # only when nothing else was written
        except OSError:
            pass


@contextlib.contextmanager
def phase(guard: interrupt.Guard, out, text: str):
    """A phase that may take a while: says what it is doing (`... text`) and, until it ends, a
    Ctrl-C is the one line naming it (`Guard.native`)."""
    with guard.native(text):
        out.info(f"... {text}")
        yield


def _claim_workdir(workdir: str, out) -> _Claim:
    """Creates and locks the workdir; RunError (one line) when it cannot be written or another
    process runs in it."""
    created = not os.path.exists(workdir)
    try:
        os.makedirs(workdir, exist_ok=True)
        lock = log_lib.WorkdirLock(workdir)
        stale = lock.acquire()
    except log_lib.WorkdirBusy as e:
        raise checks.RunError(str(e)) from None
    except OSError as e:
        raise checks.RunError(io_problem(workdir, e) + "; accepted: a directory this user can "
                              "write, on a disk with free space (--workdir DIR)") from None
    if stale:
        out.warn(f"taking over the lock of process {stale.get('pid')} on "
                 f"{stale.get('host')} (started {stale.get('started')}), which ended "
                 f"without releasing it")
    return _Claim(workdir, lock, created)


def interrupted_line(step: int, saved: int, failed, workdir: str, phase: str | None = None) -> str:
    """The line of an interrupted run: where (the phase, the step), what is saved, and what the
    same command does next (resume from the checkpoint, or start over without one)."""
    what = f"interrupted while {phase} at step {step}" if phase else f"interrupted at step {step}"
    if saved >= 0:
        where, then = f"the latest checkpoint is step {saved}", "to resume"
    else:
        where, then = "no checkpoint was written yet", "to start over from step 0"
    if failed is not None:
        where = f"{failed}; {where}"
    return (f"vdx.run: {what}; {where}; re-run the same command with {resume_hint(workdir)} "
            f"{then}")


def io_problem(workdir: str, error: OSError) -> str:
    """What went wrong writing into `workdir`, in a few words (errno's text and the file)."""
    where = f" ({error.filename})" if getattr(error, "filename", None) else ""
    reason = error.strerror or str(error).splitlines()[0]
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk of workdir {workdir} is full ({reason}{where})"
    if error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"workdir {workdir} is not writable ({reason}{where})"
    if error.errno in (errno.ENOTDIR, errno.EEXIST):
        return f"workdir {workdir} cannot be created ({reason}{where}: a part of the path is a file)"
    return f"workdir {workdir} cannot be written ({reason}{where})"


def io_error(error: BaseException) -> OSError | None:
    """The OSError behind `error` (its cause chain; orbax / tensorstore wrap them), or one made
    from an error message of the chain that names a full or read-only disk; None for other
    errors."""
    seen, e, chain = set(), error, []
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno is not None:
            return e
        chain.append(e)
        e = e.__cause__ or e.__context__
    text = " ".join(str(e) for e in chain)
    for code, phrase in ((errno.ENOSPC, "No space left on device"),
                         (errno.EDQUOT, "Disk quota exceeded"),
                         (errno.EROFS, "Read-only file system"),
                         (errno.EACCES, "Permission denied")):
        if phrase in text:
            return OSError(code, phrase)
    return None


def resume_hint(workdir: str) -> str:
    """How to resume the run in `workdir`: its --workdir, and --resume where that finds it."""
    parts = os.path.normpath(workdir).split(os.sep)
    latest = (len(parts) == 3 and parts[0] == "runs"
              and os.path.abspath(os.path.dirname(workdir)) == os.path.abspath(
                  os.path.join("runs", parts[1])))
    return f"--workdir {workdir}" + (" (or --resume while it is the latest run of the config)"
                                     if latest else "")


@dataclasses.dataclass
class _Session:
    """What the steps of a claimed run share: the learner, its checkpointer and log, and the
    train state with the counters the loop advances (`step`, `last_checkpoint`, `status`)."""
    config: ml_collections.ConfigDict
    workdir: str
    out: console_lib.Console
    layout: sharding.Layout
    guard: interrupt.Guard
    trainer: object
    checkpointer: ckpt_lib.Checkpointer
    log: object  # log_lib.RunLog on process 0, _UnwrittenLog elsewhere
    state: object
    step: int
    restored_step: int  # the restored checkpoint's step, -1 for a fresh state
    wall_before: float  # wall-clock seconds of the sessions before this one
    t_session: float
    groups: list
    status: dict = dataclasses.field(default_factory=dict)  # seed_status of `state`
    reported: set = dataclasses.field(default_factory=set)  # seeds whose divergence was printed
    compiled: dict = dataclasses.field(default_factory=dict)  # chunk length or "evaluate" -> fn
    compile_seconds: float = 0.0  # left out of ETA and steps/s
    last_checkpoint: int = -1  # the step of the last save begun
    t_loop: float = 0.0  # when this session's training began
    last_rec: dict | None = None  # this session's latest evaluation record

    def latest_complete(self) -> int:
        """The step of the newest checkpoint written completely (-1: none)."""
        saved = self.checkpointer.saved_step
        return saved if saved is not None else self.restored_step

    def wall(self) -> float:
        return self.wall_before + (time.time() - self.t_session)

    @property
    def steps_to_env(self) -> int:
        return self.config.num_envs * self.config.env_steps_per_train_step


def _run_claimed(config, workdir, out, t_session, layout, overrides, command, dry_run, guard,
                 where, had_config) -> int:
    """A run whose workdir is claimed, in its steps: build the learner, check memory and disk
    (or print the dry run and stop), restore or initialise the train state, report seeds that
    diverged before, train chunk by chunk (evaluate, log, checkpoint), print the final line."""
    trainer, abstract, memory_line = _build_learner(config, layout, guard, out)
    if dry_run:
        return _print_dry_run(config, memory_line, out)
    if sharding.is_primary():
        checks.check_disk(workdir, abstract, config, warn=out.warn)
    out.info(memory_line)
    session = _open_session(config, workdir, out, layout, guard, trainer, abstract, t_session,
                            command, had_config)
    _report_diverged_before(session)
    where["step"], where["saved"] = (lambda: session.step), session.latest_complete
    guard.on_exit[:0] = [out.close_bar, lambda: _finish_saves(session.checkpointer)]
    interrupted_status = _train(session)
    if interrupted_status is not None:
        return interrupted_status
    return _final_line(session)


def _build_learner(config, layout, guard, out):
    """The env and the learner (its setup phase announced), the train state's abstract shapes
    (the padded seed axis, sharded) and the memory check's line."""
    env = checks.make_env(config)  # a second at most (MJX: the model is put on the device)
    what = agents.setup_phase(config)
    with (phase(guard, out, what) if what else guard.native("building the learner")):
        trainer = train.make_train(config, env)  # the demonstrations are checked first
    with guard.native("tracing the train state's shapes"):
        try:
            abstract = sharding.abstract_state(trainer, layout)
        except config_lib.ConfigError as e:  # e.g. MuJoCo Warp's state on several devices
            raise checks.RunError(str(e)) from None
    device = next(d for d in layout.mesh.devices.flat if d.process_index == jax.process_index())
    memory_line = checks.check_memory(abstract, config, device, layout,
                                      reads_replay=trainer.learner.reads_replay)
    return trainer, abstract, memory_line


def _print_dry_run(config, memory_line: str, out) -> int:
    for k, v in sorted(ckpt_lib.config_to_dict(config).items()):
        out.info(f"  {k} = {json.dumps(v, sort_keys=True)}")
    out.info(memory_line)
    out.info("vdx.run: dry run: nothing trained")
    return EXIT_OK


def _open_session(config, workdir, out, layout, guard, trainer, abstract, t_session, command,
                  had_config) -> _Session:
    """The checkpointer, the train state (the latest checkpoint's, or a fresh one) and the
    metrics log; a file-system error on the way is one line (RunError), nothing trained."""
    try:
        checkpointer = ckpt_lib.Checkpointer(os.path.join(workdir, "checkpoints"),
                                             keep=config.keep_checkpoints)
        try:
            with guard.native("restoring the latest checkpoint"):
                restored = checkpointer.restore_latest(abstract, config, log=out.warn,
                                                       sharding=layout.sharding)
        except ckpt_lib.CheckpointMismatch as e:
            raise checks.RunError(str(e)) from None
        if restored is not None:
            state, meta = restored
            state = sharding.freeze_padding(state, layout)  # saved on another device count
            step, wall_before, lines = meta["step"], meta["wall_seconds"], meta["metrics_lines"]
            out.info(f"resuming from the checkpoint of step {step} ({lines} evaluations logged, "
                     f"{wall_before:.0f} s so far)")
        else:
            if had_config:
                out.info("no checkpoint in the workdir yet: starting over from step 0")
            # Sharded like a restored state, so both compile to the same program.
            with phase(guard, out, f"initialising the train state of {config.num_seeds} "
                                   f"seed(s)"):
                state = sharding.init_seeds(trainer, layout)
            step, wall_before, lines = 0, 0.0, 0
        primary = sharding.is_primary()
        if primary and had_config:
            # the run keeps its own config.json; a resume is recorded beside it
            log_lib.record_resume(workdir, step, command, log_lib.read_config(workdir), config)
        env_steps_done = step * config.num_envs * config.env_steps_per_train_step
        log = (log_lib.RunLog(workdir, config, resume_lines=lines,
                              resume_env_steps=env_steps_done, console=out.info)
               if primary else _UnwrittenLog(lines))
    except checks.RunError:
        raise
    except Exception as e:  # noqa: BLE001 - only file-system errors are turned into a line
        problem = io_error(e)
        if problem is None:
            raise
        raise checks.RunError(io_problem(workdir, problem) + "; nothing was trained; accepted: "
                              "a directory this user can write, on a disk with free space") from None
    restored_step = step if restored is not None else -1
    return _Session(config=config, workdir=workdir, out=out, layout=layout, guard=guard,
                    trainer=trainer, checkpointer=checkpointer, log=log, state=state, step=step,
                    restored_step=restored_step, wall_before=wall_before, t_session=t_session,
                    groups=log_lib.sweep_groups(config), last_checkpoint=restored_step)


def _report_diverged_before(s: _Session) -> None:
    """The seeds a resumed state holds frozen: one warning each."""
    s.status = seed_status(s.state, s.layout)
    for seed, it, loss in divergence(s.status, s.trainer.diverged_loss_names):
        s.reported.add(seed)
        s.out.warn(f"seed {seed} diverged at step {it} ({loss}) before this resume; it stays "
                   f"frozen and out of the means")


def _evaluate(s: _Session, keys) -> dict[str, np.ndarray]:
    """Every seed's evaluation of `s.state`; the first call compiles it (announced, timed)."""
    if "evaluate" not in s.compiled:
        evaluate_jit = jax.jit(jax.vmap(s.trainer.evaluate), in_shardings=s.layout.sharding,
                               out_shardings=s.layout.sharding)
        t0 = time.time()
        with phase(s.guard, s.out, f"compiling the evaluation ({s.config.eval_episodes} "
                                   f"episodes per seed)"):
            s.compiled["evaluate"] = evaluate_jit.lower(s.state, keys).compile()
        s.compile_seconds += time.time() - t0
        with phase(s.guard, s.out, "running the first evaluation"):
            return per_seed(sharding.gather(s.compiled["evaluate"](s.state, keys), s.layout))
    return per_seed(sharding.gather(s.compiled["evaluate"](s.state, keys), s.layout))


def _evaluation(s: _Session, train_means: dict, steps_per_second, start_step: int) -> dict:
    """Evaluates every seed at `s.step`, logs the record and prints its lines (with the ETA)."""
    keys = sharding.put(sharding.pad(eval_keys(s.config, s.step, s.config.num_seeds), s.layout),
                        s.layout)
    seed_metrics = {k: v for k, v in train_means.items() if k != "diverged"}
    seed_metrics.update(_evaluate(s, keys))
    rec = log_lib.record(s.step, s.step * s.steps_to_env, seed_metrics, s.status["diverged"],
                         s.status["updates"], s.wall(), steps_per_second)
    s.log.log(rec)
    done = s.step - start_step
    elapsed = time.time() - s.t_loop - s.compile_seconds
    eta = (s.config.num_train_steps - s.step) * elapsed / done if done > 0 else None
    s.out.info(console_lib.eval_line(rec, eta, s.groups))
    for line in console_lib.group_lines(rec, s.groups):
        s.out.info(line)
    return rec


def _train_chunk(s: _Session, n: int) -> tuple[dict, float]:
    """`n` train steps of every seed (the chunk compiled ahead of time on first use, so that
    steps/s and the ETA leave compilation out): the per-seed train means and the steps/s; new
    divergences are reported."""
    if n not in s.compiled:
        t0 = time.time()
        fn = s.trainer.sweep_chunk(n, sharding=s.layout.sharding)
        with phase(s.guard, s.out, f"compiling the train step (a chunk of {n} train steps)"):
            s.compiled[n] = fn.lower(s.state).compile() if hasattr(fn, "lower") else fn
        s.compile_seconds += time.time() - t0
    t0 = time.time()
    s.state, metrics = s.compiled[n](s.state)
    s.checkpointer.check()  # a save that failed in the background stops the run here
    metrics = sharding.gather(metrics, s.layout)  # waits for the chunk
    train_means = {k: v.mean(axis=1) for k, v in metrics.items()}
    s.step += n
    steps_per_second = n / max(time.time() - t0, 1e-9)
    s.status = seed_status(s.state, s.layout)
    for seed, it, loss in divergence(s.status, s.trainer.diverged_loss_names):
        if seed not in s.reported:
            s.reported.add(seed)
            s.out.warn(f"seed {seed} diverged at step {it} ({loss} became non-finite): "
                       f"frozen, excluded from the means; the other seeds go on")
    return train_means, steps_per_second


def _stop_notice(s: _Session, end: int):
    """The line a first Ctrl-C (or SIGTERM) prints while the chunk to step `end` runs (made when
    the signal comes: a save may have ended since); process 0's, the others say nothing."""
    def notice(again: str) -> str:
        if not sharding.is_primary():
            return ""
        saved = s.latest_complete()
        kept = f"the latest checkpoint is step {saved}" if saved >= 0 else "no checkpoint yet"
        return (f"vdx.run: stopping at step {end}, when the train chunk in progress, its "
                f"evaluation and a checkpoint are done; {again} again to stop now ({kept})")
    return notice


def _stop_requested(s: _Session) -> bool:
    """Whether a signal asked any process to stop (then they all stop at the same step)."""
    stop = s.guard.stop_requested
    if jax.process_count() > 1:
        stop = bool(np.any(multihost_utils.process_allgather(np.int32(stop))))
    return stop


def _train(s: _Session) -> int | None:
    """Trains to `num_train_steps` in chunks of `eval_every`: after each, an evaluation and, when
    due, a checkpoint (written in the background). A first Ctrl-C (or SIGTERM) during a chunk
    stops after it: its evaluation, a checkpoint of its step (waited for) and the
    interrupted line, so the minutes of the chunk are kept (`interrupt.Guard.deferred`). None when
    done; the exit status of a Ctrl-C (130) or of a full or unwritable disk (4, one line)
    otherwise."""
    config, out = s.config, s.out
    start_step, total = s.step, config.num_train_steps
    out.start_bar(total, min(s.step, total))
    doing = "writing metrics.jsonl at step 0"
    s.t_loop = time.time()
    t_checkpoint = s.t_loop  # when the last save began (checkpoint_minutes)
    try:
        if s.step == 0 and s.log.lines == 0:
            s.last_rec = _evaluation(s, {}, None, start_step)
        while s.step < total:
            n = min(config.eval_every, total - s.step)
            with s.guard.deferred(_stop_notice(s, s.step + n), f"training to step {s.step + n}"):
                train_means, steps_per_second = _train_chunk(s, n)
                doing = f"writing metrics.jsonl at step {s.step}"
                s.last_rec = _evaluation(s, train_means, steps_per_second, start_step)
                out.advance(n, "" if s.groups else console_lib.headline(s.last_rec))
                stop = _stop_requested(s) and s.step < total
                due = checkpoint_due(config, s.step, s.last_checkpoint, time.time() - t_checkpoint)
                if jax.process_count() > 1:  # the processes save together: process 0's clock
                    due = bool(multihost_utils.broadcast_one_to_all(np.int32(due)))
                if due or stop:
                    # blocks for the copy to host memory only; written in the background
                    doing = f"saving the checkpoint of step {s.step}"
                    t_checkpoint = time.time()
                    s.checkpointer.save(s.step, s.state, config=config, wall_seconds=s.wall(),
                                        metrics_lines=s.log.lines)
                    s.last_checkpoint = s.step
                if stop:
                    s.checkpointer.wait()
            if stop:
                raise KeyboardInterrupt  # the interrupted line, naming the checkpoint just saved
        s.checkpointer.wait()  # the last save
    except KeyboardInterrupt:
        out.close_bar()
        s.log.close()
        failed = _finish_saves(s.checkpointer)  # the save in flight is completed, not abandoned
        if sharding.is_primary():
            print(interrupted_line(s.step, s.latest_complete(), failed, s.workdir),
                  file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - a full or unwritable disk mid-run: one line, exit 4
        problem = io_error(e)
        if problem is None:
            _finish_saves(s.checkpointer)  # the workdir's lock is released after the save ends
            raise
        out.close_bar()
        try:
            s.log.close()
        except Exception:  # noqa: BLE001 - the disk is still full
            pass
        failed = _finish_saves(s.checkpointer)
        failed = e if isinstance(e, ckpt_lib.SaveFailed) else failed
        if failed is not None:  # a save that failed in the background, named by its step
            doing = f"saving the checkpoint of step {failed.step}"
            problem = io_error(failed) or problem
        line = disk_full_line(s.workdir, problem, doing, s.latest_complete(), s.log)
        print(f"vdx.run: error: {line}", file=sys.stderr, flush=True)
        return EXIT_IO
    out.close_bar()
    s.log.close()
    s.checkpointer.close()
    return None


def _final_line(s: _Session) -> int:
    """The run's last line (steps, updates, wall clock, the final evaluation's headline or the
    grid's per-setting lines, diverged seeds) and its exit status: 0, or 3 with diverged seeds."""
    last_rec = s.last_rec
    if last_rec is None:  # nothing trained in this session: the log's last record
        recs = log_lib.read_metrics(s.log.path) if os.path.exists(s.log.path) else []
        last_rec = recs[-1] if recs else {}
    diverged = divergence(s.status, s.trainer.diverged_loss_names)
    if not sharding.is_primary():
        return EXIT_DIVERGED if diverged else EXIT_OK
    num_seeds = s.config.num_seeds
    kept = num_seeds - len(diverged)
    headline = (f"{kept} seed(s) of {len(s.groups)} grid settings: per setting above" if s.groups
                else f"{console_lib.headline(last_rec) or 'no evaluation'} (mean of {kept} "
                     f"seed(s))")
    summary = (f"{s.step} train steps ({s.step * s.steps_to_env} env steps, "
               f"{int(np.max(s.status['updates']))} gradient updates) in {s.wall():.1f} s; "
               f"{headline}; workdir {s.workdir}")
    for line in console_lib.group_lines(last_rec, s.groups, prefix="vdx.run: grid setting "):
        print(line, flush=True)
    if diverged:
        which = ", ".join(f"seed {seed} at step {it} ({loss})" for seed, it, loss in diverged)
        print(f"vdx.run: finished with {len(diverged)} of {num_seeds} seed(s) diverged ({which}; "
              f"excluded from the means): {summary}", flush=True)
        return EXIT_DIVERGED
    print(f"vdx.run: finished: {summary}", flush=True)
    return EXIT_OK


class _UnwrittenLog:
    """The RunLog of a process other than 0: counts the records process 0 writes."""

    def __init__(self, lines: int):
        self.lines, self.path = lines, os.devnull

    def log(self, rec: dict) -> None:
        self.lines += 1

    def close(self) -> None:
        pass


def disk_full_line(workdir: str, problem: OSError, doing: str, last_checkpoint: int,
                   log) -> str:
    """What could not be written mid-run, what is saved, and how to resume (one line)."""
    logged = []
    try:
        with open(log.path) as f:
            for line in f:
                try:
                    logged.append(json.loads(line)["step"])
                except (ValueError, KeyError, TypeError):
                    pass  # a line torn by the full disk (dropped on resume)
    except OSError:
        pass
    metrics = (f"metrics.jsonl up to step {logged[-1]}" if logged else "no metrics")
    fix = {errno.ENOSPC: "free some space", errno.EDQUOT: "free some space"}.get(
        problem.errno, "make the workdir writable")
    if last_checkpoint >= 0:
        saved = f"the latest complete checkpoint is step {last_checkpoint} ({metrics})"
        resume = f"re-run the same command to resume from step {last_checkpoint}"
    else:
        saved = f"no checkpoint was written yet ({metrics})"
        resume = "re-run the same command to start again"
    return (f"{io_problem(workdir, problem)} while {doing}; saved: {saved}; "
            f"{fix} and {resume} (--workdir {workdir})")


def _finish_saves(checkpointer) -> ckpt_lib.SaveFailed | None:
    """Waits for the save in flight and closes `checkpointer`; the SaveFailed of a save that
    failed, None otherwise (also when closing fails, e.g. on a disk that is still full)."""
    try:
        checkpointer.close()
    except ckpt_lib.SaveFailed as e:
        return e
    except Exception:  # noqa: BLE001 - the disk is still full
        pass
    return None
