# HULC (the Table-I baseline) in CALVIN's state setting on a 2-core CPU (examples/table1_state_cpu.sh), trained
# as spil_state_cpu.yaml trains SPIL: the same data, windows, batches, step budget and learning rate, and the
# 2048-wide layers narrowed to 512 the same way (HULC's action decoder as SPIL's skill selector). Loss weights
# (plan KL 0.01, contrastive 3.0) stay HULC's own: they are part of the method.
#   lerobot-train --config_path=configs/policy/hulc_state_cpu.yaml --dataset.repo_id=... --dataset.root=...
policy:
  type: hulc
  goal_hidden_dim: 512
  plan_transformer_feedforward: 512
  plan_sequence_features: 512
  plan_proposal_hidden_dim: 512
  decoder_hidden_dim: 512
  optimizer_lr: 0.001       # as spil_state_cpu.yaml (HULC's code: 2e-4 for ~30 GPU epochs)
  play_batch_size: 16       # Algorithm 2's batches, as spil_state_cpu.yaml: 16 play + 16 language windows
  language_batch_size: 16
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 32              # = play_batch_size + language_batch_size
steps: 8000
save_freq: 2000
log_freq: 100
num_workers: 0              # in-process: camera-free windows are read from memory (datasets/fast_frames.py)
seed: 0
