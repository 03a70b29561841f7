"""Console output of a run: info lines (stdout), warnings (stderr), a progress bar, and the text
of an evaluation line."""

from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    """argparse for the command-line tools (vdx.demos, vdx.render, vdx.plot, vdx.brax_ppo): a
    usage error is one line on stderr, `<tool>: error: <message>`, and exit status 2 (the
    runner's EXIT_USAGE), instead of the usage text and the message; `-h` prints the full help.
    `<tool>` is the prog without its `python -m ` (a subcommand's parser inherits the class)."""

    def error(self, message):
        tool = self.prog.removeprefix("python -m ").split()[0]
        self.exit(2, f"{tool}: error: {' '.join(message.split())}\n")


class Console:
    """Info lines (stdout) and warnings (stderr) that do not break the progress bar."""

    def __init__(self, progress: bool = True, quiet: bool = False):
        """`quiet`: prints nothing (the processes other than 0 of a multi-process run)."""
        self.progress = progress and not quiet
        self.quiet = quiet
        self.bar = None

    def info(self, message: str) -> None:
        if not self.quiet:
            self._write(message, sys.stdout)

    def warn(self, message: str) -> None:
        if not self.quiet:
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


def headline_metrics(rec: dict) -> tuple[str, ...]:
    """The metrics that say what a run learned (its summary, progress bar, grid lines and
    `vdx.plot`'s default, the first of them a record has): for an imitation run (one that logs
    `eval_demo_distance`) the return over the demonstrations' return (`eval_normalized_return`,
    where the env has a reward and the demonstrations' return is positive), else `eval_demo_distance` (imitation has no training reward);
    for the others the success rates and the return."""
    if "eval_demo_distance" in rec:
        if rec.get("eval_normalized_return") is not None:
            return ("eval_normalized_return",)
        return ("eval_demo_distance",)
    return ("eval_success_any", "eval_success_final", "eval_return")


def headline(rec: dict) -> str:
    parts = []
    for name in headline_metrics(rec):
        if rec.get(name) is not None:
            parts.append(f"{name[5:]}={rec[name]:.3g}")
    return " ".join(parts)


def group_lines(rec: dict, groups, prefix: str = "  setting ") -> list[str]:
    """One line per grid setting (`vdx.logging.sweep_groups`): its seeds' mean of each headline
    metric (diverged seeds left out); [] without a grid."""
    if not groups or not rec:
        return []
    diverged = rec.get("diverged/seeds") or []
    out = []
    for label, seeds in groups:
        parts = []
        for name in (*headline_metrics(rec), "eval_exact_success"):
            values = rec.get(f"{name}/seeds")
            if not values:
                continue
            kept = [values[i] for i in seeds if i < len(values) and values[i] is not None
                    and not (i < len(diverged) and diverged[i])]
            parts.append(f"{name[5:]}={sum(kept) / len(kept):.3g}" if kept else f"{name[5:]}=null")
        n = len(seeds)
        out.append(f"{prefix}{label} ({n} seed{'s' if n != 1 else ''}): {' '.join(parts)}")
    return out


# shown on every step line where a learner reports them (vdx/agents/td3.py: a tanh critic head's
# saturated fraction and Q's batch max, the collapse of issue 23)
CRITIC_DIAGNOSTICS = ("critic_saturation", "q_max")


def eval_line(rec: dict, eta: float | None = None, groups=None) -> str:
    """The console line of an evaluation record: step, env steps, the evaluation metrics, losses
    and critic diagnostics (means over the seeds), steps/s and the ETA. With grid settings
    (`groups`) no metric is averaged across settings: the line says they follow, one line each
    (`group_lines`)."""
    shown = [f"step {rec['step']}", f"env_steps {rec['env_steps']}"]
    if groups:
        evals = [f"{len(groups)} grid settings, per setting below"]
        train = []
    else:
        evals = [f"{k} {fmt(v)}" for k, v in rec.items() if k.startswith("eval_") and "/" not in k]
        train = [f"{k} {fmt(rec[k])}" for k in sorted(rec)
                 if (k.endswith("_loss") or k.endswith("_nll") or k in CRITIC_DIAGNOSTICS)
                 and "/" not in k and rec[k] is not None]
    line = " | ".join(shown + [" ".join(evals)] + ([" ".join(train)] if train else []))
    if rec.get("steps_per_second"):
        line += f" | {rec['steps_per_second']:.1f} steps/s"
    if eta is not None:
        line += f" | ETA {fmt_duration(eta)}"
    return line


def fmt_duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def fmt(v) -> str:
    return "null" if v is None else f"{v:.4g}"
