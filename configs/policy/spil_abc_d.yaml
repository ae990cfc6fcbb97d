# SPIL, zero-shot multi environment A,B,C -> D (paper Table I, main result), for lerobot-train --config_path.
#   lerobot-train --config_path=configs/policy/spil_abc_d.yaml \
#     --policy.skill_prior_path=outputs/prior_abc/checkpoints/last/pretrained_model \
#     --dataset.repo_id=local/calvin_abc --dataset.root=data/calvin_abc --output_dir=outputs/spil_abc_d
# Ablations of Table I: --policy.gamma_1=0.01 | --policy.gamma_2=0.0001 | --policy.use_base_skills=false |
# N_h=4/6: a stage-1 prior trained with --policy.skill_horizon=4/6 (SPIL takes N_h from the prior).
policy:
  type: spil
  plan_kl_beta: 0.0001      # β (plan KL), paper ABC->D (default: D->D's 5e-4)
  clip_beta: 0.012          # code, loss/abc.yaml (default: D->D's 0.01)
batch_size: 64              # = play_batch_size + language_batch_size (the paper's appendix lists 32 for ABC->D)
# 30 epochs (paper). An epoch, as the code's combined loader, is one pass over the play windows: CALVIN ABC's
# ~1.79M play window starts at 32 a step = ~56k steps (the language windows are cycled).
steps: 1680000
save_freq: 56000            # one epoch
num_workers: 8
env_eval_freq: 0            # evaluate the saved checkpoints with lerobot-eval (configs/env/calvin_d_lh_mtlc.yaml)
