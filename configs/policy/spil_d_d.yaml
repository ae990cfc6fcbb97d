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
  play_batch_size: 32      # Algorithm 2: 32 play + 32 language windows per step and GPU (run_d_d.sh)
  language_batch_size: 32
  optimizer_lr: 0.0001     # paper (code config: 2e-4)
  push_to_hub: false
  device: cuda
batch_size: 64             # = play_batch_size + language_batch_size (paper D->D: 64)
# 40 epochs (paper). An epoch, as the code's combined loader, is one pass over the play windows: CALVIN D's
# ~511k play window starts at 32 a step = ~16k steps (its ~231k language starts are cycled ~2.2 times).
steps: 640000
save_freq: 16000
log_freq: 200
num_workers: 8
env_eval_freq: 0
seed: 1000
wandb:
  enable: false
