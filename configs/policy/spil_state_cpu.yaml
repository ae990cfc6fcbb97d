# SPIL in CALVIN's state setting on a 2-core CPU (examples/table1_state_cpu.sh): a dataset without cameras
# (lerobot-spil-collect --no-cameras) selects the state-observation encoder by itself. The paper's windows
# (32, truncated to >= 20) and Algorithm 2's balanced batches at half the original's count, with the 2048-wide
# layers narrowed to 512 so that a step takes well under a second on the CPU.
#   lerobot-train --config_path=configs/policy/spil_state_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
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
  optimizer_lr: 0.001       # 8,000 steps: 3e-4 completed no subtask in 6,000 (README); paper: 1e-4 for ~30 GPU epochs
  play_batch_size: 16       # Algorithm 2: 16 play + 16 language windows a step (original: 32 + 32)
  language_batch_size: 16
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 32              # = play_batch_size + language_batch_size
steps: 8000
save_freq: 2000
log_freq: 100
num_workers: 0              # in-process: camera-free windows are read from memory (datasets/fast_frames.py)
seed: 0
