# SPIL at demo size for a 2-core CPU (used by `make demo`): the paper's architecture with narrow layers and
# short windows. Scale up with spil_d_d.yaml / spil_abc_d.yaml on a GPU.
#   lerobot-train --config_path=configs/policy/spil_demo_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
policy:
  type: spil
  max_window_size: 16
  min_window_size: 10
  visual_features: 32
  goal_hidden_dim: 128
  plan_transformer_feedforward: 128
  plan_sequence_features: 256
  plan_proposal_hidden_dim: 128
  skill_selector_hidden_dim: 128
  base_skill_selector_hidden_dim: 64
  language_encoder_hidden_dim: 128
  language_encoder_dim: 64
  optimizer_lr: 0.0003
  replan_every: 15        # 3 skills: with 16-frame windows the selector RNN is trained on sequences of 2-4 skills (paper: 30 with 32)
  play_batch_size: 4      # Algorithm 2 at demo size: 4 play + 4 language windows a step
  language_batch_size: 4
  push_to_hub: false
  device: cpu
batch_size: 8           # = play_batch_size + language_batch_size
steps: 150
save_freq: 150
log_freq: 25
num_workers: 0
env_eval_freq: 0
seed: 0
wandb:
  enable: false
