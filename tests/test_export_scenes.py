"""``lerobot-spil-export-scenes``: MJCF files of scenes A–D that MuJoCo loads from disk, with the scene's bodies."""

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from lerobot_spil.envs.calvin.export_scenes import export_scenes, main, scene_file_name
from lerobot_spil.envs.calvin.scene_params import SCENES, get_scene_params
from lerobot_spil.envs.calvin.sim import CalvinSim

PARTS = ("base_link", "drawer_link", "plank_link", "slide_link", "button_link", "switch_link", "panda_link0")


def test_written_scenes_load_and_hold_their_bodies(tmp_path):
    paths = export_scenes(tmp_path)
    assert [p.name for p in paths] == [scene_file_name(s) for s in SCENES]
    for scene, path in zip(SCENES, paths, strict=True):
        model = mujoco.MjModel.from_xml_path(str(path))
        bodies = {model.body(i).name for i in range(model.nbody)}
        params = get_scene_params(scene)
        assert set(PARTS) | set(params.block_names) <= bodies, scene
        # the file is the simulator's scene: same bodies, the blocks where the scene puts them
        sim_model = CalvinSim(scene=scene, render=False).model
        assert (model.nbody, model.ngeom, model.njnt) == (sim_model.nbody, sim_model.ngeom, sim_model.njnt)
        np.testing.assert_allclose(model.body_pos, sim_model.body_pos)
        for block in params.blocks:
            np.testing.assert_allclose(model.body(block.name).pos, block.default_pose[:3], atol=1e-6)


def test_command_line(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "out"), "--scenes", "a,d"]) == 0
    printed = capsys.readouterr().out
    assert scene_file_name("A") in printed and "mujoco.viewer" in printed
    assert sorted(p.name for p in (tmp_path / "out").glob("calvin_scene_*.xml")) == [
        "calvin_scene_A.xml",
        "calvin_scene_D.xml",
    ]
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "bad"), "--scenes", "E"])
    assert exc.value.code == 2
    assert "unknown CALVIN scene 'E'" in capsys.readouterr().err


def test_runs_as_a_module(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "lerobot_spil.envs.calvin.export_scenes", "--out", str(tmp_path), "--scenes", "B"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "calvin_scene_B.xml")).nbody > 10
