"""PairDataset from a packed frame store: the very samples the files give (bit for bit, boxes too) in both crop
conventions, in the main process and in DataLoader workers, with the frame files gone; a `--max-side` store's boxes
scaled to its frames; a stale store refused; `decode_image_bytes` decodes and checks as `decode_image` does."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from uoht_data.errors import ImageError, StoreError
from uoht_data.images import decode_image, decode_image_bytes
from uoht_data.jpeg_region import turbojpeg
from uoht_data.layouts import write_coco_dataset, write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.dataset import PairDataset
from uoht_data.sampling import HybridSampler
from uoht_data.spec import parse_spec
from uoht_data.store import FrameStore, pack_store
from uoht_data.tracker.train_env import init_worker

SHAPE = (240, 320)  # height, width of every frame


def _frame(rng: np.random.Generator, box: tuple[int, int, int, int]) -> np.ndarray:
    """A photograph-like BGR frame: smooth structure, sensor noise, and the target painted in `box`."""
    coarse = rng.integers(30, 200, size=(6, 8, 3)).astype(np.uint8)
    image = cv2.resize(coarse, SHAPE[::-1], interpolation=cv2.INTER_CUBIC).astype(np.int16)
    image = np.clip(image + rng.integers(-6, 7, size=image.shape), 0, 255).astype(np.uint8)
    x, y, w, h = box
    image[y : y + h, x : x + w] = (40, 220, 240)
    image[y : y + h, x : x + w // 2] = (250, 250, 250)
    return image


def _sources(root: Path) -> list[dict]:
    """A LaSOT video (JPEG, OSTrack pairing), RUOD images (JPEG, UOHT pairing) and COCO images (PNG)."""
    rng = np.random.default_rng(0)
    boxes = np.array([[40 + 6 * t, 60 + 3 * t, 48, 40] for t in range(24)])  # 20 frames make it eligible
    write_lasot_sequence(root / "lasot", "fish-1", boxes, images=[_frame(rng, tuple(b)) for b in boxes])
    for kind, folder, annotations, suffix in (("ruod", "RUOD_pic/train", "RUOD_ANN/instances_train.json", "jpg"),
                                              ("coco", "train2017", "annotations/instances_train2017.json", "png")):
        boxes = [(60 + 30 * i, 50 + 20 * i, 56, 44) for i in range(3)]
        images = {f"{i:06d}.{suffix}": _frame(rng, b) for i, b in enumerate(boxes)}
        anns = [{"file_name": f"{i:06d}.{suffix}", "bbox": list(b), "category_id": 1} for i, b in enumerate(boxes)]
        write_coco_dataset(root / kind, annotations, folder, images, anns, [{"id": 1, "name": "fish"}],
                           extra={"type": "instances"} if kind == "ruod" else None)
    return [{"kind": "lasot", "name": "lasot", "root": str(root / "lasot"), "split": "all"},
            {"kind": "ruod", "name": "ruod", "root": str(root / "ruod")},
            {"kind": "coco", "name": "coco", "root": str(root / "coco")}]


def _build(tmp_path: Path) -> Manifest:
    spec = parse_spec({"name": "t", "seed": 0, "sources": _sources(tmp_path / "data")}, tmp_path / "spec.toml")
    build_manifest(spec, tmp_path / "manifest")
    return load_manifest(tmp_path / "manifest")


@pytest.fixture(scope="module")
def packed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the manifest folder, its byte-copied store), shared by the tests that only read them."""
    tmp = tmp_path_factory.mktemp("packed")
    _build(tmp)
    pack_store(tmp / "manifest", tmp / "store")
    return tmp / "manifest", tmp / "store"


def assert_same(a: dict, b: dict) -> None:
    """Every tensor equal bit for bit (dtype and shape too), every other value (meta) equal."""
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):  # meta; batched, its numbers are tensors
            assert_same(a[key], b[key])
        elif isinstance(a[key], torch.Tensor):
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            assert torch.equal(a[key], b[key]), key
        else:
            assert a[key] == b[key], key


@pytest.mark.parametrize("convention", ["ostrack", "exact"])
def test_pairs_from_a_copied_store_equal_pairs_from_files_bit_for_bit(packed, convention):
    manifest_dir, store_dir = packed
    manifest = load_manifest(manifest_dir)
    config = PairConfig(crop_convention=convention)
    files = PairDataset(manifest, config, seed=3)
    stored = PairDataset(manifest, config, seed=3, store=store_dir)
    assert isinstance(stored.store, FrameStore)
    pairings = set()
    for row in range(len(manifest)):
        for seed in range(4):
            sample = files.sample(row, seed)
            assert_same(sample, stored.sample(row, seed))
            pairings.add(sample["meta"]["pairing"])
    assert pairings == {"ostrack", "uoht"}  # both ways of making a pair, on JPEG and PNG frames


def test_pairs_from_a_restart_store_equal_pairs_from_files(tmp_path):
    """A `--restarts` store: its 1280x720 frames' small regions are decoded from their restart intervals, and the
    samples are the files' (bit for bit under "ostrack"; under "exact" the boxes, masks and heat maps identical and
    the crops within 1 grey level, the region decode's stated tolerance)."""
    rng = np.random.default_rng(1)
    boxes = np.array([[300 + 9 * t, 200 + 4 * t, 40, 32] for t in range(20)])
    frames = [cv2.resize(_frame(rng, (40, 50, 10, 8)), (1280, 720), interpolation=cv2.INTER_CUBIC) for _ in boxes]
    write_lasot_sequence(tmp_path / "data" / "lasot", "fish-1", boxes, images=frames)
    spec = parse_spec({"name": "t", "seed": 0, "sources": [{"kind": "lasot", "name": "lasot", "split": "all",
                                                            "root": str(tmp_path / "data" / "lasot")}]},
                      tmp_path / "spec.toml")
    build_manifest(spec, tmp_path / "manifest")
    manifest = load_manifest(tmp_path / "manifest")
    report = pack_store(manifest.root, tmp_path / "store", restarts=True)
    assert report.relaid == 20 or turbojpeg() is None
    grey = 1 / 255 / min(PairConfig().std)  # one grey level in the normalised crops
    for convention in ("ostrack", "exact"):
        config = PairConfig(crop_convention=convention)
        files = PairDataset(manifest, config, seed=3)
        stored = PairDataset(manifest, config, seed=3, store=tmp_path / "store")
        for seed in range(6):
            a, b = files.sample(0, seed), stored.sample(0, seed)
            if convention == "ostrack":
                assert_same(a, b)
                continue
            for key, value in a.items():
                if isinstance(value, torch.Tensor) and value.dtype == torch.float32 and value.dim() == 3 and \
                        value.shape[0] == 3:
                    assert (value - b[key]).abs().mean() <= grey, key
                elif isinstance(value, torch.Tensor):
                    assert torch.equal(value, b[key]), key


@pytest.mark.parametrize(("convention", "workers", "context"),
                         [("ostrack", 0, None), ("exact", 0, None), ("ostrack", 2, None), ("exact", 2, None),
                          ("exact", 2, "forkserver")])
def test_store_batches_in_workers_equal_the_files_batches_with_the_frame_files_gone(tmp_path, convention, workers,
                                                                                     context):
    """Forked workers map the store the dataset opened; forkserver ones unpickle it, which opens it again."""
    manifest = _build(tmp_path)
    pack_store(tmp_path / "manifest", tmp_path / "store")
    config = PairConfig(crop_convention=convention)

    def batches(dataset: PairDataset, num_workers: int, multiprocessing_context: str | None = None) -> list[dict]:
        sampler = HybridSampler(manifest, 24, seed=5)
        sampler.set_epoch(2)
        return list(DataLoader(dataset, batch_size=8, sampler=sampler, num_workers=num_workers,
                               worker_init_fn=init_worker, multiprocessing_context=multiprocessing_context))

    expected = batches(PairDataset(manifest, config, seed=1), 0)
    shutil.move(tmp_path / "data", tmp_path / "moved")  # any read of a frame's file would now fail
    with pytest.raises(ImageError):
        PairDataset(manifest, config, seed=1).sample(0, 0)
    got = batches(PairDataset(manifest, config, seed=1, store=tmp_path / "store"), workers, context)
    assert len(got) == len(expected) == 3
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)


def test_a_max_side_store_scales_the_boxes_to_its_smaller_frames(tmp_path):
    manifest = _build(tmp_path)
    report = pack_store(tmp_path / "manifest", tmp_path / "half", max_side=160)
    assert report.encoded == report.frames  # every 320 x 240 frame was made smaller
    store = FrameStore.open(tmp_path / "half", manifest)
    assert store.scale(0) == 0.5 and store.frame_size(0, 0) == (160, 120)
    files = PairDataset(manifest, PairConfig(), seed=0)
    stored = PairDataset(manifest, PairConfig(), seed=0, store=store)
    for row in range(len(manifest)):
        for seed in range(3):
            a, b = files.sample(row, seed), stored.sample(row, seed)
            assert a["meta"] == b["meta"]  # same frames, augmentations and no extra redraws
            # The same windows, at half the pixels: the boxes in crop coordinates are the files' up to the crop
            # side's rounding to whole pixels of the smaller frame (an unscaled box on the half-size frame would be
            # twice as wide in the crop and its target twice as far from the origin).
            for key in ("template_box", "search_box"):
                np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=0.01)
            assert (a["search_mask"] != b["search_mask"]).float().mean() < 0.03  # the padding's edge, by rounding
            # Pixels resampled from a frame of half the size, encoded again: close, not equal.
            assert (a["search"] - b["search"]).abs().mean() < 0.25, (row, seed)


def test_a_stale_store_is_refused_and_so_is_one_opened_for_another_manifest(tmp_path):
    manifest = _build(tmp_path)
    pack_store(tmp_path / "manifest", tmp_path / "store")
    other = tmp_path / "other"
    other.mkdir()
    spec = parse_spec({"name": "t", "seed": 0, "sources": _sources(other / "data")}, other / "spec.toml")
    build_manifest(spec, other / "manifest")
    pack_store(other / "manifest", other / "store")
    with pytest.raises(StoreError, match="packed from another manifest") as foreign:
        PairDataset(manifest, store=FrameStore.open(other / "store", load_manifest(other / "manifest")))
    assert "--out NEW_STORE" in foreign.value.message  # never a command that would overwrite the other store
    with pytest.raises(StoreError, match="packed from another manifest"):
        PairDataset(manifest, store=other / "store")
    build_manifest(parse_spec({"name": "t", "seed": 0, "sources": _sources(tmp_path / "data2")},
                              tmp_path / "spec.toml"), tmp_path / "manifest")  # rebuilt since the pack
    with pytest.raises(StoreError, match="stale store") as error:
        PairDataset(load_manifest(tmp_path / "manifest"), store=tmp_path / "store")
    assert error.value.path == tmp_path / "store"
    with pytest.raises(StoreError, match="not a uoht frame store"):
        PairDataset(manifest, store=tmp_path / "missing")


@pytest.mark.parametrize("suffix", [".jpg", ".png"])
@pytest.mark.parametrize("reduce", [1, 2, 4])
def test_decode_image_bytes_gives_decode_images_pixels(tmp_path, suffix, reduce):
    path = tmp_path / f"frame{suffix}"
    path.write_bytes(cv2.imencode(suffix, _frame(np.random.default_rng(1), (10, 20, 30, 40)))[1].tobytes())
    data = np.fromfile(path, dtype=np.uint8)
    np.testing.assert_array_equal(decode_image_bytes(data, path, reduce, (320, 240)),
                                  decode_image(path, reduce, (320, 240)))


def test_decode_image_bytes_refuses_as_decode_image_does_naming_the_given_name(tmp_path):
    encoded = cv2.imencode(".png", _frame(np.random.default_rng(1), (10, 20, 30, 40)))[1]
    name = tmp_path / "store" / "lasot" / "fish-1" / "00000001.png"
    cases = [(np.zeros(0, np.uint8), "empty"), (np.frombuffer(b"not an image", np.uint8), "not an image"),
             (encoded[: len(encoded) // 2], "truncated"), (encoded, "is 320x240 but the manifest says 64x48")]
    for data, what in cases:
        with pytest.raises(ImageError, match=what) as error:
            decode_image_bytes(data, name, 1, (64, 48) if "manifest" in what else (320, 240))
        assert error.value.path == name
