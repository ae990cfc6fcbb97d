"""Converter throughput beside the raw npz read rate, and peak memory on a split 10× the base split.

Builds CALVIN-format splits on disk with the test factory (exact keys, dtypes, shapes, compressed npz with
the depth/tactile keys too), then measures in the same run:

- raw read rate: frames/s of reading + checking the npz files alone (1 thread, and ``--workers`` threads);
- converter rate: frames/s of ``convert_calvin`` (video and PNG modes), each in a fresh subprocess;
- peak memory: ``ru_maxrss`` of each conversion subprocess, minus that of a subprocess that only imports the
  converter (the interpreter + torch + LeRobot baseline), on the base split and on one with 10× as many
  segments and annotations (``--long`` also: 10× longer segments, i.e. 10× longer play episodes).

Usage::

    python benchmarks/bench_convert.py                  # ~5 min on 2 CPU cores
    python benchmarks/bench_convert.py --modes video --long
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT / "tests"))


def build_split(path: Path, segments: int, length: int) -> int:
    """``segments`` segments of ``length`` frames, one 12-frame annotation per segment; returns output frames."""
    from _calvin_raw_factory import make_calvin_split

    segs = tuple((10_000 + 1000 * k, 10_000 + 1000 * k + length - 1) for k in range(segments))
    anns = tuple((s + 2, s + 13, "open_drawer", "open the drawer") for s, _ in segs)
    make_calvin_split(path, segs, anns)
    return segments * length + 12 * segments


def raw_read_rate(path: Path, workers: int) -> float:
    from lerobot_spil.datasets.calvin_raw import CalvinSplit
    from lerobot_spil.datasets.convert_calvin import FrameReader

    split = CalvinSplit(path)
    ids = [i for s in split.segments for i in range(s.start, s.end + 1)]
    reader = FrameReader(split, workers)
    start = time.perf_counter()
    n = sum(1 for _ in reader.frames(ids))
    elapsed = time.perf_counter() - start
    reader.close()
    return n / elapsed


def child(raw: str, root: str, mode: str, workers: int) -> None:
    """Run in a subprocess: one conversion (or, mode "import", just the imports); prints a JSON line."""
    from lerobot_spil.datasets.convert_calvin import convert_calvin

    result = {"frames": 0, "seconds": 0.0}
    if mode != "import":
        start = time.perf_counter()
        writer = convert_calvin(raw, "local/bench", root, use_videos=mode == "video", workers=workers, progress=False)
        result = {"frames": writer.num_frames, "seconds": time.perf_counter() - start}
    result["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps(result), flush=True)


def run_child(raw: Path, root: Path, mode: str, workers: int) -> dict:
    cmd = [sys.executable, __file__, "--child", str(raw), str(root), mode, str(workers)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--segments", type=int, default=3, help="segments of the base split")
    p.add_argument("--length", type=int, default=30, help="frames per segment of the base split")
    p.add_argument("--scale", type=int, default=10)
    p.add_argument("--modes", default="video,png")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--long", action="store_true", help="also a split with scale× longer segments")
    p.add_argument("--child", nargs=4, metavar=("RAW", "ROOT", "MODE", "WORKERS"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        raw, root, mode, workers = args.child
        child(raw, root, mode, int(workers))
        return

    tmp = Path(tempfile.mkdtemp(prefix="bench_convert_"))
    splits = {"1x": (args.segments, args.length), f"{args.scale}x segments": (args.segments * args.scale, args.length)}
    if args.long:
        splits[f"{args.scale}x longer segments"] = (args.segments, args.length * args.scale)
    paths = {}
    for name, (segments, length) in splits.items():
        paths[name] = tmp / name.replace(" ", "_") / "training"
        frames = build_split(paths[name], segments, length)
        print(f"split {name}: {segments} segments x {length} frames -> {frames} output frames")

    big = paths[f"{args.scale}x segments"]
    read_1 = raw_read_rate(big, 0)
    read_n = raw_read_rate(big, args.workers)
    print(f"\nraw npz read + check: {read_1:7.1f} frames/s (1 thread), {read_n:7.1f} frames/s ({args.workers} workers)")
    base = run_child(big, tmp / "unused", "import", 0)["maxrss_mb"]
    print(f"baseline ru_maxrss (interpreter + imports): {base:.0f} MiB\n")

    header = f"{'mode':6} {'split':22} {'frames':>7} {'frames/s':>9} {'vs raw read':>11} {'maxrss MiB':>10}"
    print(header + f" {'over baseline':>13}")
    for mode in args.modes.split(","):
        own = {}
        for name, path in paths.items():
            r = run_child(path, tmp / f"out_{mode}_{name.replace(' ', '_')}", mode, args.workers)
            rate = r["frames"] / r["seconds"]
            own[name] = r["maxrss_mb"] - base
            print(f"{mode:6} {name:22} {r['frames']:7d} {rate:9.1f} {rate / read_n:10.2f}x {r['maxrss_mb']:10.0f} "
                  f"{own[name]:12.0f}")  # fmt: skip
        for name in list(paths)[1:]:
            ratio = own[name] / max(own["1x"], 1.0)
            print(f"{mode:6} memory over baseline, {name} / 1x: {ratio:.2f}")
    print(f"\n(work folder: {tmp})")


if __name__ == "__main__":
    main()
