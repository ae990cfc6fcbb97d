"""Instruction tables: the shipped training/evaluation tables and loading a user's own table."""

import json

import numpy as np
import pytest

from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.tasks import TASK_NAMES


def test_shipped_tables():
    train, evaluation = InstructionTable.default_train(), InstructionTable.default_eval()
    assert train.tasks == evaluation.tasks == list(TASK_NAMES)
    assert all(len(train.sentences(t)) >= 5 for t in TASK_NAMES)
    assert all(len(evaluation.sentences(t)) == 1 for t in TASK_NAMES)
    # evaluation asks with sentences never seen in training
    train_sentences = {s for t in TASK_NAMES for s in train.sentences(t)}
    assert not train_sentences & {evaluation.first(t) for t in TASK_NAMES}
    assert evaluation.first("open_drawer") == "pull the handle to open the drawer"  # CALVIN's sentence
    assert evaluation.task_of("pull the handle to open the drawer") == "open_drawer"
    assert train.task_of("not a sentence") is None


def test_sample_is_seeded_and_covers_the_paraphrases():
    table = InstructionTable.default_train()
    a = [table.sample("close_drawer", np.random.default_rng(1)) for _ in range(3)]
    b = [table.sample("close_drawer", np.random.default_rng(1)) for _ in range(3)]
    assert a == b
    rng = np.random.RandomState(0)  # the legacy generator works too
    drawn = {table.sample("close_drawer", rng) for _ in range(200)}
    assert drawn == set(table.sentences("close_drawer"))


def test_own_table_yaml_and_json(tmp_path):
    yaml_file = tmp_path / "t.yaml"
    yaml_file.write_text("open_drawer: open it\nclose_drawer:\n  - shut it\n  - close it\n")
    table = InstructionTable.from_file(yaml_file, tasks=["open_drawer", "close_drawer"])
    assert table.sentences("open_drawer") == ["open it"] and table.sentences("close_drawer") == ["shut it", "close it"]
    json_file = tmp_path / "t.json"
    json_file.write_text(json.dumps({"turn_on_led": ["light the led"]}))
    assert InstructionTable.from_file(json_file, tasks=["turn_on_led"]).first("turn_on_led") == "light the led"
    with pytest.raises(KeyError, match="no sentences for task 'open_drawer'"):
        InstructionTable.from_file(json_file, tasks=["turn_on_led"]).sentences("open_drawer")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "open_the_drawer: [x]\n",
            r"t.yaml: unknown task name\(s\) \['open_the_drawer'\]; valid CALVIN tasks are: rotate_",
        ),
        ("open_drawer: [x]\n", r"t.yaml: no sentences for task\(s\) \['rotate_red_block_right'"),
        (
            "open_drawer: []\nclose_drawer: [y]\n",
            "task 'open_drawer' must map to a non-empty list of non-empty strings",
        ),
        ("open_drawer: ['  ']\nclose_drawer: [y]\n", "task 'open_drawer' must map to a non-empty list"),
        (
            "open_drawer: [same]\nclose_drawer: [same]\n",
            "sentence 'same' is given for both 'open_drawer' and 'close_drawer'",
        ),
        ("open_drawer: [x\n", "t.yaml: not valid YAML"),
        ("- open_drawer\n", "expected a mapping of task name -> list of sentences, got list"),
    ],
)
def test_own_table_errors(tmp_path, text, message):
    path = tmp_path / "t.yaml"
    path.write_text(text)
    tasks = None if "rotate_red" in message else ["open_drawer", "close_drawer"]
    with pytest.raises(ValueError, match=message):
        InstructionTable.from_file(path, tasks=tasks)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="instruction table /nonexistent/t.yaml does not exist"):
        InstructionTable.from_file("/nonexistent/t.yaml")
