"""The paper's six-dataset mix at full size on one machine: build time, stages, peak memory and a fresh load.

Generates annotation files at the real datasets' sizes and layouts (no images; `verify_images = false`):
TrackingNet's 12 chunks (30,132 sequences, ~14M frames), GOT-10k train (9,335 sequences, ~1.4M frames, with
meta files), a COCO-2017-sized `instances_train2017.json` (118,287 images, 860,001 annotations with polygons),
RUOD (14,000 images, 74,903 boxes) and FishExtend (10,000 images, 30,000 boxes), plus the real LaSOT
annotations from ../shared (3.5M frames). Then, in one run:

1. `build_manifest` end to end with workers 1 (everything in this process) and 2 (the sources' shards read on a pool
   of 2 processes while this one plans), with the wall time of each stage per source as the build reports it:
   `plan` (list the sequences, decode the COCO-format JSONs), `read` (wait for the shards, assemble them), `frames`
   (duplicate checks, domains, the frames' Parquet write, on a writer thread with workers 2), `rest` (sequences,
   rejects, manifest.json, the swap), and the CPU seconds of this process;
2. the baseline: what OSTrack's loaders do for the same files (pycocotools `COCO()` for the two COCO-format JSONs
   in their `__init__`, the per-file pandas / csv readers of pytracking's LaSOT, GOT-10k and TrackingNet classes for
   every sequence once);
3. the COCO-size JSON alone: parse + index as uoht's COCO reader does (msgspec typed decoding), beside its
   standard-library path, orjson (when installed) and pycocotools `COCO()`;
4. peak memory of a build (a child process's max RSS, less that of a child that only imports uoht) against the
   size of the output tables in Arrow;
5. a fresh process: import, `load_manifest` and the `HybridSampler` index.

Run: python benchmarks/full_scale.py [--work /tmp/uoht-full-scale] [--scale 1.0]   (needs `.[bench]` for pandas)
"""

import argparse
import contextlib
import csv
import io
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _shared import lasot_archive, require

TRACKINGNET = (12, 30_132, 96, 835)  # chunks, sequences, frame-count range [lo, hi)
GOT10K = (9_335, 51, 250)
COCO = (118_287, 860_001, 80)  # images, annotations, categories
RUOD = (14_000, 74_903, 10)
FISHEXTEND = (10_000, 30_000, 1)


def _box_lines(rng: np.random.Generator, n: int, fmt: str) -> tuple[str, np.ndarray]:
    """One text of `n` box lines and the character offset where each line ends (a prefix is a shorter file)."""
    boxes = rng.uniform([0, 0, 10, 10], [600, 400, 200, 150], size=(n, 4))
    lines = [fmt.format(*box) for box in boxes.tolist()]
    ends = np.cumsum([len(line) + 1 for line in lines])
    return "\n".join(lines) + "\n", ends


def _write_prefixes(paths: list[Path], lengths: np.ndarray, text: str, ends: np.ndarray) -> None:
    for path, n in zip(paths, lengths.tolist(), strict=True):
        path.write_text(text[: ends[n - 1]])


def write_trackingnet(root: Path, rng: np.random.Generator, scale: float) -> int:
    chunks, count, lo, hi = TRACKINGNET
    count = int(count * scale)
    lengths = rng.integers(lo, hi, size=count)
    text, ends = _box_lines(rng, hi, "{:.2f},{:.2f},{:.2f},{:.2f}")
    paths = []
    for i in range(count):
        anno = root / f"TRAIN_{i % chunks}" / "anno"
        anno.mkdir(parents=True, exist_ok=True)
        paths.append(anno / f"seq_{i:06d}.txt")
    _write_prefixes(paths, lengths, text, ends)
    return int(lengths.sum())


def write_got10k(root: Path, rng: np.random.Generator, scale: float) -> int:
    count, lo, hi = GOT10K
    count = int(count * scale)
    lengths = rng.integers(lo, hi, size=count)
    text, ends = _box_lines(rng, hi, "{:.4f},{:.4f},{:.4f},{:.4f}")
    absence = "".join("1\n" if k % 37 == 36 else "0\n" for k in range(hi))
    cover = "".join(f"{8 if k % 37 != 36 else 0}\n" for k in range(hi))
    names = [f"GOT-10k_Train_{i + 1:06d}" for i in range(count)]
    train = root / "train"
    train.mkdir(parents=True, exist_ok=True)
    (train / "list.txt").write_text("\n".join(names) + "\n")
    for name, n in zip(names, lengths.tolist(), strict=True):
        folder = train / name
        folder.mkdir(exist_ok=True)
        (folder / "groundtruth.txt").write_text(text[: ends[n - 1]])
        (folder / "absence.label").write_text(absence[: 2 * n])
        (folder / "cover.label").write_text(cover[: 2 * n])
        (folder / "cut_by_image.label").write_text("0\n" * n)
        (folder / "meta_info.ini").write_text(f"[METAINFO]\nurl: x\nbegin_time: 0\nend_time: 1\nanno_fps: 10Hz\n"
                                              f"object_class: class{n % 500}\nmotion_class: walking\n"
                                              "major_class: animal\nroot_class: object\n")
    return int(lengths.sum())


def write_coco_json(path: Path, rng: np.random.Generator, sizes: tuple[int, int, int], polygon: int) -> int:
    """A COCO instances JSON of the given size, written as text (json.dumps of ~1M dicts would take a minute)."""
    images, annotations, categories = sizes
    path.parent.mkdir(parents=True, exist_ok=True)
    image_of = rng.integers(1, images + 1, size=annotations)
    boxes = np.round(rng.uniform([0, 0, 4, 4], [500, 400, 200, 150], size=(annotations, 4)), 2)
    cats = rng.integers(1, categories + 1, size=annotations)
    poly = ",".join(["12.5"] * polygon)
    with path.open("w") as f:
        f.write('{"info": {"description": "uoht full-scale benchmark"}, "licenses": [], "images": [')
        f.write(",".join(f'{{"id": {i}, "file_name": "{i:012d}.jpg", "width": 640, "height": 480}}'
                         for i in range(1, images + 1)))
        f.write('], "annotations": [')
        step = 100_000
        for start in range(0, annotations, step):
            rows = range(start, min(start + step, annotations))
            f.write(("," if start else "") + ",".join(
                f'{{"id": {k + 1}, "image_id": {image_of[k]}, "category_id": {cats[k]}, "iscrowd": 0, '
                f'"area": {boxes[k, 2] * boxes[k, 3]:.1f}, "bbox": [{boxes[k, 0]}, {boxes[k, 1]}, {boxes[k, 2]}, '
                f'{boxes[k, 3]}], "segmentation": [[{poly}]]}}' for k in rows))
        f.write('], "categories": [')
        f.write(",".join(f'{{"id": {c}, "name": "class{c}", "supercategory": "thing"}}'
                         for c in range(1, categories + 1)))
        f.write("]}")
    return annotations


def generate(work: Path, scale: float) -> dict[str, Path]:
    """All six datasets under `work` (reused when already there); returns the roots by source name."""
    from uoht_data.layouts import lasot_from_annotation_archive

    roots = {name: work / name for name in ("lasot", "got10k", "trackingnet", "coco", "ruod", "fishextend")}
    done = work / f".generated-{scale}"
    if done.exists():
        return roots
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    lasot_from_annotation_archive(lasot_archive(), roots["lasot"])
    frames = write_trackingnet(roots["trackingnet"], rng, scale) + write_got10k(roots["got10k"], rng, scale)
    coco = tuple(int(v * scale) if k < 2 else v for k, v in enumerate(COCO))
    write_coco_json(roots["coco"] / "annotations" / "instances_train2017.json", rng, coco, polygon=24)
    ruod = tuple(int(v * scale) if k < 2 else v for k, v in enumerate(RUOD))
    write_coco_json(roots["ruod"] / "RUOD_ANN" / "instances_train.json", rng, ruod, polygon=0)
    fish = tuple(int(v * scale) if k < 2 else v for k, v in enumerate(FISHEXTEND))
    write_coco_json(roots["fishextend"] / "annotations" / "train.json", rng, fish, polygon=0)
    done.write_text("")
    print(f"generated TrackingNet + GOT-10k ({frames:,} frames), COCO, RUOD, FishExtend and LaSOT in "
          f"{time.perf_counter() - started:.0f} s under {work}")
    return roots


def spec_for(roots: dict[str, Path], work: Path):  # noqa: ANN201 - a uoht Spec
    from uoht_data.spec import parse_spec

    splits = {"lasot": "all", "got10k": "train", "trackingnet": "all", "coco": "train2017", "ruod": "train",
              "fishextend": "train"}
    sources = [{"kind": name, "root": str(root), "split": splits[name], "verify_images": False}
               for name, root in roots.items()]
    for source in sources:
        if source["kind"] in ("ruod", "fishextend"):
            source["domain"] = "underwater"
    return parse_spec({"name": "full-scale", "sources": sources}, work / "full-scale.toml")


def timed_build(spec, out: Path, workers: int) -> tuple[float, float, dict[str, dict[str, float]]]:  # noqa: ANN001
    """(wall seconds, this process's CPU seconds, {stage: {source: wall seconds}}) of one build.

    Stages, as the build reports them (`on_step`): `plan` (on the driver: list the sequences, decode COCO-format
    JSONs), `read` (wait for the source's shards and assemble them), `frames` (duplicate checks, domains, and the
    frames written, or handed to the writer thread with workers > 1), then `rest` (sequences, rejects, manifest.json,
    the swap). With workers > 1 the shards of all sources are read on the pool while the driver plans, so a
    source's `read` is the wait that is left.
    """
    from uoht_data.manifest.build import build_manifest

    marks: list[tuple[str, float]] = []
    start, cpu = time.perf_counter(), time.process_time()
    result = build_manifest(spec, out, workers=workers, on_step=lambda step: marks.append((step, time.perf_counter())))
    end, cpu = time.perf_counter(), time.process_time() - cpu
    assert result.out == out.resolve()
    names = {"planned": "plan", "scanned": "read", "frames": "frames"}
    stages: dict[str, dict[str, float]] = {name: {} for name in names.values()}
    stages["rest"] = {}
    previous = start
    for step, t in marks:
        kind, _, source = step.partition(" ")
        if kind in names:
            stages[names[kind]][source] = t - previous
            previous = t
    stages["rest"]["all"] = end - max(t for step, t in marks if step.startswith("frames "))
    return end - start, cpu, stages


def show_stages(stages: dict[str, dict[str, float]]) -> str:
    return "; ".join(f"{stage} " + ", ".join(f"{k} {v:.2f}" for k, v in times.items())
                     for stage, times in stages.items())


def baseline(roots: dict[str, Path]) -> dict[str, float]:
    """OSTrack / pytracking's loaders over the same files: COCO() per JSON, per-sequence readers for the videos."""
    import pandas
    from pycocotools.coco import COCO as PyCOCO  # noqa: N811

    def read_csv(path: Path) -> np.ndarray:
        return pandas.read_csv(path, delimiter=",", header=None, dtype=np.float32, na_filter=False,
                               low_memory=False).values

    times = {}
    start = time.perf_counter()
    for seq in sorted(p for c in roots["lasot"].iterdir() for p in c.iterdir()):
        read_csv(seq / "groundtruth.txt")
        for flag in ("full_occlusion.txt", "out_of_view.txt"):
            with open(seq / flag, newline="") as f:
                [int(v) for v in list(csv.reader(f))[0]]
    times["lasot"] = time.perf_counter() - start
    start = time.perf_counter()
    train = roots["got10k"] / "train"
    for name in (train / "list.txt").read_text().split():
        read_csv(train / name / "groundtruth.txt")
        for label in ("absence.label", "cover.label"):
            with open(train / name / label, newline="") as f:
                [int(v[0]) for v in csv.reader(f)]
        (train / name / "meta_info.ini").read_text().splitlines()
    times["got10k"] = time.perf_counter() - start
    start = time.perf_counter()
    for anno in sorted(roots["trackingnet"].glob("TRAIN_*/anno/*.txt")):
        read_csv(anno)
    times["trackingnet"] = time.perf_counter() - start
    for name, file in (("coco", "annotations/instances_train2017.json"), ("ruod", "RUOD_ANN/instances_train.json"),
                       ("fishextend", "annotations/train.json")):
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # COCO() prints its progress
            PyCOCO(str(roots[name] / file))
        times[name] = time.perf_counter() - start
    return times


def coco_json_alone(path: Path) -> dict[str, float]:
    """Seconds to parse + index the COCO-size JSON: uoht's reader (msgspec typed decoding, what the build uses), the
    same reader's standard-library path (`json.loads` + columns, the fallback for files with bad entries), orjson's
    untyped `loads` + the same columns, and pycocotools `COCO()` (the reference)."""
    from pycocotools.coco import COCO as PyCOCO  # noqa: N811

    from uoht_data.sources import coco

    def index(data: dict, columns) -> None:  # noqa: ANN001
        rejects: list = []
        if columns is None:
            coco._annotation_columns(data["annotations"], path, rejects)
        coco._index(data, path, rejects)

    times = {}
    start = time.perf_counter()
    index(*coco.read_instances(path))
    times["uoht (msgspec typed)"] = time.perf_counter() - start
    start = time.perf_counter()
    index(coco.load_instances(path), None)
    times["stdlib json"] = time.perf_counter() - start
    try:
        import orjson
    except ImportError:
        pass
    else:
        start = time.perf_counter()
        index(orjson.loads(path.read_bytes()), None)
        times["orjson untyped"] = time.perf_counter() - start
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        PyCOCO(str(path))
    times["pycocotools COCO()"] = time.perf_counter() - start
    return times


def warm_cache(roots: dict[str, Path]) -> int:
    """Read every generated file once, so that the first timed build does not pay for a cold page cache that the
    baseline (run later) would not; returns the bytes read."""
    total = 0
    for root in roots.values():
        for path in root.rglob("*"):
            if path.is_file():
                with open(path, "rb") as f:
                    total += len(f.read())
    return total


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


# VmHWM, not ru_maxrss: Linux carries ru_maxrss over fork + exec from the parent, VmHWM starts afresh with exec.
CHILD_BUILD = """
import sys
sys.path.insert(0, sys.argv[3])
from full_scale import spec_for
from pathlib import Path
import json
roots = {k: Path(v) for k, v in json.loads(sys.argv[1]).items()}
if sys.argv[2] != "-":
    from uoht_data.manifest.build import build_manifest
    build_manifest(spec_for(roots, Path(sys.argv[2]).parent), Path(sys.argv[2]))
else:
    import uoht_data.manifest.build, uoht_data.sources.coco  # the imports alone: the memory floor
print(next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:")) * 1024)
"""

FRESH = """
import sys, time
start = time.perf_counter()
from uoht_data import HybridSampler, load_manifest
manifest = load_manifest(sys.argv[1])
sampler = HybridSampler(manifest, num_samples=60_000)
print(time.perf_counter() - start, len(manifest))
"""


def peak_memory(roots: dict[str, Path], out: Path) -> tuple[int, int]:
    """(max RSS of a build, of a process that only imports uoht) in bytes, each in a fresh child."""
    here = str(Path(__file__).resolve().parent)
    args = [json.dumps({k: str(v) for k, v in roots.items()}), str(out), here]
    build = int(subprocess.run([sys.executable, "-c", CHILD_BUILD, *args], capture_output=True, text=True,
                               check=True).stdout.split()[-1])
    floor = int(subprocess.run([sys.executable, "-c", CHILD_BUILD, args[0], "-", here], capture_output=True,
                               text=True, check=True).stdout.split()[-1])
    return build, floor


def main() -> None:
    require("pandas")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-full-scale"))
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the real sizes (LaSOT stays whole)")
    args = parser.parse_args()
    from uoht_data.manifest.load import load_manifest

    roots = generate(args.work / f"data-{args.scale}", args.scale)
    print(f"page cache warmed: {warm_cache(roots) / 2**20:.0f} MiB of annotation files read once")
    spec = spec_for(roots, args.work)
    out = args.work / "manifest"
    totals = {}
    for workers in (1, 2):
        totals[workers], cpu, stages = timed_build(spec, out, workers)
        print(f"uoht build, --workers {workers}: {totals[workers]:.2f} s wall, {cpu:.2f} s CPU in this process "
              f"({show_stages(stages)})")
    manifest = load_manifest(out)
    frames = int(sum(s["frames"] for s in manifest.info["sources"].values()))
    arrow = manifest.sequences.nbytes + manifest.frames.nbytes
    print(f"manifest: {len(manifest):,} sequences, {frames:,} frames; tables in Arrow {arrow / 2**20:.0f} MiB")

    base = baseline(roots)
    total_base = sum(base.values())
    best = min(totals.values())
    print("OSTrack's loaders on the same files: " + ", ".join(f"{k} {v:.2f} s" for k, v in base.items())
          + f"; total {total_base:.2f} s")
    ratio = total_base / best
    print(f"GOAL whole build >= 5x faster than OSTrack's loaders: {ratio:.2f}x (best of workers 1/2, "
          f"{best:.2f} s vs {total_base:.2f} s) -> {verdict(ratio >= 5)}")

    times = coco_json_alone(roots["coco"] / "annotations" / "instances_train2017.json")
    ours = times["uoht (msgspec typed)"]
    print("COCO-size JSON parse + index: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()))
    print(f"GOAL COCO-size JSON parse + index <= 2 s: {ours:.2f} s -> {verdict(ours <= 2)}")

    build_rss, floor_rss = peak_memory(roots, args.work / "manifest-memory")
    above = (build_rss - floor_rss) / arrow
    print(f"GOAL peak memory <= 2x the tables' Arrow size ({arrow / 2**20:.0f} MiB): {build_rss / 2**20:.0f} MiB RSS, "
          f"{(build_rss - floor_rss) / 2**20:.0f} MiB above the {floor_rss / 2**20:.0f} MiB of the imports = "
          f"{above:.2f}x -> {verdict(above <= 2)}")

    fresh = [float(subprocess.run([sys.executable, "-c", FRESH, str(out)], capture_output=True, text=True,
                                  check=True).stdout.split()[0]) for _ in range(3)]
    print(f"GOAL fresh process import + load_manifest + HybridSampler index <= 1 s: {min(fresh):.2f} s (best of 3) "
          f"-> {verdict(min(fresh) <= 1)}")
    print(f"(this machine: {len(__import__('os').sched_getaffinity(0))} cores; "
          f"max RSS of this process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:.0f} MiB)")


if __name__ == "__main__":
    main()
