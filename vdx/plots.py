"""Learning curves from run directories, in the style of the paper's Figures 2 and 3.

One line per run: the mean over its non-diverged seeds of a metric (default: the first of
`vdx.console.headline_metrics` the run logs: the success rate at any step of the episode, the
authors' count, else the return; for imitation the return over the demonstrations' return, else
the distance to the demonstrated states) against environment steps, with the min-max range
over those seeds shaded; a run of a grid sweep (`config.sweep`) is one line per setting, never a
band over settings. The data is `metrics.jsonl` of each run (see vdx.logging).

Labels: `--labels`, else the config name; where names repeat, the config fields in which the runs
differ (e.g. "critic_lr=0.001"), else the workdir name. The legend sits below the axes. Where an
env defines reference values of the plotted metric (the cliff walk's `eval_exact_optimum` and
`eval_exact_cliff_path` for `eval_exact_success`), they are dashed horizontal lines.
"""

from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass

import numpy as np

from vdx import console
from vdx import logging as log_lib
from vdx.checkpoint import config_to_dict

LABELS = {"eval_success_any": "success rate (goal reached at any step)",
          "eval_success_final": "success rate (goal reached at the final step)",
          "eval_return": "evaluation return",
          "eval_normalized_return": "return / the demonstrations' return",
          "eval_demo_distance": "distance to the demonstrated states",
          "eval_exact_success": "success probability of the greedy policy (exact)",
          "eval_cliff_path_moves": "fraction of moves along the cliff",
          "critic_loss": "critic loss", "actor_loss": "actor loss",
          "density_nll": "density negative log-likelihood",
          "steps_per_second": "train steps per second", "wall_seconds": "wall-clock seconds"}
LEGEND_WIDTH = 60  # characters per legend line (small font): the width of the 5-inch figure
# metric -> {record field holding a reference value: its label}
REFERENCES = {"eval_exact_success": {"eval_exact_optimum": "optimal policy",
                                     "eval_exact_cliff_path": "path along the cliff"}}


def metric_label(metric: str) -> str:
    """The axis label of `metric`: LABELS, else its name in words ("eval_x_y" -> "x y")."""
    if metric in LABELS:
        return LABELS[metric]
    words = metric[len("eval_"):] if metric.startswith("eval_") else metric
    return ("evaluation " if metric.startswith("eval_") else "") + words.replace("_", " ")


# The paper's palette is matplotlib's default cycle; keep it, readable in print.
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")


@dataclass
class Curve:
    label: str
    env_steps: np.ndarray  # (T,)
    mean: np.ndarray  # (T,) NaN where no seed has a value
    low: np.ndarray  # (T,) min over seeds
    high: np.ndarray  # (T,) max over seeds
    num_seeds: int
    diverged: int = 0  # seeds diverged by the last evaluation (left out of mean and range)
    references: dict | None = None  # label -> value (horizontal lines)
    setting: str = ""  # the grid setting of these seeds ("" = the whole run)


class PlotError(ValueError):
    """A run directory or metric that cannot be plotted (message says why)."""


def run_label(run_dir: str) -> str:
    try:
        name = log_lib.read_config(run_dir).get("name")
    except (OSError, ValueError):
        name = None
    return name or os.path.basename(os.path.normpath(run_dir))


def _records(run_dir: str, metric: str | None):
    path = os.path.join(run_dir, log_lib.METRICS_FILE)
    if not os.path.isfile(path):
        inner = sorted(os.path.relpath(os.path.dirname(os.path.join(root, f)), run_dir)
                       for root, _, files in os.walk(run_dir) for f in files
                       if f == log_lib.METRICS_FILE)
        hint = f"; runs inside it: {', '.join(inner[:5])}" if inner else ""
        raise PlotError(f"{run_dir} has no {log_lib.METRICS_FILE}{hint}")
    records = log_lib.read_metrics(path)
    if not records:
        raise PlotError(f"{path} is empty (no evaluation yet)")
    metric = metric or next((m for m in console.headline_metrics(records[-1])
                             if any(m in r for r in records)), None)
    if metric is None or not any(metric in r for r in records):
        import difflib
        names = sorted({k for r in records for k in r if "/" not in k})
        close = difflib.get_close_matches(metric or "", names, n=3, cutoff=0.5)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise PlotError(f"--metric {metric!r} is not in {path}{hint}; accepted: {', '.join(names)}")
    return records, metric


def load_curves(run_dir: str, metric: str | None = None, label: str | None = None) -> list[Curve]:
    """The curves of one run: one, or one per grid setting of its config.sweep."""
    records, metric = _records(run_dir, metric)
    try:
        groups = log_lib.sweep_groups(log_lib.read_config(run_dir))
    except (OSError, ValueError):
        groups = []
    label = label or run_label(run_dir)
    if not groups:
        return [_curve(records, metric, label, None)]
    return [_curve(records, metric, label, seeds, setting) for setting, seeds in groups]


def load_curve(run_dir: str, metric: str | None = None, label: str | None = None) -> Curve:
    """The curve over all seeds of a run (see load_curves for a grid)."""
    records, metric = _records(run_dir, metric)
    return _curve(records, metric, label or run_label(run_dir), None)


def _curve(records, metric, label, seeds, setting="") -> Curve:
    xs, means, lows, highs, count = [], [], [], [], 0
    for r in records:
        if metric not in r:
            continue
        per_seed = r.get(f"{metric}/seeds") or [r[metric]]
        diverged = r.get("diverged/seeds") or [0] * len(per_seed)
        chosen = range(len(per_seed)) if seeds is None else [i for i in seeds if i < len(per_seed)]
        values = np.array([per_seed[i] for i in chosen
                           if per_seed[i] is not None and not (i < len(diverged) and diverged[i])],
                          np.float64)
        count = max(count, len(chosen))
        xs.append(r["env_steps"])
        if values.size:
            means.append(values.mean())
            lows.append(values.min())
            highs.append(values.max())
        else:
            means.append(np.nan)
            lows.append(np.nan)
            highs.append(np.nan)
    last = records[-1].get("diverged/seeds") or []
    diverged = int(sum(d for i, d in enumerate(last) if seeds is None or i in seeds))
    references = {name: records[-1][field] for field, name in REFERENCES.get(metric, {}).items()
                  if isinstance(records[-1].get(field), (int, float))}
    return Curve(label, np.asarray(xs, np.float64), np.asarray(means), np.asarray(lows),
                 np.asarray(highs), count, diverged, references or None, setting)


def plot_curves(curves: list[Curve], metric: str, out: str, title: str | None = None) -> str:
    """Writes the figure to `out` (format from the suffix, PNG by default); returns `out`."""
    import matplotlib.pyplot as plt
    fig = figure(curves, metric, title)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out


def figure(curves: list[Curve], metric: str, title: str | None = None):
    """The matplotlib figure of `curves` (one axes; the legend below it)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=150)
    for i, c in enumerate(curves):
        colour = COLOURS[i % len(COLOURS)]
        if c.num_seeds > 1:
            ax.fill_between(c.env_steps, c.low, c.high, color=colour, alpha=0.2, linewidth=0)
        seeds = f"{c.num_seeds} seed{'s' if c.num_seeds != 1 else ''}"
        if c.diverged:
            seeds += f", {c.diverged} diverged"
        name = f"{c.label}, {c.setting}" if c.setting else c.label
        ax.plot(c.env_steps, c.mean, color=colour, linewidth=1.8,
                label=textwrap.fill(f"{name} ({seeds})", LEGEND_WIDTH))
    references = {}
    for c in curves:
        references.update(c.references or {})
    for j, (name, value) in enumerate(sorted(references.items(), key=lambda kv: -kv[1])):
        ax.axhline(value, color="0.35", linestyle=("--", ":", "-.")[j % 3], linewidth=1.0,
                   label=f"{name} ({value:.3f})", zorder=1)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(metric_label(metric))
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    if metric.startswith("eval_success") or metric.endswith("success"):
        ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(left=0)
    ax.grid(True, color="0.9", linewidth=0.8)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    if title:
        ax.set_title(title)
    handles, labels = ax.get_legend_handles_labels()
    # below the axes, never over the curves; two columns only where short labels fit the width
    short = all(len(line) <= LEGEND_WIDTH // 2 for text in labels for line in text.split("\n"))
    ax.legend(frameon=False, fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.18),
              ncol=1 if len(handles) > 4 or not short else min(len(handles), 2))
    return fig


def _differences(run_dirs: list[str]) -> list[str]:
    """Per run: the config fields whose values differ between the runs ("" where unknown)."""
    flats = []
    for d in run_dirs:
        try:
            flats.append(log_lib._flat(config_to_dict(log_lib.read_config(d))))
        except (OSError, ValueError):
            flats.append(None)
    known = [f for f in flats if f is not None]
    # a grid's sweep values are not told apart here: each of its settings is its own curve
    keys = sorted({k for f in known for k in f if k not in ("name",) + log_lib.TIMING_FIELDS
                   and k.split(".")[0] != "sweep"})
    varying = [k for k in keys if len({repr(f.get(k)) for f in known}) > 1]
    return ["" if f is None else " ".join(f"{k.split('.')[-1]}={_short(f.get(k))}"
                                         for k in varying[:3]) for f in flats]


def _short(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def plot_runs(run_dirs: list[str], out: str | None = None, metric: str | None = None,
              labels: list[str] | None = None, title: str | None = None) -> str:
    if labels is not None and len(labels) != len(run_dirs):
        raise PlotError(f"--labels has {len(labels)} names for {len(run_dirs)} run(s)")
    _, metric = _records(run_dirs[0], metric)
    names = labels or [run_label(d) for d in run_dirs]
    if labels is None and len(set(names)) < len(names):  # repeated names: what tells them apart
        diffs = _differences(run_dirs)
        dirs = [os.path.basename(os.path.normpath(d)) for d in run_dirs]
        names = [f"{n} ({diff})" if diff else (f"{n} ({w})" if w != n else n)
                 for n, diff, w in zip(names, diffs, dirs)]
    curves = [c for d, name in zip(run_dirs, names) for c in load_curves(d, metric, name)]
    seen: dict[str, int] = {}
    for c in curves:  # still equal (the same run twice): numbered
        key = (c.label, c.setting)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > 1:
            c.label = f"{c.label} #{seen[key]}"
    if out is None:
        out = (os.path.join(run_dirs[0], f"{metric}.png") if len(run_dirs) == 1
               else f"{metric}.png")
    return plot_curves(curves, metric, out, title)
