"""PairDataset batches from a cold frame store: one frame read at a time against a batch prefetched (issue 23).

`PairDataset.__getitems__` (what a DataLoader with a batch size calls) asks the store for all the frames the batch's
first draws read at once (`FrameStore.prefetch`, posix_fadvise WILLNEED) before making the samples;
`__getitem__` one item at a time waits for each frame's disk read in turn. Both go through a DataLoader (the
baseline is the same dataset with `__getitems__` switched off, as torch's fetcher allows), on the same
`HybridSampler` batches, OSTrack causal pairs (one template, one search frame per item), so the samples are equal.

Data: `--sequences` LaSOT-layout videos of `--frames` 1280 x 720 JPEG frames at quality 90 (~150 KB, LaSOT's usual
size), copies of 48 distinct synthetic frames (blurred noise on gradients: the decode costs what a real frame's
does), packed with `uoht pack` (`pack_store`); the frame files are deleted after the pack, so only the store
(~180 MB by default) stays under `--work` (deleted at the end unless `--keep`). Each pass opens the store afresh
(pages another store maps cannot be evicted), evicts its shards from the page cache (`posix_fadvise(DONTNEED)`)
and times every batch of the epoch, decode and collate included: wall time (the point is the disk's waits), with
the process's CPU time beside it; the same epoch is then timed again warm (its frames cached), and cold minus warm
is what the disk cost that way. The two ways alternate, first one then the other, for `--runs` runs; each run
prints its load averages, because the disk and both cores are shared. OpenCV and torch run on one thread each,
as in a training worker.

Run: python benchmarks/prefetch_batches.py [--work /tmp/uoht-prefetch-bench] [--batch 16] [--batches 24] \
     [--runs 3] [--workers 0] [--keep]
"""

import argparse
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from _shared import evict, jpeg_pool  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

from uoht_data.layouts import write_lasot_sequence  # noqa: E402
from uoht_data.manifest.build import build_manifest  # noqa: E402
from uoht_data.manifest.load import Manifest, load_manifest  # noqa: E402
from uoht_data.pairs.config import PairConfig  # noqa: E402
from uoht_data.pairs.dataset import PairDataset  # noqa: E402
from uoht_data.sampling import HybridSampler  # noqa: E402
from uoht_data.spec import parse_spec  # noqa: E402
from uoht_data.store import FrameStore, pack_store  # noqa: E402
from uoht_data.tracker.train_env import init_worker  # noqa: E402

SIZE = (1280, 720)  # width, height
POOL = 48  # distinct frames the files are copies of


class OneAtATime(PairDataset):
    """The baseline: a DataLoader calls `__getitem__` per item when `__getitems__` is falsy (torch's
    `_MapDatasetFetcher.fetch`)."""

    __getitems__ = None


def make_store(work: Path, sequences: int, frames: int) -> tuple[Manifest, Path]:
    """The videos written, their manifest built and packed, the frame files deleted: (manifest, store)."""
    shutil.rmtree(work, ignore_errors=True)
    rng = np.random.default_rng(0)
    pool = jpeg_pool(rng, SIZE, POOL)
    root = work / "lasot"
    for n in range(sequences):
        t = np.arange(frames)
        boxes = np.stack([300 + 200 * np.sin(t / 40 + n), 200 + 100 * np.cos(t / 50 + n),
                          np.full(frames, 180), np.full(frames, 140)], axis=1).round()
        folder = write_lasot_sequence(root, f"fish-{n + 1}", boxes)
        (folder / "img").mkdir()
        for k, pick in enumerate(rng.integers(0, POOL, frames).tolist()):
            (folder / "img" / f"{k + 1:08d}.jpg").write_bytes(pool[pick])
    spec = parse_spec({"name": "prefetch", "sources": [{"kind": "lasot", "root": str(root), "split": "all",
                                                        "verify_images": False}]}, work / "spec.toml")
    build_manifest(spec, work / "manifest")
    pack_store(work / "manifest", work / "store")
    shutil.rmtree(root)  # the store alone is read
    return load_manifest(work / "manifest"), work / "store"


def passes(kind: type[PairDataset], manifest: Manifest, store_dir: Path, args: argparse.Namespace
           ) -> list[tuple[float, float, int]]:
    """One epoch of `args.batches` batches on a freshly opened, evicted store, then the same epoch again (its frames
    now cached): [(wall s, CPU s, batches)] cold, then warm."""
    store = FrameStore.open(store_dir, manifest)
    dataset = kind(manifest, PairConfig(), seed=0, store=store)
    sampler = HybridSampler(manifest, args.batch * args.batches, seed=1)
    loader = DataLoader(dataset, batch_size=args.batch, sampler=sampler, num_workers=args.workers,
                        worker_init_fn=init_worker, multiprocessing_context="fork" if args.workers else None)
    evict(sorted(store_dir.glob("shard-*.bin")))  # the store's shards out of the page cache
    timings = []
    for _ in ("cold", "warm"):
        wall, cpu = time.perf_counter(), time.process_time()
        count = sum(1 for _ in loader)
        timings.append((time.perf_counter() - wall, time.process_time() - cpu, count))
    store.close()
    return timings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-prefetch-bench"))
    parser.add_argument("--sequences", type=int, default=6)
    parser.add_argument("--frames", type=int, default=200, help="frames per sequence")
    parser.add_argument("--batch", type=int, default=16, help="pairs per batch (2 frames each)")
    parser.add_argument("--batches", type=int, default=24, help="batches per pass")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--workers", type=int, default=0, help="DataLoader workers (forked; CPU time is the main "
                        "process's alone then)")
    parser.add_argument("--keep", action="store_true", help="keep the store (the next run rebuilds it anyway)")
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as in a training worker (`uoht_data.threads`): idle pool threads spinning on shared cores
    torch.set_num_threads(1)  # would count as CPU time and slow the pass
    manifest, store = make_store(args.work, args.sequences, args.frames)
    shards = sum(p.stat().st_size for p in store.glob("shard-*.bin"))
    print(f"store: {len(manifest)} sequences, {args.sequences * args.frames} frames of {SIZE[0]}x{SIZE[1]}, "
          f"{shards / 1e6:.0f} MB; batches of {args.batch} OSTrack pairs, {args.batches} per pass, "
          f"{args.workers} workers; cores: {os.cpu_count()}")
    ways = {"__getitem__ one at a time": OneAtATime, "__getitems__ (prefetch)": PairDataset}
    ratios, waits = [], {name: [] for name in ways}
    for run in range(args.runs):
        order = list(ways) if run % 2 == 0 else list(ways)[::-1]
        rates = {}
        for name in order:
            timings = passes(ways[name], manifest, store, args)
            for cache, (wall, cpu, count) in zip(("cold", "warm"), timings, strict=True):
                print(f"  run {run + 1}  {cache}  {name:<28} {count / wall:6.2f} batches/s  ({wall:5.2f} s wall, "
                      f"{cpu:5.2f} s CPU)")
            rates[name] = timings[0][2] / timings[0][0]
            waits[name].append(timings[0][0] - timings[1][0])
        ratios.append(rates["__getitems__ (prefetch)"] / rates["__getitem__ one at a time"])
        print(f"  run {run + 1}  cold: prefetch / one at a time = {ratios[-1]:.2f}x; load averages (1, 5, 15 min): "
              + ", ".join(f"{load:.1f}" for load in os.getloadavg()))
    print(f"cold batches/s, prefetch / one at a time, over {args.runs} runs: median {np.median(ratios):.2f}x "
          f"(min {min(ratios):.2f}, max {max(ratios):.2f})")
    for name, extra in waits.items():
        print(f"  {name}: cold minus warm wall time per pass, median {np.median(extra):.2f} s "
              f"(runs: {', '.join(f'{e:.2f}' for e in extra)})")
    if not args.keep:
        shutil.rmtree(args.work)


if __name__ == "__main__":
    main()
