#!/usr/bin/env bash
# The whole SPIL pipeline on an embedded default — local data, the MuJoCo CALVIN env, no Hub — in about 15 min
# on a 2-core CPU: collect play in scene D -> stage 1 (skill prior) -> stage 2 (SPIL) -> lerobot-eval on
# LH-MTLC chains -> Table I row (and success per task).
#
# DEMO_SETTING=state (default): CALVIN's state setting (robot_obs + scene_obs, no cameras). The play covers the
#   8 tasks on the desk's articulated parts (drawer, slider, LED and lightbulb switches), and the evaluation
#   asks for those tasks only: chains drawn by CALVIN's rules from its 192 initial states (--env.chain_tasks),
#   3 subtasks long because the 8 tasks span 3 of CALVIN's categories (slider, drawer, lights). The official
#   protocol on all 34 tasks is `make table1-cpu` (or DEMO_OFFICIAL=1 here, where the other tasks fail by
#   construction).
# DEMO_SETTING=images: the image pipeline (both cameras, all 34 tasks) at toy size: it runs end to end, it does
#   not learn CALVIN in minutes (configs/policy/*_demo_cpu.yaml).
# Step counts are the presets'; DEMO_FRAMES and DEMO_CHAINS size the data and the evaluation.
set -euo pipefail
SETTING=${DEMO_SETTING:-state}
OUT=${DEMO_OUT:-outputs/demo}
SECONDS=0
case $SETTING in
  state)
    FRAMES=${DEMO_FRAMES:-20000}
    CHAINS=${DEMO_CHAINS:-50}
    TASKS=open_drawer,close_drawer,move_slider_left,move_slider_right,turn_on_lightbulb,turn_off_lightbulb,turn_on_led,turn_off_led
    # 5% of window starts labelled (CALVIN: ~1%) for enough language windows per task in 20k frames; low
    # expert action noise (collector default 0.15) so that a few thousand steps fit the demonstrations
    COLLECT=(--no-cameras --tasks "$TASKS" --episode-frames 600 --lang-fraction 0.05 --action-noise 0.05)
    PRIOR_CFG=configs/policy/skill_prior_demo_state_cpu.yaml
    SPIL_CFG=configs/policy/spil_demo_state_cpu.yaml
    EVAL=(--env.obs_type=state --eval.batch_size=4)
    REPORT=()
    if [ -z "${DEMO_OFFICIAL:-}" ]; then EVAL+=(--env.chain_tasks="$TASKS"); REPORT=(--chain-tasks "$TASKS"); fi
    SPLIT="D -> D (state, demo)" ;;
  images)
    FRAMES=${DEMO_FRAMES:-2000}
    CHAINS=${DEMO_CHAINS:-3}
    COLLECT=(--lang-fraction 0.02)
    PRIOR_CFG=configs/policy/skill_prior_demo_cpu.yaml
    SPIL_CFG=configs/policy/spil_demo_cpu.yaml
    EVAL=(--eval.batch_size=1)
    REPORT=()
    SPLIT="D -> D (demo)" ;;
  *) echo "DEMO_SETTING must be state or images, got '$SETTING'" >&2; exit 2 ;;
esac
DATA=$OUT/data/calvin_d_play
stamp() { echo "   [$1 done at ${SECONDS}s]"; }

rm -rf "$OUT"; mkdir -p "$OUT"
echo "== 1/5 collect $FRAMES frames of scripted play in scene D ($SETTING)"
lerobot-spil-collect --scene D --frames "$FRAMES" --repo-id local/calvin_d_play --root "$DATA" --seed 0 "${COLLECT[@]}"
stamp collect

echo "== 2/5 stage 1: skill prior (eq. 2)"
lerobot-train --config_path="$PRIOR_CFG" --dataset.repo_id=local/calvin_d_play --dataset.root="$DATA" \
  --output_dir="$OUT/prior" --job_name=demo_prior
PRIOR=$OUT/prior/checkpoints/last/pretrained_model
# 1,500 windows and 500 t-SNE steps (the tool's defaults: 3,000 and 1,000): the same picture, 45 s instead of 73 s here
lerobot-spil-viz-skills --policy.path="$PRIOR" --dataset.repo_id=local/calvin_d_play --dataset.root="$DATA" \
  --output="$OUT/latent_space.png" --max_windows=1500 --tsne_iterations=500
stamp "stage 1"

echo "== 3/5 stage 2: SPIL (eq. 4)"
lerobot-train --config_path="$SPIL_CFG" --policy.skill_prior_path="$PRIOR" \
  --dataset.repo_id=local/calvin_d_play --dataset.root="$DATA" --output_dir="$OUT/spil" --job_name=demo_spil
stamp "stage 2"

echo "== 4/5 lerobot-eval: LH-MTLC on calvin_d, $CHAINS chains"
lerobot-eval --policy.path="$OUT/spil/checkpoints/last/pretrained_model" --env.type=calvin_d \
  --eval.n_episodes="$CHAINS" --eval.use_async_envs=false --policy.device=cpu --output_dir="$OUT/eval" "${EVAL[@]}"
stamp eval

echo "== 5/5 Table I row"
lerobot-spil-report "$OUT/eval" --method "SPIL (demo)" --split "$SPLIT" ${REPORT[@]+"${REPORT[@]}"}
echo "videos:       $OUT/eval/videos"
echo "latent space: $OUT/latent_space.png"
echo "total: ${SECONDS}s"
