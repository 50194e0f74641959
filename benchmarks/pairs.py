"""Pair synthesis throughput on one CPU core: `PairDataset` against a decode-only floor and an OSTrack-style pipeline.

Run: `python benchmarks/pairs.py [--pairs 120] [--repeats 5]` (the script pins itself to one core and sets torch and
OpenCV to one thread). It writes its own data to a temporary folder: a LaSOT-layout video source of 1280x720
frames (OSTrack pairing), a COCO-layout set (OSTrack pairing: the image repeated) and a RUOD-layout set (UOHT
pairing) of 640x480 images, all JPEG quality 90, textured like photographs (smooth structure plus sensor noise),
targets with sqrt(w h) log-uniform in 40..240 px. Every method makes the same pairs (same rows, frames, boxes):
- floor: `cv2.imread` of just the frames a pair needs (two for a video pair, one for a detection image);
- OSTrack-style: OSTrack's data path re-implemented from its description: each frame decoded separately (a COCO
  image twice) and converted BGR->RGB, joint grayscale (p 0.05) and horizontal flip (p 0.5) of the full-resolution
  frames, jittered crop by slicing + border padding + resize with its padding mask, then per crop: tensor
  conversion with brightness jitter, a flip with p 0.5 and ImageNet normalisation;
- whole exact / whole ostrack: today's baseline, measured in the same run: `PairDataset` from the frame files with
  every frame decoded whole (`images.decode_image`, region decode switched off) and float32 output, in each crop
  convention ("exact" with its reduced JPEG decode, "ostrack" at full resolution as OSTrack decodes);
- files X: `PairDataset` from the frame files with region decode (`jpeg_region.decode_region`), float32 output;
- store X: the same from a frame store (`store.pack.pack_store` of the benchmark's manifest, bytes copied), float32;
- trainer X: what `uoht train` gets from the recommended store: the manifest packed again with restart markers
  (`pack_store(restarts=True)`, `uoht pack --restarts`: lossless copies, the same pixels), region decode (from the
  restart intervals) and `PairConfig(output="uint8")` crops.
Goals (issue 23, mix): trainer exact >= 2x whole exact and floor / trainer exact >= 1.5; trainer ostrack >= 1.5x
whole ostrack with pixels identical. Every variant's pixels are checked against the baseline's on the benchmark's
pairs (uint8 samples normalised by `DeviceNormalise`, as on the device): "ostrack" crops identical, "exact" crops'
mean absolute difference per channel (grey levels, goal <= 1), boxes, masks and heat maps identical; and the store's
"ostrack" pairs against the files' (identical).
Each kind's pairs are timed best of `--repeats` passes, the passes going round the methods in turn; the mix's time
is the sum of its kinds' best times.
Times are the process's CPU time (`--clock cpu`, the default: other processes on a shared machine do not count)
or wall time (`--clock wall`).

`--decoders` compares the JPEG decoders on the frames and regions the benchmark's pairs decode (ms per decode, and
whether the pixels are OpenCV's): OpenCV whole (today), simplejpeg whole (when installed), TurboJPEG whole, a
lossless MCU-aligned crop (TurboJPEG's transform, one iMCU of margin) then a scaled decode, and TurboJPEG's
cropping region (`decode_region`).

`--profile KIND` (video, coco or ruod) profiles "trainer exact" on that kind's pairs instead (`cProfile`, the 30
functions of most time of their own, after a pass that warms the caches): where a pair's time goes outside the decode.

`--multi` measures multi-frame samples instead: `PairDataset` ("exact") with 2 templates and 3 search frames
(causal) against 1 + 1, on the same rows and seeds, and states the cost of each crop beyond the first two (five
crops against two). Frames shared by a sample's crops are decoded once (a detection image once for all five).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from uoht_data.images import REDUCED_FLAGS, read_image_bytes  # noqa: E402
from uoht_data.jpeg_region import DecodedRegion, decode_region, decoder_name, scaled_box, turbojpeg  # noqa: E402
from uoht_data.layouts import write_coco_dataset, write_lasot_sequence  # noqa: E402
from uoht_data.manifest.build import build_manifest  # noqa: E402
from uoht_data.manifest.load import Manifest, load_manifest  # noqa: E402
from uoht_data.pairs.config import PairConfig  # noqa: E402
from uoht_data.pairs.dataset import PairDataset  # noqa: E402
from uoht_data.pairs.normalise import DeviceNormalise  # noqa: E402
from uoht_data.spec import parse_spec  # noqa: E402
from uoht_data.store.pack import pack_store  # noqa: E402
from uoht_data.store.read import FrameStore  # noqa: E402

VIDEO_SHAPE = (720, 1280)
IMAGE_SHAPE = (480, 640)
FRAMES = 40  # per video sequence
SEQUENCES = 3
IMAGES = 60  # per detection source


@dataclass(frozen=True)
class Pair:
    """One pair all methods make: its kind, frame paths and boxes (x, y, w, h) in the template and search frame."""

    kind: str
    template_path: str
    search_path: str
    template_box: np.ndarray
    search_box: np.ndarray
    row: int
    seed: int


def _photo(rng: np.random.Generator, shape: tuple[int, int], box: np.ndarray) -> np.ndarray:
    """A textured BGR frame: smooth colour structure, a brighter target, and sensor noise (std 4)."""
    height, width = shape
    coarse = rng.uniform(30, 200, (height // 40 + 2, width // 40 + 2, 3)).astype(np.float32)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    x, y, w, h = (int(v) for v in box)
    image[max(y, 0) : y + h, max(x, 0) : x + w] += 50
    image += rng.normal(0, 4, image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def _target_box(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    side = math.exp(rng.uniform(math.log(40), math.log(240)))
    aspect = math.exp(rng.uniform(-0.5, 0.5))
    w, h = min(side * aspect, shape[1] - 2), min(side / aspect, shape[0] - 2)
    return np.array([rng.uniform(0, shape[1] - w), rng.uniform(0, shape[0] - h), w, h])


def write_data(root: Path, seed: int = 0) -> Manifest:
    """The three sources and their manifest under `root`."""
    rng = np.random.default_rng(seed)
    for k in range(SEQUENCES):
        start = _target_box(rng, VIDEO_SHAPE)
        drift = rng.normal(0, 3, (FRAMES, 2)).cumsum(axis=0)
        boxes = np.array([[np.clip(start[0] + dx, 0, VIDEO_SHAPE[1] - start[2]),
                           np.clip(start[1] + dy, 0, VIDEO_SHAPE[0] - start[3]), start[2], start[3]]
                          for dx, dy in drift]).round()
        write_lasot_sequence(root / "lasot", f"car-{k + 1}", boxes,
                             images=[_photo(rng, VIDEO_SHAPE, b) for b in boxes])
    for kind, annotations, folder in (("coco", "annotations/instances_train2017.json", "train2017"),
                                      ("ruod", "RUOD_ANN/instances_train.json", "RUOD_pic/train")):
        boxes = [_target_box(rng, IMAGE_SHAPE).round() for _ in range(IMAGES)]
        images = {f"{i:06d}.jpg": _photo(rng, IMAGE_SHAPE, b) for i, b in enumerate(boxes)}
        anns = [{"file_name": f"{i:06d}.jpg", "bbox": b.tolist(), "category_id": 1} for i, b in enumerate(boxes)]
        write_coco_dataset(root / kind, annotations, folder, images, anns, [{"id": 1, "name": "fish"}],
                           extra={"type": "instances"} if kind == "ruod" else None)
    sources = [{"kind": "lasot", "name": "video", "root": str(root / "lasot"), "split": "all"},
               {"kind": "coco", "name": "coco", "root": str(root / "coco")},
               {"kind": "ruod", "name": "ruod", "root": str(root / "ruod")}]
    build_manifest(parse_spec({"name": "bench", "seed": 0, "sources": sources}, root / "spec.toml"), root / "m")
    return load_manifest(root / "m")


def plan_pairs(manifest: Manifest, dataset: PairDataset, per_kind: int, seed: int = 0) -> dict[str, list[Pair]]:
    """`per_kind` pairs per source, with the frames `PairDataset` chooses for them (so every method does the same)."""
    rng = np.random.default_rng(seed)
    sources = manifest.column("source")
    plans: dict[str, list[Pair]] = {}
    for kind in ("video", "coco", "ruod"):
        rows = np.flatnonzero(sources == kind)
        plans[kind] = []
        for row in rng.choice(rows, per_kind):
            item_seed = int(rng.integers(2**63))
            meta = dataset.sample(int(row), item_seed)["meta"]
            t, s = meta["template_frame"], meta["search_frame"]
            boxes = manifest.boxes(int(row))
            plans[kind].append(Pair(kind, str(manifest.frame_path(int(row), t)), str(manifest.frame_path(int(row), s)),
                                    boxes[t].astype(np.float64), boxes[s].astype(np.float64), int(row), item_seed))
    return plans


def floor_pair(pair: Pair, rng: np.random.Generator) -> None:
    """Decode only: the frames a pair needs, each once."""
    cv2.imread(pair.template_path)
    if pair.kind == "video":
        cv2.imread(pair.search_path)


MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


def _ostrack_crop(image: np.ndarray, box: np.ndarray, factor: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Square crop by slicing, zero border padding, resize; padding mask resized alongside (OSTrack-style)."""
    x, y, w, h = box
    side = math.ceil(math.sqrt(w * h) * factor)
    x1 = round(x + 0.5 * w - 0.5 * side)
    y1 = round(y + 0.5 * h - 0.5 * side)
    x2, y2 = x1 + side, y1 + side
    pad_l, pad_t = max(0, -x1), max(0, -y1)
    pad_r, pad_b = max(x2 - image.shape[1], 0), max(y2 - image.shape[0], 0)
    crop = image[y1 + pad_t : y2 - pad_b, x1 + pad_l : x2 - pad_r]
    crop = cv2.copyMakeBorder(crop, pad_t, pad_b, pad_l, pad_r, cv2.BORDER_CONSTANT)
    mask = np.ones(crop.shape[:2], np.float32)
    mask[pad_t : mask.shape[0] - pad_b, pad_l : mask.shape[1] - pad_r] = 0
    return cv2.resize(crop, (size, size)), cv2.resize(mask, (size, size)).astype(bool)


def _ostrack_tensor(crop: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    brightness = rng.uniform(0.8, 1.2)
    tensor = torch.from_numpy(crop).permute(2, 0, 1).float().mul(brightness / 255.0).clamp(0.0, 1.0)
    if rng.random() < 0.5:
        tensor = tensor.flip(2)
    return (tensor - MEAN) / STD


def ostrack_pair(pair: Pair, rng: np.random.Generator, config: PairConfig = PairConfig()) -> None:  # noqa: B008
    """OSTrack's data path: full-frame decode (each frame, a COCO image twice), full-frame grayscale and flip."""
    frames = [cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB) for path in (pair.template_path, pair.search_path)]
    boxes = [pair.template_box.copy(), pair.search_box.copy()]
    if rng.random() < 0.05:
        frames = [np.repeat(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2) for f in frames]
    if rng.random() < 0.5:
        frames = [np.fliplr(f).copy() for f in frames]
        for f, b in zip(frames, boxes, strict=True):
            b[0] = f.shape[1] - b[0] - b[2]
    template, _ = _ostrack_crop(frames[0], boxes[0], config.template_factor, config.template_size)
    w, h = boxes[1][2:] * np.exp(rng.standard_normal(2) * config.search_scale_jitter)
    centre = boxes[1][:2] + 0.5 * boxes[1][2:] + (rng.random(2) - 0.5) * config.search_center_jitter * math.sqrt(w * h)
    jittered = np.array([centre[0] - 0.5 * w, centre[1] - 0.5 * h, w, h])
    search, _ = _ostrack_crop(frames[1], jittered, config.search_factor, config.search_size)
    _ostrack_tensor(template, rng)
    _ostrack_tensor(search, rng)


BytesSource = Callable[[int, int], np.ndarray]  # (row, frame) -> the frame's encoded bytes


def file_bytes(manifest: Manifest) -> BytesSource:
    """Frame bytes read from the frame's file, as `PairDataset` reads them."""
    return lambda row, frame: read_image_bytes(manifest.frame_path(row, frame))


class WholeFrames(PairDataset):
    """Today's baseline: `PairDataset` with every frame decoded whole (`images.decode_image`), no region decode."""

    def _decode(self, row: int, frame: int, reduce: int, region: tuple[int, int, int, int] | None,
                path: Path) -> DecodedRegion:
        return super()._decode(row, frame, reduce, None, path)


class RegionFrom(PairDataset):
    """`PairDataset` with region decode of the bytes that `source` gives; `regions` records each decode's
    (row, frame, region, reduce) (for `--decoders`)."""

    def __init__(self, manifest: Manifest, config: PairConfig, source: BytesSource, regions: list) -> None:
        super().__init__(manifest, config)
        self.source, self.regions = source, regions

    def _decode(self, row: int, frame: int, reduce: int, region: tuple[int, int, int, int] | None,
                path: Path) -> DecodedRegion:
        if region is None:
            return super()._decode(row, frame, reduce, None, path)
        self.regions.append((row, frame, region, reduce))
        return decode_region(self.source(row, frame), path, region, reduce, self._stored_size(row))


def uoht_runner(dataset: PairDataset) -> Callable[[Pair, np.random.Generator], None]:
    def run(pair: Pair, rng: np.random.Generator) -> None:
        dataset.sample(pair.row, pair.seed)

    return run


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def best_time(method: Callable[[Pair, np.random.Generator], None], pairs: list[Pair], repeats: int,
              clock: Callable[[], float] = time.process_time) -> float:
    """Seconds for all of `pairs`, best of `repeats` passes (all data already in the page cache)."""
    return best_times({"method": method}, pairs, repeats, clock)["method"]


def best_times(methods: dict[str, Callable[[Pair, np.random.Generator], None]], pairs: list[Pair], repeats: int,
               clock: Callable[[], float] = time.process_time) -> dict[str, float]:
    """Seconds for all of `pairs` per method, best of `repeats` passes; the passes go round the methods in turn, so
    a change of the machine's load during the run falls on every method alike, not on the ones timed then."""
    best = dict.fromkeys(methods, math.inf)
    for r in range(repeats):
        for name, method in methods.items():
            rng = np.random.default_rng(r)
            start = clock()
            for pair in pairs:
                method(pair, rng)
            best[name] = min(best[name], clock() - start)
    return best


def rate(method: Callable[[Pair, np.random.Generator], None], pairs: list[Pair], repeats: int,
         clock: Callable[[], float] = time.process_time) -> float:
    """Pairs per second, best of `repeats` passes."""
    return len(pairs) / best_time(method, pairs, repeats, clock)


@dataclass(frozen=True)
class Agreement:
    """Pixels of one dataset's samples against another's over the same pairs."""

    identical: bool  # every crop equal, bit for bit (float32 after normalisation)
    mad: np.ndarray  # mean absolute difference per channel, grey levels
    labels: bool  # every box, mask and heat map equal


def agreement(reference: PairDataset, candidate: PairDataset, pairs: list[Pair]) -> Agreement:
    """`candidate`'s samples against `reference`'s; uint8 samples are normalised by `DeviceNormalise` first (on the
    CPU here), as a trainer does on its device."""
    normalise = DeviceNormalise(reference.config.mean, reference.config.std)
    std255 = torch.tensor(reference.config.std).view(3, 1, 1) * 255
    identical, labels, total, count = True, True, np.zeros(3), 0
    for pair in pairs:
        a, b = (normalise(d.sample(pair.row, pair.seed)) for d in (reference, candidate))
        for key in ("template", "search"):
            identical &= bool(torch.equal(a[key], b[key]))
            total += ((a[key] - b[key]).abs() * std255).mean(dim=(1, 2)).numpy()
            count += 1
        labels &= all(torch.equal(a[k], b[k]) for k in ("template_box", "search_box", "template_mask",
                                                         "search_mask", "heatmap"))
    return Agreement(identical, total / count, labels)


def load_average() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=120, help="pairs per kind")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu")
    parser.add_argument("--multi", action="store_true", help="k = 2, m = 3 samples against k = m = 1")
    parser.add_argument("--decoders", action="store_true", help="the JPEG decoders on the pairs' regions")
    parser.add_argument("--profile", choices=("video", "coco", "ruod"), help="profile trainer exact on one kind")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory(prefix="uoht-bench-pairs-") as tmp:
        manifest = write_data(Path(tmp))
        plans = plan_pairs(manifest, PairDataset(manifest, PairConfig(crop_convention="exact")), args.pairs)
        mix = [p for ps in plans.values() for p in ps]
        if args.multi:
            multi_frame_table(manifest, plans, args.pairs, args.repeats)
            return
        if args.decoders:
            decoder_table(manifest, mix, args.repeats)
            return
        store = FrameStore.open(pack_store(manifest.root, Path(tmp) / "store").out, manifest)
        relaid = FrameStore.open(pack_store(manifest.root, Path(tmp) / "relaid", restarts=True).out, manifest)
        if args.profile:
            trainer = PairDataset(manifest, PairConfig(crop_convention="exact", output="uint8"), store=relaid)
            profile(uoht_runner(trainer), plans[args.profile], args.repeats)
            return
        clock = CLOCKS[args.clock]
        conventions = ("exact", "ostrack")
        datasets: dict[str, PairDataset] = {}
        for name in conventions:
            config = PairConfig(crop_convention=name)
            datasets |= {f"whole {name}": WholeFrames(manifest, config), f"files {name}": PairDataset(manifest, config),
                         f"store {name}": PairDataset(manifest, config, store=store),
                         f"trainer {name}": PairDataset(manifest, replace(config, output="uint8"), store=relaid)}
        methods: dict[str, Callable[[Pair, np.random.Generator], None]] = {
            "floor": floor_pair, "ostrack-style": ostrack_pair, **{n: uoht_runner(d) for n, d in datasets.items()}}
        measured = [n for n in datasets if not n.startswith("whole")]
        print(f"pairs/s on one core ({args.pairs} pairs per kind, best of {args.repeats}, {args.clock} time; video "
              f"1280x720, images 640x480, JPEG q90); region decoder: {decoder_name()}; {load_average()}")
        print("floor/x: decoding a pair's frames whole (the floor) against making the pair, in time (> 1: the pair "
              "costs less than its decode); x/whole: pairs/s against today's baseline (whole, same convention)")
        ratios = [f"floor/{n}" for n in measured] + [f"{n}/whole" for n in measured]
        print(f"{'kind':<8}" + "".join(f"{n:>16}" for n in methods) + "".join(f"{r:>22}" for r in ratios))
        times = {kind: best_times(methods, pairs, args.repeats, clock) for kind, pairs in plans.items()}
        times["mix"] = {n: sum(times[kind][n] for kind in plans) for n in methods}
        for kind, seconds in times.items():  # the mix last: `rates` stays the mix's
            rates = {n: len(mix if kind == "mix" else plans[kind]) / t for n, t in seconds.items()}
            row = [rates[n] / rates["floor"] for n in measured]
            row += [rates[n] / rates[f"whole {n.split()[-1]}"] for n in measured]
            print(f"{kind:<8}" + "".join(f"{rates[n]:>16.1f}" for n in methods) + "".join(f"{v:>22.2f}" for v in row))
        print(f"pixels against the baseline on the {len(mix)} pairs of the mix:")
        checks = {n: agreement(datasets[f"whole {n.split()[-1]}"], datasets[n], mix) for n in measured}
        for name, check in checks.items():
            print(f"  {name}: crops identical: {check.identical}, mean abs. difference per channel "
                  f"{', '.join(f'{v:.2g}' for v in check.mad)} grey levels; boxes, masks, heat maps identical: "
                  f"{check.labels}; redraws: {dict(datasets[name].stats) or 'none'}")
        same = agreement(datasets["files ostrack"], datasets["store ostrack"], mix)
        print(f"  store ostrack against files ostrack: crops identical: {same.identical}, boxes, masks, heat maps "
              f"identical: {same.labels}")
        exact, ostrack = checks["trainer exact"], checks["trainer ostrack"]
        speedup = rates["trainer exact"] / rates["whole exact"]
        floor = rates["trainer exact"] / rates["floor"]
        met = speedup >= 2 and floor >= 1.5 and exact.mad.max() <= 1 and exact.labels
        print(f"goal (mix, trainer exact): {'met' if met else 'NOT met'}: {speedup:.2f}x whole (goal 2), floor / "
              f"pair {floor:.2f} (goal 1.5), mean abs. difference <= {exact.mad.max():.2g} grey levels (goal 1)")
        speedup = rates["trainer ostrack"] / rates["whole ostrack"]
        met = speedup >= 1.5 and ostrack.identical and ostrack.labels and same.identical and same.labels
        print(f"goal (mix, trainer ostrack): {'met' if met else 'NOT met'}: {speedup:.2f}x whole (goal 1.5), pixels "
              f"identical to the baseline's: {ostrack.identical and ostrack.labels}, store's to the files': "
              f"{same.identical and same.labels}")
        print(f"after the run: {load_average()}")


def profile(method: Callable[[Pair, np.random.Generator], None], pairs: list[Pair], repeats: int) -> None:
    """`cProfile` of `repeats` passes of `method` over `pairs` (after one unprofiled pass), by time of its own."""
    import cProfile  # noqa: PLC0415 - only this option profiles
    import pstats  # noqa: PLC0415

    rng = np.random.default_rng(0)
    for pair in pairs:
        method(pair, rng)
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(repeats):
        for pair in pairs:
            method(pair, rng)
    profiler.disable()
    pstats.Stats(profiler).sort_stats("tottime").print_stats(30)


def decoder_table(manifest: Manifest, pairs: list[Pair], repeats: int) -> None:
    """ms per decode of each candidate on the (frame, region, reduce) decodes the pairs make ("exact" and
    "ostrack"), per frame size, and whether its pixels are OpenCV's whole decode, sliced."""
    library = turbojpeg()
    decodes: dict[str, list[tuple[int, int, tuple[int, int, int, int], int]]] = {"exact": [], "ostrack": []}
    for name, made in decodes.items():
        recorder = RegionFrom(manifest, PairConfig(crop_convention=name), file_bytes(manifest), made)
        for pair in pairs:
            recorder.sample(pair.row, pair.seed)
    files = {(row, frame): read_image_bytes(manifest.frame_path(row, frame))
             for made in decodes.values() for row, frame, _, _ in made}

    def opencv(data: np.ndarray, box: tuple[int, int, int, int], reduce: int) -> np.ndarray:
        x0, y0, x1, y1 = box
        return cv2.imdecode(data, REDUCED_FLAGS[reduce])[y0:y1, x0:x1]

    candidates: dict[str, Callable[[np.ndarray, tuple[int, int, int, int], int], np.ndarray | None]] = {
        "opencv whole": opencv}
    try:
        import simplejpeg  # noqa: PLC0415 - a candidate measured where it is installed, no dependency

        def simple(data: np.ndarray, box: tuple[int, int, int, int], reduce: int) -> np.ndarray:
            height, width, _, _ = simplejpeg.decode_jpeg_header(data.tobytes())
            image = simplejpeg.decode_jpeg(data.tobytes(), "BGR", min_width=-(-width // reduce),
                                           min_height=-(-height // reduce))
            return image[box[1] : box[3], box[0] : box[2]]

        candidates["simplejpeg whole"] = simple
    except ImportError:
        print("simplejpeg is not installed: its row is left out (pip install simplejpeg)")
    if library is not None:
        def whole(data: np.ndarray, box: tuple[int, int, int, int], reduce: int) -> np.ndarray | None:
            image = library.decode(data, reduce, (0, 0, 1 << 30, 1 << 30))
            return None if image is None else image[box[1] : box[3], box[0] : box[2]]

        candidates["turbojpeg whole"] = whole
        candidates["lossless crop"] = lossless_crop_then_decode(library)
        candidates["turbojpeg region"] = lambda data, box, reduce: library.decode(data, reduce, box)
        # decode_region as PairDataset calls it (header checks included); then on a lossless copy of each frame
        # with restart markers (`jpeg_relayout.with_restarts`, as a store could hold it): the intervals alone
        candidates["decode_region"] = lambda data, box, reduce: decode_region(
            data, "frame.jpg", tuple(v * reduce for v in box), reduce).image
        from uoht_data.jpeg_relayout import with_restarts  # noqa: PLC0415 - this table's only user

        relaid = {id(data): np.frombuffer(with_restarts(data) or b"", np.uint8) for data in files.values()}
        print(f"restart copies: {sum(len(c) for c in relaid.values()) / sum(len(d) for d in files.values()):.3f}x "
              f"the files' bytes, {sum(not len(c) for c in relaid.values())} frames not copied")
        candidates["restart intervals"] = lambda data, box, reduce: decode_region(
            relaid[id(data)], "frame.jpg", tuple(v * reduce for v in box), reduce).image
    else:
        print("no TurboJPEG 3 library: its rows are left out (pip install turbojpeg)")
    print(f"ms per decode on one core (best of {repeats}, cpu time; the regions and reductions the pairs decode; "
          f"* = pixels not OpenCV's); {load_average()}")
    print(f"{'decodes of':<22}{'count':>6}" + "".join(f"{name:>18}" for name in candidates))
    by_size: dict[str, list] = {}
    for convention, made in decodes.items():
        for row, frame, region, reduce in made:
            size = (int(manifest.column("width")[row]), int(manifest.column("height")[row]))
            by_size.setdefault(f"{convention} {size[0]}x{size[1]}", []).append(
                (files[(row, frame)], scaled_box(region, size, reduce), reduce))
    for size, jobs in by_size.items():
        times, same = {}, {}
        for name, decode in candidates.items():
            best = math.inf
            for _ in range(repeats):
                start = time.process_time()
                for data, box, reduce in jobs:
                    decode(data, box, reduce)
                best = min(best, time.process_time() - start)
            times[name] = 1000 * best / len(jobs)
            same[name] = all(np.array_equal(decode(d, b, r), opencv(d, b, r)) for d, b, r in jobs)
        print(f"{size:<22}{len(jobs):>6}" + "".join(f"{times[n]:>17.2f}{' ' if same[n] else '*'}" for n in candidates))


def lossless_crop_then_decode(library):
    """A lossless MCU-aligned crop (the `turbojpeg` wheel's `transform`, TurboJPEG's tj3Transform) one iMCU wider
    than the region on each side, then a scaled decode of the cropped JPEG, sliced."""
    import turbojpeg as wheel  # noqa: PLC0415 - the pybind module of the `turbojpeg` wheel

    def decode(data: np.ndarray, box: tuple[int, int, int, int], reduce: int) -> np.ndarray | None:
        x0, y0, x1, y1 = (v * reduce for v in box)
        header = wheel.decompress_header(data)
        width, height = header["width"], header["height"]
        left, top = max(0, (x0 // 16 - 1) * 16), max(0, (y0 // 16 - 1) * 16)
        right, bottom = min(width, (x1 // 16 + 2) * 16), min(height, (y1 // 16 + 2) * 16)
        cropped = wheel.transform(data, x=left, y=top, w=right - left, h=bottom - top, crop=True)
        image = library.decode(np.frombuffer(cropped, np.uint8), reduce, (0, 0, 1 << 30, 1 << 30))
        if image is None:
            return None
        ox, oy = left // reduce, top // reduce
        return image[box[1] - oy : box[3] - oy, box[0] - ox : box[2] - ox]

    return decode


def multi_frame_table(manifest: Manifest, plans: dict[str, list[Pair]], per_kind: int, repeats: int) -> None:
    """Samples/s of k = 2, m = 3 against k = m = 1 per kind and on the mix, and the cost per extra crop."""
    runs = {"k=m=1": uoht_runner(PairDataset(manifest, PairConfig())),
            "k=2,m=3": uoht_runner(PairDataset(manifest, PairConfig(num_templates=2, num_search=3)))}
    print(f"samples/s on one core ({per_kind} per kind, best of {repeats}; exact convention, causal)")
    print(f"{'kind':<8}{'k=m=1':>10}{'k=2,m=3':>10}{'ratio':>8}{'ms/extra crop':>15}")
    for kind, pairs in (*plans.items(), ("mix", [p for ps in plans.values() for p in ps])):
        single, multi = (rate(method, pairs, repeats) for method in runs.values())
        extra_ms = 1000.0 * (1.0 / multi - 1.0 / single) / 3.0  # three crops more per sample
        print(f"{kind:<8}{single:>10.1f}{multi:>10.1f}{single / multi:>8.2f}{extra_ms:>15.2f}")


if __name__ == "__main__":
    main()
