# SPIL at demo size for a 2-core CPU (used by `make demo`): the paper's architecture with narrow layers and
# short windows. Scale up with spil_d_d.yaml / spil_abc_d.yaml on a GPU.
#   lerobot-train --config_path=configs/policy/spil_demo_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
policy:
  type: spil
  max_window_size: 16       # 2-3 skills of N_h = 5: half the paper's 32/20, half the frames to decode per window
  min_window_size: 10
  visual_features: 32       # narrow layers: a CPU step in well under a second
  goal_hidden_dim: 128
  plan_transformer_feedforward: 128
  plan_sequence_features: 256
  plan_proposal_hidden_dim: 128
  skill_selector_hidden_dim: 128
  base_skill_selector_hidden_dim: 64
  language_encoder_hidden_dim: 128
  language_encoder_dim: 64
  optimizer_lr: 0.0003      # small network, few steps (paper: 1e-4)
  replan_every: 15          # 3 skills: with 16-frame windows the selector RNN is trained on sequences of 2-4 skills
  play_batch_size: 4        # Algorithm 2 at demo size: 4 play + 4 language windows a step (= lerobot-train's
  language_batch_size: 4    # default batch_size, 8)
  device: cpu               # a CPU preset, also where a GPU is present
steps: 150
save_freq: 150
log_freq: 25
num_workers: 0
env_eval_freq: 0            # the demo evaluates its last checkpoint with lerobot-eval
seed: 0
