# SPIL, single environment D -> D (paper Table I, "Single Environment"), for lerobot-train --config_path.
#   lerobot-train --config_path=configs/policy/spil_d_d.yaml \
#     --policy.skill_prior_path=outputs/prior_d/checkpoints/last/pretrained_model \
#     --dataset.repo_id=local/calvin_dd --dataset.root=data/calvin_dd --output_dir=outputs/spil_d_d
# Values: paper where it gives them (project-page appendix), else the released code (spil/run_d_d.sh).
policy:
  type: spil
  max_window_size: 32      # windows of 20-32 frames, padded to 32 (code)
  min_window_size: 20
  kl_beta: 0.0005          # plan KL beta, paper D->D
  clip_beta: 0.01          # contrastive vision-language loss (run_d_d.sh)
  gamma_1: 0.005           # base skill regulariser (paper and code)
  gamma_2: 0.00001         # categorical regulariser (paper and code)
  use_base_skills: true    # false = Table I "w/o base skills"
  replan_every: 30
  optimizer_lr: 0.0001     # paper (code config: 2e-4)
  push_to_hub: false
  device: cuda
batch_size: 64             # paper D->D: 64 windows per step (about half play, half language)
# 40 epochs (paper) over CALVIN D as one LeRobot dataset: 512k play frames + 5,124 language episodes of
# 64 frames = ~840k frames, i.e. ~13.1k steps per epoch at batch 64.
steps: 525000
save_freq: 13000
log_freq: 200
num_workers: 8
env_eval_freq: 0
seed: 1000
wandb:
  enable: false
