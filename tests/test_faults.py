"""Bad inputs and faults a new user meets, each kept as a probe: datasets that cannot be silently mixed or
poisoned, and errors that say what was wrong, where, and what to do (one line, non-zero exit, no traceback)."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from _calvin_raw_factory import expected_frame, make_calvin_split, write_frame
from lerobot_spil.datasets import collect, convert_calvin, schema
from lerobot_spil.datasets.hub_card import DatasetCardFacts, push_dataset_to_hub
from lerobot_spil.datasets.writer import SpilDatasetWriter, interrupted_write

REPO = "local/faults"
SMALL_SEGMENTS = ((5000, 5003), (5010, 5012), (5020, 5024))
SMALL_ANNOTATIONS = ((5001, 5003, "open_drawer", "open the drawer"),)


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file of a folder with its content, to show that a refused command changed nothing."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def collect_cli(root: Path, capsys, *extra: str, frames: int = 20) -> tuple[int, str, str]:
    argv = ["--frames", str(frames), "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
            "--no-videos", "--image-writer-threads", "0", "--lang-fraction", "0", *extra]  # fmt: skip
    if "--scene" not in extra:
        argv += ["--scene", "D"]
    rc = collect.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def convert_cli(raw_dir: Path, root: Path, capsys, *extra: str) -> tuple[int, str]:
    rc = convert_calvin.main(["--raw-dir", str(raw_dir), "--repo-id", REPO, "--root", str(root), "--no-use-videos",
                              "--workers", "0", *extra])  # fmt: skip
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def raw_split(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw") / "task_D_D" / "training"
    return make_calvin_split(root, SMALL_SEGMENTS, SMALL_ANNOTATIONS, extra_keys=False)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """A tiny finished collection: scene D, seed 0, two play episodes of 10 frames, PNG cameras."""
    root = tmp_path_factory.mktemp("collected") / "play"
    assert collect.main(["--frames", "20", "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
                         "--no-videos", "--image-writer-threads", "0", "--lang-fraction", "0", "--scene", "D",
                         "--seed", "0"]) == 0  # fmt: skip
    return root


def fresh_copy(root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / root.name
    shutil.copytree(root, copy)
    return copy


# ── the collector resumes only its own collection ─────────────────────────────────────────────────────────────


def test_collect_resume_refuses_a_converted_dataset(raw_split, tmp_path, capsys):
    root = tmp_path / "converted"
    assert convert_cli(raw_split.path, root, capsys)[0] == 0
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", frames=40)
    assert rc == 1
    assert "calvin:task_D_D/training, not a lerobot-spil-collect collection" in err, err
    assert "episode 0 is PlayEpisodeRecord" in err and "mujoco:D:seed=0:episode=0" in err
    assert "Traceback" not in err and "window starts" not in out
    assert snapshot(root) == before  # refused before the writer opened it: not a byte changed


def test_convert_resume_refuses_a_collection(raw_split, collected, tmp_path, capsys):
    """The same check from the converter's side."""
    rc, err = convert_cli(raw_split.path, fresh_copy(collected, tmp_path), capsys, "--resume")
    assert rc == 1 and "mujoco:D:seed=0:episode=0" in err and "calvin:task_D_D/training" in err, err


@pytest.mark.parametrize("option", [("--scene", "A"), ("--seed", "5"), ("--scene", "D,A")])
def test_collect_resume_refuses_another_scene_or_seed(collected, tmp_path, capsys, option):
    root = fresh_copy(collected, tmp_path)
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", *option, frames=40)
    assert rc == 1, err
    assert f"{root} holds play collected with --scene D --seed 0; resume with those options" in err, err
    assert "Traceback" not in err and "window starts" not in out
    assert snapshot(root) == before


@pytest.mark.parametrize(
    ("option", "named"),
    [
        (("--home-prob", "0.5"), "play.home_prob: collected with 0.0, this run 0.5"),
        (("--action-noise", "0.05"), "play.expert.action_noise: collected with 0.15, this run 0.05"),
        (("--episode-frames", "10", "--lang-fraction", "0.02"), "lang_fraction: collected with 0.0, this run 0.02"),
        (("--lang-window", "96"), "lang_window: collected with 64, this run 96"),
        (("--block-turn-speed", "1.0"), "play.expert.block_turn_speed: collected with 0.3, this run 1.0"),
    ],
)
def test_collect_resume_refuses_other_play_options(collected, tmp_path, capsys, option, named):
    """Frames collected with other play options would mix two datasets into one: refused, naming the option."""
    root = fresh_copy(collected, tmp_path)
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", *option, frames=40)
    assert rc == 1, err
    assert f"{root} was collected with other options than this --resume" in err and named in err, err
    assert "Traceback" not in err and "window starts" not in out
    assert snapshot(root) == before


def test_collect_resume_of_a_collection_from_before_the_block_turn_options(collected, tmp_path, capsys):
    """Collections whose options file predates the block-turn options turned blocks at 0.3 with a 15-step ramp:
    a resume with the quick turns is refused naming both, and one with those values (the defaults) resumes."""
    root = fresh_copy(collected, tmp_path)
    path = root / collect.OPTIONS_FILE
    options = json.loads(path.read_text())
    for key in ("block_turn_speed", "block_turn_ramp"):
        del options["play"]["expert"][key]
    path.write_text(json.dumps(options))
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", "--block-turn-speed", "1.0", "--block-turn-ramp", "8",
                               frames=40)  # fmt: skip
    assert rc == 1 and "play.expert.block_turn_speed: collected with 0.3, this run 1.0" in err, err
    assert "play.expert.block_turn_ramp: collected with 15, this run 8" in err, err
    assert snapshot(root) == before
    rc, out, err = collect_cli(root, capsys, "--resume", frames=40)
    assert rc == 0, err


def test_collect_resume_with_nothing_to_collect_says_so(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    rc, out, err = collect_cli(root, capsys, "--resume", "--seed", "0", frames=20)
    assert rc == 0, err
    assert f"{root} already holds 20 play frames (--frames 20): nothing to collect" in out
    assert "window starts" not in out  # no collection summary as if it had collected
    assert len(schema.load_play_records(root)) == 2


def test_collect_into_an_existing_dataset_is_one_line(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    rc, _, err = collect_cli(root, capsys)
    assert rc == 1 and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("lerobot-spil-collect: error: ") and "--resume" in line


def test_collect_resume_with_videos_into_png_dataset_is_one_line(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    argv = ["--frames", "30", "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
            "--lang-fraction", "0", "--resume"]  # fmt: skip
    assert collect.main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "observation.images.static" in err and "use_videos=True" in err, err


# ── the converter stores only actions the schema promises ──────────────────────────────────────────────────────


def small_split(tmp_path: Path):
    return make_calvin_split(tmp_path / "task_D_D" / "training", SMALL_SEGMENTS, SMALL_ANNOTATIONS, extra_keys=False)


@pytest.mark.parametrize(
    "key, index, value, says",
    [
        ("rel_actions", 2, 7.0, "rel_actions[2] is 7.0, expected a value in [-1, 1]"),
        ("rel_actions", 6, 0.5, "rel_actions[6] (gripper) is 0.5, expected -1 (close) or 1 (open)"),
        ("actions", 6, 0.0, "actions[6] (gripper) is 0.0, expected -1 (close) or 1 (open)"),
    ],
)
def test_convert_refuses_actions_outside_the_schema_and_keeps_what_it_wrote(tmp_path, capsys, key, index, value, says):
    raw = small_split(tmp_path)
    bad = expected_frame(5011)[key].copy()
    bad[index] = value
    write_frame(raw.path / "episode_0005011.npz", 5011, extra_keys=False, **{key: bad})
    root = tmp_path / "ds"
    rc, err = convert_cli(raw.path, root, capsys)
    assert rc == 1 and f"episode_0005011.npz (frame 5011): {says}" in err and "--clip-actions" in err, err
    ds = LeRobotDataset(REPO, root=root)  # the play episode before the bad frame is kept, whole; the open one dropped
    assert (ds.num_episodes, ds.num_frames) == (1, 4)

    # --clip-actions, here on --resume, completes the same dataset with the value clipped (or its sign taken)
    rc, err = convert_cli(raw.path, root, capsys, "--resume", "--clip-actions")
    assert rc == 0, err
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == len(SMALL_SEGMENTS) + len(SMALL_ANNOTATIONS)
    row = 4 + 1  # frame 5011: the second frame of the second play episode
    stored = ds[row][schema.ACTION if key == "rel_actions" else schema.ABS_ACTION].numpy()
    assert stored[index] == (1.0 if value > 0 else -1.0)
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert max(stats[schema.ACTION]["max"]) <= 1.0 and min(stats[schema.ACTION]["min"]) >= -1.0


@pytest.mark.parametrize("content", [b"not a numpy file at all", b"\x93NUMPY garbage", b"\x80\x04garbage"])
def test_convert_names_a_garbage_language_file(tmp_path, capsys, content):
    raw = small_split(tmp_path)
    (raw.path / "lang_annotations" / "auto_lang_ann.npy").write_bytes(content)
    rc, err = convert_cli(raw.path, tmp_path / "ds", capsys)
    assert rc == 1 and "Traceback" not in err
    assert "lang_annotations/auto_lang_ann.npy: expected a dict with language.ann, language.task and info.indx" in err
    assert not (tmp_path / "ds").exists()  # index files are read before anything is written


# ── files and values that name themselves when they are wrong ──────────────────────────────────────────────────


def test_truncated_stage1_weights_name_the_file(tmp_path):
    from _spil_helpers import save_prior, tiny_spil_config
    from lerobot_spil.policies.spil.modeling_spil import load_skill_prior

    folder = save_prior(tmp_path / "prior")
    weights = folder / "model.safetensors"
    load_skill_prior(tiny_spil_config(folder))  # the intact checkpoint loads
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(ValueError, match="cannot be read as safetensors") as info:
        load_skill_prior(tiny_spil_config(folder))
    assert str(weights) in str(info.value) and "truncated or corrupt" in str(info.value)


@pytest.mark.parametrize("bad", ["abc", None, [0.1, 0.2]])
def test_robot_action_that_is_not_a_number_names_its_key(tmp_path, bad):
    from lerobot.robots import make_robot_from_config

    from lerobot_spil.robots import CalvinSimRobotConfig, FrankaEEConfig, UnsafeActionError
    from lerobot_spil.robots.robot_features import REL_ACTION_KEYS

    action = {k: 0.0 for k in REL_ACTION_KEYS} | {"gripper.vel": 1.0, "y.vel": bad}
    says = f"action 'y.vel' is {bad!r} ({type(bad).__name__}), expected a number"
    arm = make_robot_from_config(FrankaEEConfig(client_factory="lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient",
                                                calibration_dir=tmp_path / "arm"))  # fmt: skip
    arm.connect()
    with pytest.raises(UnsafeActionError) as info:
        arm.send_action(action)
    assert says in str(info.value) and arm.client.commands == []
    arm.disconnect()

    twin = make_robot_from_config(CalvinSimRobotConfig(calibration_dir=tmp_path / "twin"))
    twin.connect()
    with pytest.raises(ValueError) as info:
        twin.send_action(action)
    assert says in str(info.value) and twin.steps == 0
    # LeRobot's return to the initial position sends state keys: the same check
    with pytest.raises(ValueError, match="action 'tcp_x.pos' is"):
        twin.send_action({"tcp_x.pos": bad, "tcp_y.pos": 0.0, "tcp_z.pos": 0.5})
    twin.disconnect()


def test_unknown_env_task_names_the_option_and_the_closest_tasks():
    """``--env.task`` is parsed by LeRobot's lerobot-eval (draccus): our config's message is what reaches the user."""
    import draccus
    from lerobot.configs.eval import EvalPipelineConfig
    from lerobot.envs.factory import make_env_config

    from lerobot_spil.envs.calvin.configuration_calvin import EnvOptionError

    with pytest.raises(EnvOptionError) as info:
        make_env_config("calvin_d", task="open_drawr")
    message = str(info.value)
    assert message.startswith("--env.task: unknown CALVIN task/protocol 'open_drawr'; expected 'lh_mtlc'")
    assert "turn_on_led" in message and message.endswith("did you mean 'open_drawer' or 'close_drawer'?")
    # a DecodingError leaves draccus unwrapped: LeRobot's parser prints it as one line
    with pytest.raises(draccus.utils.DecodingError) as info:
        draccus.parse(EvalPipelineConfig, args=["--env.type=calvin_d", "--env.task=not_a_task"])
    assert str(info.value).startswith("--env.task: unknown CALVIN task/protocol 'not_a_task'")


@pytest.mark.parametrize(
    ("option", "expected"),
    [
        ("--env.obs_type=rgb", "--env.obs_type: unknown CALVIN obs_type 'rgb'; expected 'pixels_agent_pos'"),
        ("--env.scene=A", "env type calvin_d is scene D; got --env.scene='A'"),
        ("--env.subtask_steps=0", "--env.subtask_steps must be >= 1, got 0"),
    ],
)
def test_bad_env_options_are_decoding_errors(option, expected):
    import draccus
    from lerobot.configs.eval import EvalPipelineConfig

    with pytest.raises(draccus.utils.DecodingError) as info:
        draccus.parse(EvalPipelineConfig, args=["--env.type=calvin_d", option])
    assert str(info.value).startswith(expected)


def test_lerobot_eval_bad_env_task_is_one_line():
    """The real lerobot-eval command: a bad --env.task ends in one line naming it and the choices, exit 1."""
    result = subprocess.run(
        ["lerobot-eval", "--env.type=calvin_d", "--env.task=bogus"], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 1, result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    last = [line for line in result.stderr.splitlines() if line.strip()][-1]
    assert last.startswith("error: --env.task: unknown CALVIN task/protocol 'bogus'; expected 'lh_mtlc'")
    assert "open_drawer" in last


# ── a dataset left by a hard kill: our commands say so, and that --resume repairs it ───────────────────────────


def record_hard_kill(monkeypatch, after_episode: int, dest: Path) -> None:
    """While the next writing command runs, copy its dataset to ``dest`` right after episode ``after_episode`` is
    saved: the folder as a SIGKILL at that moment leaves it (files LeRobot has not finalized, no footer)."""
    original = SpilDatasetWriter.end_episode

    def end_episode(self):
        index = original(self)
        if index == after_episode:
            shutil.copytree(self.root, dest)
        return index

    monkeypatch.setattr(SpilDatasetWriter, "end_episode", end_episode)


@pytest.fixture(scope="module")
def killed_conversion(raw_split, tmp_path_factory):
    """A conversion killed after its 3rd episode, one episode past its checkpoint of 2."""
    tmp = tmp_path_factory.mktemp("killed_conversion")
    with pytest.MonkeyPatch.context() as monkeypatch:
        record_hard_kill(monkeypatch, 2, tmp / "killed")
        assert convert_calvin.main(["--raw-dir", str(raw_split.path), "--repo-id", REPO, "--root", str(tmp / "ds"),
                                    "--no-use-videos", "--workers", "0", "--checkpoint-every", "2"]) == 0  # fmt: skip
    return tmp / "killed"


def test_a_killed_dataset_fails_in_lerobot(killed_conversion):
    """The state the probes below start from: LeRobot cannot open it."""
    with pytest.raises(Exception, match="Parquet magic bytes not found|An error occurred while generating"):
        LeRobotDataset(REPO, root=killed_conversion)
    assert "no parquet footer" in interrupted_write(killed_conversion)
    assert interrupted_write(killed_conversion.parent / "ds") is None  # the run that finished


def test_convert_without_resume_says_interrupted_then_resume_repairs(killed_conversion, raw_split, tmp_path, capsys):
    root = fresh_copy(killed_conversion, tmp_path)
    rc, err = convert_cli(raw_split.path, root, capsys)
    assert rc == 1 and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert f"{root} was left by an interrupted run" in line and "rerun the command that wrote it with --resume" in line
    assert "last checkpoint (2 episodes)" in line
    rc, err = convert_cli(raw_split.path, root, capsys, "--resume")
    assert rc == 0, err
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == len(SMALL_SEGMENTS) + len(SMALL_ANNOTATIONS)
    assert interrupted_write(root) is None


def test_collect_without_resume_says_interrupted_then_resume_repairs(monkeypatch, tmp_path, capsys):
    killed = tmp_path / "killed"
    record_hard_kill(monkeypatch, 2, killed)
    assert collect_cli(tmp_path / "play", capsys, "--checkpoint-every", "2", frames=30)[0] == 0
    monkeypatch.undo()
    rc, _, err = collect_cli(killed, capsys, frames=30)
    assert rc == 1 and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert "was left by an interrupted run" in line and "with --resume" in line, line
    rc, _, err = collect_cli(killed, capsys, "--resume", frames=30)
    assert rc == 0, err
    assert LeRobotDataset(REPO, root=killed).num_frames == 30
    np.testing.assert_array_equal(  # the repaired dataset holds what the uninterrupted run wrote
        LeRobotDataset(REPO, root=killed).hf_dataset.with_format("numpy")[schema.STATE],
        LeRobotDataset(REPO, root=tmp_path / "play").hf_dataset.with_format("numpy")[schema.STATE],
    )


def test_viz_skills_and_hub_push_say_interrupted(killed_conversion, tmp_path, capsys):
    from _spil_helpers import save_prior
    from lerobot_spil.policies.skill_prior.viz_skills import main as viz_main

    prior = save_prior(tmp_path / "prior")
    assert viz_main([f"--policy.path={prior}", f"--dataset.root={killed_conversion}", "--method=pca",
                     f"--output={tmp_path / 'space.png'}"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "Traceback" not in err and "was left by an interrupted run" in err and "--resume" in err
    assert not (tmp_path / "space.png").exists()
    with pytest.raises(RuntimeError, match="was left by an interrupted run"):
        push_dataset_to_hub(REPO, killed_conversion, DatasetCardFacts(source="test"))  # before any upload


def test_viz_skills_names_missing_inputs(tmp_path, capsys):
    from lerobot_spil.policies.skill_prior.viz_skills import main as viz_main

    assert viz_main([f"--policy.path={tmp_path}", f"--dataset.root={tmp_path / 'none'}"]) == 1
    assert f"--dataset.root={tmp_path / 'none'}: no meta/info.json" in capsys.readouterr().err


# ── our other commands: one line, non-zero exit ──────────────────────────────────────────────────────────────


def test_convert_resume_with_videos_into_png_dataset_is_one_line(raw_split, tmp_path, capsys):
    root = tmp_path / "ds"
    assert convert_cli(raw_split.path, root, capsys, "--no-language")[0] == 0
    rc = convert_calvin.main(["--raw-dir", str(raw_split.path), "--repo-id", REPO, "--root", str(root), "--resume",
                              "--no-language"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err and "feature 'observation.images.static' is ('image'" in err, err


def test_report_and_expert_table_name_an_unwritable_output(tmp_path, capsys):
    from lerobot_spil.envs.calvin import expert_table, report

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    run = tmp_path / "eval"
    run.mkdir()
    (run / "eval_info.json").write_text(json.dumps({"per_task": [{"task_group": "lh_mtlc",
                                                                  "metrics": {"sum_rewards": [1, 5]}}]}))  # fmt: skip
    assert report.main([str(run), "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"lerobot-spil-report: error: cannot write the report into {blocker / 'sub'}"), err
    # the expert table refuses before it runs any episode
    with pytest.raises(SystemExit) as info:
        expert_table.main(["--episodes", "1", "--scenes", "D", "--tasks", "open_drawer",
                           "--output", str(blocker / "sub" / "table.md")])  # fmt: skip
    assert info.value.code == 2 and str(blocker / "sub") in capsys.readouterr().err
