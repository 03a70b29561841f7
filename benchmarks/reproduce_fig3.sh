#!/usr/bin/env bash
# Figure 3: VDI and GAIL on HalfCheetah- and Humanoid-NonExploitable over a grid of demonstration
# sizes T x S (T trajectories of the demonstration file, S states of each: every 1000/S-th step
# from step 1000/S/2; 1x50 is the authors' selection), SEEDS vmapped seeds per run, then the plots
# in the paper's form (final return against the number of demonstrated states) and a table.
#
#   bash benchmarks/reproduce_fig3.sh     # env: SEEDS TASKS VDI_SIZES GAIL_SIZES OUT BUDGET
#                                         #      VDI_ARGS GAIL_ARGS (extra --config overrides)
#                                         #      METRIC (plotted; default eval_return)
#
# Resumable and bounded: one invocation trains for at most BUDGET seconds in all (default 540,
# so one call fits a 10-minute device command), run after run in the order below; a run cut
# off by the budget is interrupted (SIGINT: it keeps its latest checkpoint, written at every
# evaluation: checkpoint_minutes=0, as the default of 10 minutes exceeds the budget) and resumed
# by the next invocation; finished runs are skipped. Call it again until
# it prints "fig3: all N runs finished"; every call ends with the plot of what exists
# ($OUT/fig3.png, $OUT/fig3.md). Checkpoints are written at evaluations only: keep eval_every
# short enough (in wall-clock) that one evaluation interval fits in BUDGET minus the compile.
# Needs demos/halfcheetah_nonexploitable.npz, demos/humanoid_nonexploitable.npz with >= 16
# trajectories (python -m vdx.demos record --expert RUN_DIR --episodes 20 --out ...).
set -euo pipefail
SEEDS=${SEEDS:-3}
TASKS=${TASKS:-"halfcheetah humanoid"}
VDI_SIZES=${VDI_SIZES-"1x5 1x10 1x50 4x50"}   # "" = no VDI runs
GAIL_SIZES=${GAIL_SIZES-"1x5 1x10 1x50 4x50 16x50"}
OUT=${OUT:-runs/fig3}
BUDGET=${BUDGET:-540}
VDI_ARGS=${VDI_ARGS:-}
GAIL_ARGS=${GAIL_ARGS:-}
MIN_SLICE=${MIN_SLICE:-90}   # do not start a run with less than this left (compile + one eval)
EPISODE=${EPISODE:-1000}     # steps of a demonstrated trajectory
VARIANT=${VARIANT:-}         # ":smoke" for a CPU check of this script
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$OUT/.jax_cache}
mkdir -p "$OUT"
start=$(date +%s)
total=0
done_runs=0

selection() {  # T x S -> the --config.demos overrides
  local t=${1%x*} s=${1#*x}
  local every=$((EPISODE / s)) traj
  traj=$(python -c "print(tuple(range($t)))")
  echo "--config.demos.trajectories=$traj --config.demos.every=$every --config.demos.offset=$((every / 2))"
}

for task in $TASKS; do
  for learner in vdi gail; do
    if [ "$learner" = vdi ]; then sizes=$VDI_SIZES; extra=$VDI_ARGS; else sizes=$GAIL_SIZES; extra=$GAIL_ARGS; fi
    for size in $sizes; do
      total=$((total + 1))
      workdir="$OUT/${task}_${learner}_${size}"
      if python benchmarks/plot_fig3.py --finished "$workdir"; then
        done_runs=$((done_runs + 1)); continue
      fi
      left=$((BUDGET - ($(date +%s) - start)))
      if [ "$left" -lt "$MIN_SLICE" ]; then continue; fi
      echo "fig3: $workdir (${left}s left in this call)"
      status=0
      # shellcheck disable=SC2046,SC2086
      timeout -s INT -k 30 "$left" python -m vdx.run --config "experiments/${task}_${learner}.py$VARIANT" \
        --workdir "$workdir" --config.num_seeds="$SEEDS" --config.checkpoint_minutes=0 \
        $(selection "$size") $extra || status=$?
      case $status in
        0|3) done_runs=$((done_runs + 1)) ;;  # 3: finished with a diverged seed (left out)
        124|130|137) echo "fig3: $workdir interrupted by the budget; call again to resume" ;;
        *) echo "fig3: $workdir failed (exit $status)"; exit "$status" ;;
      esac
    done
  done
done
if [ "$done_runs" -eq "$total" ]; then
  echo "fig3: all $total runs finished"
else
  echo "fig3: $done_runs of $total runs finished; call again to continue"
fi
python benchmarks/plot_fig3.py "$OUT" --metric "${METRIC:-eval_return}" || true
