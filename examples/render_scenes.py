"""Render MuJoCo CALVIN scenes A–D from both cameras next to the original PyBullet renders, as one PNG.

    python examples/render_scenes.py [--out docs/calvin_renders_mujoco_vs_original.png]

Rows: scenes A, B, C, D at CALVIN's evaluation start pose and each scene's default object state. Columns:
original static | MuJoCo static | original gripper | MuJoCo gripper (gripper images 84×84, enlarged to 200×200).
The originals are read from shared/reference/calvin-renders/ when that folder exists (--originals).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from lerobot_spil.envs.calvin.scene_params import SCENES
from lerobot_spil.envs.calvin.sim import CalvinSim

TILE = 200


def _tile(image: np.ndarray | None) -> Image.Image:
    if image is None:
        return Image.new("RGB", (TILE, TILE), (40, 40, 40))
    return Image.fromarray(image).convert("RGB").resize((TILE, TILE), Image.NEAREST)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/calvin_renders_mujoco_vs_original.png"))
    parser.add_argument("--originals", type=Path, default=Path("/work/shared/reference/calvin-renders"))
    parser.add_argument(
        "--fast",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fast render path (no shadows/reflections); --no-fast for the full one",
    )
    args = parser.parse_args()

    header = 18
    sheet = Image.new("RGB", (4 * TILE, len(SCENES) * TILE + header), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for col, title in enumerate(("original static", "MuJoCo static", "original gripper", "MuJoCo gripper")):
        draw.text((col * TILE + 4, 3), title, fill=(0, 0, 0))
    for row, scene in enumerate(SCENES):
        sim = CalvinSim(scene=scene, fast_render=args.fast)
        ours = sim.render()
        sim.close()
        originals = {}
        for cam in ("static", "gripper"):
            path = args.originals / f"scene_{scene}_{cam}.png"
            originals[cam] = np.asarray(Image.open(path).convert("RGB")) if path.exists() else None
        tiles = [originals["static"], ours["static"], originals["gripper"], ours["gripper"]]
        for col, image in enumerate(tiles):
            sheet.paste(_tile(image), (col * TILE, header + row * TILE))
        draw.text((4, header + row * TILE + 4), f"scene {scene}", fill=(255, 255, 0))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
