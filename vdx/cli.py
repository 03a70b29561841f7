"""The vdx runner: `python -m vdx.run --config experiments/<name>.py[:variant] [overrides]`.

    python -m vdx.run --config experiments/fetch_push_uvd.py:smoke \\
        [--config.<field>=<value> ...] [--workdir DIR | --workdir latest | --resume] [--dry-run]
        [--distributed]
    python -m vdx.run --list

* `--list` the experiment configs (names for --config) and the env names (config.env_name).
* `--config NAME[:ARG]` the experiment experiments/NAME.py (./experiments, else the
  repository's); a mistyped name fails with the nearest names.
* `--dry-run` prints the resolved config, the overrides (fields the command line changed) and
  the memory estimate, and trains nothing (the workdir is not created).
* `--resume` (= `--workdir latest`) resumes the newest runs/<config name>/<timestamp> run (a
  run started without --workdir); the start and the interruption message name the workdir.
* `--config FILE[:ARG]` an ml_collections config file whose `get_config(ARG)` returns the config
  (ARG: "" / absent = the full experiment, "smoke" = a short CPU run: tiny networks, 200 train steps; under a minute on
  PointMass, minutes of compiling on the MJX envs, README "Running experiments"). A file
  that does not load (syntax error, an exception, no get_config) or returns no vdx config
  (another project's, a mistyped field) is one line naming the file and the problem. The config
  is locked: a mistyped `--config.<field>` fails with the nearest valid names. The free-form
  mappings `--config.sweep.<name>=[v1,v2,...]` (per-seed values of a sweepable
  hyper-parameter, one per seed) and `--config.env_kwargs.<name>=<value>` (env constructor
  settings) accept new keys.
* `--config.num_seeds=S` trains S seeds side by side (vmap) in one process; the seed axis is the
  leading axis of the TrainState, seed i's key is `split(key(config.seed), S)[i]`.
* `--config.devices=all|N|i,j,...` the devices the seed axis is sharded over (vdx/sharding.py):
  every local device (default), the first N, or those local ids; seeds the devices do not
  divide are padded with frozen dummy seeds that are never reported. A resume may change it.
* `--distributed` one process of a multi-process run (`jax.distributed.initialize`: under
  SLURM `srun` everything is detected; elsewhere set JAX_COORDINATOR_ADDRESS=host:port of
  process 0, JAX_NUM_PROCESSES and JAX_PROCESS_ID). Every process runs the same command with the
  same --workdir (a shared disk) and trains its slice of the seeds; process 0 prints and writes
  the logs, every process writes its shards of the checkpoints.
* `--workdir DIR` (default `runs/<config.name>/<UTC timestamp>`). Re-running the same command
  on the same workdir resumes from its latest checkpoint; `--workdir DIR` alone (no --config)
  resumes with the config stored in DIR/config.json plus the overrides of its latest resume
  (config.json is never rewritten; every resume appends time, step, command and overrides to
  DIR/resumes.jsonl). See `vdx.checkpoint.RESUMABLE_FIELDS` for
  the fields that may change on resume (e.g. a larger `num_train_steps` extends a run). One
  process per workdir: a second one is refused, naming the first (DIR/vdx.lock); the lock of a
  killed process is taken over. Checkpoints are verified against their checksums on restore; a
  damaged one is moved aside with a warning and the previous one restored.

The cheap checks come first, then each phase that may take a while prints a `... ` line (the
imitation learners' state normalisation, the train state, the compiles, the first evaluation);
a Ctrl-C in a phase is one line and status 130 at once (vdx/interrupt.py). Before anything
compiles, the config is validated (`vdx.train.validate`: every range,
including each `sweep` value against the field it sweeps, no nan; the env name and settings,
the matmul precision, the devices) and the device memory of the seed-stacked TrainState (replay
buffers x seeds, per device of the sweep) is computed exactly with `jax.eval_shape` and compared
with what each device has; the workdir must be
writable, free and on a disk with room for a checkpoint. Every such error is one line on
stderr naming the field (or file), its value and what is accepted; exit status 2.

Training runs in chunks of `eval_every` train steps (one compiled `trainer.sweep_chunk`), each
followed by an evaluation of every seed (`jit(vmap(trainer.evaluate))`, E deterministic
episodes, keys `split(fold_in(key(seed + 1_000_003), step), S)`, independent of training), one
line in metrics.jsonl and, every `checkpoint_every` steps (0: every `checkpoint_minutes` of wall
clock, default 10; both 0: every evaluation) and at the end, a checkpoint (written in the
background while training goes on; vdx/checkpoint.py). A seed whose losses or parameters turn non-finite is frozen by the trainer; the
runner reports it once (seed, step, loss), leaves it out of the means and goes on with the
others.

Steps/s and the ETA leave compilation out (the programs are compiled ahead of time). A grid
sweep (`config.sweep`) is also reported per setting (one line per setting after each evaluation
and at the end). Weights & Biases: `config.wandb` with `wandb_project`, `wandb_entity`,
`wandb_group`, `wandb_tags`.

Files in the workdir: config.json, resumes.jsonl, metrics.jsonl, events.out.tfevents.* (TensorBoard),
checkpoints/<step>/ (see vdx.checkpoint; with checksums.json), vdx.lock, wandb/ when
`config.wandb` and wandb is installed.

Exit status: 0 finished; 2 invalid command line / config / workdir (nothing trained);
3 finished, but at least one seed diverged; 4 the disk filled up or became unwritable mid-run
(one line: what is saved, how to resume); 130 interrupted (resume with the same command).

Compilation dominates short runs; set JAX_COMPILATION_CACHE_DIR=<dir> to keep compiled programs
between runs.
"""

from __future__ import annotations

import ast
import copy
import datetime
import inspect
import os
import re
import sys
import types

import ml_collections

from vdx import checks
from vdx import config as config_lib
from vdx import logging as log_lib
from vdx import loop, sharding

FREE_FORM = ("sweep", "env_kwargs")  # config mappings that accept new keys on the command line
USAGE = __doc__


CONFIG_ACCEPTED = ("accepted: a python file whose get_config(arg=None) returns a vdx config "
                   "(vdx.config.base_config() with changes), e.g. experiments/pointmass_uvd.py")


def _where(error: BaseException, path: str) -> str:
    """' (FILE:LINE)' of the innermost traceback frame inside `path`, or ''."""
    tb, line = error.__traceback__, None
    while tb is not None:
        if os.path.abspath(tb.tb_frame.f_code.co_filename) == os.path.abspath(path):
            line = tb.tb_lineno
        tb = tb.tb_next
    return f" ({path}:{line})" if line else ""


def experiment_dirs() -> list[str]:
    """Where config names are looked up: ./experiments, then the repository's experiments/."""
    here = os.path.abspath("experiments")
    repo = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
    return [d for d in dict.fromkeys([here, repo]) if os.path.isdir(d)]


def experiment_names() -> list[str]:
    """The config names `--config NAME[:ARG]` accepts (python files of experiment_dirs())."""
    names = set()
    for d in experiment_dirs():
        names.update(n[:-3] for n in os.listdir(d) if n.endswith(".py") and not n.startswith("_"))
    return sorted(names)


def resolve_config_path(spec: str) -> str:
    """The file of `--config FILE[:ARG]` or `--config NAME[:ARG]` (experiments/NAME.py);
    RunError naming the nearest config names otherwise."""
    path = spec.partition(":")[0]
    if os.path.isfile(path):
        return path
    name = os.path.splitext(os.path.basename(path))[0]
    if os.sep not in path and not path.endswith(".py"):
        for d in experiment_dirs():
            candidate = os.path.join(d, name + ".py")
            if os.path.isfile(candidate):
                return os.path.relpath(candidate) if candidate.startswith(os.getcwd()) else candidate
    hint = config_lib.nearest(name, experiment_names())
    raise checks.RunError(f"--config={spec!r}: no such config file {path!r} (nor experiment "
                          f"name {name!r}){hint}; "
                          f"accepted: a config name (python -m vdx.run --list) or "
                          f"{CONFIG_ACCEPTED.removeprefix('accepted: ')}[:smoke]")


def load_config_file(spec: str) -> ml_collections.ConfigDict:
    """The config of `FILE[:ARG]` (or `NAME[:ARG]`, experiments/NAME.py): `get_config(ARG)` of
    the python file FILE (`get_config()` without ARG). Every way this can fail is one RunError
    line naming the file and the problem: no such file, a syntax error, an exception while
    importing it or in get_config, no get_config, or a result that is not a vdx config (missing
    or unknown fields)."""
    _, _, arg = spec.partition(":")
    path = resolve_config_path(spec)
    try:
        with open(path, encoding="utf-8") as f:
            source = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise checks.RunError(f"--config={spec}: cannot read {path}: {e}") from None
    try:
        code = compile(source, path, "exec")
    except SyntaxError as e:
        raise checks.RunError(f"--config={spec}: {path}:{e.lineno}: SyntaxError: {e.msg}; "
                              f"{CONFIG_ACCEPTED}") from None
    module = types.ModuleType("_vdx_config_file")
    module.__file__ = os.path.abspath(path)
    try:
        exec(code, module.__dict__)  # noqa: S102 - the user's own config file
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise checks.RunError(f"--config={spec}: importing {path} raised {type(e).__name__}: "
                              f"{_first_line(e)}{_where(e, path)}") from None
    get_config = module.__dict__.get("get_config")
    if not callable(get_config):
        raise checks.RunError(f"--config={spec}: {path} defines no get_config(); "
                              f"{CONFIG_ACCEPTED}")
    try:
        if arg:
            config = get_config(arg)
        else:
            try:
                inspect.signature(get_config).bind()
                config = get_config()
            except TypeError:
                config = get_config(None)
    except config_lib.ConfigError as e:
        raise checks.RunError(f"--config={spec}: {_first_line(e)}") from None
    except Exception as e:  # noqa: BLE001
        call = f"get_config({arg!r})" if arg else "get_config()"
        raise checks.RunError(f"--config={spec}: {call} raised {type(e).__name__}: "
                              f"{_first_line(e)}{_where(e, path)}") from None
    if not isinstance(config, ml_collections.ConfigDict):
        raise checks.RunError(f"--config={spec}: get_config returned a {type(config).__name__}, "
                              f"not an ml_collections.ConfigDict; {CONFIG_ACCEPTED}")
    _check_schema(config, spec)
    return config


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _check_schema(config: ml_collections.ConfigDict, spec: str) -> None:
    """RunError unless `config` has exactly vdx's fields (the free-form mappings aside)."""
    base = config_lib.base_config()
    missing, unknown = [], []

    def walk(ours, theirs, prefix):
        for k in ours.keys():
            if k not in theirs:
                missing.append(prefix + k)
            elif (isinstance(ours[k], ml_collections.ConfigDict) and k not in FREE_FORM
                  and isinstance(theirs[k], ml_collections.ConfigDict)):
                walk(ours[k], theirs[k], prefix + k + ".")
        for k in theirs.keys():
            if k not in ours:
                unknown.append(prefix + k)

    walk(base, config, "")
    if not missing and not unknown:
        return
    if len(missing) > len(base) // 2:  # most of vdx's fields are absent: another project's
        shown = ", ".join(sorted(config.keys())[:6])
        raise checks.RunError(f"--config={spec}: get_config returned a config that is not a vdx "
                              f"config (its fields: {shown}; it lacks {', '.join(missing[:3])} and "
                              f"{len(missing) - 3} more); {CONFIG_ACCEPTED}")
    if unknown:
        valid = [p for p, _ in config_lib._leaves(base)] + list(base.keys())
        raise checks.RunError(f"--config={spec}: config.{unknown[0]} is not a vdx config field"
                              f"{config_lib.nearest(unknown[0], valid)}; accepted: the fields "
                              f"of vdx.config.base_config()")
    raise checks.RunError(f"--config={spec}: the config lacks config.{', config.'.join(missing[:4])}"
                          f"{' and more' if len(missing) > 4 else ''}; accepted: a config built "
                          f"from vdx.config.base_config()")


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


LATEST = "latest"


def runs_root(name: str) -> str:
    return os.path.join("runs", name)


def latest_run(name: str) -> str | None:
    """The newest run directory of config `name` (runs/<name>/<timestamp> holding a config.json),
    or None."""
    root = runs_root(name)
    if not os.path.isdir(root):
        return None
    runs = [os.path.join(root, d) for d in os.listdir(root)
            if os.path.isfile(os.path.join(root, d, log_lib.CONFIG_FILE))]
    return max(runs, key=lambda d: (os.path.basename(d) if _STAMP.match(os.path.basename(d))
                                    else "", os.path.getmtime(d)), default=None)


_STAMP = re.compile(r"^\d{8}-\d{6}(-\d+)?$")


def overrides(base: ml_collections.ConfigDict, config: ml_collections.ConfigDict) -> dict:
    """field -> value of every field of `config` that differs from `base` (the config file's)."""
    return log_lib.config_overrides(base, config)


def parse_args(argv: list[str]) -> tuple[ml_collections.ConfigDict, str, str]:
    """(config, workdir, config source) from the command line (without the program name).
    `--workdir latest` (or `--resume`) is the newest runs/<config name>/<timestamp> directory."""
    config, workdir, source, _ = parse(argv)
    return config, workdir, source


def parse(argv: list[str]):
    """(config, workdir, config source, overrides of the config file's values)."""
    from absl import flags
    from ml_collections import config_flags

    argv = list(argv)
    free_form, rest, i = [], [], 0
    config_spec, workdir_arg, resume = None, None, False
    while i < len(argv):
        a = argv[i]
        m = _FREE_FORM_RE.match(a)
        if a == "--resume":
            resume, i = True, i + 1
            continue
        if m:
            value = m.group(3)
            if value is None:
                if i + 1 >= len(argv):
                    raise checks.RunError(f"{a} needs a value")
                value, i = argv[i + 1], i + 1
            free_form.append((m.group(1), m.group(2), value))
        elif a == "--config":
            if i + 1 >= len(argv):
                raise checks.RunError("--config needs a value: a config file FILE[:ARG]")
            config_spec, i = argv[i + 1], i + 1
        elif a.startswith("--config="):
            config_spec = a[len("--config="):]
        else:
            if a == "--workdir" and i + 1 < len(argv):
                workdir_arg = argv[i + 1]
            elif a.startswith("--workdir="):
                workdir_arg = a[len("--workdir="):]
            rest.append(a)
        i += 1

    if resume or workdir_arg == LATEST:
        if config_spec is None:
            raise checks.RunError(f"{'--resume' if resume else '--workdir latest'} needs --config "
                                  f"NAME[:ARG] (it resumes the newest run of that config); or "
                                  f"--workdir DIR of the run")
        if resume and workdir_arg not in (None, LATEST):
            raise checks.RunError(f"--resume and --workdir {workdir_arg} both name the run; "
                                  f"accepted: one of them")
    if config_spec is not None:
        config = load_config_file(config_spec)
        source = config_spec
    elif workdir_arg and os.path.isfile(os.path.join(workdir_arg, log_lib.CONFIG_FILE)):
        source = os.path.join(workdir_arg, log_lib.CONFIG_FILE)
        try:
            config = log_lib.read_run_config(workdir_arg)
        except (OSError, ValueError) as e:
            raise checks.RunError(f"{source} cannot be read ({_first_line(e)}); pass --config "
                                  f"FILE[:ARG] of the run") from None
    else:
        raise checks.RunError("--config is required (a config file FILE[:ARG]), unless --workdir "
                              "names a run directory to resume")
    base = copy.deepcopy(config)  # before the overrides: explains their errors

    fv = flags.FlagValues()
    flags.DEFINE_string("workdir", None, "run directory (resumes if it holds a checkpoint)",
                        flag_values=fv)
    try:
        # defines one flag per `--config.<field>` override (unknown fields fail here)
        config_flags.DEFINE_config_dict("config", config, "the experiment config",
                                        flag_values=fv, lock_config=True,
                                        sys_argv=["vdx.run"] + rest)
        positional = fv(["vdx.run"] + rest)
    except flags.UnrecognizedFlagError as e:
        raise checks.RunError(str(e).splitlines()[0].replace("Did you mean", "did you mean")) from None
    except flags.IllegalFlagValueError as e:
        raise checks.RunError(_explain_bad_value(str(e), base)) from None
    except (AttributeError, KeyError) as e:
        raise checks.RunError(_explain_unknown(e, rest, base)) from None
    except flags.Error as e:
        raise checks.RunError(str(e).splitlines()[0]) from None
    if len(positional) > 1:
        raise checks.RunError(f"unexpected argument(s) {' '.join(positional[1:])}; see --help")

    workdir = fv.workdir
    config = fv.config
    for group, name, raw in free_form:
        _set_free_form(config, group, name, raw)
    stem = os.path.splitext(os.path.basename(source.partition(":")[0]))[0]
    name = config.get("name") or stem
    if resume or workdir == LATEST:
        workdir = latest_run(name)
        if workdir is None:
            raise checks.RunError(f"--{'resume' if resume else 'workdir latest'}: no run of config "
                                  f"{name!r} under {runs_root(name)}/ to resume; accepted: a "
                                  f"config that has run without --workdir, or --workdir DIR")
    if not workdir:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
        workdir = os.path.join("runs", name, stamp)
        n = 1
        while os.path.exists(workdir):
            workdir = os.path.join("runs", name, f"{stamp}-{n}")
            n += 1
    return config, workdir, source, overrides(base, config)


def _set_free_form(config, group: str, name: str, raw: str) -> None:
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        if group == "sweep":  # e.g. 1e-4,3e-4 or [0.1,nan] (nan/inf: refused by validate)
            try:
                value = [float(v) for v in raw.strip().strip("[]()").split(",") if v.strip()]
            except ValueError:
                value = raw
        else:
            value = raw
    if group == "sweep":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if (not isinstance(value, (list, tuple))
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise checks.RunError(f"config.sweep.{name}={raw!r} is invalid: accepted: a list of numbers, "
                           f"one per seed, e.g. --config.sweep.{name}=[8e-4,1e-3]")
        value = [float(v) for v in value]
    with config.unlocked(), config[group].unlocked():
        config[group][name] = value


def _explain_bad_value(message: str, base) -> str:
    # absl: "flag --config.num_seeds=abc: invalid literal for int() with base 10: 'abc'"
    m = re.match(r"flag --config\.([\w.]+)=(.*?): (.*)", message)
    if not m:
        return message.splitlines()[0]
    field, value, why = m.groups()
    accepted = "a value of the field's type"
    try:
        accepted = f"a value of type {_field_type(base, field)}"
    except Exception:  # noqa: BLE001 - only improves the message
        pass
    return f"config.{field}={value!r} is invalid: accepted: {accepted} ({why.splitlines()[0]})"


def _explain_unknown(error: Exception, rest: list[str], base) -> str:
    paths = [a[len("--config."):].split("=", 1)[0] for a in rest if a.startswith("--config.")]
    for path in paths:
        message = _unknown_field(base, path)
        if message:
            return message
    text = str(error).strip("'\"").replace("\\n", " ").splitlines()
    return f"unknown config field: {text[0] if text else error!r}"


def main(argv: list[str] | None = None, *, progress: bool | None = None) -> int:
    """The command line (without the program name); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "--helpfull") for a in argv):
        return _to_a_pipe(lambda: print(USAGE) or loop.EXIT_OK)
    if "--list" in argv:
        return _to_a_pipe(list_configs)
    dry_run = "--dry-run" in argv
    if "--distributed" in argv:  # before anything starts JAX's backend
        sharding.initialize_distributed()
    argv = [a for a in argv if a not in ("--dry-run", "--distributed")]
    try:
        config, workdir, _, changed = parse(argv)
        return loop.run(config, workdir,
                        progress=sys.stderr.isatty() if progress is None else progress,
                        overrides=changed, dry_run=dry_run, command=argv)
    except checks.RunError as e:
        print(f"vdx.run: error: {e}", file=sys.stderr, flush=True)
        return loop.EXIT_USAGE


def _to_a_pipe(print_all) -> int:
    """`print_all()`'s status; 0 without a traceback when the reader of stdout stops early
    (`python -m vdx.run --list | head -3`): the rest of the text is not wanted."""
    try:
        status = print_all()
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        # stdout is gone; the interpreter's final flush must not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return loop.EXIT_OK


def list_configs() -> int:
    """`--list`: the experiment configs (by name) and the env names."""
    names = experiment_names()
    where = ", ".join(os.path.relpath(d) if d.startswith(os.getcwd()) else d
                      for d in experiment_dirs())
    print(f"experiments ({where}; --config NAME or NAME:smoke):")
    for n in names:
        print(f"  {n}")
    env_names = checks.env_names()
    print("envs (config.env_name):")
    for n in env_names:
        print(f"  {n}")
    return loop.EXIT_OK
