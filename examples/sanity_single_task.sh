#!/usr/bin/env bash
# Single-task sanity check (issue 6, "What it must show"): SPIL trained on expert play of one easy task in scene
# D, with small images, must clearly beat an untrained policy under lerobot-eval's single-task protocol.
#   collect open/close-drawer play -> stage 1 -> SPIL -> lerobot-eval --env.task=open_drawer, trained vs untrained
# Play episodes are short (100 frames) and start from CALVIN's initial states, as the evaluation does: half of
# them start with the drawer closed and open it; in the others the expert can only move freely.
# The "untrained" policy is the same SPIL config after 1 optimiser step on the same data and prior.
# Measured on the 2-core CPU with these defaults (2026-12-14): 23 min 37 s in all; success 1/20 (5%) trained vs
# 0/20 untrained, and 1/20 after resuming the SPIL run to 3000 steps. Not yet the clear margin the check asks for:
# the policy reaches the drawer front but rarely hooks the handle (SANITY_SPIL_STEPS and a GPU are the next knobs).
set -euo pipefail
OUT=${SANITY_OUT:-outputs/sanity_open_drawer}
TASK=${SANITY_TASK:-open_drawer}
PLAY_TASKS=${SANITY_PLAY_TASKS:-$TASK}
FRAMES=${SANITY_FRAMES:-6000}
EPISODE_FRAMES=${SANITY_EPISODE_FRAMES:-100}
NOISE=${SANITY_ACTION_NOISE:-0.05}  # expert action noise (the collector's default 0.15 is play-like but slow to fit)
PRIOR_STEPS=${SANITY_PRIOR_STEPS:-600}
SPIL_STEPS=${SANITY_SPIL_STEPS:-1600}
EPISODES=${SANITY_EPISODES:-20}
STATIC=64   # static camera, px (the encoder's spatial softmax needs >= 64 for a 4x4 map)
GRIPPER=48  # gripper camera, px (NatureCNN needs >= 36)
DATA=$OUT/data/calvin_d_$TASK
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

rm -rf "$OUT"; mkdir -p "$OUT"
SECONDS=0
echo "== 1/5 collect $FRAMES frames of scripted play of $PLAY_TASKS in scene D (${STATIC}px / ${GRIPPER}px)"
lerobot-spil-collect --scene D --frames "$FRAMES" --episode-frames "$EPISODE_FRAMES" --tasks "$PLAY_TASKS" \
  --repo-id "local/calvin_d_$TASK" --root "$DATA" --lang-fraction 0.3 --no-videos \
  --static-size "$STATIC" --gripper-size "$GRIPPER" --action-noise "$NOISE" --seed 0
echo "   collect: ${SECONDS}s"

echo "== 2/5 stage 1: skill prior"
lerobot-train --config_path=configs/policy/skill_prior_sanity_cpu.yaml --dataset.repo_id="local/calvin_d_$TASK" \
  --dataset.root="$DATA" --steps="$PRIOR_STEPS" --save_freq="$PRIOR_STEPS" --output_dir="$OUT/prior" \
  --job_name=sanity_prior
PRIOR=$OUT/prior/checkpoints/last/pretrained_model
echo "   stage 1 done: ${SECONDS}s"

echo "== 3/5 stage 2: SPIL, $SPIL_STEPS steps, and the untrained reference (1 step)"
for run in "spil:$SPIL_STEPS" "untrained:1"; do
  lerobot-train --config_path=configs/policy/spil_sanity_cpu.yaml --policy.skill_prior_path="$PRIOR" \
    --dataset.repo_id="local/calvin_d_$TASK" --dataset.root="$DATA" --steps="${run#*:}" --save_freq="${run#*:}" \
    --output_dir="$OUT/${run%%:*}" --job_name="sanity_${run%%:*}"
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
