# A quick look at a policy in scene D: 2 chains with short subtasks, videos included.
#   lerobot-eval --config_path=configs/env/calvin_d_smoke.yaml --policy.path=<checkpoint>/pretrained_model
env:
  type: calvin_d
  subtask_steps: 36         # 1.2 s per subtask instead of CALVIN's 12 s
eval:
  n_episodes: 2
  batch_size: 1
