"""`--engine ray`: the six fixture sources read as Ray tasks give the local engine's tables row for row."""

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import write_spec

from uoht_data.layouts import (
    write_coco_dataset,
    write_got10k_list,
    write_got10k_sequence,
    write_lasot_sequence,
    write_trackingnet_sequence,
)
from uoht_data.manifest import schema
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.ray_engine import local_temp_dir
from uoht_data.spec import load_spec

ray = pytest.importorskip("ray")

CATEGORIES = [{"id": 0, "name": "fish", "supercategory": "animal"}, {"id": 3, "name": "diver"}]


def _boxes(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform([0, 0, 5, 5], [50, 40, 30, 20], size=(n, 4)).round(2)


def _six_sources(root: Path) -> Path:
    """LaSOT, GOT-10k, TrackingNet, COCO, RUOD and FishExtend, each with a reject, images for the two verified."""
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


@pytest.fixture(scope="module")
def local_ray():  # noqa: ANN201
    temp = local_temp_dir()  # the suite runs under a TMPDIR too long for Ray's sockets
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             **({"_temp_dir": temp} if temp else {}))
    yield
    ray.shutdown()


def _tables(folder: Path) -> dict[str, object]:
    return {p.relative_to(folder).as_posix(): pq.read_table(p) for p in sorted(folder.rglob("*.parquet"))}


def test_ray_engine_writes_the_local_engines_tables_row_for_row(tmp_path: Path, local_ray: None) -> None:
    spec = load_spec(_six_sources(tmp_path / "data"))
    local = build_manifest(spec, tmp_path / "local", workers=2)
    distributed = build_manifest(spec, tmp_path / "ray", workers=2, engine="ray")
    assert distributed.summaries == local.summaries
    assert distributed.rejects.num_rows >= 6  # every source but FishExtend contributes at least one
    expected, got = _tables(tmp_path / "local"), _tables(tmp_path / "ray")
    assert sorted(got) == sorted(expected) and schema.SEQUENCES_FILE in got
    for name, table in expected.items():
        assert got[name].equals(table), name
    assert (tmp_path / "ray" / schema.INFO_FILE).is_file()


def test_a_source_error_in_a_ray_task_is_the_readers_one_line_error(tmp_path: Path, local_ray: None) -> None:
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "coco"\nroot = "{tmp_path / "coco"}"\n')
    (tmp_path / "coco" / "annotations").mkdir(parents=True)
    (tmp_path / "coco" / "annotations" / "instances_train2017.json").write_text("{broken")
    from uoht_data.errors import SourceError

    with pytest.raises(SourceError, match="broken JSON") as error:
        build_manifest(load_spec(spec), tmp_path / "out", engine="ray")
    assert type(error.value) is SourceError and "instances_train2017.json" in str(error.value)
    assert not (tmp_path / "out").exists()
