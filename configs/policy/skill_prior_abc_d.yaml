# SPIL stage 1 (skill prior), zero-shot ABC -> D: the skill space is learnt from envs A, B and C (paper).
#   lerobot-train --config_path=configs/policy/skill_prior_abc_d.yaml \
#     --dataset.repo_id=local/calvin_abc --dataset.root=data/calvin_abc --output_dir=outputs/prior_abc
# The policy defaults are the paper's values where it gives them (β1, β2, N_h, N_z), else the released code's
# (conf_sg/); this preset adds the code's training set-up.
policy:
  type: spil_skill_prior
  window_augmentation: true # code: windows of 2-5 actions padded to 5
batch_size: 256             # code (conf_sg/datamodule/datasets/default.yaml)
# The code trains 100 epochs and keeps the best validation epoch (86 for ABC). Stage 1 draws the play episodes
# only (play_only, default): CALVIN ABC's ~1.795M play window starts are ~7.0k steps per epoch at batch 256.
steps: 603000
save_freq: 70000            # ~10 epochs
log_freq: 500
num_workers: 8
env_eval_freq: 0            # no env rollouts during stage 1: it has no policy to act with
