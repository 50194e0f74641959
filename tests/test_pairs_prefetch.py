"""`PairDataset.__getitems__` (a DataLoader batch): the samples of `__getitem__` one at a time, bit for bit, with and
without a store, for OSTrack video pairs (one and 2 + 3 stacked frames, every frame sample mode), UOHT video and image
pairs, row indices and `SampleItem`s; from a store it prefetches exactly the frames the first draw attempts read, once
for the batch, without touching `stats`; DataLoader batches (0 and 2 forked workers) are the per-item ones collated;
bad items, a closed store and a row without a visible frame fail or pass as `__getitem__` does."""

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from test_store_pairs import assert_same
from torch.utils.data import DataLoader, default_collate

from uoht_data.errors import StoreError
from uoht_data.layouts import write_coco_dataset, write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.dataset import PairDataset
from uoht_data.sampling import HybridSampler, SampleItem
from uoht_data.spec import parse_spec
from uoht_data.store import FrameStore, pack_store
from uoht_data.tracker.train_env import init_worker

SHAPE = (120, 160)  # height, width of every frame
FRAMES = 24


class RecordingStore(FrameStore):
    """An opened store that records each `prefetch` call's frames and each frame `frame_bytes` reads."""

    def __init__(self, opened: FrameStore) -> None:
        super().__init__(opened.root, opened.info, opened.index, opened._shards)
        self.opened = opened  # its finalizer closes the shared shard files: kept alive as long as this one
        self.prefetched: list[list[tuple[int, int]]] = []
        self.read: list[tuple[int, int]] = []

    def prefetch(self, frames):
        frames = list(frames)
        self.prefetched.append(frames)
        super().prefetch(frames)

    def frame_bytes(self, row, frame):
        self.read.append((row, frame))
        return super().frame_bytes(row, frame)


def _frame(rng: np.random.Generator, box: tuple[int, int, int, int]) -> np.ndarray:
    """A textured BGR frame with the target painted in `box`."""
    coarse = rng.integers(30, 200, size=(6, 8, 3)).astype(np.uint8)
    image = cv2.resize(coarse, SHAPE[::-1], interpolation=cv2.INTER_CUBIC)
    x, y, w, h = box
    image[y: y + h, x: x + w] = (40, 220, 240)
    return image


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Manifest, Path]:
    """A manifest of LaSOT videos (all frames visible; one visible frame; none visible) and RUOD images, and its
    byte-copied store."""
    tmp = tmp_path_factory.mktemp("prefetch")
    rng = np.random.default_rng(0)
    boxes = np.array([[20 + 2 * t, 30 + t, 30, 24] for t in range(FRAMES)])
    images = [_frame(rng, tuple(b)) for b in boxes]
    lasot = tmp / "data" / "lasot"
    write_lasot_sequence(lasot, "fish-1", boxes, images=images)
    write_lasot_sequence(lasot, "fish-2", boxes, full_occlusion=[int(t != 5) for t in range(FRAMES)], images=images)
    write_lasot_sequence(lasot, "fish-3", boxes, full_occlusion=[1] * FRAMES, images=images)
    shots = [(20 + 20 * i, 20 + 10 * i, 36, 30) for i in range(3)]
    write_coco_dataset(tmp / "data" / "ruod", "RUOD_ANN/instances_train.json", "RUOD_pic/train",
                       {f"{i:06d}.jpg": _frame(rng, b) for i, b in enumerate(shots)},
                       [{"file_name": f"{i:06d}.jpg", "bbox": list(b), "category_id": 1} for i, b in enumerate(shots)],
                       [{"id": 1, "name": "fish"}], extra={"type": "instances"})
    sources = [{"kind": "lasot", "name": "lasot", "root": str(lasot), "split": "all"},
               {"kind": "ruod", "name": "ruod", "root": str(tmp / "data" / "ruod")}]
    build_manifest(parse_spec({"name": "t", "seed": 0, "sources": sources}, tmp / "spec.toml"), tmp / "manifest")
    pack_store(tmp / "manifest", tmp / "store")
    return load_manifest(tmp / "manifest"), tmp / "store"


def _rows(manifest: Manifest) -> dict[str, int]:
    """Row per sequence name."""
    return {str(name): row for row, name in enumerate(manifest.column("sequence"))}


def _items(manifest: Manifest) -> list:
    """Every row as an index, then each as `SampleItem`s of a few seeds."""
    return [*range(len(manifest)), *(SampleItem(row, seed) for seed in (3, 11) for row in range(len(manifest)))]


CASES = {"ostrack": ({}, {}), "ostrack stacked 2+3": ({"num_templates": 2, "num_search": 3}, {}),
         "uoht": ({}, {"lasot": "uoht", "ruod": "uoht"}), "uoht stacked 2+3": ({"num_templates": 2, "num_search": 3},
                                                                            {"lasot": "uoht"}),
         "uint8": ({"output": "uint8"}, {}),
         "order 2+2": ({"frame_sample_mode": "order", "num_templates": 2, "num_search": 2}, {}),
         "trident_pro": ({"frame_sample_mode": "trident_pro", "num_templates": 2, "max_sample_interval": (8,)}, {}),
         "clip 1+3": ({"frame_sample_mode": "clip", "num_search": 3, "clip_stride": (1, 3)}, {})}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("stored", [False, True])
def test_getitems_gives_getitems_samples_bit_for_bit(built, case, stored):
    manifest, store = built
    keys, pairing = CASES[case]
    items = _items(manifest)
    one = PairDataset(manifest, PairConfig(**keys), seed=2, pairing=pairing, store=store if stored else None)
    batch = PairDataset(manifest, PairConfig(**keys), seed=2, pairing=pairing, store=store if stored else None)
    expected = [one[item] for item in items]
    got = batch.__getitems__(items)
    assert len(got) == len(expected)
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)
    assert batch.stats == one.stats  # redraws and single visible frames, counted once each, by the real draws
    assert {s["meta"]["pairing"] for s in got} == ({"uoht"} if case.startswith("uoht") else {"ostrack", "uoht"})


@pytest.mark.parametrize("case", CASES)
def test_the_frames_prefetched_are_the_frames_the_first_attempts_read_once_per_batch(built, case):
    manifest, store_dir = built
    keys, pairing = CASES[case]
    store = RecordingStore(FrameStore.open(store_dir, manifest))
    dataset = PairDataset(manifest, PairConfig(**keys), seed=2, pairing=pairing, store=store)
    for item in _items(manifest):  # one item per batch: the read frames are that sample's alone
        store.prefetched.clear()
        store.read.clear()
        sample = dataset.__getitems__([item])[0]
        assert len(store.prefetched) == 1
        if sample["meta"]["num_redraws"] == 0:  # no redraw here: the first attempt is the sample
            assert sorted(set(store.read)) == store.prefetched[0], item
            frames = torch.cat([torch.as_tensor(sample["meta"][k]).reshape(-1) for k in
                                (("template_frames", "search_frames") if dataset.config.stacked else
                                 ("template_frame", "search_frame"))])
            assert store.prefetched[0] == [(sample["meta"]["row"], f) for f in sorted(set(frames.tolist()))]
        else:  # a row without a visible frame is prefetched nothing; its redraws read unprefetched
            assert store.prefetched[0] == [] and sample["meta"]["redraws"].startswith("no_visible_frame")
    store.prefetched.clear()
    dataset.__getitems__(_items(manifest))
    assert len(store.prefetched) == 1  # the whole batch in one call
    assert len(store.prefetched[0]) > len(manifest)


def test_the_plan_counts_nothing_in_stats(built):
    """The single-visible-frame row and the row without one are both in the plan; only the real draws count."""
    manifest, store = built
    rows = _rows(manifest)
    dataset = PairDataset(manifest, PairConfig(), seed=2, store=store)
    assert dataset._first_frames(rows["fish-2"]) == [(rows["fish-2"], 5)]
    assert dataset._first_frames(rows["fish-3"]) == []
    assert dataset._first_frames(SampleItem(len(manifest), 0)) == []  # out of range: `sample` refuses it
    assert not dataset.stats
    dataset.__getitems__([rows["fish-2"], rows["fish-3"]])
    expected = PairDataset(manifest, PairConfig(), seed=2, store=store)
    expected[rows["fish-2"]], expected[rows["fish-3"]]
    assert dataset.stats == expected.stats and dataset.stats["single_visible_frame"] == 1
    assert dataset.stats["no_visible_frame"] >= 1


@pytest.mark.parametrize("workers", [0, 2])
def test_dataloader_batches_equal_the_per_item_samples_collated(built, workers):
    manifest, store = built
    sampler = HybridSampler(manifest, 24, seed=5)
    sampler.set_epoch(1)
    indices = list(sampler)
    dataset = PairDataset(manifest, PairConfig(num_templates=2, num_search=3), seed=1, store=store)
    expected = [default_collate([dataset[i] for i in indices[at: at + 8]]) for at in range(0, len(indices), 8)]
    loader = DataLoader(PairDataset(manifest, PairConfig(num_templates=2, num_search=3), seed=1, store=store),
                        batch_size=8, sampler=sampler, num_workers=workers, worker_init_fn=init_worker,
                        multiprocessing_context="fork" if workers else None)
    got = list(loader)
    assert len(got) == len(expected) == 3
    for a, b in zip(expected, got, strict=True):
        assert_same(a, b)


def test_bad_items_and_a_closed_store_fail_as_getitem_does(built):
    manifest, store_dir = built
    store = FrameStore.open(store_dir, manifest)
    dataset = PairDataset(manifest, PairConfig(), seed=0, store=store)
    for bad, error in ((len(manifest), IndexError), (-1, IndexError), (SampleItem(-1, 0), IndexError),
                       (SampleItem(0, -1), ValueError), (SampleItem(0.5, 0), Exception), (1.5, Exception),
                       ("0", Exception), (True, Exception)):
        with pytest.raises(error) as one:
            dataset[bad]
        with pytest.raises(type(one.value), match=re.escape(str(one.value))):
            dataset.__getitems__([0, bad])
    assert dataset.__getitems__([]) == []
    as_collated = SampleItem(torch.tensor(0), torch.tensor(7))  # what `default_collate` makes of SampleItems
    assert_same(dataset.__getitems__([as_collated, np.int64(1)])[0], dataset[SampleItem(0, 7)])
    store.close()  # after reads in this process, as before none
    with pytest.raises(StoreError, match="the store is closed; open it again"):
        dataset.__getitems__([0])
    unread = FrameStore.open(store_dir, manifest)
    dataset = PairDataset(manifest, PairConfig(), seed=0, store=unread)
    unread.close()
    with pytest.raises(StoreError, match="the store is closed; open it again"):
        dataset.__getitems__([0])
