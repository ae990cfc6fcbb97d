# SPIL for the single-task sanity check on a 2-core CPU (examples/sanity_single_task.sh): the demo-size
# network (spil_demo_cpu.yaml) on 64x64 static and 48x48 gripper images, with the random-shift augmentation
# scaled to those sizes (the paper's 10 px of 200 and 4 px of 84).
#   lerobot-train --config_path=configs/policy/spil_sanity_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
policy:
  type: spil
  max_window_size: 16       # 2-3 skills of N_h = 5: half the paper's 32/20, half the frames to decode per window
  min_window_size: 10
  static_shift_pad: 3
  gripper_shift_pad: 2
  visual_features: 32       # per camera, demo size
  # Images only (state_features: default 0), as the paper. HULC's proprio option (TCP pose + gripper width) is
  # --policy.state_features=16 (2 x 32 + 16 = 80, divisible by the 8 plan-transformer heads): it was needed at
  # 1,600 steps, not at 2,400.
  goal_hidden_dim: 128
  plan_transformer_feedforward: 128
  plan_sequence_features: 256
  plan_proposal_hidden_dim: 128
  skill_selector_hidden_dim: 128
  base_skill_selector_hidden_dim: 64
  language_encoder_hidden_dim: 128
  language_encoder_dim: 64
  optimizer_lr: 0.001       # 10x the paper's 1e-4: a small network and only 2,400 steps
  replan_every: 15          # 3 skills: the selector RNN is trained on windows of 2-4 skills (16 frames)
  play_batch_size: 8        # Algorithm 2: 8 play + 8 language windows a step
  language_batch_size: 8
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 16              # = play_batch_size + language_batch_size
steps: 2400                 # images only, 50 episodes: 1,600 steps 0%, 2,400 steps 70% and 90% (README)
save_freq: 2400
log_freq: 50
num_workers: 0              # in-process: PNG frames are decoded once and read from memory (datasets/fast_frames.py)
env_eval_freq: 0            # the script evaluates the last checkpoint with lerobot-eval
seed: 0
