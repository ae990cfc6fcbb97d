"""Action windows of a LeRobot batch, as the skill prior sees them: checked, in the skill frame, padded.

:func:`skill_frame_states` and :func:`to_skill_frame` are the one definition of a skill's frame: stage 1's
training and reconstruction and stage 2's targets all convert world-frame action windows with them, so every
consumer turns dataset windows into skill-space windows the same way.
"""

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_spil.action_frames import world_to_frame

from .configuration_skill_prior import SkillPriorConfig


def pad_after(x: Tensor, lengths: Tensor) -> Tensor:
    """Steps at and after ``lengths`` (B,) replaced by "no motion, gripper held": zeros in dims 0..5, the last
    kept gripper value in dim 6 — the original code's padding of short skills."""
    steps = torch.arange(x.shape[1], device=x.device)
    keep = steps[None, :] < lengths[:, None]  # (B, T)
    last = x[torch.arange(x.shape[0], device=x.device), (lengths - 1).clamp_min(0)]  # (B, 7)
    fill = torch.zeros_like(x)
    fill[..., 6] = last[:, None, 6]
    return torch.where(keep[..., None], x, fill)


def skill_frame_states(robot_obs: Tensor, steps: int, skill_horizon: int, frame_reference: str) -> Tensor:
    """The raw robot_obs that expresses each action of (B, ``steps``) windows in its skill's frame.

    The windows are consecutive skills of N_h = ``skill_horizon`` actions. "first" (the original code): every
    action of a skill is relative to the pose at the skill's first frame; "per_step": each action to the pose
    of its own frame. ``robot_obs`` is (B, T, D) with one state per frame, or (B, 1, D) holding only the first
    frame's (then ``steps`` <= N_h). Returns (B, 1, D) or (B, steps, D), broadcasting against the actions.
    """
    if frame_reference == "per_step" or robot_obs.shape[1] == 1:
        return robot_obs
    if steps <= skill_horizon:
        return robot_obs[:, :1]
    return robot_obs[:, (torch.arange(steps, device=robot_obs.device) // skill_horizon) * skill_horizon]


def to_skill_frame(
    actions: Tensor, states: Tensor, frame: str, convention: str, lengths: Tensor | None = None
) -> Tensor:
    """World-frame rel action windows (B, T, 7) in the skill frame ``frame`` ("tcp" or "world"), converted with
    the ``states`` of :func:`skill_frame_states`; with ``lengths`` (B,), the steps from there on padded as the
    original pads short skills (:func:`pad_after`)."""
    x = world_to_frame(actions, states, frame, convention)
    return x if lengths is None else pad_after(x, lengths)


def robot_obs_reference(batch: dict[str, Tensor], config: SkillPriorConfig) -> Tensor:
    """The raw robot_obs that converts each window: (B,1,D) for "first", (B,T,D) for "per_step"."""
    if OBS_STATE not in batch:
        raise KeyError(f"action_frame='tcp' needs '{OBS_STATE}' (raw robot_obs) in the batch; got keys {sorted(batch)}")
    state = batch[OBS_STATE]
    if state.ndim == 2:
        state = state[:, None]
    if config.frame_reference == "per_step" and state.shape[1] != config.skill_horizon:
        raise ValueError(
            f"frame_reference='per_step' needs {config.skill_horizon} states per window, got '{OBS_STATE}' "
            f"of shape {tuple(batch[OBS_STATE].shape)}"
        )
    return skill_frame_states(state, config.skill_horizon, config.skill_horizon, config.frame_reference)


def _describe_frames(batch: dict[str, Tensor], rows: Tensor) -> str:
    parts = []
    for key in ("episode_index", "index"):
        if key in batch:
            values = batch[key].reshape(-1)[rows].tolist()
            parts.append(f"{key}={values[:5]}{' …' if len(values) > 5 else ''}")
    return ", ".join(parts) if parts else f"batch rows {rows.tolist()[:5]}"


def prepare_windows(batch: dict[str, Tensor], config: SkillPriorConfig) -> tuple[Tensor, Tensor]:
    """Skill-frame windows and their valid lengths from a LeRobot batch.

    Args:
        batch: ``action`` (B, N_h, 7) world-frame rel actions (from ``action_delta_indices``), optional
            ``action_is_pad`` (B, N_h), and ``observation.state`` (B, [T,] 15) when ``action_frame="tcp"``.

    Returns:
        x: (B, N_h, 7) windows in ``config.action_frame``; steps past the episode end padded (see ``pad_after``).
        lengths: (B,) number of real (non-padded) steps of each window, >= 1.
    """
    if ACTION not in batch:
        raise KeyError(f"the skill prior needs '{ACTION}' windows in the batch; got keys {sorted(batch)}")
    actions = batch[ACTION]
    if actions.ndim != 3 or actions.shape[1:] != (config.skill_horizon, config.action_dim):
        raise ValueError(
            f"'{ACTION}' must be (batch, skill_horizon={config.skill_horizon}, {config.action_dim}) windows, got shape "
            f"{tuple(actions.shape)} (are the windows built from the config's action_delta_indices?)"
        )
    is_pad = batch.get(f"{ACTION}_is_pad")
    if is_pad is None:
        is_pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
    valid = ~is_pad.to(torch.bool)
    # LeRobot pads only past the episode end, so the valid steps are a prefix of the window.
    lengths = valid.sum(1).clamp_min(1)
    bad = ~torch.isfinite(actions) & valid[..., None]
    if bad.any():
        rows = bad.any(-1).any(-1).nonzero().squeeze(-1)
        raise ValueError(
            f"'{ACTION}' holds NaN/inf values in {len(rows)} window(s) of this batch "
            f"({_describe_frames(batch, rows)}); "
            "the skill prior cannot train on them — clean the dataset's actions"
        )
    x = torch.nan_to_num(actions, nan=0.0, posinf=0.0, neginf=0.0)  # padded steps only; replaced below
    if config.action_frame != "tcp":
        return pad_after(x, lengths), lengths
    robot_obs = robot_obs_reference(batch, config)
    if not torch.isfinite(robot_obs[..., :6]).all():
        rows = (~torch.isfinite(robot_obs[..., :6])).any(-1).any(-1).nonzero().squeeze(-1)
        raise ValueError(f"'{OBS_STATE}' holds NaN/inf TCP poses ({_describe_frames(batch, rows)})")
    return to_skill_frame(x, robot_obs, "tcp", config.euler_convention, lengths), lengths


def dataset_windows(
    dataset: LeRobotDataset,
    skill_horizon: int,
    *,
    episodes: list[int] | None = None,
    stride: int = 1,
) -> dict[str, Tensor]:
    """Every full action window of a LeRobotDataset as one batch, read from its table (no image decoding).

    Args:
        dataset: a loaded dataset (any ``delta_timestamps``; only its ``action``/``observation.state`` columns are
            read).
        skill_horizon: window length N_h.
        episodes: episode indices to take windows from (default: all episodes of ``dataset``).
        stride: frames between window starts within an episode (1: every start frame).

    Returns:
        A batch like ``lerobot-train``'s: ``action`` (N, N_h, 7), ``action_is_pad`` (N, N_h) all False,
        ``observation.state`` (N, N_h, D) (the window's states), ``episode_index`` and ``index`` (N,) of each
        window's first frame.
    """
    if ACTION not in dataset.features:
        raise KeyError(f"dataset '{dataset.repo_id}' has no '{ACTION}' feature (features: {sorted(dataset.features)})")
    columns = [ACTION, "episode_index", "index"] + ([OBS_STATE] if OBS_STATE in dataset.features else [])
    table = dataset.hf_dataset.select_columns(columns)[:]
    data = {key: torch.stack(list(values)) for key, values in table.items()}
    episode_of = data["episode_index"]
    wanted = sorted(set(episode_of.tolist())) if episodes is None else list(episodes)
    starts = []
    for episode in wanted:
        rows = (episode_of == episode).nonzero().squeeze(-1)
        if len(rows) == 0:
            raise ValueError(f"episode {episode} is not in dataset '{dataset.repo_id}'")
        first, count = int(rows[0]), len(rows)
        starts += range(first, first + count - skill_horizon + 1, stride)
    if not starts:
        raise ValueError(
            f"no window of skill_horizon={skill_horizon} actions fits in episodes {wanted[:10]} of dataset "
            f"'{dataset.repo_id}': every episode is shorter"
        )
    idx = torch.as_tensor(starts)[:, None] + torch.arange(skill_horizon)[None, :]
    batch = {
        ACTION: data[ACTION][idx],
        f"{ACTION}_is_pad": torch.zeros(idx.shape, dtype=torch.bool),
        "episode_index": episode_of[idx[:, 0]],
        "index": data["index"][idx[:, 0]],
    }
    if OBS_STATE in data:
        batch[OBS_STATE] = data[OBS_STATE][idx]
    return batch
