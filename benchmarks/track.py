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
Why base misses the first goal, measured in the same run: onnxruntime's own per-op profile of the fp32 graph (the
share of kernel time in Gemm / MatMul and the GFLOP/s those reach, from their shapes: one core's FMA peak bounds
both backends), and the forward alone after onnxruntime's dynamic int8 quantisation (`quantize_dynamic`, uint8
weights and activations), which uoht does not ship: it is timed here only to show how far reduced precision goes
on this CPU, beside its max abs difference from torch's maps.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from uoht_data.evaluation.synthetic import draw_fish, underwater_background  # noqa: E402
from uoht_data.mbpp import MBPPConfig, MotionPostProcessor  # noqa: E402
from uoht_data.tracker.checkpoint import save_checkpoint  # noqa: E402
from uoht_data.tracker.export import INPUT_NAMES, OnnxForward, TrackingForward, check_inputs, export_onnx  # noqa: E402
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


def gemm_profile(onnx: Path, inputs: dict[str, np.ndarray], runs: int = 3) -> tuple[float, float]:
    """(share of onnxruntime's kernel time in matrix products, their GFLOP/s) over `runs` forwards on one thread,
    from onnxruntime's profiler (each node's kernel time and input shapes)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
    options.enable_profiling = True
    options.profile_file_prefix = str(onnx.with_suffix(""))
    session = ort.InferenceSession(str(onnx), options, providers=["CPUExecutionProvider"])
    for _ in range(runs):
        session.run(None, inputs)
    events = json.loads(Path(session.end_profiling()).read_text())
    total = products = flops = 0.0
    for event in events:
        if event.get("cat") != "Node" or not event["name"].endswith("_kernel_time"):
            continue
        total += event["dur"]
        if event["args"]["op_name"] in ("Gemm", "MatMul", "FusedMatMul"):
            products += event["dur"]
            # shapes are [{"float": [dims]}, ...]; the inner size K = |A| / |out without its last axis|, whether or
            # not A is transposed
            a = next(iter(event["args"]["input_type_shape"][0].values()))
            out = next(iter(event["args"]["output_type_shape"][0].values()))
            flops += 2 * float(np.prod(out)) * float(np.prod(a)) / float(np.prod(out[:-1]))
    return products / total, flops / (products * 1e-6) / 1e9


def int8_forward(onnx: Path, inputs: dict[str, np.ndarray], expected: list[np.ndarray], repeats: int = 3
                 ) -> tuple[float, float, float]:
    """(fp32 CPU seconds, int8 CPU seconds, int8 max abs difference from `expected`) of the forward alone, best of
    `repeats`, the int8 graph made by onnxruntime's `quantize_dynamic` (uint8 weights: no saturation on AVX2)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantised = onnx.with_suffix(".int8.onnx")
    logging.disable(logging.WARNING)  # it advises a pre-processing pass, on the root logger
    quantize_dynamic(onnx, quantised, weight_type=QuantType.QUInt8)
    logging.disable(logging.NOTSET)
    times, worst = [], 0.0
    for path in (onnx, quantised):
        forward = OnnxForward.from_file(path, threads=1)
        maps = forward.session.run(None, inputs)
        best = float("inf")
        for _ in range(repeats):
            cpu = time.process_time()
            forward.session.run(None, inputs)
            best = min(best, time.process_time() - cpu)
        times.append(best)
        worst = max(float(np.abs(m - e).max()) for m, e in zip(maps, expected, strict=True))
    return times[0], times[1], worst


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
    inputs = {name: tensor.numpy() for name, tensor in zip(INPUT_NAMES, check_inputs(model.cfg), strict=True)}
    share, gflops = gemm_profile(report.path, inputs)
    print(f"  onnxruntime fp32 profile: matrix products {100 * share:.1f} % of kernel time at {gflops:.0f} GFLOP/s "
          "(one core)")
    with torch.inference_mode():
        expected = [m.numpy() for m in TrackingForward(model)(*check_inputs(model.cfg))]
    fp32, int8, worst = int8_forward(report.path, inputs, expected)
    print(f"  forward alone, onnxruntime fp32 {1000 * fp32:.1f} ms vs dynamic int8 {1000 * int8:.1f} ms = "
          f"{fp32 / int8:.2f}x; int8 max abs difference from torch {worst:.3g} (not shipped)")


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
