# CALVIN's LH-MTLC evaluation in scene D (D→D and ABC→D): the 1000 official chains (env defaults: task lh_mtlc,
# 1000 chains of seed 0, 360 steps per subtask).
#   lerobot-eval --config_path=configs/env/calvin_d_lh_mtlc.yaml --policy.path=<checkpoint>/pretrained_model \
#       --output_dir=outputs/eval/spil_d && lerobot-spil-report outputs/eval/spil_d --method SPIL
env:
  type: calvin_d
eval:
  n_episodes: 1000          # every chain once
  batch_size: 2
