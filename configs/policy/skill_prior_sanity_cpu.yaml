# Stage 1 for the single-task sanity check on a 2-core CPU (examples/sanity_single_task.sh): the demo-size prior
# (skill_prior_demo_cpu.yaml) with the paper's beta_2 = 1e-5. The demo's beta_2 = 3e-3 clusters the latent space
# within 400 steps but caps the reconstruction (Huber 0.015 at step 400 on the sanity play, against 0.007 at
# step 300 with 1e-5); SPIL decodes every action through this frozen generator, so here reconstruction matters most.
#   lerobot-train --config_path=configs/policy/skill_prior_sanity_cpu.yaml --dataset.repo_id=... --dataset.root=... --output_dir=...
policy:
  type: spil_skill_prior
  skill_horizon: 5
  latent_dim: 20
  action_frame: tcp
  rnn_type: gru             # learns faster than the code's ReLU RNN in few steps (as the demo preset)
  encoder_hidden_dim: 128
  decoder_hidden_dim: 128
  locator_hidden_dim: 32
  optimizer_lr: 0.003       # small net, few steps (skill_prior_d_d.yaml: 2e-4)
  skill_beta: 0.00001       # the paper's beta_2 (see above)
  push_to_hub: false
  device: cpu
batch_size: 64
steps: 600                # 3 min on one core; reconstruction Huber 0.005 at step 600 on the sanity play
save_freq: 600
log_freq: 100
num_workers: 1            # loads the next batch while this one trains (loading, not the update, bounds a step)
env_eval_freq: 0
seed: 0
wandb:
  enable: false
