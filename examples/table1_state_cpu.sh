#!/usr/bin/env bash
# Table I on a CPU, in CALVIN's state-observation setting (robot_obs + scene_obs, no cameras):
#   collect scene-D play without cameras -> stage 1 (skill prior, eq. 2) -> SPIL, SPIL w/o base skills and HULC
#   on the same data with the same number of windows seen -> lerobot-eval on CALVIN's 1000 official chains
#   (--env.obs_type=state) -> the Table I block (lerobot-spil-report --row ...).
# Every stage resumes: a finished stage is skipped (its checkpoint / eval_info.json exists), an interrupted
# training continues from its last checkpoint (lerobot-train --resume), the collector from its last episode.
#   bash examples/table1_state_cpu.sh            (or: make table1-cpu)
# Knobs (environment): TABLE1_OUT, TABLE1_FRAMES, TABLE1_EPISODE_FRAMES (play episode length, default 200),
# TABLE1_LANG_FRACTION (share of annotation window starts labelled, default 0.015: on the default 500,000 frames
# 5,138 language episodes of 1,913 distinct demonstrations; TABLE1_FRAMES=100000 TABLE1_LANG_FRACTION=0.05 is the
# earlier 463-demonstration data; README: Table I), TABLE1_RECIPE (stage-2 recipe, "language" or "paper", below),
# TABLE1_LANG_WINDOW (annotation window in frames, default CALVIN's 64; 96 labels the expert's block turns, which
# 64 almost never does, but took SPIL from 0.18 to 0.06: README, Table I),
# TABLE1_HOME_PROB (share of the gaps between tasks where the play returns to the eval start pose, default 0: at 0.8
# under the old recipe SPIL scored 0.06 on both seeds, against 0.18 and 0.00 without; at 0.5 under today's, 16,000
# steps, 0.25 (0.11) against 0.55 (0.05); README: Table I),
# TABLE1_BLOCK_TURN_SPEED and TABLE1_BLOCK_TURN_RAMP (the expert's block-turn yaw rate and ramp, default the
# collector's 0.3 and 15, too slow for the annotator to label many turns; 1.0 and 8 label 1,133, but SPIL scored
# 0.11 (0.02) on that data over three seeds against 0.43 (0.08): README, Table I),
# TABLE1_CHAINS, TABLE1_SEEDS ("0 1 2" for mean (std) over seeds), TABLE1_METHODS (subset of
# "spil spil_no_base hulc"), TABLE1_EVAL_BATCH, TABLE1_JOBS (train-then-eval jobs side by side, default 2: on two
# cores, one torch thread each, each trains as fast as one two-thread job alone, so stage 2 takes half the time);
# TABLE1_PRIOR_STEPS, TABLE1_STEPS and TABLE1_SAVE_FREQ override the presets' step counts
# (skill_prior_state_cpu.yaml, spil_/hulc_state_cpu.yaml).
set -euo pipefail
OUT=${TABLE1_OUT:-outputs/table1_state}
FRAMES=${TABLE1_FRAMES:-500000}  # 1,913 distinct demonstrations at 1.5% labelled (100k at 5%: 463)
EPISODE_FRAMES=${TABLE1_EPISODE_FRAMES:-200}  # each play episode starts at CALVIN's eval start pose (README: Table I)
HOME_PROB=${TABLE1_HOME_PROB:-0}  # > 0: tasks start there too (--home-prob); made SPIL worse at 0.8 and 0.5
LANG_WINDOW=${TABLE1_LANG_WINDOW:-64}  # annotation window, frames (CALVIN's; README: Table I)
LANG_FRACTION=${TABLE1_LANG_FRACTION:-0.015}  # share of window starts labelled (CALVIN: 0.01)
TURN_ARGS=(${TABLE1_BLOCK_TURN_SPEED:+--block-turn-speed "$TABLE1_BLOCK_TURN_SPEED"}
           ${TABLE1_BLOCK_TURN_RAMP:+--block-turn-ramp "$TABLE1_BLOCK_TURN_RAMP"})  # empty: the collector's
PRIOR_STEPS=${TABLE1_PRIOR_STEPS:-}  # empty: the preset's
STEPS=${TABLE1_STEPS:-}
SAVE_FREQ=${TABLE1_SAVE_FREQ:-}
CHAINS=${TABLE1_CHAINS:-1000}
SEEDS=${TABLE1_SEEDS:-0}
METHODS=${TABLE1_METHODS:-spil spil_no_base hulc}
EVAL_BATCH=${TABLE1_EVAL_BATCH:-4}
JOBS=${TABLE1_JOBS:-2}  # (method, seed) jobs side by side in stage 2 + eval
# Stage-2 recipe, the same for every method. "language": language windows only (32 a step), padded frames left
# out of the loss, LR cosine-decayed to 1% (on the 500k data, 1000 chains, seeds 0 and 1: SPIL 0.39 (0.06),
# SPIL w/o base skills 0.40 (seed 0), HULC 0.33 (0.14); with "paper" 0.07 (0.03), 0.06 and 0.09; README: Table I).
# "paper": Algorithm 2's 16 play + 16 language windows, repeat padding, constant LR (the presets).
RECIPE=${TABLE1_RECIPE:-language}
case $RECIPE in
  language) RECIPE_ARGS=(--policy.play_batch_size=0 --policy.language_batch_size=32 --policy.window_padding=mask
                         --policy.lr_schedule=cosine) ;;
  paper) RECIPE_ARGS=() ;;
  *) echo "TABLE1_RECIPE: unknown recipe $RECIPE (expected language or paper)" >&2; exit 2 ;;
esac
# The methods: Table I row, stage-2 preset, whether it takes the stage-1 prior (--policy.skill_prior_path), and
# further lerobot-train args. The rows differ only here (the job pool below also starts hulc first, for speed).
declare -A ROW=([spil]="SPIL" [spil_no_base]="SPIL w/o base skills" [hulc]="HULC")
declare -A PRESET=([spil]=spil_state_cpu [spil_no_base]=spil_state_cpu [hulc]=hulc_state_cpu)
declare -A USES_PRIOR=([spil]=1 [spil_no_base]=1 [hulc]=0)
declare -A EXTRA_ARGS=([spil]="" [spil_no_base]="--policy.use_base_skills=false" [hulc]="")
# Bad knobs stop the script before anything runs.
for method in $METHODS; do
  if [[ ! -v ROW[$method] ]]; then
    echo "TABLE1_METHODS: unknown method $method (expected one of: ${!ROW[*]})" >&2; exit 2
  fi
done
if [[ -z ${METHODS// /} || -z ${SEEDS// /} ]]; then
  echo "TABLE1_METHODS and TABLE1_SEEDS must each name at least one (got '$METHODS' and '$SEEDS')" >&2; exit 2
fi
if ! [[ $JOBS =~ ^[1-9][0-9]*$ ]]; then
  echo "TABLE1_JOBS must be a whole number >= 1, got '$JOBS'" >&2; exit 2
fi
DATA=$OUT/data/calvin_d_state
REPO=local/calvin_d_state
CORES=$(nproc)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-$CORES}  # collection and stage 1: every core
THREADS=$(( CORES / JOBS > 0 ? CORES / JOBS : 1 ))  # torch threads of each stage-2 job
SECONDS=0
mkdir -p "$OUT"
stamp() { echo "   [$1 done at ${SECONDS}s]"; }

# lerobot-train that resumes an interrupted run and skips a finished one: its last checkpoint reached `steps`
# (when given, else the steps its own train_config.json asks for).
train() {  # train <output dir> <steps or ""> <lerobot-train args...>
  local dir=$1 steps=$2; shift 2
  local last=$dir/checkpoints/last
  if [[ -f $last/training_state/training_step.json ]] && python -c '
import json, sys
last, steps = sys.argv[1], sys.argv[2]
total = int(steps) if steps else json.load(open(f"{last}/pretrained_model/train_config.json"))["steps"]
sys.exit(json.load(open(f"{last}/training_state/training_step.json"))["step"] < total)' "$last" "$steps"; then
    echo "   $dir: already trained"; return
  fi
  if [[ -d $last ]]; then
    lerobot-train --config_path="$last/pretrained_model/train_config.json" --resume=true ${steps:+--steps=$steps}
  else
    lerobot-train "$@" ${steps:+--steps=$steps} ${SAVE_FREQ:+--save_freq=$SAVE_FREQ} --output_dir="$dir"
  fi
}

echo "== 1/4 collect $FRAMES frames of scripted play in scene D, no cameras"
# 1.5% of window starts labelled: on 500k frames 5,138 language episodes (CALVIN D: 5,124 on 512k frames at ~1%;
# the six block turns get 3-20 each: the expert takes 110-180 steps over one); expert noise 0.05 as the demo's
# play. Play episodes of 200 frames, each starting at CALVIN's eval start pose where every chain starts (with
# 600-frame episodes SPIL scored 0.03; README: Table I). 11 min here.
lerobot-spil-collect --scene D --frames "$FRAMES" --no-cameras --repo-id "$REPO" --root "$DATA" \
  --lang-fraction "$LANG_FRACTION" --action-noise 0.05 --episode-frames "$EPISODE_FRAMES" \
  --home-prob "$HOME_PROB" --lang-window "$LANG_WINDOW" "${TURN_ARGS[@]}" --seed 0 $( [[ -d $DATA ]] && echo --resume )
stamp collect

echo "== 2/4 stage 1: skill prior (eq. 2) on the play frames"
train "$OUT/prior" "$PRIOR_STEPS" --config_path=configs/policy/skill_prior_state_cpu.yaml \
  --dataset.repo_id="$REPO" --dataset.root="$DATA" --job_name=table1_prior
PRIOR=$OUT/prior/checkpoints/last/pretrained_model
stamp "stage 1"

echo "== 3/4 stage 2 + 4/4 lerobot-eval: ${METHODS} x seeds ${SEEDS}, $JOBS at a time, $CHAINS chains each"
# One job per (method, seed): lerobot-train, then lerobot-eval on the LH-MTLC chains (--env.obs_type=state); $JOBS
# side by side (TABLE1_JOBS above), each logging to $OUT/logs/<method>_s<seed>.log.
job() {  # job <method> <seed>
  local method=$1 seed=$2 args
  args=(--config_path="configs/policy/${PRESET[$method]}.yaml" ${EXTRA_ARGS[$method]})
  if (( USES_PRIOR[$method] )); then args+=(--policy.skill_prior_path="$PRIOR"); fi
  train "$OUT/$method/seed$seed" "$STEPS" "${args[@]}" "${RECIPE_ARGS[@]}" --dataset.repo_id="$REPO" \
    --dataset.root="$DATA" --seed="$seed" --job_name="table1_${method}_s$seed"
  stamp "train $method seed $seed"
  local eval_dir=$OUT/eval/$method/seed$seed
  if [[ ! -f $eval_dir/eval_info.json ]]; then
    rm -rf "$eval_dir"
    lerobot-eval --policy.path="$OUT/$method/seed$seed/checkpoints/last/pretrained_model" --env.type=calvin_d \
      --env.obs_type=state --eval.n_episodes="$CHAINS" --eval.batch_size="$EVAL_BATCH" \
      --eval.use_async_envs=false --policy.device=cpu --output_dir="$eval_dir"
  fi
  stamp "eval $method seed $seed"
}
mkdir -p "$OUT/logs"
# HULC trains about half as fast as SPIL: start it first, so that the SPIL jobs share the other slot.
LAUNCH=()
for m in $METHODS; do if [[ $m == hulc ]]; then LAUNCH=("$m" "${LAUNCH[@]}"); else LAUNCH+=("$m"); fi; done
for seed in $SEEDS; do
  for method in "${LAUNCH[@]}"; do
    while (( $(jobs -rp | wc -l) >= JOBS )); do wait -n || true; done
    log=$OUT/logs/${method}_s$seed.log
    echo "   start $method seed $seed (log: $log)"
    { set +e; ( set -e; export OMP_NUM_THREADS=$THREADS; job "$method" "$seed" ) > "$log" 2>&1; echo $? > "$log.rc"; } &
  done
done
wait
failed=()
for seed in $SEEDS; do
  for method in $METHODS; do
    rc=$(cat "$OUT/logs/${method}_s$seed.log.rc")
    (( rc == 0 )) || failed+=("$method seed $seed (exit $rc, see $OUT/logs/${method}_s$seed.log)")
  done
done
if (( ${#failed[@]} )); then
  printf 'failed: %s\n' "${failed[@]}" >&2
  echo "rerun the script to resume" >&2
  exit 1
fi
rows=()
for method in $METHODS; do
  dirs=()
  for seed in $SEEDS; do dirs+=("$OUT/eval/$method/seed$seed"); done
  rows+=(--row "${ROW[$method]}=$(IFS=,; echo "${dirs[*]}")")
done
lerobot-spil-report "${rows[@]}" --split "D -> D (state)" --out "$OUT"
echo "total: ${SECONDS}s"
