"""MBPP's cost per frame at n = 30 candidates on one CPU core, against baselines measured in the same run.

Run: `taskset -c 0 python benchmarks/mbpp.py` (the script also pins itself to one core). Figures:
- max-response: OSTrack's own decode of the top cell (argmax, decode, map back), the work every tracker does;
- MBPP: `extract_candidates` (n = 30, NMS left to `step`) + `MotionPostProcessor.step`, i.e. MBPP's whole cost;
- naive: the same MBPP rule written as per-candidate Python loops (sorted cells, nested-loop IoU/NMS).
Goal: MBPP <= 0.1 ms per frame (the UOSTrack paper reports +8.04 ms for its implementation).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from uoht_data.mbpp import BoxKalmanFilter, MotionPostProcessor, extract_candidates  # noqa: E402

FEAT = 16  # OSTrack-256 score map size
SEARCH = 256  # OSTrack-256 search crop
FRAMES = 2000
REPEATS = 5
N = 30


def _maps(rng: np.random.Generator, steady: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Score maps with a target peak and a look-alike peak plus noise.

    steady: the target sits at the crop centre with the previous box's size (the tracker is on it: the gate
    passes); otherwise both peaks jump every frame and sizes are random (the gate fails: MBPP's worst case).
    """
    yy, xx = np.mgrid[0:FEAT, 0:FEAT]
    frames = []
    for _ in range(FRAMES):
        peaks = rng.uniform(3, 13, (2, 2))
        if steady:
            peaks[0] = FEAT / 2
        score = sum(h * np.exp(-((xx - px) ** 2 + (yy - py) ** 2) / 4.0)
                    for h, (px, py) in zip((0.8, 0.7), peaks, strict=True))
        score = score + rng.uniform(0, 0.05, (FEAT, FEAT))
        if steady:
            size = np.array([40.0, 30.0])[:, None, None] / 64.0 + rng.uniform(-0.02, 0.02, (2, FEAT, FEAT))
            offset = rng.uniform(-0.1, 0.1, (2, FEAT, FEAT))
        else:
            size, offset = rng.uniform(0.1, 0.3, (2, FEAT, FEAT)), rng.uniform(0, 1, (2, FEAT, FEAT))
        frames.append((score[None], size, offset))
    return frames


def _max_response(score: np.ndarray, size: np.ndarray, offset: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """OSTrack's top-cell decode and mapping back (the baseline every tracker pays)."""
    flat = score.reshape(-1)
    idx = int(np.argmax(flat))
    row, col = divmod(idx, FEAT)
    scale = SEARCH / 4.0
    cx = (col + offset[0, row, col]) / FEAT * scale
    cy = (row + offset[1, row, col]) / FEAT * scale
    w, h = size[0, row, col] * scale, size[1, row, col] * scale
    left = prev[0] + 0.5 * prev[2] - 0.5 * scale
    top = prev[1] + 0.5 * prev[3] - 0.5 * scale
    return np.array([left + cx - 0.5 * w, top + cy - 0.5 * h, w, h])


def _iou_py(a: list[float], b: list[float]) -> float:
    iw = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    ih = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    inter = max(iw, 0.0) * max(ih, 0.0)
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def _naive_step(kf: BoxKalmanFilter, score: np.ndarray, size: np.ndarray, offset: np.ndarray, prev: np.ndarray,
                top1: np.ndarray) -> np.ndarray:
    """MBPP with per-candidate Python loops: sort all cells, decode, nested-loop NMS and choice."""
    flat = score.reshape(-1).tolist()
    cells = sorted(range(len(flat)), key=lambda i: -flat[i])
    threshold = flat[cells[N]]
    scale = SEARCH / 4.0
    left = prev[0] + 0.5 * prev[2] - 0.5 * scale
    top = prev[1] + 0.5 * prev[3] - 0.5 * scale
    boxes, scores = [], []
    for i in cells[:N]:
        if flat[i] <= threshold:
            break
        row, col = divmod(i, FEAT)
        w, h = size[0, row, col] * scale, size[1, row, col] * scale
        cx = (col + offset[0, row, col]) / FEAT * scale
        cy = (row + offset[1, row, col]) / FEAT * scale
        boxes.append([left + cx - 0.5 * w, top + cy - 0.5 * h, w, h])
        scores.append(flat[i])
    kept: list[int] = []
    for i in range(len(boxes)):
        if all(_iou_py(boxes[i], boxes[j]) <= 0.8 for j in kept):
            kept.append(i)
    prediction = kf.predict().tolist()
    output = top1
    if _iou_py(top1.tolist(), prediction) <= 0.6:
        best = max(kept, key=lambda i: _iou_py(boxes[i], prediction) * scores[i])
        output = np.array(boxes[best])
    kf.update(output)
    return output


def _time(label: str, run) -> float:  # noqa: ANN001
    """Best of REPEATS runs over all frames (the least disturbed by other processes), in ms per frame."""
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    per_frame = best / FRAMES * 1e3
    print(f"{label:<52} {per_frame * 1e3:8.1f} us/frame")
    return per_frame


def _scenario(label: str, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """Time the baseline, MBPP and the naive loop on one set of maps; print ms per frame and ratios."""
    prev = np.array([100.0, 100.0, 40.0, 30.0])
    tops = [_max_response(s, z, o, prev) for s, z, o in frames]
    candidates = [extract_candidates(s, z, o, N, prev_box=prev, resize_factor=4.0, nms_iou=None) for s, z, o in frames]

    def baseline() -> None:
        for s, z, o in frames:
            _max_response(s, z, o, prev)

    def mbpp() -> None:
        post = MotionPostProcessor()
        post.initialize(prev)
        for (s, z, o), top1 in zip(frames, tops, strict=True):
            boxes, scores = extract_candidates(s, z, o, N, prev_box=prev, resize_factor=4.0, nms_iou=None)
            post.step(top1, boxes, scores)

    def step_only() -> None:
        post = MotionPostProcessor()
        post.initialize(prev)
        for (boxes, scores), top1 in zip(candidates, tops, strict=True):
            post.step(top1, boxes, scores)

    def naive() -> None:
        kf = BoxKalmanFilter(prev)
        for (s, z, o), top1 in zip(frames, tops, strict=True):
            _naive_step(kf, s, z, o, prev, top1)

    post = MotionPostProcessor()
    post.initialize(prev)
    overridden = sum(not np.array_equal(post.step(top1, b, c), top1)
                     for (b, c), top1 in zip(candidates, tops, strict=True))
    print(f"\n{label}: {FRAMES} frames, n = {N}; MBPP overrode the top box on {overridden} frames")
    base = _time("max-response decode (baseline)", baseline)
    full = _time("MBPP: extract_candidates + step", mbpp)
    step = _time("MBPP: step only (gate, Kalman, NMS + choice)", step_only)
    slow = _time("naive per-candidate Python MBPP", naive)
    print(f"MBPP per frame: {full:.4f} ms (goal <= 0.1 ms; step alone {step:.4f} ms); "
          f"MBPP / max-response decode {full / base:.1f}x; naive / MBPP {slow / full:.1f}x")


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    print("one CPU core, best of", REPEATS, "runs")
    _scenario("steady target (gate passes)", _maps(np.random.default_rng(0), steady=True))
    _scenario("peaks jump every frame (gate fails: worst case)", _maps(np.random.default_rng(1), steady=False))


if __name__ == "__main__":
    main()
