#!/usr/bin/env bash
# Issue 23: FetchPush variants side by side on one GPU, one process per variant, the same 8 seeds
# (seed i's key is split(key(config.seed), num_seeds)[i], so equal num_seeds means equal seeds),
# each for at most SECONDS of wall clock and resumed from WORK/VARIANT by the next call on the
# same machine; OUT gets each variant's metrics.jsonl (per-seed success, critic_saturation,
# q_max) and its console log.
#
#   bash benchmarks/fetch_push_collapse.sh OUT_DIR SECONDS [VARIANT ...]
#       default variants: her_preset her_lr8e-4 her_clip49 her_flax_init uvd_preset
#       (also her_clip, her_linear_clip; her_torch_init and her_lr2e-4, the preset's since issue
#       23's fixes: torch's init, then the paper's 2e-4 for TD3 and HER; td3_preset, Figure 2's
#       TD3: with SEEDS=5, "td3_preset her_preset uvd_preset" are Figure 2's FetchPush runs, side
#       by side, whose steps_per_second add up to issue 24's aggregate rate)
#   env: WORK (default /root/vdx-collapse), SEEDS (8), SEED (config.seed, the key the SEEDS
#        seeds are split from; default 0), STEPS (train steps, default 15625 = 1M env steps per
#        seed at 64 envs, issue 23's mark), CKPT_MINUTES (1.5), VARIANT_ARG (":smoke" for a CPU
#        check), EXTRA. A run is named VARIANT at SEED 0 and 8 seeds, else VARIANT_sSEEDnSEEDS
#        (its workdir and files), so seed sets run in different sessions add up to one set:
#        plot_fetch_seeds.py --run "LEARNER:VARIANT=A.jsonl+B.jsonl"
set -u
out=${1:?OUT_DIR}; secs=${2:?SECONDS}; shift 2
variants=("$@"); [ ${#variants[@]} -gt 0 ] || variants=(her_preset her_lr8e-4 her_clip49 her_flax_init uvd_preset)
WORK=${WORK:-/root/vdx-collapse}
SEEDS=${SEEDS:-8}
SEED=${SEED:-0}
STEPS=${STEPS:-15625}
CKPT_MINUTES=${CKPT_MINUTES:-1.5}
VARIANT_ARG=${VARIANT_ARG:-}
EXTRA=${EXTRA:-}
export PYTHONUNBUFFERED=1 JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/jax-cache}
mkdir -p "$WORK" "$out"

overrides() {  # VARIANT -> config file and overrides
  case $1 in
    her_preset) echo "experiments/fetch_push_her.py" ;;
    her_lr2e-4) echo "experiments/fetch_push_her.py --config.actor_lr=2e-4 --config.critic_lr=2e-4" ;;  # paper Table 1 (the preset's)
    her_lr8e-4) echo "experiments/fetch_push_her.py --config.actor_lr=8e-4 --config.critic_lr=8e-4" ;;  # the authors' json (the preset before 2e-4)
    her_clip) echo "experiments/fetch_push_her.py --config.critic_target_clip=(-50.0,0.0)" ;;       # OpenAI HER
    her_clip49) echo "experiments/fetch_push_her.py --config.critic_target_clip=(-49.0,0.0)" ;;    # inside tanh's range
    her_linear_clip) echo "experiments/fetch_push_her.py --config.critic_output=linear --config.critic_target_clip=(-50.0,0.0)" ;;  # OpenAI HER's head
    her_torch_init) echo "experiments/fetch_push_her.py --config.network_init=torch" ;;           # the authors' torch init (the preset's)
    her_flax_init) echo "experiments/fetch_push_her.py --config.network_init=flax" ;;             # the preset before issue 23's fix
    uvd_preset) echo "experiments/fetch_push_uvd.py" ;;
    td3_preset) echo "experiments/fetch_push_td3.py" ;;  # Figure 2's third learner (issue 24's aggregate rate)
    *) echo "unknown variant $1" >&2; return 1 ;;
  esac
}

run() {  # VARIANT
  local v=$1 spec cfg
  spec=$(overrides "$v") || return 1
  [ "$SEED:$SEEDS" = 0:8 ] || v=${v}_s${SEED}n${SEEDS}
  local log="$WORK/$v.log"
  cfg=${spec%% *}; rest=${spec#"$cfg"}
  echo "=== $(date -u +%FT%TZ) $v for ${secs}s" >> "$log"
  # shellcheck disable=SC2086
  timeout -s INT -k 60 "$secs" python3 -m vdx.run --config "$cfg$VARIANT_ARG" --workdir "$WORK/$v" \
    --config.num_seeds="$SEEDS" --config.seed="$SEED" --config.num_envs=64 --config.updates_per_train_step=64 \
    --config.num_train_steps="$STEPS" --config.eval_every=250 --config.checkpoint_minutes="$CKPT_MINUTES" \
    $rest $EXTRA >> "$log" 2>&1
  local rc=$?  # (read before the date's command substitution, which resets $?)
  echo "=== $(date -u +%FT%TZ) $v exit $rc" >> "$log"
  [ -f "$WORK/$v/metrics.jsonl" ] && cp "$WORK/$v/metrics.jsonl" "$out/collapse_${v}_metrics.jsonl"
  tail -c 1000000 "$log" > "$out/collapse_${v}.log"
}

for v in "${variants[@]}"; do run "$v" & done
wait
