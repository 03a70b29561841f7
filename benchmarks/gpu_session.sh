#!/usr/bin/env bash
# One device call: the named jobs side by side, each cut by SIGINT at its own budget (SIGKILL 30 s
# later by default, so compile threads cannot hold the call), each log line stamped with its UTC
# time (so the phases' durations are read off the log), everything under ROOT/stage, which a
# collector tars into OUT_DIR/stage.tgz every 60 s and once more at the end: what ran comes back
# even when the call's limit cuts this script (the device brings back 8 files, so one archive).
#
#   bash benchmarks/gpu_session.sh OUT_DIR JOB:SECONDS [JOB:SECONDS ...]
#
# JOBs (all resume from ROOT/... when called again on the same warm machine):
#   humanoid_ppo  brax PPO expert (issue 22) via benchmarks/train_experts.sh; a fresh machine
#                 resumes from .runs/humanoid_ppo_run.tgz (carry it: stage's experts/ holds the
#                 one to keep); PPO_ARGS (default --timesteps 60000000 --num-evals 31). It may
#                 overrun SECONDS by one evaluation interval (up to +120 s), then records demos.
#   collapse      FetchPush variants side by side, 8 seeds each (issue 23), via
#                 benchmarks/fetch_push_collapse.sh: COLLAPSE_VARIANTS (default "her_preset", the
#                 preset after the fix; one process each, so one variant alone gets the card),
#                 COLLAPSE_STEPS (train steps; default the script's 1M env steps per seed),
#                 COLLAPSE_CKPT_MINUTES (default 1.5; a SIGINT saves at the chunk's end anyway),
#                 COLLAPSE_SEEDS (default 8) and COLLAPSE_SEED (config.seed, default 0): a set of
#                 8 seeds as two sets of 4 in two sessions, COLLAPSE_SEEDS=4 and COLLAPSE_SEED=0, 1
#   humanoid_vdi  the headline command, `python -m vdx.run --config experiments/humanoid_vdi.py`,
#                 with 3 seeds (issues 22 and 25; its console log and metrics come back)
#   humanoid_vdi_l2  the headline's config with 6 seeds, vdi.actor_preactivation_l2 [0,0,0,1e-3,1e-3,
#                 1e-3] in one program (issue 25: without the penalty the CPU seed saturated within
#                 1,000 actor updates, as HalfCheetah's did: RESULTS.md, "Humanoid's policy
#                 saturates without the penalty too"); VDI_CKPT_MINUTES as halfcheetah_vdi's
#   halfcheetah_vdi  the HalfCheetah VDI preset (vdi.actor_preactivation_l2 1e-3, margin 3 from update
#                 250k), 3 seeds (issue 25);
#                 VDI_PHYSICS (the env's physics for every vdx.run VDI job but the two grids,
#                 `vdi_run`; default the presets' mjx; warp needs warp-lang as warp_rate does),
#                 VDI_ARGS (more --config.FIELD=VALUE words for those jobs);
#                 VDI_CKPT_MINUTES (default 1.5): its 1.5M-transition buffers make each checkpoint
#                 large, and a SIGINT saves at the chunk's end anyway (given KILL_AFTER for it),
#                 so a chain of calls on one warm machine needs few within a call
#   vdi_grid_a, vdi_grid_b  the 9-seed HalfCheetah VDI actor_preactivation_l2 grids (issue 25;
#                 grid a's first 3 seeds are the preset, the authors' l2 = 0)
#   vdi_margin    6 HalfCheetah VDI seeds in one program, vdi.actor_preactivation_margin swept
#                 over VDI_MARGIN_SWEEP (default [3,3,3,5,5,5]: the preset's margin, seeds 0-2,
#                 beside 5, seeds 3-5), from update VDI_MARGIN_FROM (default 250000, the
#                 exploration drop; before it the plain l2) (issue 25: 2026-12-24's
#                 [0,0,0,3,3,3] made margin 3 the preset, RESULTS.md "The margin from 250k";
#                 from the start the margin let a CPU seed slide to +-1: "The margin from the
#                 start"); VDI_CKPT_MINUTES as halfcheetah_vdi's
#   vdi_rate      HalfCheetah VDI updates/s and cold compile_s at 3 seeds (issue 24):
#                 benchmarks/throughput.py twice, one after the other: no autotuning, then XLA's
#                 defaults (command buffers for WHILE and CONDITIONAL bought nothing: RESULTS.md)
#   vdi_ls        HalfCheetah VDI updates/s at 3 seeds with MJX's line search of 8 steps and of
#                 4 (env_kwargs.ls_iterations; benchmarks/RESULTS.md, "... MJX's line search"), one
#                 process, XLA_FLAGS from VDI_FLAGS (default XLA's defaults)
#   vdi_profile   a VDI train chunk's kernels and device time by named scope, HalfCheetah then
#                 Humanoid, 3 seeds (issue 24): benchmarks/profile_step.py, PROFILE_FLAGS
#   imitation_profile  the same for BC, then GAIL, on HalfCheetah, 3 seeds (issue 24)
#   vdi_chunk     HalfCheetah VDI updates/s at 3 seeds in chunks of 20 and of 2000 train steps,
#                 the 20 before and after each 2000 (issue 24: benchmarks/chunk_phase.py)
#   env_rate      locomotion env steps/s next to brax's (issue 24): benchmarks/env_throughput.py
#   warp_rate     physics mjx against warp (issue 24, item 1), 32/43/25% of the budget: env steps/s
#                 of HalfCheetah-NonExploitable and Hopper at batches 64, 1024 and 8192
#                 (env_throughput.py; with Walker2d too, 35% of 530 s measured one env of three,
#                 2026-12-25), then HalfCheetah VDI's 3-seed rate on each (throughput.py
#                 --variant; its two compiles and the mjx row took 166 s); then, where gymnasium
#                 is installed (fetch-wheels.sh extras), the warp tests on the GPU
#                 (JAX_PLATFORMS=cuda: the suite's conftest picks the CPU, where Warp needs the
#                 compiler warp_parts.sh leaves out). Needs warp-lang in /tmp/site first:
#                 benchmarks/warp_parts.sh (its parts travel over two calls before this)
#   warp_check    MuJoCo Warp on the GPU (issue 24, item 1), at matmul precision highest (the
#                 trainer's: at JAX's default, TF32, HalfCheetah-NonExploitable's warp and mjx
#                 rollouts differed by 0.095 against the CPU's 0.01; at highest they passed,
#                 2026-12-25 07:54), two pytest processes side by side for the whole budget:
#                 gymnasium's fidelity checks on warp, and the warp-vs-mjx tests then gymnasium's
#                 checks of mjx (the reference); needs warp-lang as warp_rate does
#   warp_gym      the [gym] group of warp_check alone (gymnasium's fidelity checks on warp, the
#                 headline's Humanoid-NonExploitable first), to run beside a warp training run
#                 whose physics it checks
#   warp_humanoid  Humanoid VDI's 3-seed rate on mjx (45% of the budget), then on warp (55%), two
#                 throughput.py runs (issues 24, 25: the headline's env on warp since its contact
#                 cost reads Warp's own cfrc_ext; the mjx rate was 221 updates/s per seed, its
#                 compile 97.6 s, H200; both compiled in one run were not done in 440 s,
#                 2026-12-25 08:02); needs warp-lang as warp_rate does
#
# Lessons of the 2026-12-21 call (benchmarks/RESULTS.md, GPU ledger): five processes compiling at
# once on 16 cores left every one compiling after 330 s, so run one or two jobs per call for what
# must finish, and keep the largest budget about 60 s under the call's limit.
# env: ROOT (default /root), SMOKE=1 (smoke configs and tiny sizes: a CPU check of this script),
# KILL_AFTER (default 30): seconds from a job's SIGINT to its SIGKILL; the SIGINT lets the chunk in
# progress finish and save, so a job whose chunk takes longer needs more (HalfCheetah VDI's chunk
# of 2,000 train steps takes about 54 s on an H200, then its evaluation and checkpoint)
#
# The next session (after 2026-12-25 13:19's: six failed starts left 1,049 s, too little for the
# chain below, so Figure 2's three FetchPush learners ran side by side instead, 3,067 updates/s
# for the card, and BC's profile; benchmarks/RESULTS.md, "Figure 2's FetchPush runs side by side")
#   here:    git rev-parse --short HEAD > .commit; carry .jax-cache only for Humanoid's programs
#   calls 1, 2 (carry [".warp"], one part each, back to back): bash benchmarks/warp_parts.sh stash
#   call 3 (carry [".whl", ".commit"]; <the wheel install>; bash benchmarks/warp_parts.sh install
#            && ...): KILL_AFTER=90 VDI_CKPT_MINUTES=4 VDI_PHYSICS=warp
#            VDI_ARGS=--config.eval_every=4000 bash benchmarks/gpu_session.sh $OUT halfcheetah_vdi:480
#   calls 4, 5 on the warm machine (export PYTHONPATH=/tmp/site:$PWD; the same line, :490, then
#            what is left less 110): each resumes from ROOT/halfcheetah_vdi, so the chain is the
#            GPU check of warp's resume fix too. If the runner keeps throughput.py's 809 updates/s
#            per seed (3 seeds, warp, H200), with an evaluation per 40k updates, the HalfCheetah
#            preset gets to about 900k of its 1M updates; at the 74% of it the mjx runner kept,
#            650k. That is issue 25's "every seed >= 0.8" (the margin's 3 seeds were 0.790,
#            0.770, 0.865 at 480k). A machine lost mid-way takes the stash: the two stashes again
#   or (issue 23): COLLAPSE_VARIANTS=uvd_preset COLLAPSE_SEEDS=4 COLLAPSE_SEED=0
#            COLLAPSE_CKPT_MINUTES=4 ... collapse:540, chained (UVD alone: do its two over-estimating
#            seeds of the side-by-side run come back?); the HER preset's two sets of 4 likewise
#   GAIL's profile needs a call of its own (imitation_profile's half was cut writing the trace)
#
# A session's 30 device minutes, for example (after 2026-12-24 23:54's: 6 HalfCheetah VDI seeds
# alone on an H100 over three chained calls reached 480k updates per seed at 39.1 train steps/s;
# margin 3 from 250k lifted its 3 seeds to 0.790, 0.770, 0.865, so it is the preset now:
# benchmarks/RESULTS.md, "The margin from 250k"):
#   here:    git rev-parse --short HEAD > .commit; the last session's compile cache, if it
#            brought one back: rm -rf .jax-cache && mkdir .jax-cache && tar xzf
#            FILES_AT/jax-cache.tgz -C .jax-cache (a cache of another card misses, harmlessly)
#   (2026-12-24 18:31's call ran vdi_profile beside halfcheetah_vdi: the run's chunks slowed to 27
#   train steps/s, its last chunk overran KILL_AFTER, and the profile came back empty. Run the
#   VDI chain alone.)
#   calls 1-3 (carry [".whl", ".commit", ".jax-cache"], <the wheel install> first; issue 25):
#            KILL_AFTER=90 VDI_CKPT_MINUTES=4 bash benchmarks/gpu_session.sh $OUT
#            vdi_margin:470 in a 600-s call, then vdi_margin:480 on the warm machine (each
#            resumes from ROOT/vdi_margin), then KILL_AFTER=75 ... vdi_margin:515 (the three
#            ended at 497, 492 and 546 s and left 218 s). Six seeds in one program: the
#            preset's margin 3 (seeds 0-2: are 3 more of its seeds at 0.8?) beside margin 5
#            (seeds 3-5: does freeing |x| up to 5 let the actions, 13-17% past tanh(3) at margin
#            3 against the expert's 58%, and the speed grow further?), both from 250k. About
#            480k updates. A machine taken back mid-chain takes the run's disk: commit what
#            came back (stage.tgz every 60 s) and start over in the next session.
#            `vdi_rate:300` for throughput.py's row and cold compile_s, if a call's worth is
#            left at the end (its program is the preset's at 3 seeds)
#   the Humanoid session (issue 25; after the HalfCheetah one, or instead of it if that is
#            done): KILL_AFTER=120 VDI_CKPT_MINUTES=4 bash benchmarks/gpu_session.sh $OUT
#            humanoid_vdi_l2:450, then :450 and what is left less 120 s, chained on the warm
#            machine as vdi_margin's (the job's chunks are 1,000 train steps, about 60 s at 3
#            seeds on an H200, more at 6: KILL_AFTER covers one, its evaluation and a
#            checkpoint; the first chunk's steps/s says whether 120 is enough). Does l2 1e-3 keep
#            its actions off +-1 on the GPU as on the CPU, and do its seeds fall less?
#   issue 24 (a session of its own, or what is left): vdi_chunk:400 (the runner's 2,000-step
#            chunk against a 20-step chunk before and after it, one process; about 64 + 40 s of
#            compiles and 2 x 55 s of long chunks), then vdi_profile:440 (the update's scopes,
#            without command buffers)
#   issue 24's item 1, MuJoCo Warp (physics="warp", built and checked on the CPU): here
#            `bash benchmarks/warp_parts.sh split` and `bash ../shared/device/fetch-wheels.sh
#            gymnasium==1.4.0 farama-notifications cloudpickle`; then two calls with carry
#            [".warp"] holding one part each (`bash benchmarks/warp_parts.sh stash`, seconds),
#            then carry [".whl", ".commit"]: <the wheel install>; bash benchmarks/warp_parts.sh
#            install && bash benchmarks/gpu_session.sh $OUT warp_rate:540
#   issue 23's item 3, UVD on the GPU (never measured): COLLAPSE_VARIANTS=uvd_preset
#            COLLAPSE_CKPT_MINUTES=30 bash benchmarks/gpu_session.sh $OUT collapse:540, chained
#            the same way (about 600k env steps per seed in a session at UVD's rate); the 1M mark
#            of HER as two sets of 4 seeds, one per session: COLLAPSE_SEEDS=4 COLLAPSE_SEED=0
#            (then 1) with COLLAPSE_VARIANTS=her_preset (1M fits when the first chunk makes
#            >= 11.5 train steps/s); plot_fetch_seeds.py --run "her:preset=A+B" joins them
#   issue 24's item 2, Figure 2's FetchPush runs on one card (3 learners x 5 seeds, one process
#            each): COLLAPSE_VARIANTS="td3_preset her_preset uvd_preset" COLLAPSE_SEEDS=5 bash
#            benchmarks/gpu_session.sh $OUT collapse:540; the aggregate updates/s is the sum over
#            the three of steps_per_second x 64 updates x 5 seeds in the chunks that overlap
set -u
out=${1:?OUT_DIR}; shift
[ $# -gt 0 ] || { echo "usage: gpu_session.sh OUT_DIR JOB:SECONDS [...]" >&2; exit 2; }
JOBS=" humanoid_ppo humanoid_vdi humanoid_vdi_l2 halfcheetah_vdi collapse vdi_grid_a vdi_grid_b vdi_margin vdi_rate vdi_ls vdi_profile imitation_profile vdi_chunk env_rate warp_rate warp_check warp_gym warp_humanoid "
for spec in "$@"; do  # every job checked before any starts
  name=${spec%%:*}; secs=${spec#*:}
  [[ $JOBS == *" $name "* ]] || {
    echo "gpu_session.sh: unknown job $name; accepted:${JOBS% }" >&2; exit 2; }
  [[ $secs =~ ^[0-9]+$ ]] || { echo "gpu_session.sh: $spec: SECONDS must be a whole number" >&2; exit 2; }
done

ROOT=${ROOT:-/root}
SMOKE=${SMOKE:-}
stage=$ROOT/stage
mkdir -p "$stage" "$out"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$ROOT/jax-cache}
# the persistent compile cache of an earlier session, carried (carry [".whl", ".commit",
# ".jax-cache"]): a fresh machine then loads the programs it compiled instead of compiling them
# (its keys hold the program, jax's version, the card and the flags, so a changed program or
# another card misses and compiles as before); OUT_DIR/jax-cache.tgz brings it back at the end
if [ -d .jax-cache ]; then
  mkdir -p "$JAX_COMPILATION_CACHE_DIR" && cp -rn .jax-cache/. "$JAX_COMPILATION_CACHE_DIR/"
fi
# MuJoCo Warp's kernel cache: its kernels compile at a warp program's first run (36 modules for
# Humanoid, whose first rollout took 41.9 s on this project's CPU, 7.8 s from the cache).
# warp_parts.sh install fills it from a stashed warp-cache.tgz; OUT_DIR/warp-cache.tgz brings it
# back at the end, as the compile cache
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$ROOT/warp-cache}
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total \
  --format=csv,noheader > "$stage/card.txt"
# the commit measured: the device's copy of the tree may carry a stale .git, so .commit (written
# here before the call, `git rev-parse --short HEAD > .commit`, and carried: carry [".whl",
# ".commit"]) comes first; throughput.py and train_experts.sh read it
export VDX_COMMIT=${VDX_COMMIT:-$(cat .commit 2>/dev/null || git rev-parse --short HEAD 2>/dev/null)}
echo "commit $VDX_COMMIT" >> "$stage/card.txt"
echo "start $(date -u +%FT%TZ) jobs $*" >> "$stage/card.txt"

collect() {  # the runners' metrics and configs (a run dir for vdx.plot) into stage, stage into
  local run f  # OUT (atomically); each vdx.run job's workdir is ROOT/<job>
  for run in humanoid_vdi humanoid_vdi_l2 halfcheetah_vdi vdi_grid_a vdi_grid_b vdi_margin; do
    for f in metrics.jsonl config.json; do
      [ -f "$ROOT/$run/$f" ] && cp "$ROOT/$run/$f" "$stage/${run}_$f"
    done
  done
  tar czf "$out/.stage.tgz" -C "$stage" . 2>/dev/null && mv "$out/.stage.tgz" "$out/stage.tgz"
}

cfg() { echo "experiments/$1.py${SMOKE:+:smoke}"; }
budget() { timeout -s INT -k "${KILL_AFTER:-30}" "$@"; }  # KILL_AFTER: the SIGKILL's delay
# the warp jobs' tests run on the card (the suite's conftest would pick the CPU), under SMOKE here
test_platform=$([ -n "$SMOKE" ] && echo cpu || echo cuda)
locomotion_tests() {  # SECONDS EXPR: tests/test_locomotion.py -k EXPR there, one line per test
  # as it ends (-v, streamed: each line stamped, and what a budget's cut leaves); Warp's repeated
  # warning lines (the contact test's "broadphase overflow" on purpose) and gymnasium's
  # settotalmass notes left out of the log
  JAX_PLATFORMS=$test_platform budget "$1" python3 -m pytest -v -p no:cacheprovider \
    tests/test_locomotion.py -s --tb=short -k "$2" 2>&1 \
    | grep --line-buffered -v -E \
      "^Module |limit reached|To disable|settotalmass|broadphase overflow|^[0-9:]* *$"
}
need_warp() {  # JOB: status 1, and a line, unless warp-lang imports here
  python3 -c "import warp" 2>/dev/null && return 0
  echo "$1: no warp-lang here: bash benchmarks/warp_parts.sh install first"; return 1
}

# XLA's compile-time lever left in jax 0.11's XLA: no autotuning (issue 24; its
# --xla_gpu_enable_llvm_module_compilation_parallelism is an unknown flag there, fatal at start:
# benchmarks/RESULTS.md, GPU ledger, 2026-12-24 05:56)
fast_flags="--xla_gpu_autotune_level=0"
# the 3-seed VDI rate of TASK's preset (vdi_rate, vdi_ls, the warp jobs): the presets' 100 envs and
# 10 updates; sets the array rate_cmd (HalfCheetah's unless a job sets another in its subshell)
set_rate_cmd() {
  rate_cmd=(python3 benchmarks/throughput.py --config "$(cfg "$1_vdi")" --seeds 3
            --out "$stage/throughput_vdi_$1.json" --append)
  if [ -n "$SMOKE" ]; then rate_cmd+=(--envs 4 --set updates_per_train_step=2 --chunk 2 --repeats 1)
  else rate_cmd+=(--envs 100 --set updates_per_train_step=10 --chunk 200 --repeats 2); fi
}
set_rate_cmd halfcheetah
vdi_run() {  # SECONDS ARGS: `python3 -m vdx.run ARGS` within SECONDS, on VDI_PHYSICS if set,
  # then VDI_ARGS (more --config.FIELD=VALUE words, e.g. --config.eval_every=4000)
  # shellcheck disable=SC2086
  budget "$1" python3 -m vdx.run "${@:2}" ${VDI_PHYSICS:+--config.env_kwargs.physics="$VDI_PHYSICS"} \
    ${VDI_ARGS:-}
}

job() {  # NAME SECONDS
  local name=$1 secs=$2 grid
  case $name in
    humanoid_ppo)
      local ppo_args=${PPO_ARGS:---timesteps 60000000 --num-evals 31}
      [ -n "$SMOKE" ] && ppo_args="--timesteps 2000 --num-envs 8 --num-evals 2"
      PPO_ARGS=$ppo_args WORK=$ROOT/vdx-experts EPISODES=$([ -n "$SMOKE" ] && echo 1 || echo 20) \
        bash benchmarks/train_experts.sh "$stage/experts" "humanoid_ppo:$secs" ;;
    collapse)
      local variants
      read -r -a variants <<< "${COLLAPSE_VARIANTS:-her_preset}"
      WORK=$ROOT/vdx-collapse VARIANT_ARG=${SMOKE:+:smoke} SEED=${COLLAPSE_SEED:-0} \
        SEEDS=${COLLAPSE_SEEDS:-$([ -n "$SMOKE" ] && echo 2 || echo 8)} \
        STEPS=${COLLAPSE_STEPS:-${SMOKE:+20}} CKPT_MINUTES=${COLLAPSE_CKPT_MINUTES:-1.5} \
        bash benchmarks/fetch_push_collapse.sh "$stage/collapse" "$secs" "${variants[@]}" ;;
    humanoid_vdi)
      vdi_run "$secs" --config "$(cfg humanoid_vdi)" --workdir "$ROOT/humanoid_vdi" \
        --config.num_seeds=3 --config.checkpoint_minutes=1.5 ;;
    humanoid_vdi_l2)  # chunks (= evaluations) of 1,000 train steps, not 2,000: a SIGINT waits
      # for the chunk in progress, and 2,000 took 115 s at 3 seeds (H200)
      vdi_run "$secs" --config "$(cfg humanoid_vdi)" --workdir "$ROOT/$name" \
        --config.num_seeds=6 --config.sweep.actor_preactivation_l2='[0,0,0,1e-3,1e-3,1e-3]' \
        --config.checkpoint_minutes="${VDI_CKPT_MINUTES:-1.5}" \
        --config.eval_every="$([ -n "$SMOKE" ] && echo 100 || echo 1000)" ;;
    halfcheetah_vdi)
      vdi_run "$secs" --config "$(cfg halfcheetah_vdi)" --workdir "$ROOT/halfcheetah_vdi" \
        --config.num_seeds=3 --config.checkpoint_minutes="${VDI_CKPT_MINUTES:-1.5}" ;;
    vdi_grid_a|vdi_grid_b)
      [ "$name" = vdi_grid_a ] && grid='[0,0,0,1e-3,1e-3,1e-3,1e-2,1e-2,1e-2]' ||
        grid='[3e-3,3e-3,3e-3,3e-2,3e-2,3e-2,1e-1,1e-1,1e-1]'
      budget "$secs" python3 -m vdx.run --config "$(cfg halfcheetah_vdi)" \
        --workdir "$ROOT/$name" --config.num_seeds=9 \
        --config.sweep.actor_preactivation_l2="$grid" --config.checkpoint_minutes=1.5 ;;
    vdi_margin)  # 6 seeds, the margin swept over VDI_MARGIN_SWEEP from VDI_MARGIN_FROM on,
      # all l2 1e-3
      vdi_run "$secs" --config "$(cfg halfcheetah_vdi)" --workdir "$ROOT/$name" \
        --config.num_seeds=6 --config.sweep.actor_preactivation_margin="${VDI_MARGIN_SWEEP:-[3,3,3,5,5,5]}" \
        --config.vdi.actor_preactivation_margin_from="${VDI_MARGIN_FROM:-$([ -n "$SMOKE" ] && echo 50 || echo 250000)}" \
        --config.checkpoint_minutes="${VDI_CKPT_MINUTES:-1.5}" ;;
    vdi_rate)  # twice, one after the other, half the budget each, no persistent cache
      # (compile_s is a cold compile): no autotuning, then XLA's defaults. (Command buffers for
      # WHILE and CONDITIONAL bought nothing: 547 against 544 updates/s per seed, RESULTS.md)
      local flags
      for flags in "$fast_flags" ""; do
        XLA_FLAGS=$flags budget $((secs / 2)) env -u JAX_COMPILATION_CACHE_DIR "${rate_cmd[@]}"
      done ;;
    vdi_ls)  # HalfCheetah VDI at 3 seeds, MJX's line search of 8 steps (the env's default)
      # and of 4, one process, under VDI_FLAGS (default: XLA's defaults)
      XLA_FLAGS=${VDI_FLAGS-} budget "$secs" env -u JAX_COMPILATION_CACHE_DIR \
        "${rate_cmd[@]}" --variant ls8 --variant ls4:env_kwargs.ls_iterations=4 ;;
    vdi_profile)  # where a VDI update's device time and kernels go, by named scope
      # (benchmarks/profile_step.py): HalfCheetah, then Humanoid, half the budget each, under
      # PROFILE_FLAGS (default: no command buffers, whose kernels carry no op name, so XLA's
      # defaults left 94% of the 2026-12-24 profile unattributed); 5-step chunks, since without
      # command buffers a 20-step chunk's perfetto JSON was still being written after 235 s
      # (benchmarks/RESULTS.md, "The preset from scratch a third time")
      if [ -n "$SMOKE" ]; then set -- --envs 4 --set updates_per_train_step=2 --chunk 2
      else set -- --envs 100 --set updates_per_train_step=10 --chunk 5; fi
      local task
      for task in halfcheetah humanoid; do
        XLA_FLAGS=${PROFILE_FLAGS---xla_gpu_enable_command_buffer=} budget $((secs / 2)) \
          python3 benchmarks/profile_step.py --config "$(cfg "${task}_vdi")" \
          --seeds 3 "$@" --out "$stage/profile_vdi_$task.json"
      done ;;
    imitation_profile)  # the same for BC, then GAIL, on HalfCheetah at 3 seeds (issue 24),
      # half the budget each: BC with VDI's 100 envs and 10 updates per train step, GAIL with
      # its 256 envs, a train step one PPO iteration (64 env steps per env; its one update per
      # train step set, as throughput.build would make it one per env step)
      local spec cfgname sizes
      for spec in "bc:--envs 100 --set updates_per_train_step=10 --chunk 5" \
                  "gail:--envs 256 --set updates_per_train_step=1 --chunk 2"; do
        cfgname=${spec%%:*}; read -r -a sizes <<< "${spec#*:}"
        [ -n "$SMOKE" ] && sizes=(--envs 4 --set updates_per_train_step=1 --chunk 2)
        XLA_FLAGS=${PROFILE_FLAGS---xla_gpu_enable_command_buffer=} budget $((secs / 2)) \
          python3 benchmarks/profile_step.py --config "$(cfg "halfcheetah_$cfgname")" \
          --seeds 3 "${sizes[@]}" --out "$stage/profile_${cfgname}_halfcheetah.json"
      done ;;
    vdi_chunk)  # HalfCheetah VDI at 3 seeds in one process (benchmarks/chunk_phase.py): a
      # 20-step chunk past the burn-ins, then twice a 2000-step chunk (the runner's eval_every)
      # and the 20-step one after it. The runner made 37 train steps/s where a 20-step chunk just
      # past the burn-ins made 50 (2026-12-24, H200): the chunk's length, or the phase?
      local sizes=(--envs 100 --set updates_per_train_step=10 --short 20 --long 2000)
      [ -n "$SMOKE" ] && sizes=(--envs 4 --set updates_per_train_step=2 --short 2 --long 6)
      budget "$secs" python3 benchmarks/chunk_phase.py --config "$(cfg halfcheetah_vdi)" \
        --seeds 3 "${sizes[@]}" --legs 2 --out "$stage/chunk_phase_vdi_halfcheetah.json" ;;
    env_rate)
      if [ -n "$SMOKE" ]; then set -- --envs HalfCheetah --batches 4 --steps 2 --no-latency
      else set -- --suite locomotion --batches 1 1024 8192; fi
      budget "$secs" python3 benchmarks/env_throughput.py "$@" --time-budget $((secs * 8 / 10)) \
        --out-dir "$stage/env_rate" ;;
    warp_rate)
      need_warp "$name" || return 0
      local specs=() e
      for e in HalfCheetah-NonExploitable Hopper; do  # (Ant and Humanoid not timed here)
        specs+=("$e" "$e:physics=warp"); done
      if [ -n "$SMOKE" ]; then set -- --envs HalfCheetah HalfCheetah:physics=warp --batches 4 \
        --steps 2 --no-latency
      else set -- --envs "${specs[@]}" --batches 64 1024 8192; fi
      budget $((secs * 32 / 100)) python3 benchmarks/env_throughput.py "$@" \
        --time-budget $((secs * 26 / 100)) --out-dir "$stage/warp_rate"
      budget $((secs * 43 / 100)) "${rate_cmd[@]}" --variant mjx \
        --variant warp:env_kwargs.physics=warp
      if python3 -c "import gymnasium.envs.mujoco" 2>/dev/null; then
        locomotion_tests $((secs * 25 / 100)) warp
      else echo "warp_rate: no gymnasium here: the fidelity tests on warp need it (fetch-wheels.sh extras)"; fi ;;
    warp_check)  # two pytest processes side by side for the whole budget (one alone was cut
      # after about 4 tests in 189 s, 2026-12-25): gymnasium's checks on warp; warp against mjx,
      # then gymnasium's checks of mjx (the reference); each line prefixed with its group
      need_warp "$name" || return 0
      export JAX_DEFAULT_MATMUL_PRECISION=highest
      local t0=$SECONDS
      job warp_gym "$secs" | sed -u 's/^/[gym] /' &
      { locomotion_tests "$secs" "warp and not gymnasium"
        left=$((secs - SECONDS + t0))  # what the group's budget has left
        [ "$left" -gt 0 ] && locomotion_tests "$left" \
          "test_env and (Humanoid-NonExploitable or HalfCheetah or Hopper or Walker2d)"
      } | sed -u 's/^/[mjx] /' &
      wait ;;
    warp_gym)  # warp_check's [gym] group alone
      need_warp "$name" || return 0
      JAX_DEFAULT_MATMUL_PRECISION=highest locomotion_tests "$secs" "warp and gymnasium" ;;
    warp_humanoid)  # the headline's env on each physics: Humanoid VDI's 3-seed rate, mjx first
      # (both in one throughput.py, 2026-12-25, were still compiling after 440 s: so two runs,
      # each row written as it is timed)
      need_warp "$name" || return 0
      set_rate_cmd humanoid
      budget $((secs * 45 / 100)) "${rate_cmd[@]}" --variant mjx
      budget $((secs * 55 / 100)) "${rate_cmd[@]}" --variant warp:env_kwargs.physics=warp ;;
  esac
}

stamp() {  # each line of a job's log prefixed with the UTC time it came (phase durations)
  local line TZ=UTC
  while IFS= read -r line; do printf '%(%H:%M:%S)T %s\n' -1 "$line"; done
}

pids=()
for spec in "$@"; do
  job "${spec%%:*}" "${spec#*:}" 2>&1 | stamp > "$stage/${spec%%:*}.log" &
  pids+=($!)
done
( while sleep 60; do collect; done ) > /dev/null 2>&1 &
collector=$!
trap 'collect' EXIT
wait "${pids[@]}"
pkill -P "$collector" 2>/dev/null; kill "$collector" 2>/dev/null
echo "end $(date -u +%FT%TZ)" >> "$stage/card.txt"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=utilization.gpu,memory.used \
  --format=csv,noheader >> "$stage/card.txt"
collect
bring_back() {  # NAME DIR: DIR as OUT_DIR/NAME.tgz, if it fits one file back (16 MiB)
  [ -d "$2" ] || return 0
  tar czf "$ROOT/$1.tgz" -C "$2" .
  if [ "$(stat -c %s "$ROOT/$1.tgz")" -le $((15 * 1024 * 1024)) ]; then
    mv "$ROOT/$1.tgz" "$out/$1.tgz"
  else
    echo "$1.tgz not brought back: $(du -h "$ROOT/$1.tgz" | cut -f1), over 15 MiB" >&2
  fi
}
# the caches for the next session's fresh machine: here, rm -rf .jax-cache && mkdir .jax-cache
# && tar xzf FILES_AT/jax-cache.tgz -C .jax-cache (carried); FILES_AT/warp-cache.tgz goes into
# .warp/ beside a part, for warp_parts.sh stash and install
bring_back jax-cache "$JAX_COMPILATION_CACHE_DIR"
bring_back warp-cache "$WARP_CACHE_PATH"
cat "$stage/card.txt"; du -sh "$out/stage.tgz"
for spec in "$@"; do echo "== ${spec%%:*}"; tail -n 6 "$stage/${spec%%:*}.log" | cut -c1-300; done
