"""HybridSampler throughput and start-up cost, against baselines measured in the same run.

Run: `python benchmarks/sampler.py`. Figures:
- draws/s of `HybridSampler.global_stream` (vectorised: group by weight, then a row uniformly in the group) and of
  the per-item seeds, on the real LaSOT manifest and on a paper-scale index (~1M rows: the UOHT recipe's six
  sources at their literature sizes), against a per-draw Python loop in the way OSTrack's sampler draws
  (`random.choices` over datasets, then `random.randint` until an eligible sequence). Goal: >= 5 M draws/s.
- items/s of iterating the sampler (the `SampleItem`s a DataLoader's main process pulls).
- memory: the index's bytes per manifest row and the stream's bytes per draw, and tracemalloc's peak while
  drawing.
- a fresh process that imports uoht_data, loads the real 3.5M-frame LaSOT manifest and builds a sampler index,
  against a fresh process that only imports numpy + pyarrow.parquet (the floor). Goal: <= 0.3 s; torch and pandas
  must not be imported.
The LaSOT manifest is built into /tmp (verify_images = false) from /tmp/LaSOT or the shared annotations if absent.
"""

import random
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pyarrow as pa
from _shared import best_of, lasot_archive

from uoht_data.layouts import lasot_from_annotation_archive
from uoht_data.manifest import schema
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.sampling import HybridSampler, item_seeds
from uoht_data.spec import parse_spec

WORK = Path("/tmp/uoht-bench")
MANIFEST = WORK / "lasot-manifest"
DRAWS = 10_000_000
BASELINE_DRAWS = 200_000
ITER_ITEMS = 1_000_000
FRESH_RUNS = 5
# Paper-scale index: (name, kind, rows). Literature sizes, not measured here: GOT-10k train 9,335 sequences;
# TrackingNet ~30k; COCO 2017 train ~860k non-crowd annotations; RUOD ~74k boxes; FishExtend taken as 10k.
PAPER_SCALE = (("lasot", "video", 1120), ("got10k", "video", 9335), ("trackingnet", "video", 30132),
               ("coco", "image", 860_000), ("ruod", "image", 74_000), ("fishextend", "image", 10_000))


def lasot_manifest() -> Path:
    """The real LaSOT (all 1400 sequences) manifest, built once into /tmp."""
    if (MANIFEST / schema.INFO_FILE).exists():
        return MANIFEST
    root = Path("/tmp/LaSOT")
    if not (root / "airplane").is_dir():
        root = WORK / "LaSOT"
        if not (root / "airplane").is_dir():
            lasot_from_annotation_archive(lasot_archive(), root)
    spec = parse_spec({"name": "lasot-all", "sources": [{"kind": "lasot", "name": "lasot", "root": str(root),
                                                         "split": "all", "verify_images": False}]},
                      WORK / "lasot.toml")
    build_manifest(spec, MANIFEST)
    return MANIFEST


def paper_scale_manifest() -> Manifest:
    """An in-memory manifest with the UOHT recipe's six sources at literature sizes (all rows eligible)."""
    kinds = [kind for _, kind, n in PAPER_SCALE for _ in range(n)]
    sources = [name for name, _, n in PAPER_SCALE for _ in range(n)]
    n = len(kinds)
    frames = np.where(np.array(kinds) == "video", 100, 1).astype(np.int32)
    rows = pa.table({"source": sources, "sequence": [str(i) for i in range(n)], "kind": kinds,
                     "domain": ["open-air"] * n, "num_frames": frames, "num_visible": frames})
    info = {"spec": {"name": "paper-scale"},
            "sources": {name: {"root": "/nonexistent", "weight": 1.0, "kind": name} for name, _, _ in PAPER_SCALE}}
    return Manifest(WORK, info, schema.conform(rows, schema.SEQUENCES))




def vectorised_rate(sampler: HybridSampler) -> tuple[float, float]:
    """Draws/s of the global stream (a fresh epoch each repeat, no cache) and of rows + seeds together."""
    epochs = iter(range(1, 100))

    def stream() -> None:
        sampler.global_stream(next(epochs))

    positions = np.arange(DRAWS, dtype=np.int64)
    rows = DRAWS / best_of(stream)
    seeds = DRAWS / best_of(lambda: item_seeds(0, 1, positions))
    return rows, 1 / (1 / rows + 1 / seeds)


def loop_rate(sampler: HybridSampler) -> float:
    """Draws/s of a per-draw Python loop in OSTrack's manner: dataset by weight, then a sequence until eligible."""
    index = sampler.index
    groups = list(range(len(index.names)))
    weights = index.weights.tolist()
    eligible = index.eligible.tolist()
    rows_of: dict[str, list[int]] = {name: [] for name in index.names}
    for row, name in enumerate(sampler.manifest.sequences.column("source").to_pylist()):
        if name in rows_of:
            rows_of[name].append(row)  # every row of the dataset; eligibility is checked per draw, as OSTrack does
    datasets = [rows_of[name] for name in index.names]
    rng = random.Random(0)

    def loop() -> None:
        for _ in range(BASELINE_DRAWS):
            rows = datasets[rng.choices(groups, weights)[0]]
            while True:
                row = rows[rng.randint(0, len(rows) - 1)]
                if eligible[row]:
                    break

    return BASELINE_DRAWS / best_of(loop, repeats=2)


def iteration_rate(manifest: Manifest) -> float:
    sampler = HybridSampler(manifest, ITER_ITEMS)
    sampler.global_stream()

    def consume() -> None:
        for _ in sampler:
            pass

    return ITER_ITEMS / best_of(consume, repeats=2)


def memory(sampler: HybridSampler) -> tuple[float, float, float]:
    """Index bytes per manifest row, peak traced bytes per draw while drawing, stream bytes per draw."""
    index = sampler.index
    index_bytes = sum(a.nbytes for a in (index.weights, index.probabilities, index.counts, index.offsets,
                                         index.members, index.eligible))
    tracemalloc.start()
    stream = sampler.global_stream(999)  # an epoch not drawn before: a cold draw
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return index_bytes / index.num_rows, peak / sampler.num_samples, stream.nbytes / sampler.num_samples


FRESH = """
import sys, time
start = time.perf_counter()
from uoht_data import HybridSampler, load_manifest
manifest = load_manifest(sys.argv[1])
sampler = HybridSampler(manifest, num_samples=60_000)
elapsed = time.perf_counter() - start
print(elapsed, len(manifest), int(manifest.info["sources"]["lasot"]["frames"]), "torch" in sys.modules,
      "pandas" in sys.modules)
"""
FLOOR = """
import time
start = time.perf_counter()
import numpy, pyarrow, pyarrow.compute, pyarrow.parquet
print(time.perf_counter() - start)
"""


def fresh_process(manifest: Path) -> tuple[float, float, float, str]:
    """Median in-process seconds (import + load + index), median process wall, floor import, and a facts line."""
    inner, wall, floor = [], [], []
    facts = ""
    for _ in range(FRESH_RUNS):
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", FRESH, str(manifest)], capture_output=True, text=True,
                             check=True).stdout.split()
        wall.append(time.perf_counter() - start)
        inner.append(float(out[0]))
        facts = f"{int(out[1]):,} sequences, {int(out[2]):,} frames, torch imported: {out[3]}, pandas: {out[4]}"
        floor.append(float(subprocess.run([sys.executable, "-c", FLOOR], capture_output=True, text=True,
                                          check=True).stdout))
    return statistics.median(inner), statistics.median(wall), statistics.median(floor), facts


def main() -> None:
    WORK.mkdir(parents=True, exist_ok=True)
    path = lasot_manifest()
    lasot = load_manifest(path)
    print(f"LaSOT manifest: {path}")
    for label, manifest in (("LaSOT (1400 rows)", lasot), ("paper-scale (~1M rows)", paper_scale_manifest())):
        sampler = HybridSampler(manifest, DRAWS)
        rows, with_seeds = vectorised_rate(sampler)
        base = loop_rate(sampler)
        per_row, peak, per_draw = memory(sampler)
        print(f"\n{label}: {len(sampler.index.names)} group(s), {len(sampler.index.members):,} eligible rows")
        print(f"  vectorised draws:        {rows / 1e6:8.1f} M/s   ({rows / base:,.0f} x the loop; goal >= 5 M/s)")
        print(f"  draws + per-item seeds:  {with_seeds / 1e6:8.1f} M/s")
        print(f"  per-draw Python loop:    {base / 1e6:8.3f} M/s   (OSTrack-style random.choices + randint)")
        print(f"  memory: index {per_row:.1f} B/row; stream {per_draw:.0f} B/draw; "
              f"tracemalloc peak while drawing {peak:.1f} B/draw")
    items = iteration_rate(lasot)
    print(f"\niterating SampleItems (what a DataLoader pulls): {items / 1e6:.2f} M items/s")
    inner, wall, floor, facts = fresh_process(path)
    print(f"\nfresh process, import uoht_data + load LaSOT manifest + build index ({facts}):")
    print(f"  in-process {inner:.3f} s (goal <= 0.3 s), whole process {wall:.3f} s")
    print(f"  floor: importing numpy + pyarrow.parquet alone {floor:.3f} s -> uoht's own part "
          f"{inner - floor:.3f} s ({inner / floor:.2f} x the floor)")


if __name__ == "__main__":
    main()
