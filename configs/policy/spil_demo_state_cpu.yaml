# Stage 2 of `make demo` (examples/demo.sh): SPIL in CALVIN's state setting, spil_state_cpu.yaml's 512-wide nets
# trained 5,000 steps, 11–12 minutes on 2 cores (651 s and 725 s in two `make demo` runs). A dataset without cameras selects the state-observation encoder by itself.
#   lerobot-train --config_path=configs/policy/spil_demo_state_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
policy:
  type: spil
  goal_hidden_dim: 512
  plan_transformer_feedforward: 512
  plan_sequence_features: 512
  plan_proposal_hidden_dim: 512
  skill_selector_hidden_dim: 512
  base_skill_selector_hidden_dim: 256
  language_encoder_hidden_dim: 512
  language_encoder_dim: 128
  optimizer_lr: 0.001       # a few thousand steps: fits faster than the Table-I preset's 3e-4
  plan_transformer_dropout: 0.0  # a short run: no regularisation to slow the fit, and a cheaper step
  play_batch_size: 16       # Algorithm 2: 16 play + 16 language windows a step (original: 32 + 32)
  language_batch_size: 16
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 32              # = play_batch_size + language_batch_size
steps: 5000
save_freq: 5000
log_freq: 100
num_workers: 0              # in-process: camera-free windows are read from memory (datasets/fast_frames.py)
seed: 0
