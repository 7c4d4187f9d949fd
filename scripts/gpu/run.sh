#!/usr/bin/env bash
# The benchmark rows of docs/benchmarks.md, one JSON per row:
#
#   bash scripts/gpu/run.sh ROW [ROW ...]          # e.g. bash scripts/gpu/run.sh env farm_paper
#   bash scripts/gpu/run.sh all                    # every row below, in this order
#   SMOKE=1 bash scripts/gpu/run.sh all            # tiny sizes, to check the commands on a CPU
#
# Each row writes $OUT/ROW_CARD.json (OUT defaults to results/bench, or to /tmp/bottlefarm_smoke
# with SMOKE=1; CARD is the accelerator's short name: h100, h200, h100x2 for two cards, cpu).
# Every timed row is cold: a fresh process with its own empty compilation cache under
# $CACHE/ROW ($CACHE defaults to .cache/bench), except farm_paper_warm, which reruns the study on
# the caches that farm_paper or study_paper filled (a researcher's second run).
#
# Rows:
#   env                   bottlefarm bench env, unscrew_thread at 1k, 4k, 16k and 32k worlds
#   env_ls2               the same at 16k worlds with the default 8 line-search iterations and
#                         with 2, one after the other (the solver's cost of the grip's convergence)
#   env_integrator        the same at 16k worlds at the studies' step (8 x 1/80 s, ramped), Euler and
#                         implicitfast one after the other (the cost of the studies' integrator)
#   farm_paper            bench farm, configs/paper.yaml (100 runs DR), with the SB3 baseline
#   farm_paper_repeat     the same study in a second fresh process, own empty cache, no SB3
#   farm_paper_warm       the same study on farm_paper's (or study_paper's) filled caches, no SB3
#   farm_kinematic        bench farm, configs/paper_kinematic.yaml, with the SB3 baseline
#   farm_no_dr            bench farm, configs/paper_no_dr.yaml (arm dynamics), no SB3
#   farm_paper_stepped    farm_paper with stepped servo targets at 12 x 1/120 s, no SB3 (the DR
#                         studies' physics before their ramped 8 x 1/80 s)
#   farm_no_dr_stepped    farm_no_dr with stepped targets at the default 25 x 4 ms under Euler
#                         (paper_no_dr.yaml's physics before its ramped 10 x 1/100 s)
#   farm_paper_autotune0  farm_paper with XLA_FLAGS=--xla_gpu_autotune_level=0, no SB3
#   farm_paper_par16      farm_paper with XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16
#   farm_paper_cmdbuf     farm_paper with while loops as CUDA-graph nodes
#                         (XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL)
#   compile_flags         scripts/gpu/compile_flags.py configs/paper.yaml: bare mjx.step at the DR
#                         study's width compiled cold under XLA flag sets, one fresh process each
#   profile_chunk         scripts/gpu/profile_chunk.py configs/paper.yaml: compile and run time
#                         of the update's pieces
#   profile_env           profile_chunk's env step and its parts only (PROFILE_PIECES=env)
#   profile_ik            profile_chunk's env step and its Eq. 2 and IK only (PROFILE_PIECES=command)
#   startup_timeline      scripts/gpu/startup_timeline.py configs/paper.yaml, cold: the farm's start-up
#                         steps as they overlap, as the farm orders them and with the init started
#                         after the collect trace (STARTUP_ORDER=after_trace), one fresh process each
#   study_paper           the DR study trained with every result written (bench farm --results-out),
#                         cold, no SB3; its metrics, config, status and checkpoints packed into
#                         $OUT/study_paper_CARD.tgz (the data of Fig. 10 and of `compare`)
#   study_nominal         the same for configs/paper_nominal.yaml (same scene, no DR)
#   study_full_dr         the same for configs/paper_full_dr.yaml (pitch/friction, grip and actuation DR)
# A row's time limit is ROW_S seconds if set (e.g. farm_paper_S=300), else the default below.
set -o pipefail
cd "$(dirname "$0")/../.." || exit 1
ALL="env env_ls2 env_integrator farm_paper farm_paper_repeat farm_paper_warm farm_kinematic farm_no_dr
farm_paper_stepped farm_no_dr_stepped farm_paper_autotune0
farm_paper_par16 farm_paper_cmdbuf compile_flags profile_chunk profile_env profile_ik startup_timeline study_paper study_nominal study_full_dr"
[ $# -eq 0 ] && { sed -n '2,/^set -o/p' "$0" | sed '$d'; exit 2; }
[ "$1" = all ] && set -- $ALL
for row in "$@"; do
  case " $(echo $ALL) " in *" $row "*) ;; *) echo "run.sh: unknown row '$row'; rows: $(echo $ALL)" >&2; exit 2;; esac
done

if [ -n "$SMOKE" ]; then OUT="${OUT:-/tmp/bottlefarm_smoke}"; else OUT="${OUT:-results/bench}"; fi
source scripts/gpu/setup.sh || exit 1
mkdir -p "$OUT" && OUT="$(cd "$OUT" && pwd)"
CACHE="${CACHE:-$PWD/.cache/bench}"
CARD="$(card)"
echo "card: $CARD; writing $OUT/ROW_$CARD.json"

# Tiny sizes with SMOKE=1: the same code paths (configs, flags, SB3) in seconds instead of minutes.
if [ -n "$SMOKE" ]; then
  ENV_SIZES="4"; ENV_LS2_SIZES="4"; ENV_STEPS=2
  SETS=(n_runs=2 total_timesteps=128 ppo.n_envs=4 ppo.n_steps=16 ppo.batch_size=32 ppo.n_epochs=2
        chunk_updates=2)
  SB3=(--sb3-steps 64 --sb3-procs 2)
else
  ENV_SIZES="1024 4096 16384 32768"; ENV_LS2_SIZES="16384"; ENV_STEPS=20
  SETS=()
  SB3=(--sb3-steps 2048)
fi

FARM_SETS=(); for kv in "${SETS[@]}"; do FARM_SETS+=(--set "$kv"); done

# limit ROW SECONDS: the row's time limit, ROW_S if set; with SMOKE=1 at least 900 s (CPU compiles).
limit() { local v="${1}_S" s="$2"; [ -n "$SMOKE" ] && [ "$s" -lt 900 ] && s=900; echo "${!v:-$s}"; }
# cold ROW: an empty JAX compilation cache and program cache (train/cache.py keeps its programs
# beside JAX's, in CACHE/ROW_programs) for the row.
cold() { rm -rf "$CACHE/$1" "$CACHE/$1_programs"; export BOTTLEFARM_JAX_CACHE="$CACHE/$1"; }
# xla_ok FLAGS: does this jaxlib accept the flags? (An unknown XLA flag aborts the process.)
xla_ok() { XLA_FLAGS="$1" python3 -c "import jax.numpy as j; j.ones(2).block_until_ready()" >/dev/null 2>&1; }
# farm ROW SECONDS CONFIG [bench farm flags]: one cold `bench farm` into $OUT/ROW_CARD.json,
# its summary lines kept (no progress bar).
farm() {
  local row=$1 s=$2 config=$3; shift 3
  timeout "$s" python3 -m bottlefarm.cli bench farm --config "configs/$config.yaml" \
    --out "$OUT/${row}_$CARD.json" "${FARM_SETS[@]}" "$@" 2>&1 \
    | nowarp | tr '\r' '\n' | grep -v "^ *[0-9]*%\|it/s" | tail -8
}
# study ROW SECONDS CONFIG: a cold `bench farm --results-out` (the study trained and written), then
# the folder without its resume state packed into $OUT/ROW_CARD.tgz.
study() {
  local row=$1 s=$2 config=$3 dir="$OUT/$1"
  rm -rf "$dir"; cold "$row"
  farm "$row" "$s" "$config" --no-sb3 --results-out "$dir" || return
  tar -C "$OUT" --exclude state.npz -czf "$OUT/${row}_$CARD.tgz" "$row" && rm -rf "$dir"
}
# env_pair ROW BENCHMARK KEY1 SETS1 KEY2 SETS2: `bench env` at $ENV_LS2_SIZES worlds under two
# settings (`--set` flags), one after the other in the same call, cold, into one JSON
# $OUT/ROW_CARD.json: {"benchmark": BENCHMARK, KEY1: the first's JSON, KEY2: the second's}.
env_pair() {
  local row=$1 benchmark=$2 key sets files=()
  shift 2
  cold "$row"
  while [ $# -gt 0 ]; do
    key=$1 sets=$2; shift 2
    # shellcheck disable=SC2086  # $sets holds several --set flags
    timeout "$(limit "$row" 150)" python3 -m bottlefarm.cli bench env --batch-sizes $ENV_LS2_SIZES \
      --steps $ENV_STEPS $sets --out "$CACHE/${row}_$key.json" 2>&1 | nowarp || return
    files+=("$key" "$CACHE/${row}_$key.json")
  done
  python3 -c "import json, sys; a = sys.argv[3:]; json.dump({'benchmark': sys.argv[1],
      **{k: json.load(open(f)) for k, f in zip(a[::2], a[1::2])}}, open(sys.argv[2], 'w'), indent=2)" \
    "$benchmark" "$OUT/${row}_$CARD.json" "${files[@]}"
}
flagged() {  # flagged ROW FLAGS: the DR study cold with XLA_FLAGS
  if ! xla_ok "$2"; then echo "$1: this jaxlib does not accept XLA_FLAGS=$2; skipped"; return 1; fi
  cold "$1"; XLA_FLAGS="$2" farm "$1" "$(limit "$1" 150)" paper --no-sb3
}

status=0
for row in "$@"; do
  echo "== $row"
  case $row in
    env)
      cold env
      timeout "$(limit env 400)" python3 -m bottlefarm.cli bench env --batch-sizes $ENV_SIZES \
        --steps $ENV_STEPS --out "$OUT/env_$CARD.json" 2>&1 | nowarp ;;
    env_ls2) env_pair env_ls2 env_ls ls8 "--set mjx_ls_iterations=8" ls2 "--set mjx_ls_iterations=2" ;;
    env_integrator)
      study_step="--set timestep_s=0.0125 --set n_substeps=8 --set ctrl_ramp=true"
      env_pair env_integrator env_integrator euler "$study_step --set integrator=euler" \
        implicitfast "$study_step --set integrator=implicitfast" ;;
    farm_paper) cold farm_paper; farm farm_paper "$(limit farm_paper 300)" paper "${SB3[@]}" ;;
    farm_paper_repeat) cold farm_paper_repeat; farm farm_paper_repeat "$(limit farm_paper_repeat 150)" paper --no-sb3 ;;
    farm_paper_warm)  # on the caches of farm_paper, or of study_paper (the same study) where that ran instead
      from=""; for r in farm_paper study_paper; do [ -d "$CACHE/$r" ] && { from=$r; break; }; done
      if [ -z "$from" ]; then echo "farm_paper_warm: run farm_paper or study_paper first (their caches)"; false
      else echo "farm_paper_warm: on the caches of $from"; export BOTTLEFARM_JAX_CACHE="$CACHE/$from"
        farm farm_paper_warm "$(limit farm_paper_warm 120)" paper --no-sb3; fi ;;
    farm_kinematic) cold farm_kinematic; farm farm_kinematic "$(limit farm_kinematic 150)" paper_kinematic "${SB3[@]}" ;;
    farm_no_dr) cold farm_no_dr; farm farm_no_dr "$(limit farm_no_dr 120)" paper_no_dr --no-sb3 ;;
    farm_paper_stepped) cold farm_paper_stepped; farm farm_paper_stepped "$(limit farm_paper_stepped 150)" paper \
      --no-sb3 --set env_overrides.ctrl_ramp=false --set env_overrides.n_substeps=12 \
      --set env_overrides.timestep_s=0.0083333333 ;;
    farm_no_dr_stepped) cold farm_no_dr_stepped; farm farm_no_dr_stepped "$(limit farm_no_dr_stepped 120)" paper_no_dr \
      --no-sb3 --set env_overrides.ctrl_ramp=false --set env_overrides.n_substeps=25 \
      --set env_overrides.timestep_s=0.004 --set env_overrides.integrator=euler ;;
    farm_paper_autotune0) flagged farm_paper_autotune0 --xla_gpu_autotune_level=0 ;;
    farm_paper_par16) flagged farm_paper_par16 --xla_gpu_force_compilation_parallelism=16 ;;
    farm_paper_cmdbuf) flagged farm_paper_cmdbuf --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL ;;
    compile_flags)
      timeout "$(limit compile_flags 560)" python3 scripts/gpu/compile_flags.py configs/paper.yaml \
        "$OUT/compile_flags_$CARD.json" "${SETS[@]}" 2>&1 | nowarp ;;
    profile_chunk|profile_env|profile_ik)
      export BOTTLEFARM_JAX_CACHE=off
      case $row in profile_env) pieces=env;; profile_ik) pieces=command;; *) pieces=all;; esac
      PROFILE_PIECES=$pieces timeout "$(limit "$row" 300)" python3 scripts/gpu/profile_chunk.py configs/paper.yaml \
        "$OUT/${row}_$CARD.json" "${SETS[@]}" 2>&1 | nowarp ;;
    startup_timeline)
      for order in farm after_trace; do
        cold "startup_timeline_$order"
        STARTUP_ORDER=$order timeout "$(limit startup_timeline 150)" python3 scripts/gpu/startup_timeline.py \
          configs/paper.yaml "$OUT/startup_timeline_${order}_$CARD.json" "${SETS[@]}" 2>&1 | nowarp || break
      done ;;
    study_paper) study study_paper "$(limit study_paper 240)" paper ;;
    study_nominal) study study_nominal "$(limit study_nominal 240)" paper_nominal ;;
    study_full_dr) study study_full_dr "$(limit study_full_dr 240)" paper_full_dr ;;
  esac
  rc=$?
  if [ $rc -ne 0 ]; then echo "$row: failed (exit $rc; 124 = over its time limit)"; status=1; fi
  unset BOTTLEFARM_JAX_CACHE
done
ls -la "$OUT"
exit $status
