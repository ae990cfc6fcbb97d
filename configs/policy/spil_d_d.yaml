# SPIL, single environment D -> D (paper Table I, "Single Environment"), for lerobot-train --config_path.
#   lerobot-train --config_path=configs/policy/spil_d_d.yaml \
#     --policy.skill_prior_path=outputs/prior_d/checkpoints/last/pretrained_model \
#     --dataset.repo_id=local/calvin_dd --dataset.root=data/calvin_dd --output_dir=outputs/spil_d_d
# The policy defaults are this setting's (paper where it gives them, else the released code's spil/run_d_d.sh):
# windows of 20-32 frames, plan KL β 5e-4, contrastive 0.01, γ1 5e-3, γ2 1e-5, 32 play + 32 language windows a
# step, learning rate 1e-4. Ablations of Table I: --policy.use_base_skills=false ("w/o base skills").
policy:
  type: spil
batch_size: 64              # = play_batch_size + language_batch_size (paper D->D: 64)
# 40 epochs (paper). An epoch, as the code's combined loader, is one pass over the play windows: CALVIN D's
# ~511k play window starts at 32 a step = ~16k steps (its ~231k language starts are cycled ~2.2 times).
steps: 640000
save_freq: 16000            # one epoch
num_workers: 8
env_eval_freq: 0            # evaluate the saved checkpoints with lerobot-eval (configs/env/calvin_d_lh_mtlc.yaml)
