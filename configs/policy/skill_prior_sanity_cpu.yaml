# Stage 1 for the single-task sanity check on a 2-core CPU (examples/sanity_single_task.sh): the demo-size prior
# (skill_prior_demo_cpu.yaml) with the paper's β2 (the default, 1e-5). The demo's β2 = 3e-3 clusters the latent
# space within 400 steps but caps the reconstruction; SPIL decodes every action through this frozen generator, so
# here reconstruction matters most.
#   lerobot-train --config_path=configs/policy/skill_prior_sanity_cpu.yaml --dataset.repo_id=... --dataset.root=... --output_dir=...
policy:
  type: spil_skill_prior
  rnn_type: gru             # learns faster than the code's ReLU RNN in few steps (as the demo preset)
  encoder_hidden_dim: 128   # small nets for a few hundred CPU steps (as the demo preset)
  decoder_hidden_dim: 128
  locator_hidden_dim: 32
  optimizer_lr: 0.003       # small net, few steps (skill_prior_d_d.yaml: 2e-4)
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 64
steps: 600
save_freq: 600
log_freq: 100
num_workers: 0              # in-process: PNG frames are decoded once and read from memory (datasets/fast_frames.py)
env_eval_freq: 0            # no env rollouts during stage 1: it has no policy to act with
seed: 0
