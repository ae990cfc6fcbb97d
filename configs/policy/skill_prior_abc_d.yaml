# SPIL stage 1 (skill prior), zero-shot ABC -> D: the skill space is learnt from envs A, B and C (paper).
#   lerobot-train --config_path=configs/policy/skill_prior_abc_d.yaml \
#     --dataset.repo_id=local/calvin_abc --dataset.root=data/calvin_abc --output_dir=outputs/prior_abc
# Values: the paper where it gives them (beta_1, beta_2, N_h, N_z), else the released code (conf_sg/).
policy:
  type: spil_skill_prior
  skill_horizon: 5          # N_h (paper and code)
  latent_dim: 20            # N_z (paper and code)
  action_frame: tcp         # code: world_to_tcp_frame before the VAE
  kl_beta: 0.0001           # beta_1, paper (code default 1e-6)
  skill_beta: 0.00001       # beta_2, paper and code
  label_variant: paper      # soft q(y|x), eq. 1 (code: hard argmax, label_variant=code)
  window_augmentation: true # code: windows of 2-5 actions padded to 5
  rnn_type: rnn             # code: 2-layer ReLU Elman RNNs, 256 units
  optimizer_lr: 0.0002      # code's skill-VAE config (Adam, constant)
  push_to_hub: false
  device: cuda
batch_size: 256             # code (conf_sg/datamodule/datasets/default.yaml)
# The code trains 100 epochs and keeps the best validation epoch (86 for ABC). Stage 1 draws the play episodes
# only (play_only, default): CALVIN ABC's ~1.795M play window starts are ~7.0k steps per epoch at batch 256.
steps: 603000
save_freq: 70000
log_freq: 500
num_workers: 8
env_eval_freq: 0
seed: 1000
wandb:
  enable: false
