#!/usr/bin/env bash
# Issue 22: train (or resume) the TD3 experts of HalfCheetah and Humanoid side by side on one GPU,
# each for at most its budget of wall-clock seconds, then record each run's best seed (by its
# latest evaluation return) and bring back through OUT_DIR what a session needs: metrics, the
# console logs and the recorded demonstrations re-observed in the NonExploitable variant
# (OUT_DIR/TASK_nonexploitable.npz, the files the VDI configs name).
#
#   bash benchmarks/train_experts.sh OUT_DIR [TASK:SECONDS:SEEDS ...]
#       default tasks: halfcheetah:420:3 humanoid:480:3; TASK humanoid_ppo (or halfcheetah_ppo)
#       trains with brax's PPO instead (vdx/brax_ppo.py; SEEDS ignored, PPO_ARGS passed on)
#   env: WORK (default /root/vdx-experts; runs resume from WORK/TASK when called again on the
#        same machine; a PPO task without one resumes from CARRIED/TASK_run.tgz, default .runs,
#        the OUT_DIR/TASK_run.tgz of an earlier session), EPISODES (recorded per task, default
#        20), RECORD_ARGS (more `vdx.demos record` flags of a PPO task, e.g. --env-kwargs
#        {"integrator":null}, no spaces since it is word-split, to record an expert trained with
#        PPO_ARGS --env-kwargs {"integrator":"euler"} on the model's RK4), VARIANT (":smoke" for a CPU
#        check of this script), EXTRA (more --config overrides for every run)
#
# Every run is cut by SIGINT at its budget: it keeps its latest checkpoint (one every
# checkpoint_minutes=1.5 of wall clock and at every evaluation once that much time passed) and
# the next call resumes it. Recording needs a checkpoint; a task without one is skipped.
set -u
out=${1:?OUT_DIR}; shift
tasks=("$@"); [ ${#tasks[@]} -gt 0 ] || tasks=(halfcheetah:420:3 humanoid:480:3)
WORK=${WORK:-/root/vdx-experts}
EPISODES=${EPISODES:-20}
VARIANT=${VARIANT:-}
EXTRA=${EXTRA:-}
PPO_ARGS=${PPO_ARGS:-}
RECORD_ARGS=${RECORD_ARGS:-}
CARRIED=${CARRIED:-.runs}
export PYTHONUNBUFFERED=1 JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/jax-cache}
# two processes share the card: each takes what it needs, not 75% of it up front
export XLA_PYTHON_CLIENT_PREALLOCATE=false
mkdir -p "$WORK" "$out"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total \
  --format=csv,noheader | tee "$out/card.txt"
echo "${VDX_COMMIT:-$(git rev-parse --short HEAD 2>/dev/null)}" | tee "$out/commit.txt"

# the variant VDI imitates, re-derived from the recording's qpos/qvel (only it comes back: a
# Humanoid recording in the full 348-D observation is too large for OUT)
declare -A NONEXPLOITABLE=([halfcheetah]=HalfCheetah-NonExploitable [humanoid]=Humanoid-NonExploitable)
declare -A ENV_NAME=([halfcheetah]=HalfCheetah [humanoid]=Humanoid)
# the observation the VDI config's env has (Humanoid: + the previous action, 60-D)
declare -A NONEXPLOITABLE_KWARGS=([halfcheetah]='{}' [humanoid]='{"previous_action": true}')

expert() {  # TASK SECONDS SEEDS: train, then record the best seed
  local task=$1 secs=$2 seeds=$3 run="$WORK/$1" log="$WORK/$1.log" status best latest
  echo "=== $(date -u +%FT%TZ) train $task for ${secs}s, $seeds seeds" >> "$log"
  if [ "${task%_ppo}" != "$task" ]; then  # brax PPO (vdx/brax_ppo.py): one policy, own budget
    # a run brought back by an earlier session (OUT_DIR/TASK_run.tgz, kept in CARRIED and
    # carried) resumes on a fresh machine: its record and latest checkpoint are a few MB
    if [ ! -d "$run" ] && [ -f "$CARRIED/${task}_run.tgz" ]; then
      mkdir -p "$run" && tar xzf "$CARRIED/${task}_run.tgz" -C "$run" &&
        echo "=== resumed from $CARRIED/${task}_run.tgz" >> "$log"
    fi
    # shellcheck disable=SC2086
    timeout -s INT -k 60 $((secs + 120)) python3 -m vdx.brax_ppo train --env "${ENV_NAME[${task%_ppo}]}" \
      --out "$run" --seconds "$secs" $PPO_ARGS >> "$log" 2>&1
    status=$?
    echo "=== $(date -u +%FT%TZ) train $task exit $status" >> "$log"
    [ -f "$run/brax_ppo.json" ] && cp "$run/brax_ppo.json" "$out/${task}_expert_run.json"
    latest=$(ls "$run/checkpoints" 2>/dev/null | sort -n | tail -1)
    [ -n "$latest" ] && tar czf "$out/${task}_run.tgz" -C "$run" brax_ppo.json "checkpoints/$latest"
  else
  # shellcheck disable=SC2086
  timeout -s INT -k 60 "$secs" python3 -m vdx.run --config "experiments/${task}_expert.py$VARIANT" \
    --workdir "$run" --config.num_seeds="$seeds" --config.checkpoint_minutes=1.5 $EXTRA \
    >> "$log" 2>&1
  status=$?
  echo "=== $(date -u +%FT%TZ) train $task exit $status" >> "$log"
  [ -f "$run/metrics.jsonl" ] && cp "$run/metrics.jsonl" "$out/${task}_expert_metrics.jsonl"
  fi
  if [ -d "$run/checkpoints" ] && [ "${task%_ppo}" != "$task" ]; then
    # shellcheck disable=SC2086
    python3 -m vdx.demos record --expert "$run" --episodes "$EPISODES" $RECORD_ARGS \
      --out "$WORK/${task}_expert_demos.npz" --force >> "$log" 2>&1 &&
      python3 -m vdx.demos reobserve "$WORK/${task}_expert_demos.npz" --env "${NONEXPLOITABLE[${task%_ppo}]}" \
        --env-kwargs "${NONEXPLOITABLE_KWARGS[${task%_ppo}]}" --out "$out/${task}_nonexploitable.npz" --force >> "$log" 2>&1 &&
      python3 -m vdx.demos info "$out/${task}_nonexploitable.npz" --trajectories >> "$log" 2>&1
  elif [ -d "$run/checkpoints" ]; then
    best=$(python3 -c "
import json, sys
rows = [json.loads(l) for l in open('$run/metrics.jsonl')]
seeds = [r for r in rows if 'eval_return/seeds' in r][-1]['eval_return/seeds']
print(max(range(len(seeds)), key=lambda i: seeds[i]))" 2>> "$log" || echo 0)
    echo "=== record $task seed index $best" >> "$log"
    python3 -m vdx.demos record --expert "$run" --seed-index "$best" --episodes "$EPISODES" \
      --out "$WORK/${task}_expert_demos.npz" --force >> "$log" 2>&1 &&
      python3 -m vdx.demos reobserve "$WORK/${task}_expert_demos.npz" --env "${NONEXPLOITABLE[$task]}" \
        --env-kwargs "${NONEXPLOITABLE_KWARGS[$task]}" --out "$out/${task}_nonexploitable.npz" --force >> "$log" 2>&1 &&
      python3 -m vdx.demos info "$out/${task}_nonexploitable.npz" --trajectories >> "$log" 2>&1
  fi
  tail -c 2000000 "$log" > "$out/${task}_expert.log"
}

for spec in "${tasks[@]}"; do
  IFS=: read -r task secs seeds <<< "$spec"
  expert "$task" "$secs" "${seeds:-3}" &
done
wait
ls -la "$out"
