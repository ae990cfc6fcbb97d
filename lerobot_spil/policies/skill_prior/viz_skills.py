"""``lerobot-spil-viz-skills``: the learned skill latent space as a PNG (like the paper's Figure 3).

Encodes the action windows of a LeRobotDataset with a trained ``spil_skill_prior`` checkpoint, projects the
posterior means (and the three base-skill locator means) to 2-D with t-SNE or PCA, and draws them coloured
by their base-skill label (eq. 1, the checkpoint's labelling settings)::

    lerobot-spil-viz-skills --policy.path=outputs/train/prior/checkpoints/last/pretrained_model \\
        --dataset.root=data/calvin_d --dataset.repo_id=local/calvin_d --output=skill_space.png
"""

import argparse
import logging
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from sklearn.decomposition import PCA  # noqa: E402
from sklearn.manifold import TSNE  # noqa: E402
from tqdm import tqdm  # noqa: E402

from lerobot_spil.datasets.writer import check_finalized  # noqa: E402
from lerobot_spil.skills import BASE_SKILLS  # noqa: E402

from .modeling_skill_prior import SkillPriorPolicy  # noqa: E402
from .windows import dataset_windows  # noqa: E402

# The paper's Figure 3 colours: translation blue, rotation green, grasping red.
SKILL_COLORS = {"translation": "#4a90d9", "rotation": "#5cb85c", "grasp": "#d9534f"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="lerobot-spil-viz-skills", description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy.path", dest="policy_path", required=True, help="spil_skill_prior checkpoint dir")
    parser.add_argument("--dataset.root", dest="dataset_root", required=True, help="local LeRobotDataset dir")
    parser.add_argument("--dataset.repo_id", dest="dataset_repo_id", default=None, help="default: local/<root name>")
    parser.add_argument("--dataset.episodes", dest="dataset_episodes", default=None, help="e.g. '[0,1,2]'")
    parser.add_argument("--output", default="skill_latent_space.png", help="PNG path")
    parser.add_argument("--method", choices=("tsne", "pca"), default="tsne")
    parser.add_argument("--max_windows", type=int, default=3000, help="random subset of windows to draw")
    parser.add_argument("--stride", type=int, default=1, help="frames between window starts")
    parser.add_argument("--perplexity", type=float, default=60.0, help="t-SNE perplexity (original code: 60)")
    parser.add_argument("--tsne_iterations", type=int, default=1000, help="t-SNE optimisation steps (>= 250)")
    parser.add_argument("--batch_size", type=int, default=1024)
    parser.add_argument("--width", type=float, default=6.4, help="figure width (inches)")
    parser.add_argument("--height", type=float, default=4.8, help="figure height (inches)")
    parser.add_argument("--dpi", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy.device", dest="device", default="cpu")
    return parser.parse_args(argv)


def _parse_episodes(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(e) for e in text.strip("[] ").split(",") if e.strip()]
    except ValueError as e:
        raise SystemExit(f"--dataset.episodes must look like '[0,1,2]', got {text!r}") from e


def encode_dataset(
    policy: SkillPriorPolicy, dataset: LeRobotDataset, *, episodes: list[int] | None, stride: int,
    max_windows: int, batch_size: int, seed: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Posterior means (N, N_z) and base-skill labels q(y|x) (N, 3) of (a random subset of) the windows."""
    windows = dataset_windows(dataset, policy.config.skill_horizon, episodes=episodes, stride=stride)
    n = windows["action"].shape[0]
    if n > max_windows:
        pick = torch.as_tensor(np.sort(np.random.default_rng(seed).choice(n, max_windows, replace=False)))
        windows = {k: v[pick] for k, v in windows.items()}
        n = max_windows
    device = next(policy.parameters()).device
    mus, labels = [], []
    with torch.no_grad():
        for start in tqdm(range(0, n, batch_size), desc="encoding windows", unit="batch"):
            batch = {k: v[start : start + batch_size].to(device) for k, v in windows.items()}
            mu, _, label = policy.encode(batch)
            mus.append(mu.cpu())
            labels.append(label.cpu())
    return torch.cat(mus).numpy(), torch.cat(labels).numpy()


def project(points: np.ndarray, method: str, perplexity: float, seed: int, tsne_iterations: int = 1000) -> np.ndarray:
    """2-D embedding of ``points`` (N, D) with t-SNE or PCA."""
    if method == "pca":
        return PCA(n_components=2, random_state=seed).fit_transform(points)
    perplexity = min(perplexity, max(1.0, (len(points) - 1) / 3))  # t-SNE needs perplexity < N
    tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", max_iter=tsne_iterations, random_state=seed)
    return tsne.fit_transform(points)


def draw(xy: np.ndarray, labels: np.ndarray, locator_xy: np.ndarray, title: str, output: Path, args) -> None:
    fig, ax = plt.subplots(figsize=(args.width, args.height), dpi=args.dpi)
    hard = labels.argmax(-1)
    for k, name in enumerate(BASE_SKILLS):
        sel = hard == k
        ax.scatter(xy[sel, 0], xy[sel, 1], s=6, alpha=0.7, color=SKILL_COLORS[name], label=f"{name} ({sel.sum()})")
    ax.scatter(locator_xy[:, 0], locator_xy[:, 1], s=180, marker="*", c=[SKILL_COLORS[n] for n in BASE_SKILLS],
               edgecolors="black", linewidths=1.0, label="locator means p(z|y)")  # fmt: skip
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=args.dpi)  # no bbox_inches: the PNG is exactly width×height×dpi pixels
    plt.close(fig)


def visualize_skills(argv: list[str] | None = None) -> Path:
    """Encode dataset windows with a stage-1 checkpoint and save the latent-space PNG; returns its path."""
    args = parse_args(argv)
    if args.tsne_iterations < 250:
        raise SystemExit(f"--tsne_iterations must be >= 250 (scikit-learn's minimum), got {args.tsne_iterations}")
    root = Path(args.dataset_root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"--dataset.root={root}: no meta/info.json; expected a local LeRobotDataset folder")
    check_finalized(root)  # a dataset left by a killed writer: say so, and that --resume repairs it
    policy_path = Path(args.policy_path).expanduser()
    if (policy_path.is_absolute() or policy_path.exists()) and not (policy_path / "config.json").is_file():
        raise FileNotFoundError(
            f"--policy.path={args.policy_path}: no config.json; expected a spil_skill_prior checkpoint folder "
            "(…/checkpoints/last/pretrained_model) or a Hub id"
        )
    torch.manual_seed(args.seed)
    policy = SkillPriorPolicy.from_pretrained(args.policy_path)
    policy.to(args.device).eval()
    repo_id = args.dataset_repo_id or f"local/{root.name}"
    dataset = LeRobotDataset(repo_id, root=root)
    mu, labels = encode_dataset(
        policy, dataset, episodes=_parse_episodes(args.dataset_episodes), stride=args.stride,
        max_windows=args.max_windows, batch_size=args.batch_size, seed=args.seed,
    )  # fmt: skip
    with torch.no_grad():
        locator_mu = policy.model.locator()[0].cpu().numpy()
    xy = project(np.concatenate([mu, locator_mu]), args.method, args.perplexity, args.seed, args.tsne_iterations)
    title = f"Skill latent space ({args.method.upper()}, {len(mu)} windows of {policy.config.skill_horizon} actions)"
    output = Path(args.output)
    draw(xy[: len(mu)], labels, xy[len(mu) :], title, output, args)
    shares = ", ".join(f"{n} {s:.2f}" for n, s in zip(BASE_SKILLS, labels.mean(0), strict=True))
    logging.info("wrote %s (label shares: %s)", output, shares)
    return output


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``lerobot-spil-viz-skills`` (exit status 0 on success)."""
    logging.basicConfig(level=logging.INFO)
    try:
        visualize_skills(argv)
    except (OSError, ValueError, RuntimeError) as e:  # missing or unfinished inputs: one line, no traceback
        print(f"lerobot-spil-viz-skills: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
