"""The samples `PairDataset` makes are unchanged, bit for bit, by the speed work on `uoht_data/pairs` (issue 23: the
cost of a pair outside its JPEG decode): a fixture of a LaSOT-layout video source, a COCO set (JPEG and PNG images)
and a RUOD set (one grayscale JPEG), with targets small, large (frames decoded at 1/2 and 1/4), at the frames' edges
and partly outside them, is sampled under both crop conventions, float32 and uint8 output, OSTrack and UOHT pairing
(augmentation probabilities raised so that flips, rotations, grayscale, noise and blur all occur), one and 2 + 3
stacked frames, both rotated-box rules, from the frame files, from a byte-copied store and from a `--max-side` store;
every tensor of every sample, its meta and the datasets' redraw counts are hashed (SHA-256) and compared with the
digests the code wrote before that work (`data/pairs_unchanged.json`, written by `python
tests/test_pairs_unchanged.py` on the code before it: rerun that only to record an intended change of the samples).

The digests hold for the OpenCV, numpy and albumentations versions they were written with (the JSON names them): the
test is skipped under others, whose resampling or noise may differ by a grey level. They are the same whichever
decoder cuts the JPEG regions (TurboJPEG's or OpenCV's whole decode sliced: `jpeg_region.decoder_name`)."""

import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import albumentations
import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uoht_data.layouts import write_coco_dataset, write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.crop import CropWindow, padding_mask, transform_box
from uoht_data.pairs.dataset import PairDataset
from uoht_data.sampling import SampleItem
from uoht_data.spec import parse_spec
from uoht_data.store import pack_store

GOLDEN = Path(__file__).parent / "data" / "pairs_unchanged.json"
VIDEO_SHAPE = (360, 480)  # height, width
IMAGE_SHAPE = (300, 400)
SEEDS = (0, 1, 2)
# Every augmentation on often, so that each of them (and their combinations) is in the digests.
MANY_UOHT = {"uoht_grayscale": 0.3, "uoht_hflip": 0.5, "uoht_noise": 0.3, "uoht_blur": 0.3, "uoht_rotate": 0.5}
MANY_OSTRACK = {"ostrack_grayscale": 0.4}
ALL_UOHT = {"video": "uoht", "coco": "uoht", "ruod": "uoht"}
ALL_OSTRACK = {"video": "ostrack", "coco": "ostrack", "ruod": "ostrack"}


@dataclass(frozen=True)
class Case:
    """One dataset of the golden: its config, pairing override and where its frames come from."""

    config: PairConfig
    pairing: dict[str, str] | None = None
    frames: str = "files"  # "files" | "store" (bytes copied) | "small" (a --max-side store)


def _cases() -> dict[str, Case]:
    many = {**MANY_UOHT, **MANY_OSTRACK}
    configs: dict[str, tuple[PairConfig, dict[str, str] | None]] = {
        "exact": (PairConfig(crop_convention="exact"), None),
        "ostrack": (PairConfig(crop_convention="ostrack"), None),
        "exact-uint8": (PairConfig(crop_convention="exact", output="uint8"), None),
        "ostrack-uint8": (PairConfig(crop_convention="ostrack", output="uint8"), None),
        "exact-uoht-many": (PairConfig(crop_convention="exact", **many), ALL_UOHT),
        "ostrack-uoht-many-corners": (PairConfig(crop_convention="ostrack", rotated_box="corners", **many), ALL_UOHT),
        "exact-uoht-corners-uint8": (PairConfig(crop_convention="exact", rotated_box="corners", output="uint8",
                                                **many), ALL_UOHT),
        "exact-ostrack-many": (PairConfig(crop_convention="exact", **many), ALL_OSTRACK),
        "exact-full-decode": (PairConfig(crop_convention="exact", reduced_decode=False, **many), None),
        "ostrack-reduced-decode": (PairConfig(crop_convention="ostrack", reduced_decode=True, **many), None),
        "exact-stacked-uint8": (PairConfig(crop_convention="exact", num_templates=2, num_search=3, output="uint8",
                                           **many), None),
        "ostrack-stacked": (PairConfig(crop_convention="ostrack", num_templates=2, num_search=3, **many), None),
        "exact-stacked-uoht": (PairConfig(crop_convention="exact", num_templates=2, num_search=3, **many), ALL_UOHT),
        "ostrack-stacked-uoht-uint8": (PairConfig(crop_convention="ostrack", num_templates=2, num_search=3,
                                                  output="uint8", rotated_box="corners", **many), ALL_UOHT),
        "exact-order": (PairConfig(frame_sample_mode="order", num_templates=2, num_search=2, max_sample_interval=6),
                        None),
        "ostrack-clip": (PairConfig(crop_convention="ostrack", frame_sample_mode="clip", num_templates=1,
                                    num_search=3, clip_stride=(1, 3), max_sample_interval=8), None),
        "exact-trident": (PairConfig(frame_sample_mode="trident", num_templates=2, max_sample_interval=(10,)), None),
        "exact-jittered-template": (PairConfig(template_scale_jitter=0.2, template_center_jitter=0.5, **many), None),
        "ostrack-wide-jitter": (PairConfig(crop_convention="ostrack", search_scale_jitter=0.6, search_center_jitter=6.0,
                                           **many), ALL_UOHT),
    }
    cases = {}
    for name, (config, pairing) in configs.items():
        for frames in ("files", "store"):
            cases[f"{name} {frames}"] = Case(config, pairing, frames)
    for name in ("exact", "ostrack-uint8", "exact-uoht-many"):
        cases[f"{name} small"] = Case(*configs[name], "small")
    return cases


def _photo(rng: np.random.Generator, shape: tuple[int, int], box: np.ndarray, channels: int = 3) -> np.ndarray:
    """A photograph-like BGR frame (smooth structure, sensor noise) with a brighter target, left half brightest."""
    height, width = shape
    coarse = rng.uniform(30, 180, (height // 30 + 2, width // 30 + 2, 3)).astype(np.float32)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    x, y, w, h = (int(v) for v in box)
    image[max(y, 0) : max(y + h, 0), max(x, 0) : max(x + w, 0)] += 50
    image[max(y, 0) : max(y + h, 0), max(x, 0) : max(x + w // 2, 0)] += 20
    image += rng.normal(0, 5, image.shape).astype(np.float32)
    image = np.clip(image, 0, 255).astype(np.uint8)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if channels == 1 else image


def write_fixture(root: Path) -> Manifest:
    """Three sources under `root` and their manifest: a LaSOT video of three sequences (a mid-size target with
    occluded frames, a small one running along the frame's edges, a large one), COCO (five JPEGs, one PNG) and RUOD
    (five JPEGs, one of them grayscale) with targets from a 6 x 5 corner box to nearly the whole image."""
    rng = np.random.default_rng(23)
    height, width = VIDEO_SHAPE
    frames = 16
    t = np.arange(frames)
    sequences = {
        "fish-1": (np.stack([60 + 12 * t, 80 + 5 * t, 140 + 0 * t, 110 + 2 * t], axis=1), [3, 4, 9]),
        "fish-2": (np.stack([np.where(t < 8, 1 + 2 * t, width - 44 - 2 * (t - 8)), 2 + 20 * t, 42 + 0 * t,
                             30 + 0 * t], axis=1), []),
        "crab-1": (np.stack([40 + 4 * t, 30 + 2 * t, 300 + 0 * t, 250 + 0 * t], axis=1), [15]),
    }
    for name, (boxes, occluded) in sequences.items():
        flags = np.isin(t, occluded).astype(int)
        write_lasot_sequence(root / "lasot", name, boxes, full_occlusion=flags,
                             images=[_photo(rng, VIDEO_SHAPE, b) for b in boxes])
    image_boxes = [(0, 0, 6, 5), (10, 8, 380, 284), (150, 120, 90, 70), (396 - 8, 40, 8, 150), (300, 230, 100, 70),
                   (170, 110, 37.5, 61.25)]
    for kind, annotations, folder in (("coco", "annotations/instances_train2017.json", "train2017"),
                                      ("ruod", "RUOD_ANN/instances_train.json", "RUOD_pic/train")):
        names = [f"{i:06d}.{'png' if kind == 'coco' and i == 4 else 'jpg'}" for i in range(len(image_boxes))]
        images = {name: _photo(rng, IMAGE_SHAPE, np.array(b), 1 if kind == "ruod" and i == 2 else 3)
                  for i, (name, b) in enumerate(zip(names, image_boxes, strict=True))}
        anns = [{"file_name": name, "bbox": list(b), "category_id": 1}
                for name, b in zip(names, image_boxes, strict=True)]
        write_coco_dataset(root / kind, annotations, folder, images, anns, [{"id": 1, "name": "fish"}],
                           extra={"type": "instances"} if kind == "ruod" else None)
    sources = [{"kind": "lasot", "name": "video", "root": str(root / "lasot"), "split": "all"},
               {"kind": "coco", "name": "coco", "root": str(root / "coco")},
               {"kind": "ruod", "name": "ruod", "root": str(root / "ruod")}]
    build_manifest(parse_spec({"name": "golden", "seed": 0, "sources": sources}, root / "spec.toml"), root / "m")
    return load_manifest(root / "m")


def _digest(value: object) -> str:
    """SHA-256 of a tensor or array (dtype, shape and bytes) or of any other value (its JSON)."""
    if isinstance(value, torch.Tensor):
        value = value.numpy()
    if isinstance(value, np.ndarray):
        head = f"{value.dtype.str}{value.shape}".encode()
        return hashlib.sha256(head + np.ascontiguousarray(value).tobytes()).hexdigest()
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def sample_digests(sample: dict) -> dict[str, str]:
    """One digest per key of a sample (meta's tensors as dtype, shape and bytes, its other values as JSON)."""
    meta = {key: (_digest(v) if isinstance(v, torch.Tensor) else v) for key, v in sample["meta"].items()}
    return {**{key: _digest(v) for key, v in sample.items() if key != "meta"}, "meta": _digest(meta)}


def case_digests(dataset: PairDataset, rows: int) -> dict:
    """Every (row, seed) sample of `dataset`, and `__getitem__` of a plain index and of a `SampleItem`: a digest per
    sample (of its keys' digests) and per key (over all samples), and the redraw counts."""
    samples = [dataset.sample(row, seed) for row in range(rows) for seed in SEEDS]
    samples += [dataset[row] for row in range(0, rows, 3)] + [dataset[SampleItem(row, 7 + row)] for row in (1, 5)]
    per_sample = [sample_digests(s) for s in samples]
    keys = sorted(per_sample[0])
    return {"samples": [_digest([d[key] for key in keys])[:16] for d in per_sample],
            "keys": {key: _digest([d[key] for d in per_sample]) for key in keys},
            "stats": dict(sorted(dataset.stats.items()))}


def golden_digests(base: Path, manifest: Manifest) -> dict:
    """Every case's digests on `manifest` (`write_fixture(base)`), with its two stores written under `base`."""
    stores = {"files": None, "store": pack_store(base / "m", base / "store").out,
              "small": pack_store(base / "m", base / "small", max_side=200, quality=85).out}
    digests = {}
    for name, case in _cases().items():
        dataset = PairDataset(manifest, case.config, seed=5, pairing=case.pairing, store=stores[case.frames])
        digests[name] = case_digests(dataset, len(manifest))
    sources = manifest.column("source").tolist()
    return {"versions": _versions(), "rows": {s: sources.count(s) for s in sorted(set(sources))}, "cases": digests}


def _versions() -> dict[str, str]:
    """What the digests depend on besides uoht's code (not the region decoder: TurboJPEG's and OpenCV's whole
    decode, sliced, gave the same digests): the libraries' versions, and the BLAS kernel numpy's 2 x 2 products run
    on, which the build picks per CPU (turned crop windows use them; kernels that fuse multiply-adds round
    differently): `_blas_probe`."""
    return {"opencv": cv2.__version__, "numpy": np.__version__, "albumentations": albumentations.__version__,
            "blas_probe": _blas_probe()}


def _blas_probe() -> str:
    """A digest of 2 x 2 matrix-vector and matrix-matrix products of fixed random doubles, the shapes turned
    windows multiply: equal on machines whose kernels round those products alike."""
    rng = np.random.default_rng(0)
    products = [m @ v for m, v in zip(rng.normal(size=(64, 2, 2)), rng.normal(size=(64, 2)), strict=True)]
    products += [a @ b for a, b in zip(rng.normal(size=(64, 2, 2)), rng.normal(size=(64, 2, 2)), strict=True)]
    return hashlib.sha256(b"".join(p.tobytes() for p in products)).hexdigest()[:16]


@pytest.fixture(scope="module")
def fixture(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Manifest]:
    base = tmp_path_factory.mktemp("golden")
    return base, write_fixture(base)


def test_pairs_are_bit_for_bit_what_they_were(fixture: tuple[Path, Manifest]) -> None:
    if not GOLDEN.is_file():
        pytest.skip("golden digests not written")
    expected = json.loads(GOLDEN.read_text())
    if expected["versions"] != _versions():
        pytest.skip(f"digests written under {expected['versions']}, this is {_versions()}")
    got = golden_digests(*fixture)
    assert got["rows"] == expected["rows"]
    assert got["cases"].keys() == expected["cases"].keys()
    for name, want in expected["cases"].items():
        case = got["cases"][name]
        changed = [key for key, digest in want["keys"].items() if case["keys"].get(key) != digest]
        first = next((k for k, (a, b) in enumerate(zip(case["samples"], want["samples"], strict=True)) if a != b), None)
        assert not changed and first is None, f"{name}: keys {changed} differ, first at sample {first}"
        assert case["stats"] == want["stats"], name


class Recording(PairDataset):
    """`PairDataset` that records the reduction of every decode it makes."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 - PairDataset's
        super().__init__(*args, **kwargs)
        self.reductions: set[int] = set()

    def _decode(self, row, frame, reduce, *rest):  # noqa: ANN001, ANN002, ANN202 - PairDataset's
        self.reductions.add(reduce)
        return super()._decode(row, frame, reduce, *rest)


def test_the_fixture_reaches_every_path(fixture: tuple[Path, Manifest]) -> None:
    """The golden covers what it claims: reduced decodes at 1/2 and 1/4, PNG and grayscale frames, redraws, every
    augmentation, padding, rotations, and both pairings on every source."""
    manifest = fixture[1]
    cases = _cases()
    seen: set[str] = set()
    for name in ("exact-uoht-many files", "exact-ostrack-many files", "ostrack-uoht-many-corners files",
                 "ostrack-wide-jitter files"):
        dataset = Recording(manifest, cases[name].config, seed=5, pairing=cases[name].pairing)
        for row in range(len(manifest)):
            for seed in SEEDS:
                sample = dataset.sample(row, seed)
                seen |= {n for part in sample["meta"]["augmentations"].split(";") for n in part.split(",") if n}
                seen |= {f"padding {name}"} if bool(sample["search_mask"].any()) else set()
        seen |= {f"redraw {reason}" for reason in dataset.stats}
        seen |= {f"reduce {r}" for r in dataset.reductions}
    assert {"grayscale", "hflip", "noise", "blur", "rotate", "template_hflip", "search_hflip", "brightness"} <= seen
    assert {"reduce 1", "reduce 2", "reduce 4", "redraw box_outside_crop"} <= seen, seen
    assert {f"padding {name}" for name in ("exact-uoht-many files", "ostrack-uoht-many-corners files")} <= seen
    suffixes = {manifest.frame_path(row, 0).suffix for row in range(len(manifest))}
    assert suffixes == {".jpg", ".png"}


def _numpy_transform_box(box: np.ndarray, matrix: np.ndarray, rotated_box: str) -> np.ndarray:
    """`transform_box` as it was, all in numpy (the reference of the scalar one)."""
    x, y, w, h = (float(v) for v in box)
    linear, offset = matrix[:, :2], matrix[:, 2]
    centre = linear @ np.array([x + 0.5 * w, y + 0.5 * h]) + offset
    half = np.array([0.5 * w, 0.5 * h])
    extent = np.sqrt((linear**2) @ (half**2)) if rotated_box == "ellipse" else np.abs(linear) @ half
    return np.array([*(centre - extent), *(2 * extent)], dtype=np.float32)


def _numpy_padding_mask(matrix: np.ndarray, image_hw: tuple[int, int], out_size: int) -> np.ndarray:
    """`padding_mask` of an unturned matrix as it was: every crop pixel centre mapped back, in numpy."""
    centres = np.arange(out_size, dtype=np.float64) + 0.5
    xs = (centres - matrix[0, 2]) / matrix[0, 0]
    ys = (centres - matrix[1, 2]) / matrix[1, 1]
    return np.logical_or.outer((ys < 0) | (ys >= image_hw[0]), (xs < 0) | (xs >= image_hw[1]))


@settings(max_examples=300, deadline=None)
@given(cx=st.floats(-300, 900), cy=st.floats(-300, 900), side=st.integers(1, 3000), out=st.sampled_from([16, 128, 256]),
       hflip=st.booleans(), angle=st.sampled_from([0.0, 0.0, 3.7, 10.0]), ostrack=st.booleans(),
       box=st.tuples(st.floats(-300, 900), st.floats(-300, 900), st.floats(0.01, 900), st.floats(0.01, 900)),
       rotated_box=st.sampled_from(["ellipse", "corners"]))
def test_the_scalar_box_label_is_numpys_bit_for_bit(cx, cy, side, out, hflip, angle, ostrack, box, rotated_box):
    """The label in Python floats (`CropWindow.crop_box`, `transform_box`) equals the numpy arithmetic it replaced,
    for unturned windows (scalars) and turned ones (numpy kept), under both conventions."""
    window = CropWindow(cx, cy, side, out, hflip, angle, "ostrack" if ostrack else "exact")
    box32 = np.array(box, dtype=np.float32)
    expected = _numpy_transform_box(box32, window.box_matrix(), rotated_box)
    for got in (window.crop_box(box32, rotated_box), transform_box(box32, window.box_matrix(), rotated_box)):
        assert got.dtype == np.float32 and got.tobytes() == expected.tobytes()


@settings(max_examples=400, deadline=None)
@given(fx=st.floats(0.3, 0.7), fy=st.floats(0.3, 0.7), fit=st.floats(0.8, 1.2), out=st.sampled_from([16, 128]),
       hflip=st.booleans(), reduce=st.sampled_from([1, 2, 4]), height=st.integers(1, 300), width=st.integers(1, 300))
def test_a_mask_without_padding_is_what_the_per_pixel_arithmetic_gives(fx, fy, fit, out, hflip, reduce, height,
                                                                       width):
    """The shortcut for crops inside the image (first and last pixel centres inside: all-False) gives the mask the
    per-pixel arithmetic gives, for windows about the size of the (decoded) image: inside, just inside, across."""
    side = max(1, round(fit * reduce * min(height, width)))
    matrix = CropWindow(fx * reduce * width, fy * reduce * height, side, out, hflip).matrix(reduce)
    assert np.array_equal(padding_mask(matrix, (height, width), out), _numpy_padding_mask(matrix, (height, width), out))


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        digests = golden_digests(Path(folder), write_fixture(Path(folder)))
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    print(f"{GOLDEN}: {len(digests['cases'])} cases, rows {digests['rows']}", file=sys.stderr)
