"""How an imitator's gait differs from the demonstrations': speed, stride and closeness to the
states the imitator was shown, from demonstration files (`vdx.demos` .npz, qvel included).

    python -m vdx.demos record --expert RUN_DIR --seed-index I --episodes 1 --out IMITATOR.npz
    python benchmarks/imitation_gait.py --demos demos/halfcheetah_nonexploitable.npz \
        IMITATOR.npz [IMITATOR2.npz ...] [--skip 200] [--json OUT]

For each episode (the demonstration file's trajectories 1-4 as the reference for what an expert
trajectory scores, then each imitator file's first episode), from step `--skip` on:
- `x_velocity`: mean root x-velocity, qvel[0] (the one quantity the reward pays, and the one the
  NonExploitable observation leaves out), and its fraction of trajectory 0's;
- `stride_hz`: the dominant frequency of the joint angles (obs 2-7 for HalfCheetah, the median
  over joints of each one's FFT peak; dt from the file's env) and `stride_length` = x_velocity /
  stride_hz, metres per stride;
- `nn_shown`: median distance of each visited state to the nearest of the states VDI is shown
  (trajectory 0, every `stride`-th from `offset`: the config's 10::20), `nn_all`: to the nearest
  of trajectory 0's 1000, both in units of trajectory 0's per-dimension standard deviation.
An imitator as close to the shown states as another expert trajectory while slower is matching
what it was shown without the speed, which the observation does not contain.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from vdx import demofile
from vdx.demofile import DemoError

JOINT_ANGLES = slice(2, 8)  # HalfCheetah obs: z, pitch, then the 6 joint angles


def nearest_distance(states: np.ndarray, reference: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Per row of `states`, the Euclidean distance to its nearest row of `reference`, both
    divided by `scale` per dimension."""
    x, r = states / scale, reference / scale
    return np.sqrt(np.min(np.sum((x[:, None, :] - r[None]) ** 2, axis=-1), axis=1))


def stride_frequency(angles: np.ndarray, dt: float) -> float:
    """The median over columns of each column's dominant frequency (Hz, FFT peak, DC left out)."""
    centred = angles - angles.mean(axis=0)
    spectrum = np.abs(np.fft.rfft(centred, axis=0))
    peaks = np.argmax(spectrum[1:], axis=0) + 1
    return float(np.median(peaks / (len(angles) * dt)))


def gait(obs: np.ndarray, qvel: np.ndarray, length: int, skip: int, dt: float, shown: np.ndarray,
         dense: np.ndarray, scale: np.ndarray) -> dict:
    """The row of one episode: `obs` (T, n) and `qvel` (T + 1, nv) of its `length` steps."""
    if length <= skip + 20:
        raise DemoError(f"an episode of {length} steps is too short for --skip {skip}; accepted: "
                        f"episodes longer than skip + 20 steps")
    o, v = obs[skip:length], qvel[skip:length]
    x_velocity = float(np.mean(v[:, 0]))
    hz = stride_frequency(o[:, JOINT_ANGLES], dt)
    return {"x_velocity": round(x_velocity, 3), "stride_hz": round(hz, 3),
            "stride_length": round(x_velocity / hz, 3),
            "nn_shown": round(float(np.median(nearest_distance(o, shown, scale))), 3),
            "nn_all": round(float(np.median(nearest_distance(o, dense, scale))), 3)}


def compare(demos_path: str, imitators: list[str], skip: int = 200, offset: int = 10,
            stride: int = 20, references: int = 4) -> list[dict]:
    """The rows: demonstration trajectories 1..`references`, then each imitator's episode 0."""
    demos = demofile.load(demos_path, check_env=False)
    if "HalfCheetah" not in demos.env_name:
        raise DemoError(f"{demos_path}: env {demos.env_name}; accepted: a HalfCheetah file (the "
                        f"joint-angle columns of the stride are HalfCheetah's)")
    dt = 0.05  # HalfCheetah: frame_skip 5 x timestep 0.01
    n0 = int(demos.lengths[0])
    dense = demos.obs[0, :n0]
    shown = dense[offset::stride]
    scale = np.maximum(dense.std(axis=0), 1e-6)
    base = float(np.mean(demos.qvel[0, skip:n0, 0]))
    episodes = [(f"{demos_path} trajectory {i}", demos, i)
                for i in range(1, min(references, len(demos.lengths) - 1) + 1)]
    for path in imitators:
        imitator = demofile.load(path, check_env=False)
        if imitator.env_name != demos.env_name or imitator.obs.shape[-1] != demos.obs.shape[-1]:
            raise DemoError(f"{path}: env {imitator.env_name}, obs size "
                            f"{imitator.obs.shape[-1]}; accepted: {demos.env_name}, obs size "
                            f"{demos.obs.shape[-1]} (the demonstrations' env)")
        episodes.append((f"{path} ({imitator.source})", imitator, 0))
    rows = []
    for name, d, i in episodes:
        row = gait(d.obs[i], d.qvel[i], int(d.lengths[i]), skip, dt, shown, dense, scale)
        rows.append({"episode": name, **row,
                     "x_velocity_fraction": round(row["x_velocity"] / base, 3)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/imitation_gait.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("imitators", nargs="+", metavar="IMITATOR.npz")
    parser.add_argument("--demos", required=True, metavar="FILE")
    parser.add_argument("--skip", type=int, default=200, help="steps left out at the start")
    parser.add_argument("--json", default=None, metavar="OUT", help="write the rows to OUT")
    args = parser.parse_args(argv)
    try:
        rows = compare(args.demos, args.imitators, skip=args.skip)
    except (DemoError, OSError) as e:
        print(f"imitation_gait: error: {e}", file=sys.stderr)
        return 2
    keys = ("x_velocity", "x_velocity_fraction", "stride_hz", "stride_length", "nn_shown",
            "nn_all")
    print(" | ".join(("episode",) + keys))
    for r in rows:
        print(" | ".join([r["episode"]] + [f"{r[k]:.3f}" for k in keys]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
