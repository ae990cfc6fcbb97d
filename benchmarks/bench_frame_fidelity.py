"""Training frames against evaluation frames: PSNR between rendered camera frames and the same frames read back
from a dataset, per camera, for several storage settings, with their disk and speed cost.

Evaluation (lerobot-eval) feeds the policy raw renders; training feeds it frames after the dataset's storage
(video encoding, or PNG). This renders scripted play in scene D exactly as ``lerobot-spil-collect`` does, writes
it with :class:`SpilDatasetWriter` once per setting, reads every frame back through ``LeRobotDataset`` (the
training loader's decoding: ``--video-backend``, default LeRobot's) and prints, per setting and camera, the mean
and minimum PSNR over frames, bytes per frame on disk (the whole dataset folder), write speed (writer, encoding
included), read speed frame by frame, and the rate of random 32-frame training windows (both cameras).

Run: ``python benchmarks/bench_frame_fidelity.py [--frames 600] [--settings default,av1-crf30,h264-444-crf18]``.
"""

import argparse
import os
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.configs.video import RGBEncoderConfig  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from lerobot_spil.datasets import schema  # noqa: E402
from lerobot_spil.datasets.collect import PlayConfig, play_actions, random_start  # noqa: E402
from lerobot_spil.datasets.writer import SpilDatasetWriter, default_rgb_encoder  # noqa: E402
from lerobot_spil.envs.calvin.expert import ScriptedExpert  # noqa: E402
from lerobot_spil.envs.calvin.sim import CalvinSim  # noqa: E402

CAMERAS = {"static": schema.STATIC_IMAGE, "gripper": schema.GRIPPER_IMAGE}
# name -> RGBEncoderConfig kwargs (None: PNG images in parquet, lossless). "default" is the writer's default.
SETTINGS = {
    "lerobot-av1-crf30": dict(vcodec="libsvtav1", pix_fmt="yuv420p", crf=30),  # LeRobot's RGBEncoderConfig()
    "av1-crf10": dict(vcodec="libsvtav1", pix_fmt="yuv420p", crf=10),
    "h264-420-crf10": dict(vcodec="h264", pix_fmt="yuv420p", crf=10),
    "h264-444-crf18": dict(vcodec="h264", pix_fmt="yuv444p", crf=18),
    "h264-444-crf14": dict(vcodec="h264", pix_fmt="yuv444p", crf=14),
    "h264-444-crf10": dict(vcodec="h264", pix_fmt="yuv444p", crf=10),
    "h264-444-crf10-fastdecode": dict(vcodec="h264", pix_fmt="yuv444p", crf=10, fast_decode=1),  # tune=fastdecode
    "h264-444-crf0": dict(vcodec="h264", pix_fmt="yuv444p", crf=0),
    "png": None,
}  # every video setting keeps LeRobot's GOP of 2 frames (fast random access); h264 = libx264, preset medium


def render_play(frames: int, static_size: int, gripper_size: int, seed: int) -> list[dict]:
    """``frames`` schema frames of scripted play in scene D, rendered as the collector renders them."""
    sim = CalvinSim("D", static_size=static_size, gripper_size=gripper_size, render=True, fast_render=True)
    rng = np.random.default_rng(seed)
    config = PlayConfig()
    random_start(sim, rng, config.block_jitter)
    expert = ScriptedExpert(sim, config.expert, seed=seed)
    actions = play_actions(expert, rng, config, Counter())
    out = []
    for _ in range(frames):
        images = sim.render()
        action = next(actions)
        out.append(schema.make_frame(images["static"], images["gripper"], sim.robot_obs(), sim.scene_obs(), action,
                                     np.zeros(7), task=schema.NO_INSTRUCTION))  # fmt: skip
        sim.step(action, mode="rel")
    sim.close()
    return out


def psnr(reference: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    """Per-frame PSNR in dB of uint8 frames (N, H, W, 3); inf where identical."""
    mse = ((reference.astype(np.float64) - decoded.astype(np.float64)) ** 2).reshape(len(reference), -1).mean(1)
    with np.errstate(divide="ignore"):
        return 10 * np.log10(255.0**2 / mse)


def measure(name: str, encoder: dict | None, frames: list[dict], episode_frames: int, root: Path,
            video_backend: str | None, window: int, windows: int) -> dict:  # fmt: skip
    """Write ``frames`` with one storage setting, read them back, and compare."""
    rgb_encoder = default_rgb_encoder() if name == "default" else (RGBEncoderConfig(**encoder) if encoder else None)
    shape = lambda cam: frames[0][CAMERAS[cam]].shape  # noqa: E731
    t = time.perf_counter()
    with SpilDatasetWriter("local/bench_fidelity", root, use_videos=name == "default" or encoder is not None,
                           static_shape=shape("static"), gripper_shape=shape("gripper"), rgb_encoder=rgb_encoder,
                           handle_signals=False) as writer:  # fmt: skip
        for start in range(0, len(frames), episode_frames):
            writer.start_play_episode(source="bench", source_start=start, scene="D")
            for frame in frames[start : start + episode_frames]:
                writer.add_frame(frame)
            writer.end_episode()
    write_s = time.perf_counter() - t
    stored = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())  # the whole dataset folder

    dataset = LeRobotDataset("local/bench_fidelity", root=root, video_backend=video_backend)
    t = time.perf_counter()
    decoded = {cam: [] for cam in CAMERAS}
    for i in range(len(dataset)):
        item = dataset[i]
        for cam, key in CAMERAS.items():
            decoded[cam].append((item[key].permute(1, 2, 0) * 255).round().clamp(0, 255).to(torch.uint8).numpy())
    read_s = time.perf_counter() - t
    # What a training step reads: windows of `window` frames of both cameras from random starts (SPIL's items).
    windowed = LeRobotDataset(
        "local/bench_fidelity",
        root=root,
        video_backend=video_backend,
        return_uint8=True,
        delta_timestamps={key: [i / schema.FPS for i in range(window)] for key in CAMERAS.values()},
    )
    starts = np.random.default_rng(0).integers(0, len(windowed), windows)
    t = time.perf_counter()
    for i in starts:
        windowed[int(i)]
    window_s = time.perf_counter() - t
    row = {"setting": name, "write_fps": len(frames) / write_s, "read_fps": len(frames) / read_s,
           "windows_per_s": windows / window_s, "bytes_per_frame": stored / len(frames),
           "backend": dataset._video_backend if encoder or name == "default" else "-"}  # fmt: skip
    for cam, key in CAMERAS.items():
        values = np.minimum(psnr(np.stack([f[key] for f in frames]), np.stack(decoded[cam])), 99.0)  # 99: identical
        row[cam] = (float(values.mean()), float(values.min()))
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=600, help="rendered play frames (scene D)")
    p.add_argument("--episode-frames", type=int, default=300, help="frames per written episode")
    p.add_argument(
        "--settings", default=",".join(["default", *SETTINGS]), help=f"comma-separated of default,{','.join(SETTINGS)}"
    )
    p.add_argument("--static-size", type=int, default=200)
    p.add_argument("--gripper-size", type=int, default=84)
    p.add_argument("--video-backend", default=None, help="decoder: torchcodec or pyav (default: LeRobot's choice)")
    p.add_argument("--window", type=int, default=32, help="frames per training window read (SPIL: 32)")
    p.add_argument("--windows", type=int, default=40, help="random training windows read per setting")
    p.add_argument("--repeats", type=int, default=1, help="runs per setting; speeds are the best run (shared CPUs)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    names = [s.strip() for s in args.settings.split(",") if s.strip()]
    unknown = [n for n in names if n != "default" and n not in SETTINGS]
    if unknown:
        p.error(f"unknown settings {unknown}; choose from default,{','.join(SETTINGS)}")

    t = time.perf_counter()
    frames = render_play(args.frames, args.static_size, args.gripper_size, args.seed)
    print(f"rendered {len(frames)} frames in {time.perf_counter() - t:.1f} s; torch threads {torch.get_num_threads()}, "
          f"{os.cpu_count()} CPUs; default = {default_rgb_encoder()}")  # fmt: skip
    rows: dict[str, dict] = {}
    for repeat in range(args.repeats):  # settings in turn, so that a change of machine load hits them alike
        for name in names:
            tmp = Path(tempfile.mkdtemp(prefix="bench_fidelity_"))
            try:
                r = measure(name, SETTINGS.get(name), frames, args.episode_frames, tmp / "ds", args.video_backend,
                            args.window, args.windows)  # fmt: skip
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            best = rows.setdefault(name, r)  # PSNR and sizes are deterministic; rates: the best of the repeats
            for key in ("write_fps", "read_fps", "windows_per_s"):
                best[key] = max(best[key], r[key])
            print(f"  {name} (run {repeat + 1}): static {r['static'][0]:.1f} dB, gripper {r['gripper'][0]:.1f} dB, "
                  f"write {r['write_fps']:.0f} frames/s", flush=True)  # fmt: skip
    rows = list(rows.values())

    print(
        f"\n{args.frames} frames of scene-D play, static {args.static_size}² and gripper {args.gripper_size}² cameras "
        f"(PSNR: mean / min over frames, 99 = identical; speeds: best of {args.repeats})"
    )
    print(
        f"| setting | static PSNR dB | gripper PSNR dB | bytes/frame | write frames/s | read frames/s | "
        f"{args.window}-frame windows/s | decoder |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['static'][0]:.1f} / {r['static'][1]:.1f} | {r['gripper'][0]:.1f} / "
              f"{r['gripper'][1]:.1f} | {r['bytes_per_frame']:,.0f} | {r['write_fps']:.0f} | {r['read_fps']:.0f} | "
              f"{r['windows_per_s']:.1f} | {r['backend']} |")  # fmt: skip


if __name__ == "__main__":
    main()
