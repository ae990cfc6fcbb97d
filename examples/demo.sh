#!/usr/bin/env bash
# The whole SPIL pipeline on a tiny embedded default — local data, the MuJoCo CALVIN env, no Hub:
# collect play in scene D -> stage 1 (skill prior) -> stage 2 (SPIL) -> lerobot-eval on calvin_d -> Table I row.
# Tiny settings so it finishes in well under 30 minutes on a 2-core CPU; see the README to scale it up.
set -euo pipefail
OUT=${DEMO_OUT:-outputs/demo}
FRAMES=${DEMO_FRAMES:-2000}
PRIOR_STEPS=${DEMO_PRIOR_STEPS:-}  # empty: the preset's steps (configs/policy/skill_prior_demo_cpu.yaml)
SPIL_STEPS=${DEMO_SPIL_STEPS:-}    # empty: the preset's steps (configs/policy/spil_demo_cpu.yaml)
CHAINS=${DEMO_CHAINS:-3}
DATA=$OUT/data/calvin_d_play
steps() { [[ -z $1 ]] || echo "--steps=$1 --save_freq=$1"; }  # a step count that overrides the preset's

rm -rf "$OUT"; mkdir -p "$OUT"
echo "== 1/5 collect $FRAMES frames of scripted play in scene D"
lerobot-spil-collect --scene D --frames "$FRAMES" --repo-id local/calvin_d_play --root "$DATA" --lang-fraction 0.02 --seed 0

echo "== 2/5 stage 1: skill prior (eq. 2)"
lerobot-train --config_path=configs/policy/skill_prior_demo_cpu.yaml --dataset.repo_id=local/calvin_d_play \
  --dataset.root="$DATA" $(steps "$PRIOR_STEPS") --output_dir="$OUT/prior" --job_name=demo_prior
PRIOR=$OUT/prior/checkpoints/last/pretrained_model
lerobot-spil-viz-skills --policy.path="$PRIOR" --dataset.repo_id=local/calvin_d_play --dataset.root="$DATA" --output="$OUT/latent_space.png"

echo "== 3/5 stage 2: SPIL (eq. 4)"
lerobot-train --config_path=configs/policy/spil_demo_cpu.yaml --policy.skill_prior_path="$PRIOR" \
  --dataset.repo_id=local/calvin_d_play --dataset.root="$DATA" $(steps "$SPIL_STEPS") --output_dir="$OUT/spil" \
  --job_name=demo_spil

echo "== 4/5 lerobot-eval: LH-MTLC on calvin_d, $CHAINS chains"
lerobot-eval --policy.path="$OUT/spil/checkpoints/last/pretrained_model" --env.type=calvin_d \
  --eval.n_episodes="$CHAINS" --eval.batch_size=1 --eval.use_async_envs=false --policy.device=cpu --output_dir="$OUT/eval"

echo "== 5/5 Table I row"
lerobot-spil-report "$OUT/eval" --method "SPIL (demo)" --split "D -> D"
echo "videos:       $OUT/eval/videos"
echo "latent space: $OUT/latent_space.png"
