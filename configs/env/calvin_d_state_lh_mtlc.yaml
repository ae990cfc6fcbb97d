# CALVIN's state-observation setting in scene D: robot_obs + scene_obs, no camera rendered while stepping (only the
# 10 chains lerobot-eval records as videos are rendered); the 1000 official chains, 360 steps per subtask.
#   lerobot-eval --config_path=configs/env/calvin_d_state_lh_mtlc.yaml --policy.path=<checkpoint>/pretrained_model \
#       --output_dir=outputs/eval/spil_state_d && lerobot-spil-report outputs/eval/spil_state_d --method SPIL
env:
  type: calvin_d
  obs_type: state
eval:
  n_episodes: 1000          # every chain once
  # Four chains a batch in one process: on 2 cores that cost the least CPU per env step of batch 1/2/4, sync/async
  # (benchmarks/bench_eval.py), since a state env step is cheaper than a round trip to a worker process.
  batch_size: 4
  use_async_envs: false
