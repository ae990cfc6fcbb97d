# SPIL, zero-shot multi environment A,B,C -> D (paper Table I, main result: Avg. Len. 1.71), for
# lerobot-train --config_path.
#   lerobot-train --config_path=configs/policy/spil_abc_d.yaml \
#     --policy.skill_prior_path=outputs/prior_abc/checkpoints/last/pretrained_model \
#     --dataset.repo_id=local/calvin_abc --dataset.root=data/calvin_abc --output_dir=outputs/spil_abc_d
# Ablations of Table I: --policy.gamma_1=0.01 | --policy.gamma_2=0.0001 | --policy.use_base_skills=false |
# N_h=4/6: a stage-1 prior trained with --policy.skill_horizon=4/6 (SPIL takes N_h from the prior).
policy:
  type: spil
  max_window_size: 32
  min_window_size: 20
  kl_beta: 0.0001          # plan KL beta, paper ABC->D
  clip_beta: 0.012         # code, loss/abc.yaml
  gamma_1: 0.005
  gamma_2: 0.00001
  use_base_skills: true
  replan_every: 30
  optimizer_lr: 0.0001
  push_to_hub: false
  device: cuda
batch_size: 32             # paper ABC->D: 32
# 30 epochs (paper) over CALVIN ABC: 1.795M play frames + 17,870 language episodes of 64 frames = ~2.94M
# frames, i.e. ~92k steps per epoch at batch 32.
steps: 2760000
save_freq: 92000
log_freq: 200
num_workers: 8
env_eval_freq: 0
seed: 1000
wandb:
  enable: false
