"""What exporting with candidate elimination off costs or gains in accuracy: one checkpoint, two ONNX graphs.

Run: `python benchmarks/ce_accuracy.py CHECKPOINT [--root BENCH]` (needs the [deploy] extra), e.g. with the tiny
tracker `uoht demo` trains (`runs/demo/run/last.pt`) on the demo's look-alike benchmark (`runs/demo/benchmark`);
without --root it writes a look-alike benchmark (6 sequences of 80 frames, seed 0) to a temporary folder.
Each sequence is tracked from its first ground-truth box by `StreamTracker(backend="onnx")` on the graph exported at
the checkpoint's CE keep ratios (what `uoht eval` runs) and on the graph with CE off (keep rate 1.0, as OSTrack's
released model also tracks), with and without MBPP, and scored (OPE AUC, precision at 20 px).
"""

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from uoht_data.evaluation.benchmarks import load_benchmark
from uoht_data.evaluation.score import score_boxes
from uoht_data.evaluation.synthetic import write_lookalike_benchmark
from uoht_data.tracker.checkpoint import load_tracker
from uoht_data.tracker.export import export_onnx
from uoht_data.tracker.stream import StreamTracker


def track_all(tracker: StreamTracker, bench_file: Path, root: Path) -> tuple[dict[str, np.ndarray], dict]:
    benchmark = load_benchmark(str(bench_file))
    preds, gts = {}, {}
    for name in benchmark.names():
        sequence = benchmark.load_sequence(root, name)
        frames = [cv2.imread(str(p)) for p in sequence.frames]
        tracker.initialize(frames[0], sequence.ground_truth[0])
        boxes = [sequence.ground_truth[0]] + [tracker.track(f).box for f in frames[1:]]
        preds[name], gts[name] = np.array(boxes), sequence.ground_truth
    return preds, gts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--root", type=Path, help="a look-alike benchmark root (with benchmark.json)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        root = args.root
        if root is None:
            root = folder / "benchmark"
            write_lookalike_benchmark(root, num_sequences=6, seed=0)
        model, trained = load_tracker(args.checkpoint)
        print(f"checkpoint {args.checkpoint}: CE blocks {model.cfg.ce_loc}, keep ratios {model.cfg.ce_keep_ratio}, "
              f"crops cut as {trained.name!r}")
        for keep_rate, label in ((None, "CE at the checkpoint's ratios"), (1.0, "CE off (keep rate 1.0)")):
            onnx = export_onnx(model, folder / f"m-{keep_rate}.onnx", keep_rate=keep_rate,
                               crop_convention=trained.name).path
            for mbpp in (False, True):
                tracker = StreamTracker.from_checkpoint(args.checkpoint, mbpp=mbpp, backend="onnx", onnx=onnx)
                preds, gts = track_all(tracker, root / "benchmark.json", root)
                summary = score_boxes(preds, gts).summary()
                print(f"  {label:<30} {'MBPP' if mbpp else 'DBPP':<5} AUC {summary['auc']:6.2f}  "
                      f"precision@20px {summary['precision']:6.2f}  ({len(gts)} sequences)")


if __name__ == "__main__":
    main()
