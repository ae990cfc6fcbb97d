"""Instruction tables: the sentences a CALVIN task is asked for with.

Two tables ship with the package (``data/``): a training table with several paraphrases of our own per task
(used to annotate play data) and an evaluation table with one sentence per task (CALVIN's validation
sentences, the ones its LH-MTLC evaluation uses), so that evaluation asks with sentences never seen in
training. A user's own table is a YAML or JSON mapping ``task name -> sentence or list of sentences``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import yaml

from lerobot_spil.envs.calvin.tasks import TASK_NAMES

DATA_DIR = Path(__file__).parent / "data"
TRAIN_TABLE = DATA_DIR / "instructions_train.yaml"
EVAL_TABLE = DATA_DIR / "instructions_eval.yaml"


class InstructionTable:
    """Sentences per CALVIN task, validated on construction.

    Every task name must be one of the 34, every task must have at least one non-empty sentence, and no
    sentence may belong to two tasks (a policy must be able to tell subtasks apart by their sentence).
    With ``tasks`` given, only those tasks are required (others may still be present).
    """

    def __init__(
        self, table: Mapping[str, Iterable[str] | str], source: str = "<table>", tasks: Iterable[str] | None = None
    ):
        if not isinstance(table, Mapping):
            raise ValueError(
                f"{source}: expected a mapping of task name -> list of sentences, got {type(table).__name__}"
            )
        unknown = sorted(set(table) - set(TASK_NAMES))
        if unknown:
            raise ValueError(
                f"{source}: unknown task name(s) {unknown}; valid CALVIN tasks are: {', '.join(TASK_NAMES)}"
            )
        required = list(TASK_NAMES if tasks is None else tasks)
        missing = [t for t in required if t not in table]
        if missing:
            raise ValueError(f"{source}: no sentences for task(s) {missing}; every task needs at least one sentence")
        self.source = source
        self._table: dict[str, list[str]] = {}
        owner: dict[str, str] = {}
        for task in TASK_NAMES:
            if task not in table:
                continue
            value = table[task]
            sentences = [value] if isinstance(value, str) else list(value) if isinstance(value, Iterable) else None
            if not sentences or not all(isinstance(s, str) and s.strip() for s in sentences):
                raise ValueError(
                    f"{source}: task {task!r} must map to a non-empty list of non-empty strings, got {value!r}"
                )
            for s in sentences:
                s = s.strip()
                if owner.get(s, task) != task:
                    raise ValueError(f"{source}: sentence {s!r} is given for both {owner[s]!r} and {task!r}")
                owner[s] = task
            self._table[task] = [s.strip() for s in sentences]
        self._owner = owner

    @classmethod
    def from_file(cls, path: str | Path, tasks: Iterable[str] | None = None) -> InstructionTable:
        """Load a YAML (``.yaml``/``.yml``) or JSON table; errors name the file and what is wrong."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"instruction table {path} does not exist")
        text = path.read_text(encoding="utf-8")
        try:
            data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
        except (json.JSONDecodeError, yaml.YAMLError) as e:
            raise ValueError(f"{path}: not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: {e}") from e
        return cls(data if data is not None else {}, source=str(path), tasks=tasks)

    @classmethod
    def default_train(cls) -> InstructionTable:
        """Our paraphrases, several per task (for annotating training data)."""
        return cls.from_file(TRAIN_TABLE)

    @classmethod
    def default_eval(cls) -> InstructionTable:
        """One sentence per task: CALVIN's evaluation sentences."""
        return cls.from_file(EVAL_TABLE)

    @property
    def tasks(self) -> list[str]:
        return list(self._table)

    def sentences(self, task: str) -> list[str]:
        """All sentences of ``task``."""
        try:
            return list(self._table[task])
        except KeyError:
            raise KeyError(f"{self.source}: no sentences for task {task!r} (has: {', '.join(self._table)})") from None

    def first(self, task: str) -> str:
        """The first sentence of ``task`` (what CALVIN's evaluation uses: ``annotations[task][0]``)."""
        return self.sentences(task)[0]

    def sample(self, task: str, rng: np.random.Generator | np.random.RandomState) -> str:
        """One sentence of ``task`` drawn uniformly with ``rng``."""
        sentences = self.sentences(task)
        return sentences[int(rng.integers(len(sentences)) if hasattr(rng, "integers") else rng.randint(len(sentences)))]

    def task_of(self, sentence: str) -> str | None:
        """The task a sentence belongs to, or None."""
        return self._owner.get(sentence.strip())

    def to_dict(self) -> dict[str, list[str]]:
        return {t: list(s) for t, s in self._table.items()}

    def __len__(self) -> int:
        return len(self._table)
