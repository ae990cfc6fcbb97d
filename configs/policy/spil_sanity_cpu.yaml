# SPIL for the single-task sanity check on a 2-core CPU (examples/sanity_single_task.sh): the demo-size
# network (spil_demo_cpu.yaml) on 64x64 static and 48x48 gripper images, with the random-shift augmentation
# scaled to those sizes (the paper's 10 px of 200 and 4 px of 84), plus 16 state features.
#   lerobot-train --config_path=configs/policy/spil_sanity_cpu.yaml --policy.skill_prior_path=... --dataset.repo_id=... --dataset.root=...
policy:
  type: spil
  max_window_size: 16       # 2-3 skills of N_h = 5: half the paper's 32/20, half the frames to decode per window
  min_window_size: 10
  static_shift_pad: 3
  gripper_shift_pad: 2
  visual_features: 32       # per camera, demo size
  # TCP pose + gripper width (HULC's proprio option): hooking the fixed handle needs a precise TCP pose, which
  # 64 px images give only coarsely (see the README's sanity check); 2 x 32 + 16 = 80, divisible by the 8
  # plan-transformer heads.
  state_features: 16
  goal_hidden_dim: 128
  plan_transformer_feedforward: 128
  plan_sequence_features: 256
  plan_proposal_hidden_dim: 128
  skill_selector_hidden_dim: 128
  base_skill_selector_hidden_dim: 64
  language_encoder_hidden_dim: 128
  language_encoder_dim: 64
  optimizer_lr: 0.001       # 10x the paper's 1e-4: a small network and only 1,600 steps
  replan_every: 15          # 3 skills: the selector RNN is trained on windows of 2-4 skills (16 frames)
  play_batch_size: 8        # Algorithm 2: 8 play + 8 language windows a step
  language_batch_size: 8
  device: cpu               # a CPU preset, also where a GPU is present
batch_size: 16              # = play_batch_size + language_batch_size
steps: 1600
save_freq: 1600
log_freq: 50
num_workers: 0              # in-process: PNG frames are decoded once and read from memory (datasets/fast_frames.py)
env_eval_freq: 0            # the script evaluates the last checkpoint with lerobot-eval
seed: 0
