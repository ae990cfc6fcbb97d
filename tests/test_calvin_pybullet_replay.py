"""MuJoCo CALVIN follows the original PyBullet CALVIN along the 17 recorded action sequences (scene D)."""

import numpy as np
import pytest

from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS, ControlConfig
from lerobot_spil.envs.calvin.pybullet_replay import format_table, load_replays, main, replay_errors
from lerobot_spil.envs.calvin.sim import CalvinSim


def _replay(controller: str):
    sim = CalvinSim("D", render=False, control=ControlConfig.preset(controller))
    try:
        return replay_errors(sim, load_replays())
    finally:
        sim.close()


@pytest.fixture(scope="module")
def results():
    """The "pybullet" controller: PyBullet's IK as calvin_env calls it."""
    return _replay("pybullet")


@pytest.fixture(scope="module")
def converged():
    """The default controller, which the scripted expert and the datasets use."""
    return _replay("converged")


def test_all_seventeen_sequences_start_on_the_recording(results):
    assert sorted(results) == sorted(
        [f"axis{i}{s}1" for i in range(6) for s in "+-"] + ["gripper"] + [f"random{i}" for i in range(4)]
    )
    for r in results.values():
        assert r.tcp_mm[0] < 1.0, r.name
        assert r.orn_rad[0] < 1e-3, r.name


def test_free_motion_follows_pybullet(results):
    """Until the robot touches something, every path stays within millimetres of PyBullet's: the IK (PyBullet's
    damped least squares with its null space), the motors and the action scaling match."""
    for r in results.values():
        assert r.free_tcp_mm.mean() < 2.5, (r.name, r.free_tcp_mm.mean())
        assert r.free_tcp_mm.max() < 10.0, (r.name, r.free_tcp_mm.max())
    # the single-axis moves that touch nothing, whole
    for name in ("axis0+1", "axis0-1", "axis1-1", "axis2+1", "axis3+1", "axis3-1", "axis4+1", "axis4-1", "axis5+1"):
        assert not results[name].contact_steps, name
        assert results[name].mean_tcp_mm < 5.0, (name, results[name].mean_tcp_mm)
        assert results[name].orn_rad.max() < 0.01, (name, results[name].orn_rad.max())
    assert results["gripper"].gripper_mm.mean() < 2.0


def test_pybullet_ik_is_what_brings_the_free_paths_close(results, converged):
    """The default (converged) IK tracks the target tighter than PyBullet's damped IK: at far reaches and along
    the random paths it drifts from the recording by centimetres before anything is touched."""
    assert converged["axis0+1"].mean_tcp_mm > 3 * results["axis0+1"].mean_tcp_mm
    assert converged["random2"].mean_tcp_mm > 3 * results["random2"].mean_tcp_mm
    randoms = [np.median([r[f"random{i}"].mean_tcp_mm for i in range(4)]) for r in (results, converged)]
    assert randoms[1] > 2 * randoms[0], randoms


def test_whole_random_paths_stay_near_pybullet(results):
    """Measured 12.9 mm (median over random0-3 of the mean TCP error), from 31.7 with the former controller; the
    error grows only once the hand touches the desk, the drawer handle or a block (see the xfail below)."""
    randoms = [results[f"random{i}"].mean_tcp_mm for i in range(4)]
    assert np.median(randoms) < 15.0, randoms
    assert results["random2"].mean_tcp_mm < 5.0  # the one path that touches nothing
    assert "median over the random paths" in format_table(results)


@pytest.mark.xfail(strict=True, reason="contacts with the desk and the drawer handle differ from PyBullet's (#14)")
def test_issue_targets_along_whole_paths(results):
    randoms = [results[f"random{i}"].mean_tcp_mm for i in range(4)]
    assert np.median(randoms) < 10.0
    assert all(r.mean_tcp_mm < 5.0 for name, r in results.items() if name.startswith("axis"))


def test_bad_replay_file_names_the_key(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, **{"axis0+1/actions": np.zeros((3, 7))})
    with pytest.raises(ValueError, match=r"axis0\+1/robot_obs is missing"):
        load_replays(path)
    np.savez(path, **{"p/actions": np.zeros((3, 7)), "p/robot_obs": np.zeros((3, 15))})
    with pytest.raises(ValueError, match=r"p has actions \(3, 7\) and robot_obs \(3, 15\)"):
        load_replays(path)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        load_replays(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="unknown CALVIN controller 'bullet'"):
        ControlConfig.preset("bullet")


def test_replay_command_prints_the_table(capsys, tmp_path):
    path = tmp_path / "one.npz"
    actions = np.zeros((3, 7))
    actions[:, 6] = 1.0
    obs = np.tile(EVAL_START_ROBOT_OBS, (4, 1))
    np.savez(path, **{"still/actions": actions, "still/robot_obs": obs})
    main(["--npz", str(path), "--controller", "converged"])
    out = capsys.readouterr().out
    assert "controller 'converged'" in out
    row = next(line for line in out.splitlines() if line.startswith("| still |"))
    assert float(row.split("|")[2].split("/")[0]) < 1.0  # standing still at the start pose: on the recording
