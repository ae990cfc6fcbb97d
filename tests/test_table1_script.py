"""examples/table1_state_cpu.sh (`make table1-cpu`) end to end at toy size (slow): the collection, stage 1, the
three methods trained and evaluated side by side with the real presets, the Table I block; a rerun resumes
(skips every finished stage); bad knobs stop it before anything runs."""

import json
import subprocess
from pathlib import Path

import pytest

from test_spil_train import _env

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "table1_state_cpu.sh"
TOY = {  # a few hundred frames, a few steps, two chains: the script's own logic, not a result
    "TABLE1_FRAMES": "1200", "TABLE1_LANG_FRACTION": "0.3", "TABLE1_PRIOR_STEPS": "4", "TABLE1_STEPS": "4",
    "TABLE1_SAVE_FREQ": "2", "TABLE1_CHAINS": "2", "TABLE1_EVAL_BATCH": "2",
}  # fmt: skip
METHODS = ("spil", "spil_no_base", "hulc")


def _script(out: Path, **knobs: str) -> subprocess.CompletedProcess:
    env = {**_env(), **TOY, "TABLE1_OUT": str(out), **knobs}
    return subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_table1_script_runs_every_stage_and_resumes(tmp_path):
    out = tmp_path / "t1"
    turns = {"TABLE1_BLOCK_TURN_SPEED": "1.0", "TABLE1_BLOCK_TURN_RAMP": "8"}  # the quick turns reach the collector
    first = _script(out, **turns)
    assert first.returncode == 0, f"{first.stdout[-3000:]}\n{first.stderr[-3000:]}"
    options = json.loads((out / "data" / "calvin_d_state" / "meta" / "spil_collect_options.json").read_text())
    assert (options["play"]["expert"]["block_turn_speed"], options["play"]["expert"]["block_turn_ramp"]) == (1.0, 8)
    for method in METHODS:
        assert (out / "logs" / f"{method}_s0.log.rc").read_text().strip() == "0"
        step = json.loads((out / method / "seed0" / "checkpoints" / "last" / "training_state" / "training_step.json")
                          .read_text())["step"]  # fmt: skip
        assert step == 4, method
        info = json.loads((out / "eval" / method / "seed0" / "eval_info.json").read_text())
        assert info["overall"]["n_episodes"] == 2, method
    # each method trained with its own entry of the script's method table
    policy = {m: json.loads((out / m / "seed0" / "checkpoints" / "last" / "pretrained_model" / "config.json")
                            .read_text()) for m in METHODS}  # fmt: skip
    assert [policy[m]["type"] for m in METHODS] == ["spil", "spil", "hulc"]
    assert policy["spil"]["use_base_skills"] is True and policy["spil_no_base"]["use_base_skills"] is False
    prior = str(out / "prior" / "checkpoints" / "last" / "pretrained_model")
    assert policy["spil"]["skill_prior_path"] == policy["spil_no_base"]["skill_prior_path"] == prior
    report = (out / "calvin_report.md").read_text()
    for name in ("| SPIL |", "| SPIL w/o base skills |", "| HULC |"):
        assert name in report, report
    # HULC, the slowest to train, is started first
    starts = [line.split()[1] for line in first.stdout.splitlines() if line.strip().startswith("start ")]
    assert starts == ["hulc", "spil", "spil_no_base"], first.stdout

    evals = {m: (out / "eval" / m / "seed0" / "eval_info.json").stat().st_mtime_ns for m in METHODS}
    again = _script(out, **turns)
    assert again.returncode == 0, f"{again.stdout[-3000:]}\n{again.stderr[-3000:]}"
    assert "nothing to collect" in again.stdout + again.stderr
    assert "prior: already trained" in again.stdout
    for method in METHODS:  # each job's log (rewritten by the rerun) says its training was skipped
        assert "already trained" in (out / "logs" / f"{method}_s0.log").read_text(), method
    assert evals == {m: (out / "eval" / m / "seed0" / "eval_info.json").stat().st_mtime_ns for m in METHODS}


@pytest.mark.parametrize(
    ("knobs", "message"),
    [
        ({"TABLE1_METHODS": "spil mcil"}, "TABLE1_METHODS: unknown method mcil"),
        ({"TABLE1_RECIPE": "fast"}, "TABLE1_RECIPE: unknown recipe fast"),
        ({"TABLE1_JOBS": "0"}, "TABLE1_JOBS must be a whole number >= 1, got '0'"),
        ({"TABLE1_SEEDS": " "}, "TABLE1_METHODS and TABLE1_SEEDS must each name at least one"),
    ],
)
def test_table1_script_rejects_bad_knobs_before_collecting(tmp_path, knobs, message):
    result = _script(tmp_path / "t1", **knobs)
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert not (tmp_path / "t1").exists()  # nothing collected or written
