# Stage 1 of `make demo` (examples/demo.sh): skill_prior_state_cpu.yaml's small, fast net for one epoch of the
# demo's 20k play frames (about a minute on 2 cores).
#   lerobot-train --config_path=configs/policy/skill_prior_demo_state_cpu.yaml --dataset.repo_id=... --dataset.root=... --output_dir=...
policy:
  type: spil_skill_prior
  rnn_type: gru             # learns faster than the code's ReLU RNN in a few hundred steps
  encoder_hidden_dim: 128
  decoder_hidden_dim: 128
  locator_hidden_dim: 64
  optimizer_lr: 0.001       # small net, few steps (code: 2e-4 for 320k steps)
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 128
steps: 600
save_freq: 600
log_freq: 100
num_workers: 0              # in-process: camera-free windows are read from memory (datasets/fast_frames.py)
seed: 0
