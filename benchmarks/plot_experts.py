"""Training curves of the experts (issue 22): evaluation return against env steps (per env step
of one seed) and against wall-clock, per seed of a vdx run (its metrics.jsonl) and for a brax
PPO run (its brax_ppo.json), with each task's target; prints a markdown table of the final
return, the best, and the env steps and wall-clock at which each seed first reached its target.

    python benchmarks/plot_experts.py --run "HalfCheetah TD3=PATH/metrics.jsonl:6000" \
        --run "Humanoid PPO=PATH/brax_ppo.json:5000" --out benchmarks/results/experts.png
"""
from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def curves(path: str) -> list[tuple[list[float], list[float], list[float]]]:
    """[(env_steps, wall_seconds, returns)] per seed (one for a brax PPO run)."""
    if path.endswith(".json"):
        ev = json.load(open(path))["evaluations"]
        return [([e["env_steps"] for e in ev], [e["wall_seconds"] for e in ev],
                 [e["episode_reward"] for e in ev])]
    rows = [json.loads(line) for line in open(path)]
    rows = [r for r in rows if "eval_return/seeds" in r]
    n = len(rows[0]["eval_return/seeds"])
    # env_steps in metrics.jsonl count one seed's env steps (all envs of that seed)
    return [([r["env_steps"] for r in rows], [r["wall_seconds"] for r in rows],
             [r["eval_return/seeds"][i] for r in rows]) for i in range(n)]


def first_reach(steps, secs, returns, target):
    for s, t, r in zip(steps, secs, returns):
        if r is not None and r >= target:
            return s, t
    return None, None


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--run", action="append", required=True, metavar="LABEL=PATH:TARGET")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    print("| run | seed | final return | best | env steps | reached target at (env steps, s) |")
    print("|---|---|---|---|---|---|")
    for spec in args.run:
        label, rest = spec.split("=", 1)
        path, target = rest.rsplit(":", 1)
        target = float(target)
        for i, (steps, secs, returns) in enumerate(curves(path)):
            name = f"{label} seed {i}" if not path.endswith(".json") else label
            line, = ax1.plot(steps, returns, label=name)
            ax2.plot(secs, returns, color=line.get_color())
            s, t = first_reach(steps, secs, returns, target)
            reached = f"{s:,}, {t:.0f}" if s is not None else "not yet"
            valid = [r for r in returns if r is not None]
            print(f"| {label} | {i} | {returns[-1]:.0f} | {max(valid):.0f} | {steps[-1]:,} | "
                  f"{reached} |")
        for ax in (ax1, ax2):
            ax.axhline(target, color="gray", lw=0.8, ls="--")
    ax1.set_xlabel("env steps (one seed)")
    ax2.set_xlabel("wall-clock seconds (compile included)")
    ax1.set_ylabel("evaluation return (deterministic policy)")
    ax1.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
