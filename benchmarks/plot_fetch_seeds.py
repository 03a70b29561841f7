"""Per-seed FetchPush curves of the critic-collapse comparison (issue 23): success at the final
step against env steps per seed, one panel per (learner, variant) run, each seed's line marked
where its critic is collapsed (Q's max at or below -49, or more than half of the tanh heads'
Q values saturated) or over-estimating (TD3's and HER's: the batch's mean Q above 0, above every
return a reward in [-1, 0] allows; UVD's, whose Q is a scaled density and positive: the density
bound active on fewer than 1 in 1,000 of the critic's targets, the bootstrap above almost every
density); prints, per run, how many seeds reach 0.9 at the last evaluation and in
the mean of the last 4; writes the rows of benchmarks/results/fetch_push_seeds.json (the record
nearest below MARK env steps per seed, or the last one where the run is shorter: `env_steps`
says which) and prints a markdown table per run.

A run's PATH may be several metrics files joined by "+": seed sets of one learner and variant
run apart (fetch_push_collapse.sh's SEED and SEEDS), their seeds numbered in that order.

    python benchmarks/plot_fetch_seeds.py --run "her:preset=PATH/metrics.jsonl" \
        --run "her:clip49=PATH/metrics.jsonl" --out benchmarks/results/fetch_push_seeds.png \
        --json benchmarks/results/fetch_push_seeds.json [--mark 1000000]
"""
from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

METRIC = "eval_success_final"
TARGET = 0.9  # issue 23: at least 7 of 8 seeds at >= 0.9 by 1M env steps per seed
WINDOW = 4  # evaluations in the trailing mean (4 x 16k env steps at the collapse runs' cadence)


def reaches(success: float, target: float = TARGET) -> bool:
    """success >= target for a fraction of episodes logged in float32: 45 of 50 episodes is
    0.8999999761581421 in the log, which is 0.9."""
    return success >= target - 1e-6


def trailing_mean(success: list, window: int = WINDOW) -> float:
    """The mean of a seed's last `window` evaluations: one evaluation of 50 episodes has a
    standard error of 0.04 at 0.9 success, so a seed at 0.93 reads below 0.9 about a quarter of
    the time."""
    tail = success[-window:]
    return sum(tail) / len(tail)


def seed_curves(path: str) -> dict:
    """env_steps, success (per seed), q_max, q_mean, critic_saturation and bound_active_fraction
    (per seed; None where the learner does not log them) of every evaluation record after
    training began."""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    rows = [r for r in rows if f"{METRIC}/seeds" in r]
    trained = [r for r in rows if "q_max/seeds" in r or r["step"] > 0]
    n = len(rows[0][f"{METRIC}/seeds"])
    col = lambda r, key, i: (r.get(f"{key}/seeds") or [None] * n)[i]
    return {"env_steps": [r["env_steps"] for r in rows],
            "success": [[r[f"{METRIC}/seeds"][i] for r in rows] for i in range(n)],
            "q_max": [[col(r, "q_max", i) for r in trained] for i in range(n)],
            "q_mean": [[col(r, "q_mean", i) for r in trained] for i in range(n)],
            "saturation": [[col(r, "critic_saturation", i) for r in trained] for i in range(n)],
            "bound_active": [[col(r, "bound_active_fraction", i) for r in trained]
                             for i in range(n)],
            "trained_steps": [r["env_steps"] for r in trained]}


def merged_curves(paths: list[str]) -> dict:
    """seed_curves of runs of the same learner and variant from different seed sets (e.g. two
    sessions of 4 seeds, config.seed 0 and 1) as one run: the seeds of each in order, at the
    evaluations all of them logged."""
    runs = [seed_curves(path) for path in paths]
    merged = {}
    for steps_key, keys in (("env_steps", ("success",)),
                            ("trained_steps", ("q_max", "q_mean", "saturation", "bound_active"))):
        common = sorted(set.intersection(*(set(c[steps_key]) for c in runs)))
        merged[steps_key] = common
        for key in keys:
            merged[key] = [[curve[c[steps_key].index(s)] for s in common]
                           for c in runs for curve in c[key]]
    return merged


def collapsed(q_max, saturation) -> bool:
    """The last record's critic: Q's max at or below -49, or more than half saturated."""
    q = q_max[-1] if q_max else None
    s = saturation[-1] if saturation else None
    return (q is not None and q <= -49.0) or (s is not None and s > 0.5)


BOUND_INACTIVE = 1e-3


def over_estimating(q_mean, bound_active) -> bool:
    """The last record's critic. Where the learner logs a density bound (UVD, eq. 4: the target
    is max(bootstrap, density), so Q's fixed point is at most the density's largest value):
    the bound active on fewer than BOUND_INACTIVE of the critic's targets, the bootstrap above
    almost every density (H200 2026-12-25: two UVD seeds at Q 9 and 58 had it active on 0.009%
    and 0.028%, the three at Q 0.3 on 2.6-3.8%). Else the batch's mean Q above 0, which no
    reward in [-1, 0] allows (issue 23's second failure: the actor pinned at the action bounds,
    Q about +16)."""
    b = bound_active[-1] if bound_active else None
    if b is not None:
        return b < BOUND_INACTIVE
    q = q_mean[-1] if q_mean else None
    return q is not None and q > 0.0


def critic_state(c: dict, seed: int) -> str:
    """"collapsed", "over-estimating" or "" for the last record of `seed`."""
    if collapsed(c["q_max"][seed], c["saturation"][seed]):
        return "collapsed"
    return ("over-estimating" if over_estimating(c["q_mean"][seed], c["bound_active"][seed])
            else "")


def rows_at(label: str, c: dict, mark: int) -> list[dict]:
    learner, _, variant = label.partition(":")
    steps = c["env_steps"]
    idx = max([i for i, s in enumerate(steps) if s <= mark] or [0])
    return [{"learner": learner, "variant": variant or "preset", "seed": seed,
             "env_steps": int(steps[idx]), "success_final": success[idx]}
            for seed, success in enumerate(c["success"])]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True,
                   help='"LEARNER:VARIANT=PATH" (a metrics.jsonl; PATH+PATH...: seed sets '
                        'of one run, their seeds in order)')
    p.add_argument("--out", required=True, help="the PNG")
    p.add_argument("--json", help="the rows file (fetch_push_seeds.json)")
    p.add_argument("--mark", type=int, default=1_000_000, help="env steps per seed of the rows")
    args = p.parse_args(argv)
    runs = []
    for spec in args.run:
        label, sep, path = spec.partition("=")
        if not sep or ":" not in label:
            p.error(f'--run {spec!r}: expected "LEARNER:VARIANT=PATH"')
        runs.append((label, merged_curves(path.split("+"))))
    fig, axes = plt.subplots(1, len(runs), figsize=(4 * len(runs), 3.2), sharey=True,
                             squeeze=False)
    rows = []
    for ax, (label, c) in zip(axes[0], runs):
        for seed, success in enumerate(c["success"]):
            state = critic_state(c, seed)
            ax.plot(c["env_steps"], success, lw=1,
                    ls={"collapsed": "--", "over-estimating": ":"}.get(state, "-"),
                    label=f"seed {seed}" + (f" ({state})" if state else ""))
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("env steps per seed")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
        rows += rows_at(label, c, args.mark)
        finals = [s[-1] for s in c["success"]]
        means = [trailing_mean(s) for s in c["success"]]
        qs = [q[-1] if q else None for q in c["q_max"]]
        q_means = [q[-1] if q else None for q in c["q_mean"]]
        sats = [s[-1] if s else None for s in c["saturation"]]
        print(f"\n{label}: {c['env_steps'][-1]} env steps per seed, "
              f"{sum(map(reaches, finals))} of {len(finals)} seeds >= {TARGET} at the last "
              f"evaluation, {sum(map(reaches, means))} in the mean of the last {WINDOW}")
        print(f"| seed | success_final | mean of last {WINDOW} | q_mean | q_max | "
              "critic_saturation | critic |")
        print("|---|---|---|---|---|---|---|")
        for seed, (f, m, qm, q, s) in enumerate(zip(finals, means, q_means, qs, sats)):
            fmt = lambda v: "-" if v is None else f"{v:.3g}"
            print(f"| {seed} | {fmt(f)} | {fmt(m)} | {fmt(qm)} | {fmt(q)} | {fmt(s)} | "
                  f"{critic_state(c, seed) or 'ok'} |")
    axes[0][0].set_ylabel("success at the final step")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"mark_env_steps": args.mark, "rows": rows}, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
