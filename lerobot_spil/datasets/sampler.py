"""Algorithm 2's batches under plain ``lerobot-train``: every batch holds a fixed number of play and language windows.

The paper (Algorithm 2) and the original code draw each optimisation step from two datasets, a batch of play
windows and a batch of language windows (32 + 32 per GPU in the released run scripts). This project keeps both
kinds in one LeRobotDataset (play episodes with task ``NO_INSTRUCTION``, language episodes with the instruction,
see ``schema.py``), and lerobot-train (0.6.1) draws every batch from one ``EpisodeAwareSampler``: a uniform
shuffle of all window starts, so the share of language windows is that of language starts (about 31% on CALVIN
D) and varies from batch to batch. lerobot-train has no option for another sampler: it builds
``EpisodeAwareSampler(...)`` by name in ``lerobot.scripts.lerobot_train.train``.

So a policy built with dataset metadata (as lerobot-train builds it, before its sampler) registers a
:class:`BatchRecipe` for that dataset, and :func:`register_batch_recipe` replaces that one name in the running
lerobot_train module by :func:`recipe_sampler`, a function with the sampler's signature. For the registered
dataset it returns

- a :class:`PlayLanguageSampler` for stage 2: the sampler's positions come in blocks of ``play`` play starts
  then ``language`` language starts, so with ``--batch_size = play + language`` every batch, on every process
  under DDP (accelerate hands out whole batches), is one block; with one kind at 0 (``play_batch_size=0`` or
  ``language_batch_size=0``) the blocks hold the other kind only, and no batch falls short of it;
- LeRobot's own ``EpisodeAwareSampler`` over the play episodes only, for stage 1 (language episodes are
  copies of play windows);

and for any other dataset LeRobot's sampler with the arguments it was given. Nothing else of lerobot-train
changes: its loop, resume (the sampler keeps EpisodeAwareSampler's ``epoch``/``start_index`` state), DDP and
logging are LeRobot's own.
"""

import logging
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from lerobot.datasets.sampler import EpisodeAwareSampler

from lerobot_spil.datasets.schema import NO_INSTRUCTION

logger = logging.getLogger(__name__)

LEROBOT_TRAIN_MODULE = "lerobot.scripts.lerobot_train"


def language_episodes(episode_tasks: Sequence[Sequence[str]], where: str) -> np.ndarray:
    """Per episode: True for a language episode (its frames carry an instruction), False for a play episode
    (every frame ``NO_INSTRUCTION``). ``episode_tasks`` is ``LeRobotDatasetMetadata.episodes["tasks"]``."""
    kinds = []
    for index, tasks in enumerate(episode_tasks):
        tasks = list(tasks)
        play = [t == NO_INSTRUCTION for t in tasks]
        if any(play) and not all(play):
            raise ValueError(
                f"{where}: episode {index} holds play frames ({NO_INSTRUCTION!r}) and instructions {tasks}; the schema "
                "keeps play and language in separate episodes (lerobot_spil/datasets/schema.py)"
            )
        kinds.append(not any(play))
    return np.asarray(kinds, dtype=bool)


@dataclass
class BatchRecipe:
    """What a policy asks of lerobot-train's sampler for one dataset.

    ``play`` / ``language``: windows of each kind per batch; ``play=None`` means play windows only, as many as
    ``--batch_size`` (stage 1). ``sampler`` is set once lerobot-train has built the sampler for it.
    """

    policy: str
    play: int | None
    language: int
    repo_id: str
    from_index: np.ndarray
    to_index: np.ndarray
    is_language: np.ndarray
    sampler: object | None = field(default=None, repr=False)
    warned: bool = field(default=False, repr=False)  # the policy warned that no sampler was built for it

    @classmethod
    def for_dataset(cls, meta, policy: str, play: int | None, language: int) -> "BatchRecipe":
        """The recipe for a ``LeRobotDatasetMetadata``; raises if the dataset lacks a kind it needs."""
        episodes = meta.episodes
        where = f"dataset {meta.repo_id!r} ({meta.root})"
        recipe = cls(
            policy=policy, play=play, language=language, repo_id=meta.repo_id,
            from_index=np.asarray(episodes["dataset_from_index"], dtype=np.int64),
            to_index=np.asarray(episodes["dataset_to_index"], dtype=np.int64),
            is_language=language_episodes(episodes["tasks"], where),
        )  # fmt: skip
        recipe.check_kinds(np.arange(len(recipe.is_language)), where)
        return recipe

    def check_batch(self, tasks: Sequence[str]) -> None:
        """Under lerobot-train's recipe sampler, a training batch (its windows' ``task``) must hold exactly the
        configured play and language windows: another --batch_size would mix blocks."""
        if self.sampler is None:
            if not self.warned:
                self.warned = True
                logger.warning(
                    "training batches do not come from the play/language sampler (a streaming dataset, or a loop "
                    "other than lerobot-train's): they are not Algorithm 2's fixed %s + %s windows",
                    self.play, self.language,
                )  # fmt: skip
            return
        if self.play is None:
            return
        n_lang = sum(task != NO_INSTRUCTION for task in tasks)
        if (len(tasks) - n_lang, n_lang) != (self.play, self.language):
            raise ValueError(
                f"a training batch holds {len(tasks) - n_lang} play and {n_lang} language windows, but play_batch_size="
                f"{self.play} and language_batch_size={self.language}: run lerobot-train with "
                f"--batch_size={self.play + self.language}"
            )

    @property
    def needs(self) -> dict[str, int | None]:
        """Window kinds this recipe draws, with their count per batch (None: all of the batch)."""
        needs = {"play": self.play} if self.play != 0 else {}
        return needs | ({"language": self.language} if self.language else {})

    def check_kinds(self, used: np.ndarray, where: str) -> None:
        """Raise, naming what the episodes ``used`` hold, if one of the needed kinds is missing."""
        n_lang = int(self.is_language[used].sum())
        found = {"play": len(used) - n_lang, "language": n_lang}
        missing = [kind for kind in self.needs if found[kind] == 0]
        if not missing:
            return
        per_batch = {
            "play": "as many as --batch_size: stage 1 learns its skills from play"
            if self.play is None
            else f"play_batch_size={self.play} per batch",
            "language": f"language_batch_size={self.language} per batch",
        }
        hint = {
            "language": "a dataset with annotated windows (lerobot-spil-collect --lang-fraction > 0, or a CALVIN split "
            "with lang_annotations), or --policy.language_batch_size=0 to train on play windows only",
            "play": "a dataset with play episodes (lerobot-spil-collect, lerobot-spil-convert-calvin), or "
            + (
                "--policy.play_only=false to learn skills from every episode"
                if self.play is None
                else "--policy.play_batch_size=0 to train on language windows only"
            ),
        }
        raise ValueError(
            f"{where} holds {found['play']} play episodes (task {NO_INSTRUCTION!r}) and {found['language']} language "
            f"episodes among the {len(used)} used; {self.policy} trains on "
            + " and ".join(f"{kind} windows ({per_batch[kind]})" for kind in self.needs)
            + ". Use "
            + "; or ".join(hint[kind] for kind in missing)
        )

    def matches(self, from_index: Sequence[int], to_index: Sequence[int]) -> bool:
        same = np.array_equal(np.asarray(from_index), self.from_index)
        return same and np.array_equal(np.asarray(to_index), self.to_index)


class PlayLanguageSampler:
    """Window starts in blocks of ``play`` play starts then ``language`` language starts.

    Each kind is its own LeRobot ``EpisodeAwareSampler`` (same frame selection: ``drop_n_last_frames`` etc.),
    read as one endless stream: a stream reshuffles when it is used up, independently of the other. An epoch
    is enough blocks for every start of both kinds to be drawn at least once (the other stream is cycled, as
    the original's combined loader cycles its shorter dataset). The state (``epoch``, ``start_index``) and
    its semantics are EpisodeAwareSampler's, and the order is a pure function of (seed, epoch, position), so
    lerobot-train's sample-exact resume and its DDP sharding of whole batches work unchanged.
    """

    def __init__(self, play: EpisodeAwareSampler | None, language: EpisodeAwareSampler | None,
                 play_per_batch: int, language_per_batch: int):  # fmt: skip
        if play_per_batch < 0 or language_per_batch < 0 or play_per_batch + language_per_batch == 0:
            raise ValueError(
                f"windows per batch must be >= 0 and not both 0, got {play_per_batch} + {language_per_batch}"
            )
        self.streams = [(s, n) for s, n in ((play, play_per_batch), (language, language_per_batch)) if n]
        if any(s is None for s, _ in self.streams):
            raise ValueError("a sampler is needed for every kind drawn (play or language)")
        self.block = play_per_batch + language_per_batch
        self.blocks_per_epoch = max(math.ceil(len(s) / n) for s, n in self.streams)
        self._slots = np.repeat(np.arange(len(self.streams)), [n for _, n in self.streams])  # stream of each slot
        self._epoch = 0
        self._start_index = 0

    def __len__(self) -> int:
        return self.blocks_per_epoch * self.block

    def set_epoch(self, epoch: int) -> None:
        self._epoch = epoch

    def state_dict(self) -> dict:
        return {"epoch": self._epoch, "start_index": self._start_index}

    def load_state_dict(self, state: dict) -> None:
        self._epoch = state["epoch"]
        self._start_index = state["start_index"]

    def __iter__(self) -> Iterator[int]:
        epoch, start = self._epoch, self._start_index
        self._epoch += 1  # advanced eagerly, as EpisodeAwareSampler
        self._start_index = 0
        return self._iter_epoch(epoch, start)

    def _iter_epoch(self, epoch: int, start: int) -> Iterator[int]:
        block, slot = divmod(start, self.block)
        block += epoch * self.blocks_per_epoch
        iters = []
        for i, (stream, per_block) in enumerate(self.streams):
            # positions of this stream before `start`: whole blocks, then this block's slots already taken
            iters.append(_endless(stream, block * per_block + int((self._slots[:slot] == i).sum())))
        for k in range(start, len(self)):
            yield next(iters[self._slots[k % self.block]])


def _endless(sampler: EpisodeAwareSampler, position: int) -> Iterator[int]:
    """The sampler's epochs one after another, from overall position ``position``."""
    epoch, start = divmod(position, len(sampler))
    sampler.load_state_dict({"epoch": epoch, "start_index": start})
    while True:
        yield from iter(sampler)


_RECIPE: BatchRecipe | None = None


def register_batch_recipe(recipe: BatchRecipe) -> BatchRecipe:
    """Make lerobot-train's next sampler for ``recipe``'s dataset follow it (see the module doc)."""
    global _RECIPE
    _RECIPE = recipe
    for module in _lerobot_train_modules():
        if module.__dict__.get("EpisodeAwareSampler") is EpisodeAwareSampler:
            module.EpisodeAwareSampler = recipe_sampler
    return recipe


def _lerobot_train_modules() -> list:
    """The loaded lerobot_train module: imported (``lerobot-train``), or run as ``__main__`` (``python -m`` and
    ``accelerate launch -m lerobot.scripts.lerobot_train``)."""
    modules = [sys.modules[LEROBOT_TRAIN_MODULE]] if LEROBOT_TRAIN_MODULE in sys.modules else []
    main = sys.modules.get("__main__")
    if getattr(getattr(main, "__spec__", None), "name", None) == LEROBOT_TRAIN_MODULE:
        modules.append(main)
    return modules


def recipe_sampler(
    dataset_from_indices: Sequence[int],
    dataset_to_indices: Sequence[int],
    episode_indices_to_use: Sequence[int] | None = None,
    drop_n_first_frames: int = 0,
    drop_n_last_frames: int = 0,
    shuffle: bool = False,
    seed: int = 0,
    absolute_to_relative_idx: dict[int, int] | None = None,
) -> EpisodeAwareSampler | PlayLanguageSampler:
    """``EpisodeAwareSampler``'s signature: the registered recipe's sampler for its dataset, else LeRobot's."""
    frames = dict(drop_n_first_frames=drop_n_first_frames, drop_n_last_frames=drop_n_last_frames, shuffle=shuffle,
                  absolute_to_relative_idx=absolute_to_relative_idx)  # fmt: skip
    recipe = _RECIPE
    if recipe is None or not recipe.matches(dataset_from_indices, dataset_to_indices):
        return EpisodeAwareSampler(
            dataset_from_indices, dataset_to_indices, episode_indices_to_use, seed=seed, **frames
        )
    used = np.arange(len(recipe.is_language)) if episode_indices_to_use is None else np.asarray(episode_indices_to_use)
    recipe.check_kinds(used, f"dataset {recipe.repo_id!r}")
    lengths = recipe.to_index - recipe.from_index - drop_n_first_frames - drop_n_last_frames
    kinds = {}
    for name, is_lang in (("play", False), ("language", True)):
        episodes = used[recipe.is_language[used] == is_lang]
        if name in recipe.needs and not (lengths[episodes] > 0).any():
            raise ValueError(
                f"dataset {recipe.repo_id!r}: none of its {len(episodes)} {name} episodes has a window start (the "
                f"longest has {int((recipe.to_index - recipe.from_index)[episodes].max())} frames; "
                f"{drop_n_first_frames + drop_n_last_frames} are dropped from each, e.g. min_window_size - 1)"
            )
        kinds[name] = episodes
    if recipe.play is None:  # stage 1: play windows, as many as --batch_size
        sampler = EpisodeAwareSampler(dataset_from_indices, dataset_to_indices, kinds["play"], seed=seed, **frames)
        logger.info("%s: batches of play windows only (%d window starts)", recipe.policy, len(sampler))
    else:  # one seed per stream, so that the two shuffles are independent; a kind at 0 gets no stream
        stream_seeds = np.random.SeedSequence([seed, 0x5B11]).generate_state(2)
        counts = {"play": recipe.play, "language": recipe.language}
        streams = {
            name: EpisodeAwareSampler(dataset_from_indices, dataset_to_indices, kinds[name], seed=int(s), **frames)
            if counts[name] else None
            for name, s in zip(counts, stream_seeds, strict=True)
        }  # fmt: skip
        # Whole blocks, also with one kind only, so that no batch (the last of an epoch included) falls short.
        sampler = PlayLanguageSampler(streams["play"], streams["language"], recipe.play, recipe.language)
        logger.info(
            "%s: every batch holds %d play + %d language windows (Algorithm 2); %s window starts, an epoch is %d "
            "batches", recipe.policy, recipe.play, recipe.language,
            " and ".join(f"{len(st)} {name}" for name, st in streams.items() if st is not None),
            sampler.blocks_per_epoch,
        )  # fmt: skip
    recipe.sampler = sampler
    return sampler
