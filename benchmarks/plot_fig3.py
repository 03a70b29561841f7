"""Figure 3 in the paper's form: final evaluation return against the number of demonstrated
states (trajectories x states per trajectory), one line per learner (VDI, GAIL), one panel per
env, mean over seeds with the min-max range, the demonstrations' mean return dashed; and a
markdown table (benchmarks/RESULTS.md style).

    python benchmarks/plot_fig3.py runs/fig3 [--last 3] [--out runs/fig3/fig3.png]
    python benchmarks/plot_fig3.py --finished RUN_DIR   # exit 0 if the run reached its last step

Run directories are `<root>/<task>_<learner>_<T>x<S>` (benchmarks/reproduce_fig3.sh). A seed's
final return is its mean over the last `--last` evaluations; diverged seeds are left out.
The demonstrations' return is eval_return / eval_normalized_return (the learners' own ratio to
the selected trajectories' mean return).
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from vdx import logging as log_lib

NAME = re.compile(r"^(?P<task>[a-z]+)_(?P<learner>[a-z]+)_(?P<t>\d+)x(?P<s>\d+)$")


def finished(run_dir: str) -> bool:
    try:
        config = log_lib.read_config(run_dir)
        records = log_lib.read_metrics(run_dir)
    except (OSError, ValueError):
        return False
    return bool(records) and records[-1]["step"] >= config["num_train_steps"]


def final_values(run_dir: str, last: int, metric: str = "eval_return") -> dict:
    records = [r for r in log_lib.read_metrics(run_dir) if metric in r]
    if not records:
        return {}
    tail = records[-last:]
    per_seed = np.array([r.get(f"{metric}/seeds") or [r[metric]] for r in tail], float)
    diverged = np.array(records[-1].get("diverged/seeds") or [0] * per_seed.shape[1]) > 0
    seeds = per_seed.mean(axis=0)[~diverged]
    demo = [r["eval_return"] / r["eval_normalized_return"] for r in tail
            if r.get("eval_normalized_return")]
    return {"seeds": seeds, "demo_return": float(np.mean(demo)) if demo else float("nan"),
            "env_steps": records[-1]["env_steps"], "finished": finished(run_dir),
            "wall_seconds": records[-1].get("wall_seconds", float("nan"))}


def collect(root: str, last: int, metric: str = "eval_return") -> dict:
    table = {}
    for run in sorted(glob.glob(os.path.join(root, "*"))):
        m = NAME.match(os.path.basename(run))
        if not m or not os.path.isfile(os.path.join(run, log_lib.METRICS_FILE)):
            continue
        values = final_values(run, last, metric)
        if values:
            key = (m["task"], m["learner"], int(m["t"]), int(m["s"]))
            table[key] = values
    return table


def markdown(table: dict, metric: str = "eval_return") -> str:
    header = (f"| env | learner | demonstrated states (T x S) | {metric}, mean over seeds "
              f"(min - max) | / demonstrations' return | seeds | env steps | finished |")
    lines = [header, "|---|---|---|---|---|---|---|---|"]
    for (task, learner, t, s), v in sorted(table.items(), key=lambda kv: (kv[0][0], kv[0][1],
                                                                        kv[0][2] * kv[0][3])):
        x = v["seeds"]
        ratio = (np.mean(x) / v["demo_return"]
                 if metric == "eval_return" and np.isfinite(v["demo_return"]) else float("nan"))
        lines.append(f"| {task} | {learner} | {t * s} ({t}x{s}) | {np.mean(x):.4g} "
                     f"({np.min(x):.4g} - {np.max(x):.4g}) | {ratio:.2f} | {len(x)} | "
                     f"{v['env_steps']:.3g} | {'yes' if v['finished'] else 'no'} |")
    return "\n".join(lines)


def plot(table: dict, out: str, metric: str = "eval_return") -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({k[0] for k in table})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        demo = []
        for i, learner in enumerate(sorted({k[1] for k in table if k[0] == task})):
            cells = sorted(((t * s, t, s, v) for (tk, ln, t, s), v in table.items()
                            if tk == task and ln == learner), key=lambda c: c[0])
            xs = np.array([c[0] for c in cells], float)
            mean = np.array([np.mean(c[3]["seeds"]) for c in cells])
            low = np.array([np.min(c[3]["seeds"]) for c in cells])
            high = np.array([np.max(c[3]["seeds"]) for c in cells])
            colour = f"C{i}"
            ax.plot(xs, mean, "o-", color=colour, label=learner.upper())
            ax.fill_between(xs, low, high, color=colour, alpha=0.2)
            for x, (_, t, s, _) in zip(xs, cells):
                ax.annotate(f"{t}x{s}", (x, high[list(xs).index(x)]), fontsize=7,
                            textcoords="offset points", xytext=(0, 4), ha="center")
            demo += [c[3]["demo_return"] for c in cells if np.isfinite(c[3]["demo_return"])]
        if demo and metric == "eval_return":
            ax.axhline(np.mean(demo), color="k", ls="--", lw=1, label="demonstrations")
        ax.set_xscale("log")
        ax.set_xlabel("demonstrated states (trajectories x states per trajectory)")
        ax.set_ylabel("evaluation return" if metric == "eval_return" else metric)
        ticks = sorted({t * s for (tk, _, t, s) in table if tk == task})
        ax.set_xticks(ticks, [str(x) for x in ticks])
        ax.minorticks_off()
        ax.set_title({"halfcheetah": "HalfCheetah-NonExploitable",
                      "humanoid": "Humanoid-NonExploitable"}.get(task, task))
        ax.legend()
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=120)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", nargs="?", help="the directory of the Figure 3 runs")
    p.add_argument("--last", type=int, default=3, help="evaluations averaged per seed")
    p.add_argument("--out", default=None, help="image (default ROOT/fig3.png)")
    p.add_argument("--metric", default="eval_return",
                   help="plotted metric (default eval_return; e.g. eval_demo_distance)")
    p.add_argument("--finished", metavar="RUN_DIR", help="exit 0 if RUN_DIR finished, else 1")
    args = p.parse_args(argv)
    if args.finished:
        return 0 if finished(args.finished) else 1
    if not args.root:
        p.error("ROOT is required")
    table = collect(args.root, args.last, args.metric)
    if not table:
        print(f"plot_fig3: no runs with evaluations under {args.root}", file=sys.stderr)
        return 2
    text = markdown(table, args.metric)
    with open(os.path.join(args.root, "fig3.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    print(plot(table, args.out or os.path.join(args.root, "fig3.png"), args.metric))
    return 0


if __name__ == "__main__":
    sys.exit(main())
