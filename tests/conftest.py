"""Shared test helpers: spec writing and the CLI runner."""

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from uoht_data.workers import ensure_short_socket_dir

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
ensure_short_socket_dir()  # the tests' own DataLoaders (not only PairDataset's) under a long TMPDIR

SHARED = Path(__file__).resolve().parents[2] / "shared"


def write_spec(path: Path, body: str, name: str = "test") -> Path:
    """A spec TOML at `path` with a name line and the given [[sources]] body."""
    path.write_text(f'name = "{name}"\nseed = 0\n{body}', encoding="utf-8")
    return path


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


def one_source_spec(tmp_path: Path, kind: str, root: Path, **keys: object) -> Path:
    """`tmp_path/spec.toml` with one source of `kind` at `root`; extra keys as TOML values (JSON-compatible)."""
    import json

    lines = ['name = "t"', "[[sources]]", f'kind = "{kind}"', f'root = "{root}"']
    lines += [f"{key} = {json.dumps(value)}" for key, value in keys.items()]
    path = tmp_path / "spec.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def one_thread() -> Iterator[None]:
    """torch on one thread for the test (training tests compare losses run to run), restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


CATEGORIES = [{"id": 0, "name": "fish", "supercategory": "animal"}, {"id": 3, "name": "diver"}]


def _boxes(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform([0, 0, 5, 5], [50, 40, 30, 20], size=(n, 4)).round(2)


def six_sources(root: Path) -> Path:
    """A spec of LaSOT, GOT-10k, TrackingNet, COCO, RUOD and FishExtend under `root`, each (but FishExtend) with a
    reject, images for the two verified; for comparing engines and worker counts table by table."""
    from uoht_data.layouts import (
        write_coco_dataset,
        write_got10k_list,
        write_got10k_sequence,
        write_lasot_sequence,
        write_trackingnet_sequence,
    )

    image = np.full((24, 32, 3), 90, np.uint8)
    for i, name in enumerate(["fish-1", "fish-2", "cat-1"]):
        write_lasot_sequence(root / "lasot", name, _boxes(6, i), images=[image] * 6 if name != "fish-2" else None)
    (root / "lasot" / "cat" / "cat-1" / "groundtruth.txt").write_text("1,2,3,4\n1,2,x,4\n")
    names = ["GOT-10k_Train_000001", "GOT-10k_Train_000002", "GOT-10k_Train_000003"]
    write_got10k_list(root / "got10k", "train", names)
    for i, name in enumerate(names):
        write_got10k_sequence(root / "got10k", "train", name, _boxes(5, 10 + i), absence=[0, 0, 1, 0, 0] if i else None,
                              meta={"object_class": "fish", "major_class": "animal"})
    (root / "got10k" / "train" / names[2] / "cover.label").write_text("8\n8\n")  # 2 flags for 5 boxes
    for i, (chunk, name) in enumerate([("TRAIN_0", "a"), ("TRAIN_0", "b"), ("TRAIN_1", "c"), ("TRAIN_1", "a")]):
        write_trackingnet_sequence(root / "trackingnet", chunk, name, _boxes(4 + i, 20 + i))
    anns = [{"file_name": "a.jpg", "bbox": [1, 2, 10, 8], "category_id": 0},
            {"file_name": "b.jpg", "bbox": [3, 4, 5, 6], "category_id": 3},
            {"file_name": "a.jpg", "bbox": [0, 0, 4, 4], "category_id": 9},  # unknown category: a reject
            {"file_name": "gone.jpg", "bbox": [0, 0, 4, 4], "category_id": 0}]  # missing image: a reject (verified)
    images = {"a.jpg": image, "b.jpg": image[:10], "gone.jpg": None}
    write_coco_dataset(root / "coco", "annotations/instances_train2017.json", "train2017", images, anns, CATEGORIES)
    write_coco_dataset(root / "ruod", "RUOD_ANN/instances_train.json", "RUOD_pic/train", images, anns, CATEGORIES)
    write_coco_dataset(root / "fishextend", "annotations/train.json", "images", images, anns[:2], CATEGORIES)
    body = ""
    for kind, split, verify in (("lasot", "all", True), ("got10k", "train", False), ("trackingnet", "all", False),
                                ("coco", "train2017", True), ("ruod", "train", False), ("fishextend", "train", False)):
        body += (f'[[sources]]\nkind = "{kind}"\nroot = "{root / kind}"\nsplit = "{split}"\n'
                 f"verify_images = {str(verify).lower()}\n")
    return write_spec(root / "six.toml", body)


def parquet_tables(folder: Path) -> dict[str, object]:
    """Every Parquet file under `folder`, read, by its relative path."""
    import pyarrow.parquet as pq

    return {p.relative_to(folder).as_posix(): pq.read_table(p) for p in sorted(folder.rglob("*.parquet"))}
