#!/usr/bin/env bash
# Single-task sanity check: SPIL trained on expert play of one easy task in scene D, with small images and the
# robot state, must clearly beat an untrained policy under lerobot-eval's single-task protocol (results: README).
#   collect open_drawer play -> stage 1 -> SPIL -> lerobot-eval --env.task=open_drawer, trained vs untrained
# Play episodes are short (100 frames) and start from CALVIN's initial states, as the evaluation does: half of
# them start with the drawer closed and open it; in the others the expert can only move freely. SPIL sees the
# two cameras only, as in the paper; SANITY_SPIL_ARGS="--policy.state_features=16" adds the TCP pose and gripper
# width (HULC's proprio option).
# The "untrained" policy is the same SPIL config after 1 optimiser step on the same data and prior.
#   bash examples/sanity_single_task.sh
# Re-run only some stages: SANITY_SKIP_COLLECT=1 (reuse the data), SANITY_SKIP_PRIOR=1 (reuse data and prior).
set -euo pipefail
OUT=${SANITY_OUT:-outputs/sanity_open_drawer}
TASK=${SANITY_TASK:-open_drawer}
PLAY_TASKS=${SANITY_PLAY_TASKS:-$TASK}
FRAMES=${SANITY_FRAMES:-12000}  # 120 play episodes -> ~200 open_drawer language episodes (6000 gave 79)
EPISODE_FRAMES=${SANITY_EPISODE_FRAMES:-100}
LANG_FRACTION=${SANITY_LANG_FRACTION:-0.3}
NOISE=${SANITY_ACTION_NOISE:-0.05}  # expert action noise (the collector's default 0.15 is play-like but slow to fit)
PRIOR_STEPS=${SANITY_PRIOR_STEPS:-}  # empty: the preset's steps (configs/policy/skill_prior_sanity_cpu.yaml)
SPIL_STEPS=${SANITY_SPIL_STEPS:-}    # empty: the preset's steps (configs/policy/spil_sanity_cpu.yaml)
EPISODES=${SANITY_EPISODES:-50}  # 50 of the 96 open_drawer starts (a success ends an episode early: cheap)
STATIC=64   # static camera, px (the encoder's spatial softmax needs >= 64 for a 4x4 map)
GRIPPER=48  # gripper camera, px (NatureCNN needs >= 36)
DATA=$OUT/data/calvin_d_$TASK
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
steps() { [[ -z $1 ]] || echo "--steps=$1 --save_freq=$1"; }  # a step count that overrides the preset's

SKIP_COLLECT=${SANITY_SKIP_COLLECT:-0}  # 1: reuse $DATA from an earlier run (stage 1 and SPIL re-run)
SKIP_PRIOR=${SANITY_SKIP_PRIOR:-0}      # 1: also reuse the stage-1 prior in $OUT/prior (only SPIL + eval re-run)
SPIL_ARGS=${SANITY_SPIL_ARGS:-}         # extra lerobot-train args (both SPIL runs), e.g. "--policy.state_features=16"

SECONDS=0
if [[ $SKIP_PRIOR == 1 ]]; then rm -rf "$OUT"/{spil,untrained,eval_spil,eval_untrained}
elif [[ $SKIP_COLLECT == 1 ]]; then rm -rf "$OUT"/{prior,spil,untrained,eval_spil,eval_untrained}
else rm -rf "$OUT"; fi
mkdir -p "$OUT"
if [[ $SKIP_COLLECT != 1 && $SKIP_PRIOR != 1 ]]; then
echo "== 1/5 collect $FRAMES frames of scripted play of $PLAY_TASKS in scene D (${STATIC}px / ${GRIPPER}px)"
lerobot-spil-collect --scene D --frames "$FRAMES" --episode-frames "$EPISODE_FRAMES" --tasks "$PLAY_TASKS" \
  --repo-id "local/calvin_d_$TASK" --root "$DATA" --lang-fraction "$LANG_FRACTION" --no-videos \
  --static-size "$STATIC" --gripper-size "$GRIPPER" --action-noise "$NOISE" --seed 0
echo "   collect: ${SECONDS}s"
fi

PRIOR=$OUT/prior/checkpoints/last/pretrained_model
if [[ $SKIP_PRIOR != 1 ]]; then
echo "== 2/5 stage 1: skill prior"
lerobot-train --config_path=configs/policy/skill_prior_sanity_cpu.yaml --dataset.repo_id="local/calvin_d_$TASK" \
  --dataset.root="$DATA" $(steps "$PRIOR_STEPS") --output_dir="$OUT/prior" \
  --job_name=sanity_prior
echo "   stage 1 done: ${SECONDS}s"
fi

echo "== 3/5 stage 2: SPIL, and the untrained reference (1 step)"
for run in "spil:$SPIL_STEPS" "untrained:1"; do
  lerobot-train --config_path=configs/policy/spil_sanity_cpu.yaml --policy.skill_prior_path="$PRIOR" \
    --dataset.repo_id="local/calvin_d_$TASK" --dataset.root="$DATA" $(steps "${run#*:}") \
    --output_dir="$OUT/${run%%:*}" --job_name="sanity_${run%%:*}" $SPIL_ARGS
  echo "   ${run%%:*} done: ${SECONDS}s"
done

echo "== 4/5 lerobot-eval: single task $TASK in scene D, $EPISODES episodes each"
for run in spil untrained; do
  lerobot-eval --policy.path="$OUT/$run/checkpoints/last/pretrained_model" --env.type=calvin_d --env.task="$TASK" \
    --env.static_size="$STATIC" --env.gripper_size="$GRIPPER" --eval.n_episodes="$EPISODES" --eval.batch_size=1 \
    --eval.use_async_envs=false --policy.device=cpu --output_dir="$OUT/eval_$run"
  echo "   eval $run done: ${SECONDS}s"
done

echo "== 5/5 success rates"
for run in spil untrained; do
  echo "-- $run"
  lerobot-spil-report "$OUT/eval_$run" --single-task
done
echo "total: ${SECONDS}s; videos: $OUT/eval_spil/videos, $OUT/eval_untrained/videos"
