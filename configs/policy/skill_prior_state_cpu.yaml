# Stage 1 for the CPU Table I in CALVIN's state setting (examples/table1_state_cpu.sh) and the demo. Stage 1 sees
# actions only, so the state setting needs nothing of its own here: the paper's β2 with a smaller, faster net.
#   lerobot-train --config_path=configs/policy/skill_prior_state_cpu.yaml --dataset.repo_id=... --dataset.root=... --output_dir=...
policy:
  type: spil_skill_prior
  rnn_type: gru             # learns faster than the code's ReLU RNN in a few thousand steps
  encoder_hidden_dim: 128
  decoder_hidden_dim: 128
  locator_hidden_dim: 64
  optimizer_lr: 0.001       # small net, few steps (code: 2e-4 for 320k steps)
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 128
steps: 3000
save_freq: 1000
log_freq: 250
num_workers: 0              # in-process: camera-free windows are read from memory (datasets/fast_frames.py)
seed: 0
