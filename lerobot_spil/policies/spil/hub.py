"""What a SPIL or HULC model card says beyond LeRobot's template: training data, stage-1 source (SPIL), settings,
CALVIN evaluation row."""

from lerobot_spil.datasets.schema import NO_INSTRUCTION
from lerobot_spil.envs.calvin.report import chain_lengths_from_eval_info, chain_results
from lerobot_spil.policies.configuration_hulc_encoder import HULCEncoderConfig

from .configuration_spil import SPILConfig


def _data_lines(config: HULCEncoderConfig, dataset_repo_id: str | None, dataset_meta) -> list[str]:
    lines = ["### Training data"]
    if dataset_meta is not None:
        tasks = [str(t) for t in dataset_meta.tasks.index]
        n_instr = sum(t != NO_INSTRUCTION for t in tasks)
        lines.append(
            f"- Dataset `{dataset_meta.repo_id}`: {dataset_meta.total_episodes} episodes, {dataset_meta.total_frames} "
            f"frames at {dataset_meta.fps} fps, {n_instr} distinct instructions (play frames carry `{NO_INSTRUCTION}`)."
        )
    else:
        lines.append(f"- Dataset `{dataset_repo_id}`.")
    inputs = ", ".join(f"`{k}`" for k in config.perception_keys)
    lines.append(f"- Observation setting: {config.observation_setting} ({inputs}).")
    return lines


def _evaluation_lines(config: HULCEncoderConfig) -> list[str]:
    lines = ["### Evaluation (CALVIN LH-MTLC, lerobot-eval)", ""]
    if config.eval_info_path:
        # The LH-MTLC row as lerobot-spil-report computes it: success of 1..5 instructions in a row, Avg. Len.
        row = chain_results(chain_lengths_from_eval_info(config.eval_info_path), source=config.eval_info_path)
        lines += [
            "| 1 | 2 | 3 | 4 | 5 | Avg. Len. | chains |",
            "|---|---|---|---|---|---|---|",
            "| "
            + " | ".join(f"{100 * r:.1f}%" for r in row.success_rates)
            + f" | {row.avg_len:.2f} | {row.n_chains} |",
        ]
    else:
        lines.append(
            "Not evaluated yet (set `--policy.eval_info_path=<lerobot-eval output>/eval_info.json` to add the row)."
        )
    return lines


def spil_card_section(config: SPILConfig, dataset_repo_id: str | None, dataset_meta=None) -> str:
    """Markdown appended to the LeRobot model card of a SPIL policy."""
    lines = ["## SPIL (skill priors for language-conditioned imitation)", ""]
    lines += _data_lines(config, dataset_repo_id, dataset_meta)
    lines += [
        "",
        "### Stage-1 skill prior (frozen skill generator f_θ and base skill locator f_κ, stored in these weights)",
    ]
    prior = config.skill_prior_config or {}
    lines.append(
        f"- Source: `{config.skill_prior_path}`"
        + (f" @ `{config.skill_prior_revision}`" if config.skill_prior_revision else "")
    )
    lines.append(
        f"- N_h = {prior.get('skill_horizon')}, N_z = {prior.get('latent_dim')}, "
        f"action frame `{prior.get('action_frame')}`."
    )
    lines += ["", "### Hyper-parameters", ""]
    lines.append(
        f"γ1 = {config.gamma_1}, γ2 = {config.gamma_2}, plan KL β = {config.plan_kl_beta}, "
        f"CLIP β = {config.clip_beta}, "
        f"base skills {'on' if config.use_base_skills else 'off (ablation w/o base skills)'}, windows "
        f"{config.min_window_size}–{config.max_window_size} frames, replan every {config.replan_every} steps, "
        f"lr {config.optimizer_lr}."
    )
    lines += ["", *_evaluation_lines(config)]
    return "\n".join(lines) + "\n"


def hulc_card_section(config: HULCEncoderConfig, dataset_repo_id: str | None, dataset_meta=None) -> str:
    """Markdown appended to the LeRobot model card of a HULC policy (the baseline of SPIL's Table I)."""
    lines = ["## HULC (hierarchical universal language-conditioned policy; SPIL's Table-I baseline)", ""]
    lines += _data_lines(config, dataset_repo_id, dataset_meta)
    lines += ["", "### Hyper-parameters", ""]
    lines.append(
        f"Per-step actions from a discretised logistic mixture ({config.n_mixtures} components, {config.action_bins} "
        f"bins over [-1, 1]), plan KL β = {config.plan_kl_beta}, CLIP β = {config.clip_beta}, windows "
        f"{config.min_window_size}–{config.max_window_size} frames, replan every {config.replan_every} steps, lr "
        f"{config.optimizer_lr}."
    )
    lines += ["", *_evaluation_lines(config)]
    return "\n".join(lines) + "\n"
