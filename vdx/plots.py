"""Learning curves from run directories, in the style of the paper's Figures 2 and 3.

One line per run: the mean over its non-diverged seeds of a metric (default: the success rate at
any step of the episode, the authors' count) against environment steps, with the min-max range
over those seeds shaded. The data is `metrics.jsonl` of each run (see vdx.logging).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from vdx import logging as log_lib

DEFAULT_METRICS = ("eval_success_any", "eval_return")
LABELS = {"eval_success_any": "success rate (goal reached at any step)",
          "eval_success_final": "success rate (goal reached at the final step)",
          "eval_return": "evaluation return"}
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


class PlotError(ValueError):
    """A run directory or metric that cannot be plotted (message says why)."""


def run_label(run_dir: str) -> str:
    try:
        name = log_lib.read_config(run_dir).get("name")
    except (OSError, ValueError):
        name = None
    return name or os.path.basename(os.path.normpath(run_dir))


def load_curve(run_dir: str, metric: str | None = None, label: str | None = None) -> Curve:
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
    metric = metric or next((m for m in DEFAULT_METRICS if any(m in r for r in records)), None)
    if metric is None or not any(metric in r for r in records):
        names = sorted({k for r in records for k in r if "/" not in k})
        raise PlotError(f"metric {metric!r} is not in {path}; accepted: {', '.join(names)}")
    xs, means, lows, highs, seeds = [], [], [], [], 0
    for r in records:
        if metric not in r:
            continue
        per_seed = r.get(f"{metric}/seeds") or [r[metric]]
        diverged = r.get("diverged/seeds") or [0] * len(per_seed)
        values = np.array([v for v, d in zip(per_seed, diverged) if v is not None and not d],
                          np.float64)
        seeds = max(seeds, len(per_seed))
        xs.append(r["env_steps"])
        if values.size:
            means.append(values.mean())
            lows.append(values.min())
            highs.append(values.max())
        else:
            means.append(np.nan)
            lows.append(np.nan)
            highs.append(np.nan)
    diverged = int(sum(records[-1].get("diverged/seeds") or []))
    return Curve(label or run_label(run_dir), np.asarray(xs, np.float64), np.asarray(means),
                 np.asarray(lows), np.asarray(highs), seeds, diverged)


def plot_curves(curves: list[Curve], metric: str, out: str, title: str | None = None) -> str:
    """Writes the figure to `out` (format from the suffix, PNG by default); returns `out`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=150)
    for i, c in enumerate(curves):
        colour = COLOURS[i % len(COLOURS)]
        ax.fill_between(c.env_steps, c.low, c.high, color=colour, alpha=0.2, linewidth=0)
        seeds = f"{c.num_seeds} seed{'s' if c.num_seeds != 1 else ''}"
        if c.diverged:
            seeds += f", {c.diverged} diverged"
        ax.plot(c.env_steps, c.mean, color=colour, linewidth=1.8, label=f"{c.label} ({seeds})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel(LABELS.get(metric, metric))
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
    ax.legend(frameon=False, fontsize="small", loc="best")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_runs(run_dirs: list[str], out: str | None = None, metric: str | None = None,
              labels: list[str] | None = None, title: str | None = None) -> str:
    if labels is not None and len(labels) != len(run_dirs):
        raise PlotError(f"--labels has {len(labels)} names for {len(run_dirs)} run(s)")
    first = load_curve(run_dirs[0], metric, labels[0] if labels else None)
    metric = metric or next(m for m in DEFAULT_METRICS
                            if any(m in r for r in log_lib.read_metrics(run_dirs[0])))
    curves = [first] + [load_curve(d, metric, labels[i + 1] if labels else None)
                        for i, d in enumerate(run_dirs[1:])]
    seen: dict[str, int] = {}
    for c in curves:  # make duplicate labels distinguishable
        seen[c.label] = seen.get(c.label, 0) + 1
        if seen[c.label] > 1:
            c.label = f"{c.label} #{seen[c.label]}"
    if out is None:
        out = (os.path.join(run_dirs[0], f"{metric}.png") if len(run_dirs) == 1
               else f"{metric}.png")
    return plot_curves(curves, metric, out, title)
