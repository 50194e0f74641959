"""WebUOT-1M at its real size: manifest build, fresh load, and pairs from the .mp4 clips against pairs from imgs/.

1. A synthetic WebUOT-1M in the release's layout (`Train/<clip>/<clip>.mp4`, `groundtruth_rect.txt`,
   `absent.txt`, `attributes.txt`, `language.txt` and the stray `00000001.jpg`): 1,500 clips and ~1.1M frames at
   `--scale 1`, the clips at 16 x 16 pixels so that they fit on disk, with the real frame counts (drawn around the
   release's mean of 733 frames a clip). No `imgs/`: the frames are the videos'.
2. `build_manifest` of it (verify_images off, one process), against the MMOT toolkit's loader on the same layout,
   re-implemented step for step (`toolkit_loader`: `got10k/datasets/uwvlt.py`, class `UWVLT`), taking turns, best of
   `--repeats`: wall time and CPU time (this process's user + system seconds, which other work on a shared machine
   disturbs less; the build's includes its helper threads', and the calling thread's alone is shown beside it),
   with the load average. That loader counts no frame without `imgs/`, so the baseline does less
   than the build (which reads every MP4 header): the ratio flatters the toolkit. Then the build with verify_images
   on (the first and last frame of every clip decoded).
3. A fresh process: a new interpreter imports uoht, runs `load_manifest` and builds the `HybridSampler` index,
   each timed from inside it; beside it the start and exit of a bare interpreter (`python -c pass`).
4. Pairs per second: `--pair-clips` clips at 640 x 360 written as .mp4, twice: with OpenCV's MPEG-4 Part 2 writer
   (a key frame every 12 frames) and, when PyAV is installed, H.264 by libx264 with a key frame every 250 (x264's
   default, as web videos have them), each extracted to `imgs/%08d.jpg` the way `Videos2Frames.py` does (OpenCV
   decode, JPEG quality 100); one manifest reads the frames from imgs/, one from the .mp4 of the same clips;
   `PairDataset.sample` on the same rows and seeds, one process. Beside it the cost of one frame read: a JPEG
   decode, a seek-and-decode from the .mp4 (OpenCV, and PyAV), and OpenCV's sequential decode.

Run: python benchmarks/webuot_scale.py [--work /tmp/uoht-webuot] [--scale 1.0] [--repeats 5] [--pair-clips 12]
     [--no-pairs] (the build and the fresh load only)
"""

import argparse
import glob
import math
import os
import shutil
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from _shared import best_of

from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.dataset import PairDataset
from uoht_data.spec import parse_spec
from uoht_data.video import read_video_frame

CLIPS, FRAMES = 1_500, 1_100_000  # WebUOT-1M (NeurIPS 2024): 1,500 clips, 1.1M frames
TINY = (16, 16)
PAIR_SIZE = (640, 360)

FRESH = """
import sys, time
start = time.perf_counter()
from uoht_data import HybridSampler, load_manifest
import uoht_data.sampling
imported = time.perf_counter()
manifest = load_manifest(sys.argv[1])
loaded = time.perf_counter()
sampler = HybridSampler(manifest, num_samples=60_000)
indexed = time.perf_counter()
print(imported - start, loaded - imported, indexed - loaded, len(manifest), len(sampler))
"""


def write_clip(folder: Path, clip: str, count: int, size: tuple[int, int], rng: np.random.Generator,
               images: list[np.ndarray] | None = None, codec: str = "mp4v") -> None:
    """One clip folder as the release ships it (no imgs/): video, annotation files, the stray first frame. `codec`
    `mp4v` is OpenCV's MPEG-4 Part 2 writer (a key frame every 12 frames), `h264` PyAV's libx264 (every 250)."""
    folder.mkdir(parents=True, exist_ok=True)
    w, h = size
    x = np.clip(np.cumsum(rng.normal(0, 2, count)) + w / 3, 0, w - 4).astype(int)
    boxes = np.column_stack([x, np.full(count, h // 3), np.full(count, max(2, w // 4)), np.full(count, max(2, h // 4))])
    boxes[rng.random(count) < 0.03] = 0  # absent frames
    np.savetxt(folder / "groundtruth_rect.txt", boxes, fmt="%d", delimiter=",")
    (folder / "absent.txt").write_text("\n".join("0" for _ in range(count)) + "\n")
    codes = [*rng.integers(0, 2, 4), rng.integers(0, 3), rng.integers(0, 3), *rng.integers(0, 2, 11),
             rng.integers(0, 2), rng.integers(0, 2), rng.integers(0, 3), rng.integers(0, 12), rng.integers(0, 16),
             rng.integers(0, 3)]
    (folder / "attributes.txt").write_text(",".join(str(int(c)) for c in codes) + "\n")
    (folder / "language.txt").write_text("a small fish swimming between the rocks near the bottom\n")
    frame = np.zeros((h, w, 3), np.uint8)

    def frames():  # noqa: ANN202 - the clip's images in order
        for k in range(count):
            if images is not None:
                yield images[k % len(images)]
            else:
                frame[:] = (k * 7) % 200
                yield frame

    if codec == "h264":
        import av

        with av.open(str(folder / f"{clip}.mp4"), "w") as container:
            stream = container.add_stream("libx264", rate=30)
            stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
            stream.options = {"g": "250", "preset": "veryfast"}
            for image in frames():
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="bgr24")))
            container.mux(stream.encode())
    else:
        writer = cv2.VideoWriter(str(folder / f"{clip}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, size)
        for image in frames():
            writer.write(image)
        writer.release()
    cv2.imwrite(str(folder / "00000001.jpg"), frame)


def generate(root: Path, scale: float, seed: int = 0) -> tuple[int, int]:
    """The synthetic release under `root/Train`; (clips, frames)."""
    rng = np.random.default_rng(seed)
    clips = max(1, round(CLIPS * scale))
    counts = rng.integers(200, 2 * FRAMES // CLIPS - 200, clips)
    for k, count in enumerate(counts.tolist()):
        clip = f"WebUOT-1M_Train_{k + 1:06d}"
        write_clip(root / "Train" / clip, clip, count, TINY, rng)
    return clips, int(counts.sum())


def spec(root: Path, verify: bool, work: Path):  # noqa: ANN201 - a uoht Spec
    return parse_spec({"name": "webuot", "sources": [{"kind": "webuot1m", "root": str(root), "split": "train",
                                                      "verify_images": verify}]}, work / "spec.toml")


def toolkit_loader(root: Path) -> int:
    """The MMOT toolkit's WebUOT-1M loader, re-implemented step for step: `got10k/datasets/uwvlt.py`, class `UWVLT`
    (983632847/Awesome-Multimodal-Object-Tracking, `MMOT_Evaluation_Toolkit/`). `__init__` runs `_check_integrity`
    (list the root, `isdir` every entry) and sorts the glob `*/groundtruth_rect.txt`; then one pass over the
    dataset, as `ExperimentUWVLT.report` iterates it (`return_meta=True`): `__getitem__` sorts the glob
    `imgs/*.jpg`, reads the boxes with `np.loadtxt(delimiter=',')` and asserts 4 columns, and `_fetch_meta` reads
    `attributes.txt` with `np.loadtxt(delimiter=',')` and `language.txt` (`read().strip()`). Returns the number of
    boxes read. It counts no frame without `imgs/` (the build reads every MP4 header): the ratio flatters it."""
    root_dir = os.path.join(root, "Train")
    seq_names = [name for name in os.listdir(root_dir) if not name[0] == "."]  # _check_integrity
    if not (os.path.isdir(root_dir) and seq_names):
        raise RuntimeError("Dataset not found or corrupted.")
    for seq_name in seq_names:
        if not os.path.isdir(os.path.join(root_dir, seq_name)):
            print(f"Warning: sequence {seq_name} not exists.")
    anno_files = sorted(glob.glob(os.path.join(root_dir, "*/groundtruth_rect.txt")))
    seq_dirs = [os.path.dirname(f) for f in anno_files]
    boxes = 0
    for index in range(len(seq_dirs)):  # iterating the dataset: __getitem__(index) until IndexError
        sorted(glob.glob(os.path.join(seq_dirs[index], "imgs/*.jpg")))
        anno = np.loadtxt(anno_files[index], delimiter=",")
        assert anno.shape[1] == 4
        meta = {}
        try:
            meta["att"] = np.loadtxt(os.path.join(seq_dirs[index], "attributes.txt"), delimiter=",")
        except Exception:  # noqa: BLE001 - the toolkit's bare except: it prints and goes on
            print("No attributes.txt")
        try:
            with open(os.path.join(seq_dirs[index], "language.txt")) as file:
                meta["nlp"] = file.read().strip()
        except Exception:  # noqa: BLE001, S110 - as the toolkit: a clip without language.txt is fine
            pass
        boxes += len(anno)
    return boxes


def key_frame_interval(path: Path) -> float:
    """Mean frames between key frames of an MP4 (its stss box: sync samples), from the header."""
    data = path.read_bytes()
    at = data.find(b"stss")
    count = struct.unpack_from(">I", data, at + 8)[0] if at >= 0 else 0
    total = struct.unpack_from(">I", data, data.find(b"stsz") + 12)[0]
    return total / count if count else float("nan")


def pair_data(work: Path, clips: int, frames: int, codec: str, seed: int = 1) -> tuple[Path, Path]:
    """The same clips at 640 x 360 twice: with imgs/ (extracted as Videos2Frames.py does) and .mp4 only."""
    rng = np.random.default_rng(seed)
    with_imgs, video_only = work / f"pairs-imgs-{codec}", work / f"pairs-mp4-{codec}"
    for k in range(clips):
        clip = f"WebUOT-1M_Train_{k + 1:06d}"
        images = [cv2.GaussianBlur(rng.integers(0, 255, (PAIR_SIZE[1], PAIR_SIZE[0], 3), dtype=np.uint8), (0, 0), 3)
                  for _ in range(8)]
        write_clip(with_imgs / "Train" / clip, clip, frames, PAIR_SIZE, rng, images, codec)
        (with_imgs / "Train" / clip / "imgs").mkdir()
        capture = cv2.VideoCapture(str(with_imgs / "Train" / clip / f"{clip}.mp4"))
        number = 1
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            cv2.imwrite(str(with_imgs / "Train" / clip / "imgs" / f"{number:08d}.jpg"), frame,
                        [cv2.IMWRITE_JPEG_QUALITY, 100])
            number += 1
        capture.release()
        target = video_only / "Train" / clip
        target.mkdir(parents=True)
        for name in ("groundtruth_rect.txt", "absent.txt", "attributes.txt", "language.txt", f"{clip}.mp4"):
            shutil.copy(with_imgs / "Train" / clip / name, target / name)
    return with_imgs, video_only


def pairs_per_second(root: Path, out: Path, work: Path, count: int) -> float:
    """`PairDataset.sample` on `count` fixed (row, seed) draws, pairs per second (best of 2)."""
    build_manifest(spec(root, False, work), out)
    manifest = load_manifest(out)
    dataset = PairDataset(manifest, PairConfig())
    rows = [k % len(manifest) for k in range(count)]
    return count / best_of(lambda: [dataset.sample(row, seed) for seed, row in enumerate(rows)], 2)


def frame_costs(with_imgs: Path, frames: int) -> dict[str, float]:
    """Seconds per frame read: JPEG decode, OpenCV seek + decode, OpenCV sequential decode, PyAV seek + decode."""
    clip = next((with_imgs / "Train").iterdir())
    video = clip / f"{clip.name}.mp4"
    rng = np.random.default_rng(0)
    picks = rng.integers(0, frames, 40).tolist()
    costs = {"jpeg": best_of(lambda: [cv2.imread(str(clip / "imgs" / f"{k + 1:08d}.jpg")) for k in picks], 2) / 40,
             "opencv_seek": best_of(lambda: [read_video_frame(video, k) for k in picks], 2) / 40}

    def sequential() -> None:
        capture = cv2.VideoCapture(str(video))
        while capture.read()[0]:
            pass
        capture.release()

    costs["opencv_sequential"] = best_of(sequential, 2) / frames
    try:
        import av
    except ImportError:
        return costs

    def pyav_seek() -> None:
        for k in picks:
            with av.open(str(video)) as container:
                stream = container.streams.video[0]
                container.seek(int(k / stream.average_rate / stream.time_base), stream=stream, backward=True)
                for frame in container.decode(stream):
                    if frame.pts * stream.time_base * stream.average_rate >= k - 0.5:
                        frame.to_ndarray(format="bgr24")
                        break

    costs["pyav_seek"] = best_of(pyav_seek, 2) / 40
    return costs


def alternated(runs: dict[str, Callable[[], object]], repeats: int
               ) -> tuple[dict[str, tuple[float, float, float]], dict[str, list[float]]]:
    """Each of `runs` `repeats` times, taking turns (so that the load of a shared machine falls on all alike): its
    fastest wall-clock time, its fastest CPU time (this process's user + system seconds, all threads) and its fastest
    CPU time of the calling thread alone, in seconds; and every round's wall time, in order."""
    best = {name: (math.inf, math.inf, math.inf) for name in runs}
    walls: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            wall, cpu, own = time.perf_counter(), time.process_time(), time.thread_time()
            run()
            wall, cpu, own = time.perf_counter() - wall, time.process_time() - cpu, time.thread_time() - own
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu), min(best[name][2], own))
            walls[name].append(wall)
    return best, walls


def load_average() -> str:
    """The 1-minute load average: what else ran on the machine's cores (`os.cpu_count()` of them) meanwhile."""
    return f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"


def fresh_process(manifest: Path, repeats: int) -> tuple[list[float], float, float]:
    """A new interpreter that imports uoht, loads `manifest` and builds the HybridSampler index, `repeats` times:
    the fastest (import, load, index) seconds timed inside it, the fastest wall time of the whole process seen from
    here, and the fastest start and exit of a bare interpreter (`python -c pass`), which the goal leaves out."""
    inside, whole, bare = [math.inf] * 3, math.inf, math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        bare = min(bare, time.perf_counter() - start)
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", FRESH, str(manifest)], capture_output=True, text=True,
                             check=True).stdout.split()
        whole = min(whole, time.perf_counter() - start)
        parts = [float(v) for v in out[:3]]
        if sum(parts) < sum(inside):
            inside = parts
    return inside, whole, bare


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-webuot"))
    parser.add_argument("--scale", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=5, help="runs of each timed step, best kept")
    parser.add_argument("--pair-clips", type=int, default=12)
    parser.add_argument("--pair-frames", type=int, default=300)
    parser.add_argument("--pairs", type=int, default=120)
    parser.add_argument("--no-pairs", action="store_true", help="only the build and the fresh load")
    args = parser.parse_args()
    shutil.rmtree(args.work, ignore_errors=True)
    args.work.mkdir(parents=True)
    root = args.work / "WebUOT-1M"
    start = time.perf_counter()
    clips, frames = generate(root, args.scale)
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    print(f"synthetic WebUOT-1M: {clips} clips, {frames} frames, {size / 1e6:.0f} MB on disk "
          f"(generated in {time.perf_counter() - start:.0f} s)")
    print(f"before the build timings: {load_average()}")
    best, walls = alternated({"toolkit": lambda: toolkit_loader(root),
                              "build": lambda: build_manifest(spec(root, False, args.work), args.work / "m")},
                             args.repeats)
    (base_wall, base_cpu, _), (build_wall, build_cpu, build_own) = best["toolkit"], best["build"]
    rows = len(load_manifest(args.work / "m"))
    rounds = sorted(t / b for t, b in zip(walls["toolkit"], walls["build"], strict=True))
    print(f"build (verify_images off, one process), best of {args.repeats} taking turns, {load_average()}:")
    print(f"  wall: build {build_wall:.2f} s for {rows} clips, MMOT toolkit loader {base_wall:.2f} s -> "
          f"{base_wall / build_wall:.1f}x (goal >= 5x)")
    print(f"  wall, round by round (each round's loader over its build): {rounds[0]:.1f}x to {rounds[-1]:.1f}x, "
          f"median {rounds[len(rounds) // 2]:.1f}x, {sum(r >= 5 for r in rounds)} of {len(rounds)} rounds >= 5x")
    print(f"  CPU:  build {build_cpu:.2f} s, MMOT toolkit loader {base_cpu:.2f} s -> {base_cpu / build_cpu:.1f}x")
    print(f"  the build's calling thread alone: {build_own:.2f} s of CPU (the rest is the box parse and the frames "
          "write, each shard's beside the next shards' reads, on helper threads)")
    verified = best_of(lambda: build_manifest(spec(root, True, args.work), args.work / "mv"), 1)
    print(f"build (verify_images on: first and last frame of every clip decoded): {verified:.2f} s")
    (imported, loaded, indexed), whole, bare = fresh_process(args.work / "m", args.repeats)
    print(f"fresh process, best of {args.repeats}, {load_average()}: import {imported:.3f} s + load_manifest "
          f"{loaded:.3f} s + HybridSampler index {indexed:.3f} s = {imported + loaded + indexed:.2f} s timed inside "
          f"(goal <= 1 s); the whole process {whole:.2f} s seen from outside, of which a bare interpreter's start "
          f"and exit {bare:.2f} s")
    if args.no_pairs:
        return
    try:
        import av  # noqa: F401 - PyAV encodes the H.264 clips
        codecs = ("mp4v", "h264")
    except ImportError:
        codecs = ("mp4v",)
        print("PyAV is not installed: the H.264 rows are left out (pip install av)")
    for codec in codecs:
        with_imgs, video_only = pair_data(args.work, args.pair_clips, args.pair_frames, codec)
        count = args.pairs if codec == "mp4v" else max(10, args.pairs // 4)
        from_imgs = pairs_per_second(with_imgs, args.work / f"p-imgs-{codec}", args.work, count)
        from_video = pairs_per_second(video_only, args.work / f"p-mp4-{codec}", args.work, count)
        video = next((video_only / "Train").iterdir())
        gop = key_frame_interval(video / f"{video.name}.mp4")
        print(f"{codec} (a key frame every {gop:.0f} frames): pairs/s at {PAIR_SIZE[0]}x{PAIR_SIZE[1]}, one process: "
              f"imgs/ {from_imgs:.1f}, .mp4 {from_video:.1f} -> the .mp4 path costs {from_imgs / from_video:.2f}x "
              "the JPEG path")
        costs = frame_costs(with_imgs, args.pair_frames)
        print("  one frame read (ms): " + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in costs.items()))

if __name__ == "__main__":
    main()
