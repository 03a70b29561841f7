"""Peer baseline: stable-baselines3 TD3 + HerReplayBuffer on gymnasium-robotics FetchPush-v4.

The same-card comparison of the issue: run this and a vdx Fetch Push run on one machine in one
call, then `compare_fetch_push.py` gives the throughput ratio and success vs wall-clock / env
steps for both. Not part of vdx: stable-baselines3, torch, gymnasium and gymnasium-robotics are
installed only for this script (benchmarks/peers/README.md).

Settings (the authors' sizes where SB3 has the knob, SB3's TD3 defaults elsewhere):
  actor and critics 400-400 (SB3's ReLU), batch 512, gamma 0.98, tau (Polyak) 0.01, Adam 1e-3,
  replay 1e6, 1000 uniformly random steps first (learning_starts), one env, one gradient update
  per env step (train_freq 1 step, gradient_steps 1), exploration N(0, 0.2) on the online actor,
  policy_delay 2, target-policy noise 0.2 clipped at 0.5, HER "future" with n_sampled_goal 3:
  SB3's relabel fraction is 1 - 1/(n_sampled_goal + 1), so 3 gives vdx's p = 0.75 (1 - 1/her_k
  with her_k = 4); SB3's default of 4 would relabel 0.8.

Evaluation: the deterministic online actor on --eval-episodes fresh episodes (50 steps each) of a
separate env; `success` is the mean of the last step's info["is_success"] (vdx's
eval_success_final), `success_any` whether any step had it (vdx's eval_success_any). Each row is
also checked against the goal distance (achieved vs desired goal < distance_threshold): a
mismatch count other than 0 means the metric does not read what gymnasium-robotics reports.

Timing: `wall_s` is training wall-clock (env steps, replay, updates), evaluation time excluded;
`wall_total_s` includes it. env_steps_per_s = env steps / training wall-clock.

    python benchmarks/peers/sb3_her_fetch_push.py --env-steps 100000 --eval-every 10000 \
        --time-budget 540 --out /tmp/sb3_push.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time

import numpy as np

ENV_ID = "FetchPush-v4"  # the newest FetchPush that gymnasium-robotics 1.4.2 registers


def _reference_module():
    """vdx's envs/fetch/reference.py, loaded from its file: the peer's process needs none of
    vdx's own packages (importing the `envs` package would need jax and MJX)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "envs", "fetch",
                        "reference.py")
    spec = importlib.util.spec_from_file_location("vdx_fetch_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_env(seed: int | None = None):
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make(ENV_ID)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def evaluate(model, env, episodes: int) -> dict:
    """Deterministic online actor on `episodes` episodes of `env` (a plain gymnasium env)."""
    threshold = float(env.unwrapped.distance_threshold)
    final, anyhit, mismatches, lengths = [], [], 0, []
    for _ in range(episodes):
        obs, _ = env.reset()
        hit, steps = False, 0
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            s = bool(info["is_success"])
            d = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
            mismatches += int(s != (d < threshold))
            hit |= s
            if terminated or truncated:
                break
        final.append(float(s))
        anyhit.append(float(hit))
        lengths.append(steps)
    return {"success": float(np.mean(final)), "success_any": float(np.mean(anyhit)),
            "episode_length": float(np.mean(lengths)), "success_mismatches": mismatches}


def versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("stable-baselines3", "torch", "gymnasium", "gymnasium-robotics", "mujoco",
                 "numpy"):
        try:
            out[name.replace("-", "_")] = md.version(name)
        except md.PackageNotFoundError:
            out[name.replace("-", "_")] = None
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env-steps", type=int, default=100_000, help="env steps to train")
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--time-budget", type=float, default=None,
                   help="stop after this many seconds of training wall-clock (evaluation "
                        "excluded), evaluate once more and write the results")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto (cuda when available), cuda or cpu")
    p.add_argument("--out", default="sb3_her_fetch_push.json")
    p.add_argument("--learning-starts", type=int, default=1000,
                   help="uniformly random env steps before the first update (1000: the authors')")
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument("--batch-size", type=int, default=512)
    p.add_argument("--n-sampled-goal", type=int, default=3,
                   help="SB3 relabels 1 - 1/(n+1) of each batch: 3 -> 0.75 (vdx's her_k = 4)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch.set_num_threads (default: torch's own)")
    args = p.parse_args(argv)

    import torch
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = args.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device_name = torch.cuda.get_device_name(0) if device.startswith("cuda") else (
        f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{torch.get_num_threads()} torch threads)")
    patched = _reference_module().patch_gymnasium_robotics()

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    n_actions = env.action_space.shape[0]
    settings = dict(
        env_id=ENV_ID, env_steps=args.env_steps, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, time_budget=args.time_budget, seed=args.seed,
        device=device, num_envs=1, learning_rate=1e-3, optimizer="adam",
        buffer_size=args.buffer_size, learning_starts=args.learning_starts,
        batch_size=args.batch_size, tau=0.01, gamma=0.98, train_freq=1, gradient_steps=1,
        policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5, action_noise_sigma=0.2,
        net_arch=dict(pi=[400, 400], qf=[400, 400]), activation="relu (SB3 default)",
        her=dict(goal_selection_strategy="future", n_sampled_goal=args.n_sampled_goal,
                 relabel_probability=1 - 1 / (args.n_sampled_goal + 1)),
        eval_policy="deterministic online actor", gymnasium_robotics_mujoco4_patch=patched,
    )
    model = TD3(
        "MultiInputPolicy", env,
        learning_rate=1e-3, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
        batch_size=args.batch_size, tau=0.01, gamma=0.98, train_freq=(1, "step"),
        gradient_steps=1, policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
        action_noise=NormalActionNoise(np.zeros(n_actions), 0.2 * np.ones(n_actions)),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=args.n_sampled_goal,
                                  goal_selection_strategy="future"),
        policy_kwargs=dict(net_arch=dict(pi=[400, 400], qf=[400, 400])),
        seed=args.seed, device=device, verbose=0,
    )

    rows: list[dict] = []
    clock = {"start": None, "eval": 0.0, "last_wall": 0.0, "last_steps": 0}

    def train_wall() -> float:
        return time.perf_counter() - clock["start"] - clock["eval"]

    def sync():
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    def eval_row(env_steps: int) -> dict:
        sync()
        wall = train_wall() if clock["start"] is not None else 0.0
        t0 = time.perf_counter()
        r = evaluate(model, eval_env, args.eval_episodes)
        dt = time.perf_counter() - t0
        if clock["start"] is not None:
            clock["eval"] += dt
        window = wall - clock["last_wall"]
        sps = (env_steps - clock["last_steps"]) / window if window > 0 else None
        row = {"env_steps": env_steps, "wall_s": round(wall, 3),
               "wall_total_s": round(wall + clock["eval"], 3),
               "success": r["success"], "success_any": r["success_any"],
               "env_steps_per_s": None if sps is None else round(sps, 3),
               "eval_s": round(dt, 3), "episode_length": r["episode_length"],
               "success_mismatches": r["success_mismatches"]}
        clock["last_wall"], clock["last_steps"] = wall, env_steps
        rows.append(row)
        print(f"sb3: env steps {env_steps:>8d}  train wall {wall:8.1f} s  "
              f"steps/s {'-' if sps is None else f'{sps:7.1f}'}  success {r['success']:.3f}  "
              f"(any {r['success_any']:.3f}, eval {dt:.1f} s)", flush=True)
        return row

    class Cb(BaseCallback):
        def _on_training_start(self) -> None:
            clock["start"] = time.perf_counter()

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if n % args.eval_every == 0 and n < args.env_steps:
                eval_row(n)
            if args.time_budget is not None and train_wall() >= args.time_budget:
                print(f"sb3: time budget {args.time_budget} s reached at {n} env steps",
                      flush=True)
                return False
            return True

    print(f"sb3: TD3+HER on {ENV_ID}, device {device_name}, {args.env_steps} env steps, "
          f"eval every {args.eval_every} on {args.eval_episodes} episodes", flush=True)
    eval_row(0)
    model.learn(total_timesteps=args.env_steps, callback=Cb(), progress_bar=False)
    if rows[-1]["env_steps"] != model.num_timesteps:
        eval_row(model.num_timesteps)
    steps, wall = rows[-1]["env_steps"], rows[-1]["wall_s"]
    stopped = "time_budget" if steps < args.env_steps else "env_steps"
    result = {
        "peer": "stable-baselines3 TD3 + HerReplayBuffer", "device": device_name,
        "versions": versions(), "settings": settings, "evaluations": rows,
        "env_steps": steps, "train_wall_s": wall, "total_wall_s": rows[-1]["wall_total_s"],
        "gradient_updates": int(model._n_updates),
        "env_steps_per_s": round(steps / wall, 3) if wall > 0 else None,
        "stopped_by": stopped, "success_mismatches": sum(r["success_mismatches"] for r in rows),
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    sps = result["env_steps_per_s"]
    print(f"sb3: {steps} env steps ({result['gradient_updates']} updates) in {wall:.1f} s of "
          f"training ({'-' if sps is None else f'{sps:.1f}'} env steps/s), stopped by {stopped}; "
          f"final success {rows[-1]['success']:.3f}; wrote {args.out}", flush=True)
    if result["success_mismatches"]:
        print(f"sb3: WARNING: {result['success_mismatches']} eval steps where is_success "
              f"disagrees with the goal distance", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
