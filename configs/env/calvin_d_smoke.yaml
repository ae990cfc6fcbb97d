# A quick look at a policy in scene D: 2 chains with short subtasks (36 steps = 1.2 s each), videos included.
#   lerobot-eval --config_path=configs/env/calvin_d_smoke.yaml --policy.path=<checkpoint>/pretrained_model
env:
  type: calvin_d
  task: lh_mtlc
  subtask_steps: 36
eval:
  n_episodes: 2
  batch_size: 1
