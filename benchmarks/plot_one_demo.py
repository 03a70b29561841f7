"""Imitation from one demonstration (issue 25): per env, the true return as a fraction of the
demonstrations' mean return (`eval_normalized_return`, the env's standard reward, never seen in
training) of every seed against env steps and against wall-clock, one colour per learner; writes
the rows of benchmarks/results/vdi_one_demo.json (each seed's last evaluation) and prints a
markdown table per env (with the fall fraction where the env logs one, Humanoid). RUN_DIR@3,4,5
takes those seeds of a run only (one setting of a grid sweep), each row keeping its seed number.

    python benchmarks/plot_one_demo.py --run "halfcheetah:vdi=RUN_DIR" \
        --run "halfcheetah:bc=RUN_DIR/metrics.jsonl" --out benchmarks/results/vdi_one_demo.png \
        --json benchmarks/results/vdi_one_demo.json
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from vdx import logging as log_lib  # noqa: E402

METRIC = "eval_normalized_return"
FALLS = "eval_fall_fraction"


def seed_curves(run_dir: str, seeds: list[int] | None = None) -> dict:
    """env_steps, wall_seconds and, per seed (all, or those of `seeds`), its number, the return
    fraction and the fall fraction (None where not logged) of every evaluation record of a run
    directory or metrics file."""
    rows = [r for r in log_lib.read_metrics(run_dir) if f"{METRIC}/seeds" in r]
    if not rows:
        raise SystemExit(f"plot_one_demo: error: {run_dir} has no evaluation with {METRIC}")
    n = len(rows[0][f"{METRIC}/seeds"])
    if seeds is not None and not all(0 <= i < n for i in seeds):
        raise SystemExit(f"plot_one_demo: error: --run {run_dir}@{','.join(map(str, seeds))}: "
                         f"the run has seeds 0-{n - 1}")
    seeds = list(range(n)) if seeds is None else seeds
    falls = lambda r, i: (r.get(f"{FALLS}/seeds") or [None] * n)[i]
    return {"env_steps": [r["env_steps"] for r in rows],
            "wall_seconds": [r.get("wall_seconds", float("nan")) for r in rows],
            "seeds": seeds,
            "fraction": [[r[f"{METRIC}/seeds"][i] for r in rows] for i in seeds],
            "falls": [[falls(r, i) for r in rows] for i in seeds]}


def parse_run(spec: str) -> tuple[str, str, str, list[int] | None]:
    """'ENV:LEARNER=RUN_DIR[@SEED,SEED,...]' -> (env, learner, run_dir, seeds or None)."""
    label, sep, path = spec.partition("=")
    env, colon, learner = label.partition(":")
    head, at, tail = path.rpartition("@")
    seeds = None
    if at and re.fullmatch(r"\d+(,\d+)*", tail):
        path, seeds = head, [int(i) for i in tail.split(",")]
    if not (sep and colon and env and learner and path):
        raise SystemExit(f"plot_one_demo: error: --run {spec!r}; accepted: "
                         "ENV:LEARNER=RUN_DIR[@SEED,SEED,...]")
    if not (os.path.isfile(path) or os.path.isfile(os.path.join(path, log_lib.METRICS_FILE))):
        raise SystemExit(f"plot_one_demo: error: --run {spec!r}: neither a metrics file nor a "
                         f"run directory with {log_lib.METRICS_FILE}")
    return env, learner, path, seeds


def rows_of(runs: list[tuple[str, str, dict]]) -> list[dict]:
    """One row per env, learner and seed: its last evaluation."""
    rows = []
    for env, learner, c in runs:
        for seed, fraction, falls in zip(c["seeds"], c["fraction"], c["falls"]):
            row = {"env": env, "learner": learner, "seed": seed, "env_steps": c["env_steps"][-1],
                   "return_fraction": round(float(fraction[-1]), 4)}
            if falls[-1] is not None:
                row["fall_fraction"] = round(float(falls[-1]), 4)
            rows.append(row)
    return rows


def table(rows: list[dict], env: str) -> str:
    mine = [r for r in rows if r["env"] == env]
    falls = any("fall_fraction" in r for r in mine)
    head = "| learner | seed | env steps | return fraction |" + (" fall fraction |" if falls else "")
    lines = [f"{env}:", head, "|---" * (5 if falls else 4) + "|"]
    for r in mine:
        cells = [r["learner"], str(r["seed"]), f"{r['env_steps']:,}", f"{r['return_fraction']:.3f}"]
        if falls:
            cells.append(f"{r['fall_fraction']:.2f}" if "fall_fraction" in r else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(runs: list[tuple[str, str, dict]], out: str) -> None:
    envs = list(dict.fromkeys(env for env, _, _ in runs))
    learners = list(dict.fromkeys(learner for _, learner, _ in runs))
    colours = {learner: f"C{i}" for i, learner in enumerate(learners)}
    fig, axes = plt.subplots(len(envs), 2, figsize=(10, 3.6 * len(envs)), squeeze=False)
    for row, env in zip(axes, envs):
        for env_, learner, c in runs:
            if env_ != env:
                continue
            for k, fraction in enumerate(c["fraction"]):
                label = learner if k == 0 else None
                row[0].plot(c["env_steps"], fraction, colours[learner], alpha=.8, label=label)
                row[1].plot([w / 60 for w in c["wall_seconds"]], fraction, colours[learner],
                            alpha=.8)
        for ax, xlabel in zip(row, ("env steps", "wall-clock (min)")):
            ax.axhline(1.0, color="k", ls="--", lw=.8)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("return / demonstrations' mean")
            ax.set_title(env)
        row[0].ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        row[0].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", action="append", required=True, help="ENV:LEARNER=RUN_DIR (or its metrics.jsonl), @SEED,SEED,... for those seeds only")
    p.add_argument("--out", help="the PNG")
    p.add_argument("--json", help="the rows' file (benchmarks/results/vdi_one_demo.json)")
    args = p.parse_args(argv)
    runs = [(env, learner, seed_curves(path, seeds))
            for env, learner, path, seeds in map(parse_run, args.run)]
    rows = rows_of(runs)
    for env in dict.fromkeys(r["env"] for r in rows):
        print(table(rows, env))
    if args.json:
        with open(args.json, "w") as f:  # one row per line
            f.write('{"rows": [\n' + ",\n".join(json.dumps(r) for r in rows) + "\n]}\n")
    if args.out:
        plot(runs, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
