"""StreamTracker's frames per second on one CPU core, 640x480 frames: torch eager, onnxruntime, onnxruntime + MBPP.

Run: `python benchmarks/track.py [--sizes tiny,base] [--frames 20] [--repeats 2]` (needs the [deploy] extra; the
script pins itself to one core and sets torch and onnxruntime to one thread). For each size it exports the
(randomly initialised) tracker with `export_onnx`, whose parity check (<= 1e-4 max abs on every map) must pass,
then tracks the same synthetic underwater sequence three ways in this one process, each the whole per-frame step
(BGR->RGB, crop, forward, window, decode, map back, and MBPP's candidates + Kalman step in the third). Weights do not
change the cost; an untrained tracker trips MBPP's motion gate often, which is MBPP's costly path.
Figures: CPU ms/frame and frames/s (the run of --repeats with the least CPU time; wall time beside it),
onnxruntime / torch, MBPP's share of the frame time.
Goals: onnxruntime >= 1.5x torch eager for base; MBPP <= 2 % of the frame time.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from uoht_data.evaluation.synthetic import draw_fish, underwater_background  # noqa: E402
from uoht_data.mbpp import MBPPConfig, MotionPostProcessor  # noqa: E402
from uoht_data.tracker.checkpoint import save_checkpoint  # noqa: E402
from uoht_data.tracker.export import OnnxForward, export_onnx  # noqa: E402
from uoht_data.tracker.inference import Tracker  # noqa: E402
from uoht_data.tracker.model import create_tracker  # noqa: E402
from uoht_data.tracker.step import mbpp_box, tracking_params  # noqa: E402
from uoht_data.tracker.stream import StreamTracker  # noqa: E402

SIZE = (640, 480)  # width, height
WARMUP = 2  # frames tracked before timing (allocator, onnxruntime's first-run set-up)


def frames(count: int) -> tuple[list[np.ndarray], tuple[float, float, float, float]]:
    """A fish crossing a 640x480 underwater scene with a look-alike swimming the other way; its first box."""
    rng = np.random.default_rng(0)
    background = underwater_background(rng, SIZE)
    out = []
    for t in range(count):
        image = np.clip(background + rng.normal(0.0, 4.0, background.shape), 0, 255).astype(np.uint8)
        draw_fish(image, np.array([500.0 - 6 * t, 230.0, 90.0, 56.0]), (40, 140, 235), facing=-1)
        draw_fish(image, np.array([60.0 + 6 * t, 220.0, 90.0, 56.0]), (40, 140, 235), facing=1)
        out.append(image)
    return out, (60.0, 220.0, 90.0, 56.0)


def seconds_per_frame(tracker: StreamTracker, images: list[np.ndarray], box: tuple[float, ...], repeats: int
                      ) -> tuple[float, float, float]:
    """Per tracked frame, from the run with the least CPU time of `repeats`: CPU seconds, wall seconds and MBPP's
    own (wall) seconds.

    CPU time is the process's (one thread): on a shared machine wall time also counts the other processes' turns.
    """
    best = (float("inf"), 0.0, 0.0)
    for _ in range(repeats):
        tracker.initialize(images[0], box)
        for image in images[1 : 1 + WARMUP]:
            tracker.track(image)
        timed = images[1 + WARMUP :]
        mbpp = 0.0
        cpu, wall = time.process_time(), time.perf_counter()
        for image in timed:
            mbpp += tracker.track(image).mbpp_seconds
        run = ((time.process_time() - cpu) / len(timed), (time.perf_counter() - wall) / len(timed), mbpp / len(timed))
        best = min(best, run)
    return best


def mbpp_cpu_seconds(onnx: Path, images: list[np.ndarray], box: tuple[float, ...], replays: int = 20) -> float:
    """MBPP's CPU seconds per frame (`mbpp_box`: maps to host, candidates, Kalman gate and choice) replayed on the
    maps the exported tracker gives on these frames: MBPP alone is too short to time reliably as a difference of
    two whole-frame runs on a shared machine."""
    forward = OnnxForward.from_file(onnx, threads=1)
    tracker = Tracker(forward, tracking_params(forward))
    tracker.initialize(cv2.cvtColor(images[0], cv2.COLOR_BGR2RGB), box)
    steps = [tracker.track(cv2.cvtColor(image, cv2.COLOR_BGR2RGB)) for image in images[1:]]
    post = MotionPostProcessor(MBPPConfig.iou_gate, MBPPConfig.nms_iou)
    start = time.process_time()
    for _ in range(replays):
        post.initialize(box)
        for dbpp, raw in steps:
            mbpp_box(post, dbpp, raw, MBPPConfig.candidates, SIZE, forward.cfg.search_size)
    return (time.process_time() - start) / (replays * len(steps))


def bench_size(size: str, images: list[np.ndarray], box: tuple[float, ...], repeats: int, folder: Path) -> None:
    torch.manual_seed(0)
    model = create_tracker(size)
    checkpoint = save_checkpoint(folder / f"{size}.pt", model)
    report = export_onnx(model, folder / f"{size}.onnx")
    diffs = ", ".join(f"{k} {v:.2g}" for k, v in report.max_abs_difference.items())
    print(f"{size}: export parity onnxruntime vs torch, max abs: {diffs} (limit 1e-4: passed)")
    runs = {
        "torch eager": StreamTracker.from_checkpoint(checkpoint, mbpp=False, threads=1),
        "onnxruntime": StreamTracker.from_checkpoint(checkpoint, mbpp=False, backend="onnx", onnx=report.path,
                                                     threads=1),
        "onnxruntime + MBPP": StreamTracker.from_checkpoint(checkpoint, mbpp=True, backend="onnx", onnx=report.path,
                                                            threads=1),
    }
    timing = {name: seconds_per_frame(tracker, images, box, repeats) for name, tracker in runs.items()}
    for name, (cpu, wall, _) in timing.items():
        print(f"  {name:<20} {1000 * cpu:9.1f} ms/frame CPU {1 / cpu:7.2f} frames/s   (wall {1000 * wall:.1f} ms)")
    eager, ort, (with_mbpp, wall, mbpp_wall) = (timing["torch eager"][0], timing["onnxruntime"][0],
                                                timing["onnxruntime + MBPP"])
    mbpp = mbpp_cpu_seconds(report.path, images, box)
    print(f"  onnxruntime / torch eager: {eager / ort:.2f}x (goal >= 1.5x for base)")
    print(f"  MBPP: {1000 * mbpp:.3f} ms/frame CPU = {100 * mbpp / with_mbpp:.2f} % of the frame (goal <= 2 %); "
          f"in-loop wall timer {100 * mbpp_wall / wall:.2f} % (counts other processes' turns); "
          f"whole-frame CPU with / without MBPP {100 * (with_mbpp - ort) / ort:+.1f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="tiny,base")
    parser.add_argument("--frames", type=int, default=20, help="timed frames per run")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    torch.set_num_threads(1)
    images, box = frames(1 + WARMUP + args.frames)
    print(f"one CPU core, 1 thread, {SIZE[0]}x{SIZE[1]} frames, {args.frames} timed frames, best of {args.repeats}; "
          f"torch {torch.__version__}, CPU only (no GPU on this machine)")
    with tempfile.TemporaryDirectory() as folder:
        for size in args.sizes.split(","):
            bench_size(size.strip(), images, box, args.repeats, Path(folder))


if __name__ == "__main__":
    main()
