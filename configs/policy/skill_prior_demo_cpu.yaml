# Stage 1 at demo size for a 2-core CPU (used by `make demo`); scale up with skill_prior_d_d.yaml on a GPU.
#   lerobot-train --config_path=configs/policy/skill_prior_demo_cpu.yaml --dataset.repo_id=... --dataset.root=... --output_dir=...
policy:
  type: spil_skill_prior
  rnn_type: gru             # learns faster than the code's ReLU RNN in few steps
  encoder_hidden_dim: 128   # small nets for a few hundred CPU steps
  decoder_hidden_dim: 128
  locator_hidden_dim: 32
  optimizer_lr: 0.003
  beta_2: 0.003             # β2 large enough to shape the latent space in a few hundred steps (see README)
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 64
steps: 400
save_freq: 400
log_freq: 100
num_workers: 0
env_eval_freq: 0            # no env rollouts during stage 1: it has no policy to act with
seed: 0
