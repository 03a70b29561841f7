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
import sys

import ml_collections

from vdx import checks
from vdx import config as config_lib
from vdx import logging as log_lib
from vdx import loop

FREE_FORM = ("sweep", "env_kwargs")  # config mappings that accept new keys on the command line
USAGE = __doc__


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
                    raise checks.RunError(f"{a} needs a value")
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
            raise checks.RunError(f"--config={config_spec!r}: no such config file {path!r}; accepted: "
                           f"a python file with get_config(arg), e.g. experiments/<name>.py:smoke")
    saved_argv = sys.argv
    # config_flags also scans sys.argv for `--config.<field>` overrides: show it only `rest`.
    sys.argv = ["vdx.run"] + rest
    try:
        positional = fv(["vdx.run"] + rest)
    except flags.UnrecognizedFlagError as e:
        raise checks.RunError(str(e).splitlines()[0].replace("Did you mean", "did you mean")) from None
    except flags.IllegalFlagValueError as e:
        raise checks.RunError(_explain_bad_value(str(e), config_spec)) from None
    except (AttributeError, KeyError) as e:
        raise checks.RunError(_explain_unknown(e, rest, config_spec)) from None
    except flags.Error as e:
        raise checks.RunError(str(e).splitlines()[0]) from None
    finally:
        sys.argv = saved_argv
    if len(positional) > 1:
        raise checks.RunError(f"unexpected argument(s) {' '.join(positional[1:])}; see --help")

    workdir = fv.workdir
    if fv.config is None:
        if workdir and os.path.isfile(os.path.join(workdir, log_lib.CONFIG_FILE)):
            config = log_lib.read_config(workdir)
            config.lock()
            source = os.path.join(workdir, log_lib.CONFIG_FILE)
        else:
            raise checks.RunError("--config is required (a config file FILE[:ARG]), unless --workdir "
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
            raise checks.RunError(f"config.sweep.{name}={raw!r} is invalid: accepted: a list of numbers, "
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


def main(argv: list[str] | None = None, *, progress: bool | None = None) -> int:
    """The command line (without the program name); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "--helpfull") for a in argv):
        print(USAGE)
        return loop.EXIT_OK
    try:
        config, workdir, _ = parse_args(argv)
        return loop.run(config, workdir,
                        progress=sys.stderr.isatty() if progress is None else progress)
    except checks.RunError as e:
        print(f"vdx.run: error: {e}", file=sys.stderr, flush=True)
        return loop.EXIT_USAGE
