"""Manifest figures on the real LaSOT annotations (../shared/data/lasot-annotations.tar.xz), on one core.

1. baseline: read every sequence as OSTrack/pytracking's LaSOT loader does (pandas.read_csv per groundtruth.txt,
   csv.reader for the two flag files), vs `build_manifest` end to end on the same files, same run;
2. loading the 3.5M-frame manifest and building a sampler index in a fresh process;
3. one sequence's boxes + visibility as tensors: OSTrack's per-draw re-read vs a manifest slice.

Run: python benchmarks/manifest.py [--work /tmp/uoht-bench]
"""

import argparse
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from _shared import best_of, lasot_archive, require


def pytracking_read(seq_dir: Path):  # noqa: ANN201 - mirrors the baseline's return
    """What pytracking's Lasot.get_sequence_info does per sequence (re-implemented for timing)."""
    import pandas
    import torch

    gt = pandas.read_csv(seq_dir / "groundtruth.txt", delimiter=",", header=None, dtype=np.float32,
                         na_filter=False, low_memory=False).values
    with open(seq_dir / "full_occlusion.txt", newline="") as f:
        occlusion = torch.ByteTensor([int(v) for v in list(csv.reader(f))[0]])
    with open(seq_dir / "out_of_view.txt", newline="") as f:
        out_of_view = torch.ByteTensor([int(v) for v in list(csv.reader(f))[0]])
    bbox = torch.tensor(gt)
    valid = (bbox[:, 2] > 0) & (bbox[:, 3] > 0)
    visible = ~occlusion.bool() & ~out_of_view.bool() & valid
    return bbox, visible




FRESH_LOAD = """
import time; t0 = time.perf_counter()
import sys
from uoht_data import load_manifest

m = load_manifest(sys.argv[1])
index = None
try:
    from uoht_data import HybridSampler
    index = HybridSampler(m, num_samples=60000, seed=0)
except (ImportError, AttributeError):
    counts = m.column("num_frames"); visible = m.column("num_visible")
    index = ((counts >= 20) & (visible > 4)).nonzero()
print(time.perf_counter() - t0, "torch" in sys.modules, "pandas" in sys.modules)
"""


def main() -> None:
    require("pandas")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-bench"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    from uoht_data.layouts import lasot_from_annotation_archive
    from uoht_data.manifest.build import build_manifest
    from uoht_data.manifest.load import load_manifest
    from uoht_data.spec import parse_spec

    root = args.work / "LaSOT"
    if not root.exists():
        print(f"laying out {lasot_archive().name} as LaSOT in {root} ...")
        lasot_from_annotation_archive(lasot_archive(), root)
    spec = parse_spec({"name": "bench", "sources": [{"kind": "lasot", "root": str(root), "split": "all",
                                                      "verify_images": False}]}, args.work / "bench.toml")
    seq_dirs = sorted(p for c in root.iterdir() for p in c.iterdir())
    out = args.work / "manifest"

    baseline = best_of(lambda: [pytracking_read(d) for d in seq_dirs], args.repeat)
    build = best_of(lambda: build_manifest(spec, out), args.repeat)
    print(f"(1) read {len(seq_dirs)} sequences pytracking-style: {baseline:.3f} s")
    print(f"(1) uoht build-manifest (parse + write Parquet):   {build:.3f} s  -> {baseline / build:.2f}x faster "
          f"(goal >= 3x)")

    fresh = []
    for _ in range(args.repeat):
        result = subprocess.run([sys.executable, "-c", FRESH_LOAD, str(out)], capture_output=True, text=True,
                                check=True)
        seconds, has_torch, has_pandas = result.stdout.split()
        fresh.append(float(seconds))
    print(f"(2) fresh process: import + load manifest + sampler index: {min(fresh):.3f} s (goal <= 0.3 s; "
          f"torch imported: {has_torch}, pandas imported: {has_pandas})")

    manifest = load_manifest(out)
    lengths = manifest.column("num_frames")
    index = int(np.argmin(np.abs(lengths - 2500)))
    seq_dir = seq_dirs[[d.name for d in seq_dirs].index(manifest.column("sequence")[index])]
    import torch

    manifest.boxes(index)  # first touch reads the frames table once
    n = 200
    reread = best_of(lambda: [pytracking_read(seq_dir) for _ in range(n)], args.repeat) / n
    sliced = best_of(lambda: [(torch.from_numpy(manifest.boxes(index)), torch.from_numpy(manifest.visible(index)))
                              for _ in range(n * 100)], args.repeat) / (n * 100)
    print(f"(3) one {lengths[index]}-frame sequence as tensors: re-read {reread * 1e3:.3f} ms, manifest slice "
          f"{sliced * 1e6:.2f} us -> {reread / sliced:.0f}x (goal >= 300x)")


if __name__ == "__main__":
    main()
