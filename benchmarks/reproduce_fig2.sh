#!/usr/bin/env bash
# Figure 2: TD3, TD3+HER and TD3+UVD on FetchPush, FetchSlide, FetchSlide+noise and small-goal
# FetchPush, SEEDS vmapped seeds each, in runner invocations of at most 10 minutes that resume from
# their checkpoints (one at every evaluation, checkpoint_minutes=0: the default of one every 10
# minutes would never save within a 10-minute invocation), then the learning curves (success at
# any step and at the final step).
#
#   bash benchmarks/reproduce_fig2.sh   # env: SEEDS, ENVS, STEPS, OUT, TASKS, LEARNERS, EXTRA, TAG
#
# The settings are the authors' (vdx/presets.py:fetch, issue 16; docs/design.md "The authors'
# Figure 2 protocol"): torch RMSprop, an actor step every update and targets every second, HER
# with p = 0.75 and the authors' reward (her.reward=future_achieved), goal shuffling for UVD on
# Slide only, lr 2e-4 for TD3 and HER (the paper's; issue 23) and for UVD on small-goal Push (8e-4
# elsewhere), torch's init, UVD reward factor 0.1 and the Slide normaliser on Slide
# tasks, 500-500 critics, the target actor evaluated. EXTRA adds runner flags to every run and TAG
# suffixes the run directories, e.g. standard HER's reward on FetchPush beside the authors':
#
#   TASKS=push LEARNERS=her TAG=_recomputed EXTRA=--config.her.reward=recomputed \
#     bash benchmarks/reproduce_fig2.sh
#
# ENVS parallel envs per seed step once per train step and the train step makes ENVS gradient
# updates, so the authors' ratio (one env step per update) holds while the simulator's batch-1
# latency is paid once per ENVS updates.
set -euo pipefail
SEEDS=${SEEDS:-5}
ENVS=${ENVS:-16}
STEPS=${STEPS:-125000}          # train steps; env steps per seed = STEPS * ENVS
OUT=${OUT:-runs/fig2}
TASKS=${TASKS:-"push slide slide_noise push_small_goal"}
LEARNERS=${LEARNERS:-"td3 her uvd"}
EXTRA=${EXTRA:-}                # extra runner flags, word-split (e.g. --config.her.reward=recomputed)
TAG=${TAG:-}                    # suffix of the run directories
export JAX_DEFAULT_MATMUL_PRECISION=${JAX_DEFAULT_MATMUL_PRECISION:-highest}
for task in $TASKS; do
  for learner in $LEARNERS; do
    workdir="$OUT/${task}_${learner}${TAG}"
    for attempt in $(seq 1 100); do
      status=0
      timeout 600 python -m vdx.run --config "experiments/fetch_${task}_${learner}.py" \
        --workdir "$workdir" --config.num_seeds="$SEEDS" --config.num_envs="$ENVS" \
        --config.updates_per_train_step="$ENVS" --config.num_train_steps="$STEPS" \
        --config.eval_every=$((10000 / ENVS)) --config.checkpoint_minutes=0 $EXTRA || status=$?
      [ "$status" -eq 124 ] || break   # 124: the 10-minute limit; resume from the checkpoint
    done
  done
  runs=()
  for learner in $LEARNERS; do runs+=("$OUT/${task}_${learner}${TAG}"); done
  for metric in eval_success_any eval_success_final; do
    python -m vdx.plot "${runs[@]}" --metric "$metric" \
      --out "$OUT/fig2_${task}${TAG}_${metric}.png"
  done
done
