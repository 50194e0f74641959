"""Which crop convention to train with: `tiny` trained both ways for the same steps, AUC on the look-alike benchmark.

Writes the demo's synthetic data (`uoht_data.demo.data`: LaSOT-, GOT-10k-, COCO- and RUOD-layout sets and a
UTB180-layout look-alike benchmark) under --work, builds the demo's "uoht" manifest, and for each seed trains
`tiny` with crop_convention "exact" and "ostrack" for the same number of steps (same sample stream: the
conventions draw the same random numbers, so only where the crops are cut and labelled differs). Each checkpoint
is then tracked on the look-alike benchmark with both conventions (OSTrack's test procedure, no MBPP) and scored:
the diagonal is training and tracking alike, the off-diagonal what a mismatched convention costs.

Run: python benchmarks/crop_convention.py [--work /tmp/uoht-bench-crops] [--epochs 40] [--seeds 0 1]
(16 steps of batch 8 per epoch; one thread: about 3 minutes per 320 steps on a shared 2-core machine.)
"""

import argparse
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")  # on a shared 2-core machine two spinning OpenMP threads cost 10x

CONVENTIONS = ("exact", "ostrack")
SOURCES = {"lasot": "all", "got10k": "train", "coco": "train2017", "ruod": "train"}  # the demo's uoht recipe


def build(work: Path) -> tuple[Path, Path]:
    """The demo data and its uoht manifest under `work` (reused when present): (manifest, benchmark root)."""
    from uoht_data.demo.data import DemoData, write_demo_data
    from uoht_data.manifest.build import build_manifest
    from uoht_data.spec import parse_spec

    root = work / "data"
    if (root / "UTB180-lookalike" / "benchmark.json").is_file():  # written last: the data is complete
        data = DemoData(lasot=root / "LaSOT", got10k=root / "GOT-10k", coco=root / "COCO", ruod=root / "RUOD",
                        benchmark=root / "UTB180-lookalike")
    else:
        data = write_demo_data(root, seed=0)
    roots = {"lasot": data.lasot, "got10k": data.got10k, "coco": data.coco, "ruod": data.ruod}
    manifest = work / "manifest"
    if not (manifest / "manifest.json").is_file():
        sources = [{"kind": kind, "root": str(roots[kind]), "split": split, "weight": 1.0}
                   for kind, split in SOURCES.items()]
        build_manifest(parse_spec({"name": "uoht-demo", "seed": 0, "sources": sources}, work / "spec.toml"),
                       manifest)
    return manifest, data.benchmark


def train_one(manifest: Path, out: Path, convention: str, seed: int, epochs: int,
              batch: int) -> tuple[Path, int, float]:
    """Train `tiny` with `convention`: (checkpoint, steps, seconds)."""
    from uoht_data.tracker.train import train
    from uoht_data.tracker.train_config import TrainConfig

    shutil.rmtree(out, ignore_errors=True)
    config = TrainConfig(manifest=str(manifest), size="tiny", epochs=epochs, samples_per_epoch=batch * 16,
                         batch_size=batch, num_workers=0, seed=seed, device="cpu", crop_convention=convention)
    start = time.perf_counter()
    result = train(config, out)
    return out / "last.pt", result.step, time.perf_counter() - start


def auc(checkpoint: Path, bench_root: Path, out: Path, convention: str) -> float:
    """AUC (%) of the checkpoint's tracker on the look-alike benchmark, cropping in `convention`."""
    from uoht_data.evaluation.benchmarks import load_benchmark
    from uoht_data.evaluation.score import score_results
    from uoht_data.evaluation.track import evaluate_benchmark
    from uoht_data.tracker.checkpoint import load_tracker

    model, _ = load_tracker(checkpoint)
    benchmark = load_benchmark(str(bench_root / "benchmark.json"))
    evaluate_benchmark(model, benchmark, bench_root, out, device="cpu", crop_convention=convention, overwrite=True)
    return score_results(benchmark, bench_root, [out]).scores[0].summary()["auc"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-bench-crops"))
    parser.add_argument("--epochs", type=int, default=40, help="epochs of 16 steps")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--train", nargs="+", choices=CONVENTIONS, default=list(CONVENTIONS),
                        help="conventions to train (a run folder already trained is reused)")
    args = parser.parse_args()
    manifest, bench_root = build(args.work)
    rows = []
    for seed in args.seeds:
        for trained in args.train:
            checkpoint, steps, seconds = train_one(manifest, args.work / f"run-{trained}-{seed}", trained, seed,
                                                   args.epochs, args.batch)
            # The convention it was trained with first: the one its checkpoint makes `uoht eval` use.
            order = sorted(CONVENTIONS, key=lambda name: name != trained)
            scores = {tracked: auc(checkpoint, bench_root, args.work / f"results-{trained}-{seed}-{tracked}",
                                   tracked) for tracked in order}
            rows.append((seed, trained, steps, seconds, scores))
            print(f"seed {seed}, trained {trained}: {steps} steps in {seconds:.0f} s; AUC tracked exact "
                  f"{scores['exact']:.1f}, tracked ostrack {scores['ostrack']:.1f}", flush=True)
    print(f"\nAUC (%) on the look-alike benchmark, tiny, {rows[0][2]} steps of batch {args.batch} per run")
    print(f"{'seed':<6}{'trained':<10}{'tracked exact':>15}{'tracked ostrack':>17}")
    for seed, trained, _, _, scores in rows:
        print(f"{seed:<6}{trained:<10}{scores['exact']:>15.1f}{scores['ostrack']:>17.1f}")
    for trained in args.train:
        same = [s[trained] for _, t, _, _, s in rows if t == trained]
        print(f"mean, trained and tracked {trained}: {sum(same) / len(same):.1f}")


if __name__ == "__main__":
    main()
