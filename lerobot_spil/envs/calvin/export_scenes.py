"""Write the MuJoCo CALVIN scenes A–D as MJCF files to open in MuJoCo's viewer (or load with ``MjModel``).

    lerobot-spil-export-scenes --out calvin_scenes            # or: python -m lerobot_spil.envs.calvin.export_scenes
    python -m mujoco.viewer --mjcf=calvin_scenes/calvin_scene_D.xml

Each scene file is the MJCF the simulator builds (:func:`scene_params.build_scene_xml`), with the shared
options/materials and the robot beside it as the two files it includes. The blocks and articulated parts stand in
their default state; the robot is at the model's reference pose (the simulator moves it to CALVIN's start pose on
reset and sets the motor gains at run time, see ``sim.py``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from lerobot_spil.envs.calvin.chains import check_scene
from lerobot_spil.envs.calvin.scene_params import SCENES, build_scene_xml, get_scene_params, load_model_assets


def scene_file_name(scene: str) -> str:
    return f"calvin_scene_{scene}.xml"


def export_scenes(out_dir: str | Path, scenes: Sequence[str] = SCENES) -> list[Path]:
    """Write one MJCF per scene (and the files they include) into ``out_dir``; returns the scene files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, data in load_model_assets().items():
        (out / name).write_bytes(data)
    paths = []
    for scene in scenes:
        path = out / scene_file_name(scene)
        path.write_text(build_scene_xml(get_scene_params(scene)), encoding="utf-8")
        paths.append(path)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("calvin_scenes"), help="folder to write into")
    parser.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scenes (default: all four)")
    args = parser.parse_args(argv)
    try:
        scenes = [check_scene(s) for s in args.scenes.split(",")]
        paths = export_scenes(args.out, scenes)
    except (ValueError, OSError) as e:
        parser.error(str(e))
    for path in paths:
        print(path)
    print(f"open one with: python -m mujoco.viewer --mjcf={paths[-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
