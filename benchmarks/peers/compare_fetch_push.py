"""vdx vs the SB3 TD3+HER peer on Fetch Push: throughput ratio and success curves.

Reads the JSON of sb3_her_fetch_push.py and one or more vdx run workdirs (their metrics.jsonl,
read with vdx.logging.read_metrics, and config.json), prints the throughput ratio and writes a
plot of success vs training wall-clock and vs env steps for both, plus a JSON summary.

Both throughputs are env steps / training wall-clock:
  SB3: env steps and `train_wall_s` (env stepping, replay and updates; evaluation excluded).
  vdx: env steps per seed (metrics.jsonl `env_steps`) and the sum over evaluation chunks of
       (train steps in the chunk) / `steps_per_second`: the trainer's own chunk timing, which
       leaves out evaluation and compilation. With S seeds trained side by side, vdx also makes
       S times as many env steps in all; both the per-seed and the all-seed ratio are printed.
The end-to-end ratio (vdx `wall_seconds`, i.e. compilation, evaluation and start-up included, vs
SB3's `total_wall_s`) is given next to it. Success is the final-step success of the evaluation
episodes (vdx `eval_success_final`, SB3 `success`, both gymnasium-robotics' is_success rule).

    python benchmarks/peers/compare_fetch_push.py --sb3 /tmp/sb3_push.json \
        --vdx /tmp/vdx_push --out /tmp/push_compare.png --summary /tmp/push_compare.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def read_metrics(workdir: str) -> list[dict]:
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    from vdx.logging import read_metrics as read  # numpy-only module

    return read(workdir)


def vdx_curve(workdir: str) -> dict:
    """A vdx run as rows {env_steps, wall_s (training), wall_total_s, success, success_any}."""
    recs = read_metrics(workdir)
    if not recs:
        raise SystemExit(f"compare_fetch_push: {workdir}: metrics.jsonl has no evaluation yet")
    config = {}
    cpath = os.path.join(workdir, "config.json")
    if os.path.exists(cpath):
        with open(cpath) as f:
            config = json.load(f)
    seeds = len(recs[-1].get("diverged/seeds") or [0]) or 1
    rows, train_wall, prev_step = [], 0.0, recs[0]["step"]
    if prev_step != 0:
        print(f"compare_fetch_push: warning: {workdir} starts at step {prev_step} (a resumed or "
              f"truncated log): its training wall-clock counts from there", file=sys.stderr)
    for r in recs:
        sps = r.get("steps_per_second")
        if r["step"] > prev_step:
            if not sps:
                raise SystemExit(f"compare_fetch_push: {workdir}: step {r['step']} has no "
                                 f"steps_per_second, so its training time is unknown")
            train_wall += (r["step"] - prev_step) / sps
        prev_step = r["step"]
        rows.append({"env_steps": r["env_steps"], "wall_s": round(train_wall, 3),
                     "wall_total_s": r["wall_seconds"], "success": r.get("eval_success_final"),
                     "success_any": r.get("eval_success_any")})
    last = rows[-1]
    first_total = rows[0]["wall_total_s"]
    return {
        "label": f"vdx {config.get('name', os.path.basename(os.path.normpath(workdir)))}"
                 + (f" ({seeds} seeds)" if seeds > 1 else ""),
        "workdir": workdir, "seeds": seeds, "rows": rows, "env_steps": last["env_steps"],
        "train_wall_s": last["wall_s"], "total_wall_s": last["wall_total_s"],
        "startup_s": first_total,  # start-up, env/trainer build, first compile, first evaluation
        "env_steps_per_s": (round(last["env_steps"] / last["wall_s"], 3) if last["wall_s"] > 0
                            else None),
        "config": {k: config.get(k) for k in (
            "env_name", "learner", "num_envs", "num_seeds", "env_steps_per_train_step",
            "updates_per_train_step", "batch_size", "actor_hidden", "critic_hidden",
            "eval_episodes", "eval_every", "num_train_steps")},
    }


def sb3_curve(path: str) -> dict:
    with open(path) as f:
        d = json.load(f)
    return {"label": "SB3 TD3+HER", "json": path, "seeds": 1, "rows": d["evaluations"],
            "env_steps": d["env_steps"], "train_wall_s": d["train_wall_s"],
            "total_wall_s": d["total_wall_s"], "env_steps_per_s": d["env_steps_per_s"],
            "device": d.get("device"), "versions": d.get("versions"),
            "success_mismatches": d.get("success_mismatches")}


def at_env_steps(curve: dict, n: int) -> dict | None:
    """The last evaluation at or before `n` env steps."""
    rows = [r for r in curve["rows"] if r["env_steps"] <= n]
    return rows[-1] if rows else None


def steady_rate(curve: dict, warmup: int) -> float | None:
    """Env steps / training wall-clock from the first evaluation at or past `warmup` env steps
    (the uniformly random steps before the first update are cheap) to the last."""
    rows = [r for r in curve["rows"] if r["env_steps"] >= warmup]
    if len(rows) < 2 or rows[-1]["wall_s"] <= rows[0]["wall_s"]:
        return None
    return round((rows[-1]["env_steps"] - rows[0]["env_steps"])
                 / (rows[-1]["wall_s"] - rows[0]["wall_s"]), 3)


def ratio(a, b):
    return round(a / b, 3) if a and b else None


def plot(curves: list[dict], out: str, log_wall: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, c in enumerate(curves):
        color = f"C{i}"
        xs_w = [r["wall_s"] for r in c["rows"]]
        xs_e = [r["env_steps"] for r in c["rows"]]
        ys = [r["success"] for r in c["rows"]]
        ya = [r.get("success_any") for r in c["rows"]]
        sps = c["env_steps_per_s"]
        label = f"{c['label']}, {sps:.0f} env steps/s" if sps else c["label"]
        for ax, xs in ((axes[0], xs_w), (axes[1], xs_e)):
            ax.plot(xs, ys, "o-", color=color, label=label, ms=3)
            if any(v is not None for v in ya):
                ax.plot(xs, ya, ":", color=color, alpha=0.6)
    axes[0].set_xlabel("training wall-clock (s; evaluation and compilation excluded)")
    if log_wall:
        axes[0].set_xscale("symlog", linthresh=1.0)
    axes[1].set_xlabel("env steps (per seed)")
    for ax in axes:
        ax.set_ylabel("eval success (final step; dotted: any step)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle("FetchPush: vdx vs stable-baselines3 TD3+HER", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sb3", required=True, help="JSON written by sb3_her_fetch_push.py")
    p.add_argument("--vdx", nargs="+", required=True, help="vdx run workdir(s)")
    p.add_argument("--out", default="fetch_push_compare.png", help="plot (PNG)")
    p.add_argument("--summary", default=None, help="summary JSON (default: --out with .json)")
    p.add_argument("--linear-wall", action="store_true",
                   help="linear wall-clock axis (default: symlog, the two speeds differ a lot)")
    p.add_argument("--warmup", type=int, default=1000,
                   help="env steps before the first update (both: 1000) for the steady-state "
                        "ratio, which counts only evaluations from there on")
    args = p.parse_args(argv)

    sb3 = sb3_curve(args.sb3)
    runs = [vdx_curve(w) for w in args.vdx]
    names = [r["label"] for r in runs]
    for r in runs:  # tell apart runs of the same config
        if names.count(r["label"]) > 1:
            r["label"] += f" [{os.path.basename(os.path.normpath(r['workdir']))}]"
    print(f"SB3: {sb3['env_steps']} env steps in {sb3['train_wall_s']:.1f} s of training = "
          f"{sb3['env_steps_per_s']:.1f} env steps/s (device {sb3['device']}); final success "
          f"{sb3['rows'][-1]['success']:.3f}")
    sb3["steady_env_steps_per_s"] = steady_rate(sb3, args.warmup)
    summary = {"sb3": {k: v for k, v in sb3.items() if k != "rows"}, "vdx": []}
    for v in runs:
        common = min(v["env_steps"], sb3["env_steps"])
        a, b = at_env_steps(v, common), at_env_steps(sb3, common)
        per_seed = ratio(v["env_steps_per_s"], sb3["env_steps_per_s"])
        v["steady_env_steps_per_s"] = steady_rate(v, args.warmup)
        entry = {k: val for k, val in v.items() if k != "rows"}
        entry.update({
            "ratio_steady_env_steps_per_s": ratio(v["steady_env_steps_per_s"],
                                                  sb3["steady_env_steps_per_s"]),
            "ratio_env_steps_per_s": per_seed,
            "ratio_env_steps_per_s_all_seeds": ratio(
                v["env_steps_per_s"] and v["env_steps_per_s"] * v["seeds"],
                sb3["env_steps_per_s"]),
            "ratio_end_to_end": ratio(v["env_steps"] / v["total_wall_s"],
                                      sb3["env_steps"] / sb3["total_wall_s"]),
            "common_env_steps": common,
            "at_common": {"vdx": a, "sb3": b},
        })
        summary["vdx"].append(entry)
        if not v["env_steps_per_s"]:
            print(f"{v['label']}: no train step finished yet ({len(v['rows'])} evaluation(s), "
                  f"{v['total_wall_s']:.1f} s end to end): no ratio")
            continue
        print(f"{v['label']}: {v['env_steps']} env steps per seed in {v['train_wall_s']:.1f} s of "
              f"training = {v['env_steps_per_s']:.1f} env steps/s per seed "
              f"(end to end {v['total_wall_s']:.1f} s, of which {v['startup_s']:.1f} s before "
              f"the first train step); final success {v['rows'][-1]['success']}")
        print(f"  ratio vdx/SB3 env steps/s: {per_seed} per seed"
              + (f", {entry['ratio_env_steps_per_s_all_seeds']} over all {v['seeds']} seeds"
                 if v["seeds"] > 1 else "")
              + f"; from {args.warmup} env steps on (after the random warm-up) "
                f"{entry['ratio_steady_env_steps_per_s']} ({v['steady_env_steps_per_s']} vs "
                f"{sb3['steady_env_steps_per_s']} env steps/s)"
              + f"; end to end {entry['ratio_end_to_end']}")
        if a and b:
            print(f"  at {common} env steps (last evaluations at or before): vdx success "
                  f"{a['success']} after {a['wall_s']:.1f} s at {a['env_steps']}, SB3 "
                  f"{b['success']} after {b['wall_s']:.1f} s at {b['env_steps']}")
        if v["env_steps"] != sb3["env_steps"]:
            print(f"  note: the runs made different numbers of env steps ({v['env_steps']} vs "
                  f"{sb3['env_steps']}); the plot shows both in full")
    if sb3.get("success_mismatches"):
        print(f"warning: the SB3 JSON reports {sb3['success_mismatches']} is_success mismatches")
    plot([sb3] + runs, args.out, not args.linear_wall)
    out_json = args.summary or os.path.splitext(args.out)[0] + ".json"
    with open(out_json, "w") as f:
        json.dump(summary, f, indent=1)
    print(f"wrote {args.out} and {out_json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
