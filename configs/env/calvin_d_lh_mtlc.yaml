# CALVIN's LH-MTLC evaluation in scene D (D→D and ABC→D): the 1000 official chains, 360 steps per subtask.
#   lerobot-eval --config_path=configs/env/calvin_d_lh_mtlc.yaml --policy.path=<checkpoint>/pretrained_model \
#       --output_dir=outputs/eval/spil_d && lerobot-spil-report outputs/eval/spil_d --method SPIL
env:
  type: calvin_d
  task: lh_mtlc
  subtask_steps: 360
  num_chains: 1000
  chain_seed: 0
eval:
  n_episodes: 1000
  batch_size: 2
