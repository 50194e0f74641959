"""Scoring a UTB180-sized result set (180 sequences, 58,963 frames, UTB180's own lengths) on one CPU core.

Run: `taskset -c 0 python benchmarks/score.py`. Figures, against a baseline in the same run:
- vectorised `score_boxes` on in-memory arrays (the scoring itself);
- `score_results` end to end: reading 180 ground-truth and 180 result files, then scoring;
- baseline: a per-frame Python-loop scorer (the same conventions, one frame and threshold at a time), which must
  agree with the vectorised scores.
Goal: scoring <= 0.5 s.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import math  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from uoht_data.evaluation.benchmarks import load_benchmark  # noqa: E402
from uoht_data.evaluation.score import score_boxes, score_results  # noqa: E402


def _make(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray]:
    """A random walk of boxes with 2% invalid frames, and a noisy prediction with a few zero sizes, 1% short."""
    centre = 200 + np.cumsum(rng.normal(0, 2, (length, 2)), axis=0)
    size = rng.uniform(20, 80, 2) * np.exp(np.cumsum(rng.normal(0, 0.01, (length, 2)), axis=0))
    gt = np.concatenate([centre - size / 2, size], axis=1).round()
    gt[rng.uniform(size=length) < 0.02] = 0.0
    pred = gt + rng.normal(0, 4, gt.shape)
    pred[:, 2:] = np.abs(pred[:, 2:])
    pred[rng.uniform(size=length) < 0.01, 2] = 0.0
    return gt, pred[: max(1, int(length * 0.99))]


def _loop_scores(preds: dict[str, np.ndarray], gts: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """Per-frame pure-Python scorer with the same conventions (the baseline)."""
    thresholds_iou = [i * 0.05 for i in range(21)]
    success, precision, norm = [0.0] * 21, [0.0] * 51, [0.0] * 51
    for name, gt in gts.items():
        pred = preds[name].tolist()[: len(gt)]
        for i in range(1, len(pred)):
            if pred[i][2] == 0.0 or pred[i][3] == 0.0:
                pred[i] = pred[i - 1]
        pred += [[0.0, 0.0, 0.0, 0.0]] * (len(gt) - len(pred))
        pred[0] = gt[0].tolist()
        hits_s, hits_p, hits_n = [0] * 21, [0] * 51, [0] * 51
        for (px, py, pw, ph), (gx, gy, gw, gh) in zip(pred, gt.tolist(), strict=True):
            if gw > 0 and gh > 0:
                sw = max(min(px + pw - 1.0, gx + gw - 1.0) - max(px, gx) + 1.0, 0.0)
                sh = max(min(py + ph - 1.0, gy + gh - 1.0) - max(py, gy) + 1.0, 0.0)
                overlap = sw * sh / (pw * ph + gw * gh - sw * sh)
                pcx, pcy = px + 0.5 * (pw - 1.0), py + 0.5 * (ph - 1.0)
                gcx, gcy = gx + 0.5 * (gw - 1.0), gy + 0.5 * (gh - 1.0)
                error = math.sqrt((pcx - gcx) ** 2 + (pcy - gcy) ** 2)
                norm_error = math.sqrt((pcx / gw - gcx / gw) ** 2 + (pcy / gh - gcy / gh) ** 2)
            else:
                overlap, error, norm_error = -1.0, math.inf, -1.0
            for j, t in enumerate(thresholds_iou):
                hits_s[j] += overlap > t
            for j in range(51):
                hits_p[j] += error <= j
                hits_n[j] += norm_error <= j / 100.0
        for curve, hits in ((success, hits_s), (precision, hits_p), (norm, hits_n)):
            for j, h in enumerate(hits):
                curve[j] += h / len(gt) / len(gts)
    return 100 * sum(success) / 21, 100 * precision[20], 100 * norm[20]


def _time(label: str, run, repeats: int = 3) -> tuple[float, object]:  # noqa: ANN001
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = run()
        best = min(best, time.perf_counter() - start)
    print(f"{label:<58} {best:8.3f} s")
    return best, result


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    bench = load_benchmark("utb180")
    rng = np.random.default_rng(0)
    gts, preds = {}, {}
    for name, info in bench.sequences.items():
        gts[name], preds[name] = _make(rng, info.length)
    print(f"{len(gts)} sequences, {sum(len(g) for g in gts.values())} frames, one CPU core, best of 3")
    with tempfile.TemporaryDirectory() as tmp:
        root, results = Path(tmp) / "utb180", Path(tmp) / "results"
        results.mkdir()
        for name, info in bench.sequences.items():
            (root / info.anno).parent.mkdir(parents=True)
            np.savetxt(root / info.anno, gts[name], fmt="%d", delimiter="\t")
            np.savetxt(results / f"{name}.txt", preds[name], fmt="%.4f", delimiter=",")
        vectorised, scores = _time("score_boxes (vectorised, in memory)", lambda: score_boxes(preds, gts))
        end_to_end, report = _time("score_results (read 360 files + score)", lambda: score_results(bench, root,
                                                                                                  [results]))
    loop, loop_summary = _time("baseline: per-frame Python loop (in memory)", lambda: _loop_scores(preds, gts), 1)
    summary = scores.summary()
    print(f"AUC {summary['auc']:.4f} / P {summary['precision']:.4f} / nP {summary['norm_precision']:.4f}; "
          f"loop {loop_summary[0]:.4f} / {loop_summary[1]:.4f} / {loop_summary[2]:.4f}")
    assert np.allclose(list(summary.values()), loop_summary, atol=1e-9), "vectorised and loop scores disagree"
    assert report.scores[0].summary()["auc"] == summary["auc"]
    print(f"scoring {vectorised:.3f} s, end to end {end_to_end:.3f} s (goal <= 0.5 s); "
          f"loop / vectorised {loop / vectorised:.0f}x")


if __name__ == "__main__":
    main()
