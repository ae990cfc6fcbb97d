"""MuJoCo CALVIN against the original PyBullet CALVIN, along recorded action sequences.

`data/pybullet_calvin_D_replay.npz` holds relative-action sequences run in calvin_env (scene D, robot reset to
CALVIN's evaluation start pose, 30 Hz) with the `robot_obs` after every step: 12 single-axis moves
`axis{0..5}{+,-}1` (20 steps of ±1), `gripper` (30 steps: close, then open) and four play-like paths
`random0`–`random3` (90 steps of piecewise-constant random actions). `replay_errors` runs the same actions
through `CalvinSim` from the same pose and reports how far the TCP, its orientation and the gripper width stray
from the recording, and which steps touch something in our scene (the recording's objects were in calvin_env's
own reset state, so a path that touches an object may differ for that reason alone).

    python -m lerobot_spil.envs.calvin.pybullet_replay [--controller pybullet|converged] [--npz PATH]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from lerobot_spil.envs.calvin.controller import CONTROLLERS, EVAL_START_ROBOT_OBS, ControlConfig
from lerobot_spil.envs.calvin.sim import CalvinSim


def default_replay_path() -> Path:
    """The recording shipped with the package (78 KB)."""
    return Path(str(resources.files("lerobot_spil.envs.calvin.data") / "pybullet_calvin_D_replay.npz"))


@dataclass
class ReplayError:
    """How one replayed sequence compares with the PyBullet recording (errors over all T + 1 observations).

    tcp_mm: TCP position error per observation, millimetres. orn_rad: largest Euler-angle error per observation
    (wrapped to ±π), radians. gripper_mm: gripper-width error per observation, millimetres. contact_steps: the
    steps (1-based, the observation after the action) at which the robot touches anything in our scene.
    """

    name: str
    tcp_mm: np.ndarray
    orn_rad: np.ndarray
    gripper_mm: np.ndarray
    contact_steps: list[int]

    @property
    def mean_tcp_mm(self) -> float:
        return float(self.tcp_mm.mean())

    @property
    def free_tcp_mm(self) -> np.ndarray:
        """TCP errors of the observations before the robot first touches anything (all when it never does)."""
        return self.tcp_mm[: self.contact_steps[0]] if self.contact_steps else self.tcp_mm


def load_replays(path: str | Path | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{name: (actions (T, 7), robot_obs (T + 1, 15))} from a replay file; bad files name the key at fault."""
    path = Path(path) if path is not None else default_replay_path()
    if not path.is_file():
        raise FileNotFoundError(f"PyBullet replay file {path} does not exist")
    out = {}
    with np.load(path) as data:
        names = sorted({key.split("/")[0] for key in data.files})
        for name in names:
            for part in ("actions", "robot_obs"):
                if f"{name}/{part}" not in data.files:
                    raise ValueError(f"{path}: key {name}/{part} is missing (expected NAME/actions and NAME/robot_obs)")
            actions, obs = data[f"{name}/actions"], data[f"{name}/robot_obs"]
            if actions.ndim != 2 or actions.shape[1] != 7 or obs.shape != (len(actions) + 1, 15):
                raise ValueError(
                    f"{path}: {name} has actions {actions.shape} and robot_obs {obs.shape}; "
                    "expected (T, 7) and (T + 1, 15)"
                )
            out[name] = (actions, obs)
    return out


def replay_errors(sim: CalvinSim, replays: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, ReplayError]:
    """Replay each recorded action sequence in `sim` from CALVIN's eval start pose; compare with the recording."""
    results = {}
    for name, (actions, ref) in replays.items():
        sim.reset(robot_obs=EVAL_START_ROBOT_OBS)
        obs, touching = [sim.robot_obs()], []
        for t, action in enumerate(actions, start=1):
            sim.step(action)
            obs.append(sim.robot_obs())
            if sim.contacts()["robot"]:
                touching.append(t)
        obs = np.asarray(obs)
        orn = np.abs((obs[:, 3:6] - ref[:, 3:6] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
        results[name] = ReplayError(
            name=name,
            tcp_mm=1000 * np.linalg.norm(obs[:, :3] - ref[:, :3], axis=1),
            orn_rad=orn,
            gripper_mm=1000 * np.abs(obs[:, 6] - ref[:, 6]),
            contact_steps=touching,
        )
    return results


def format_table(results: dict[str, ReplayError]) -> str:
    """A markdown table of the replay errors, and the median over the random paths of their mean TCP error."""
    lines = [
        "| sequence | TCP mean / max (mm) | first step > 5 mm | before first contact: TCP mean / max (mm) | "
        "orientation mean / max (rad) | gripper mean (mm) | steps touching our scene |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results.values():
        over = np.flatnonzero(r.tcp_mm > 5)
        first = str(int(over[0])) if over.size else "–"
        touch = f"{r.contact_steps[0]}–{r.contact_steps[-1]} ({len(r.contact_steps)})" if r.contact_steps else "–"
        lines.append(
            f"| {r.name} | {r.mean_tcp_mm:.1f} / {r.tcp_mm.max():.1f} | {first} | {r.free_tcp_mm.mean():.1f} / "
            f"{r.free_tcp_mm.max():.1f} | {r.orn_rad.mean():.3f} / "
            f"{r.orn_rad.max():.3f} | {r.gripper_mm.mean():.1f} | {touch} |"
        )
    randoms = [r.mean_tcp_mm for name, r in results.items() if name.startswith("random")]
    if randoms:
        lines.append(f"\nmedian over the random paths of the mean TCP error: {np.median(randoms):.1f} mm")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--npz", default=None, help="replay file (default: the one shipped with the package)")
    parser.add_argument(
        "--controller", default="pybullet", choices=list(CONTROLLERS), help="ControlConfig preset (default pybullet)"
    )
    args = parser.parse_args(argv)
    replays = load_replays(args.npz)
    sim = CalvinSim("D", render=False, control=ControlConfig.preset(args.controller))
    try:
        print(f"controller {args.controller!r}, scene D, from CALVIN's eval start pose\n")
        print(format_table(replay_errors(sim, replays)))
    finally:
        sim.close()


if __name__ == "__main__":
    main()
