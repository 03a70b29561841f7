#!/usr/bin/env bash
# Issue 14's exploration on one GPU: FetchPush training throughput of HER and UVD over
# precision policies, envs per seed, update unrolling and XLA command buffers, and two traced
# train steps (benchmarks/profile_step.py). Every stage is time-boxed so that a partial result
# still comes back; all rows go to one JSON (benchmarks/throughput.py --append).
#   bash benchmarks/speed_explore.sh her OUT_DIR     # HER grid + profile of the base setting
#   bash benchmarks/speed_explore.sh uvd OUT_DIR     # UVD grid, bf16 profile, command buffers
set -u
part=${1:?her|uvd}; out=${2:?OUT_DIR}
export JAX_COMPILATION_CACHE_DIR=/tmp/vdx-jax-cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
export PYTHONUNBUFFERED=1
P=experiments/fetch_push_her.py
U=experiments/fetch_push_uvd.py
T="python3 benchmarks/throughput.py --chunk 20 --repeats 3 --compile-threads 8 --append"
nets() { echo "actor_precision=$1,critic_precision=$1"; }
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
if [ "$part" = her ]; then
  timeout 250 $T --config $P --seeds 1 16 --envs 16 64 --out $out/throughput_explore.json \
    --variant base --variant "bf16:$(nets bf16)"
  timeout 200 $T --config $P --seeds 1 16 --envs 64 --out $out/throughput_explore.json \
    --variant "tf32:$(nets tf32)" --variant "bf16_u4:$(nets bf16),update_unroll=4" \
    --variant "bf16_u16:$(nets bf16),update_unroll=16" --variant "default:matmul_precision=default"
  timeout 90 python3 benchmarks/profile_step.py --config $P --seeds 1 --envs 16 --chunk 20 \
    --out $out/profile_her_s1_e16_base.json
else
  timeout 200 $T --config $U --seeds 1 16 --envs 64 --out $out/throughput_explore.json \
    --variant base --variant "bf16:$(nets bf16),flow_precision=float32" \
    --variant "bf16_flow_bf16:$(nets bf16),flow_precision=bf16"
  timeout 90 python3 benchmarks/profile_step.py --config $P --seeds 16 --envs 64 --chunk 10 \
    --set actor_precision=bf16 --set critic_precision=bf16 --out $out/profile_her_s16_e64_bf16.json
  timeout 90 python3 benchmarks/profile_step.py --config $P --seeds 1 --envs 64 --chunk 10 \
    --set actor_precision=bf16 --set critic_precision=bf16 --out $out/profile_her_s1_e64_bf16.json
  XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL timeout 150 $T --config $P \
    --seeds 1 --envs 16 64 --out $out/throughput_explore.json --variant "cmdbuf_bf16:$(nets bf16)"
fi
