"""Where a train step's device time goes: one warm sweep chunk traced with `jax.profiler`, its
device kernels summed by the named scope they come from.

    python benchmarks/profile_step.py --config experiments/fetch_push_her.py --seeds 1 --envs 16 \
        --chunk 20 --out profile.json [--trace-dir DIR]

The trainer and learners mark their parts with `jax.named_scope` (vdx/train.py: act, env_step,
buffer_add, sample_<name>, divergence_check, metrics; vdx/agents/td3.py: td_target,
critic_step, actor_step, target_update; vdx/agents/uvd.py: flow_step; vdx/agents/vdi.py:
density_refresh, flow_step, td_target, critic_step, actor_step, action_diagnostics,
target_update; bc.py: actor_step; gail.py: ppo_step, discriminator_step). Every device event of
the trace names its HLO instruction (`hlo_op`); the compiled program's HLO text gives that
instruction's `op_name`, the path of scopes it was traced under; a kernel counts towards the
innermost scope of `SCOPES` in that path ("other" where none). Also reported: the chunk's
wall-clock, the time the device was busy (the union of its kernel intervals) and idle (launch
latency, host round trips of loop conditions), kernels per gradient update, and the heaviest
HLO instructions. Precision settings and overrides as in benchmarks/throughput.py (`--set`).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import tempfile
import time

import jax
import numpy as np

import throughput  # benchmarks/throughput.py (this script's directory is on sys.path)
from vdx import train

SCOPES = ("act", "env_step", "buffer_add", "sample_critic", "sample_density", "sample_visited",
          "td_target", "critic_step", "actor_step", "target_update", "flow_step",
          "density_refresh", "action_diagnostics", "ppo_step", "discriminator_step",
          "divergence_check", "metrics")
_INSTRUCTION = re.compile(r'^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{[^}]*op_name="([^"]*)"')


def op_names(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> op_name metadata, for every instruction of the module."""
    names = {}
    for line in hlo_text.splitlines():
        m = _INSTRUCTION.match(line)
        if m:
            names[m.group(1)] = m.group(2)
    return names


def scope_of(op_name: str) -> str:
    """The innermost of `SCOPES` in an op_name path ("other" if none)."""
    parts = re.split(r"[/()]", op_name)
    for part in reversed(parts):
        if part in SCOPES:
            return part
    return "other"


def device_events(trace: dict) -> list[dict]:
    """Complete ("X") events on accelerator timelines (process names naming a device) that
    carry an `hlo_op`."""
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    device_pids = set()
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            name = str(e.get("args", {}).get("name", ""))
            if "/device:" in name and "CPU" not in name.upper().split("/DEVICE:")[-1][:4]:
                device_pids.add(e["pid"])
    out = [e for e in events if e.get("ph") == "X" and "hlo_op" in (e.get("args") or {})
           and (not device_pids or e.get("pid") in device_pids)]
    return out


def busy_seconds(events: list[dict]) -> float:
    """Length of the union of the events' [ts, ts + dur] intervals (microseconds in, s out)."""
    spans = sorted((float(e["ts"]), float(e["ts"]) + float(e.get("dur", 0))) for e in events)
    total, end = 0.0, -np.inf
    for start, stop in spans:
        if stop <= end:
            continue
        total += stop - max(start, end)
        end = stop
    return total * 1e-6


CONTAINERS = ("while", "conditional", "call")  # thunks that enclose other kernels (XLA:CPU)


def summarize(events: list[dict], names: dict[str, str], updates: int) -> dict:
    """Kernel seconds and counts per scope, and the heaviest instructions. Container thunks are
    left out (their kernels are counted themselves); instructions without an op_name that XLA
    inserted (copies of loop state, say) count as "copy (xla)" / "other"."""
    by_scope = collections.Counter()
    count_scope = collections.Counter()
    by_op = collections.Counter()
    events = [e for e in events if not e["args"]["hlo_op"].startswith(CONTAINERS)]
    for e in events:
        op = e["args"]["hlo_op"]
        dur = float(e.get("dur", 0)) * 1e-6
        scope = scope_of(names.get(op, ""))
        if scope == "other" and not names.get(op) and op.startswith("copy"):
            scope = "copy (xla)"
        by_scope[scope] += dur
        count_scope[scope] += 1
        by_op[(op, names.get(op, "")[-120:])] += dur
    kernel_s = sum(by_scope.values())
    return {
        "kernel_seconds": kernel_s, "device_busy_s": busy_seconds(events), "kernels": len(events),
        "kernels_per_update": len(events) / max(updates, 1),
        "scopes": {k: {"seconds": v, "fraction": v / max(kernel_s, 1e-12),
                       "kernels": count_scope[k]} for k, v in by_scope.most_common()},
        "top_ops": [{"hlo_op": op, "op_name": name, "seconds": s}
                    for (op, name), s in by_op.most_common(25)],
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--trace-dir", default="")
    parser.add_argument("--out", default="profile.json")
    args = parser.parse_args()
    c, trainer = throughput.build(args.config, args.set, args.seeds, args.envs)
    compiled, compile_s = throughput.compile_chunk(trainer, args.chunk)
    state = throughput.warm_up(compiled, train.init_seeds(trainer))  # past every burn-in
    start = time.perf_counter()
    state, _ = compiled(state)
    jax.block_until_ready(state)
    untraced_s = time.perf_counter() - start
    trace_dir = args.trace_dir or tempfile.mkdtemp(prefix="vdx-profile-")
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        start = time.perf_counter()
        state, _ = compiled(state)
        jax.block_until_ready(state)
        traced_s = time.perf_counter() - start
    path = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"),
                            recursive=True))[-1]
    with gzip.open(path) as f:
        trace = json.load(f)
    events = device_events(trace)
    updates = args.chunk * c.updates_per_train_step * args.seeds
    summary = summarize(events, op_names(compiled.as_text()), updates)
    busy = summary["device_busy_s"]
    result = {"device": jax.devices()[0].device_kind, "config": args.config,
              "overrides": args.set, "seeds": args.seeds, "envs_per_seed": args.envs,
              "chunk": args.chunk, "updates_per_train_step": c.updates_per_train_step,
              **{f: c[f] for f in throughput.PRECISION_FIELDS},
              "xla_flags": os.environ.get("XLA_FLAGS", ""), "compile_s": compile_s,
              "chunk_s_untraced": untraced_s, "chunk_s_traced": traced_s,
              "updates_per_s_untraced": updates / untraced_s,
              "device_idle_fraction": 1.0 - busy / traced_s,
              "trace": path, **summary}
    print(f"device {result['device']}  {args.config} {' '.join(args.set)}  seeds {args.seeds}  "
          f"envs {args.envs}  chunk {args.chunk}: {untraced_s:.3f} s untraced "
          f"({result['updates_per_s_untraced']:.0f} updates/s), traced {traced_s:.3f} s, device "
          f"busy {busy:.3f} s (idle {100 * result['device_idle_fraction']:.0f}%), "
          f"{summary['kernels_per_update']:.0f} kernels per update")
    for scope, v in summary["scopes"].items():
        print(f"  {scope:>18} {1e3 * v['seconds']:9.2f} ms  {100 * v['fraction']:5.1f}%  "
              f"{v['kernels']:7d} kernels")
    for op in summary["top_ops"][:10]:
        print(f"  {1e3 * op['seconds']:8.2f} ms  {op['hlo_op']}  {op['op_name']}")
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
