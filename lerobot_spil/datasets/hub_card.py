"""The Hub dataset card of a dataset in the project schema, and its upload with LeRobot's own ``push_to_hub``.

The card is LeRobot's template (``create_lerobot_dataset_card``) with a summary of the schema (two kinds of
episodes, their records, the feature keys) and the facts the calling command knows (source, licence, paper).
"""

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.utils import create_lerobot_dataset_card

from lerobot_spil.datasets import schema
from lerobot_spil.datasets.schema import FPS, NO_INSTRUCTION
from lerobot_spil.datasets.writer import check_finalized


@dataclass
class DatasetCardFacts:
    """What the caller knows about the data, rendered into LeRobot's dataset card template."""

    source: str  # where the frames come from, e.g. "CALVIN task_D_D, training split"
    description: str = ""  # free text placed before the schema summary
    url: str | None = None  # homepage of the source data
    paper: str | None = None
    citation_bibtex: str | None = None
    license: str | None = "apache-2.0"  # a Hub license identifier
    tags: list[str] = field(default_factory=list)


def dataset_card_description(facts: DatasetCardFacts, repo_id: str) -> str:
    """Markdown description of a dataset in the project schema, with the caller's facts."""
    lines = [
        facts.description.strip(),
        "",
        f"**Source:** {facts.source}",
        "",
        "Written by lerobot-spil in the SPIL dataset schema (LeRobotDataset v3, "
        f"{FPS} fps). Two kinds of episodes share the dataset:",
        "",
        f"- *play episodes*: long continuous streams; every frame has `task = {NO_INSTRUCTION!r}`;",
        "- *language episodes*: each language-annotated window copied as its own episode; its frames carry "
        "the instruction as `task`.",
        "",
        f"`{schema.PLAY_RECORDS_FILE}` and `{schema.LANGUAGE_RECORDS_FILE}` record, one JSON line per episode, "
        "the source frames each episode copies, the scene, and (language) the task id.",
        "",
        "| key | content |",
        "|---|---|",
        f"| `{schema.STATIC_IMAGE}` | static camera, CALVIN `rgb_static` |",
        f"| `{schema.GRIPPER_IMAGE}` | gripper camera, CALVIN `rgb_gripper` |",
        f"| `{schema.STATE}` | CALVIN `robot_obs` (15) |",
        f"| `{schema.ENV_STATE}` | CALVIN `scene_obs` (24) |",
        f"| `{schema.ACTION}` | CALVIN `rel_actions` (7, world frame, in [-1, 1], gripper ±1) |",
        f"| `{schema.ABS_ACTION}` | CALVIN `actions` (7, absolute TCP pose + gripper) |",
        "",
        f"Load with `LeRobotDataset({repo_id!r})`.",
    ]
    return "\n".join(lines).strip()


def _card_fields(facts: DatasetCardFacts, repo_id: str) -> dict:
    """The card's fields, the same for the card written locally and the one pushed with the dataset."""
    return {
        "tags": ["spil", "calvin", *facts.tags],
        "license": facts.license,
        "dataset_description": dataset_card_description(facts, repo_id),
        "url": facts.url,
        "paper": facts.paper,
        "citation_bibtex": facts.citation_bibtex,
    }


def build_dataset_card(repo_id: str, root: str | Path, facts: DatasetCardFacts):
    """LeRobot's dataset card (``create_lerobot_dataset_card``) filled with the schema summary and ``facts``."""
    check_finalized(root)
    meta = LeRobotDataset(repo_id, root=root).meta
    return create_lerobot_dataset_card(dataset_info=meta.info, repo_id=repo_id, **_card_fields(facts, repo_id))


def push_dataset_to_hub(
    repo_id: str, root: str | Path, facts: DatasetCardFacts, private: bool | None = None, **kwargs
) -> None:
    """Upload a finished dataset with ``LeRobotDataset.push_to_hub`` (files, card, version tag)."""
    check_finalized(root)
    dataset = LeRobotDataset(repo_id, root=root)
    dataset.push_to_hub(
        private=private,
        **_card_fields(facts, repo_id),
        **kwargs,
    )
