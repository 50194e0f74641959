"""FishExtend reader: `images/` + `annotations/<split>.json`, category id 0, underwater domain."""

from pathlib import Path

import numpy as np
from conftest import one_source_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.layouts import write_coco_dataset
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import load_spec

CATEGORIES = [{"id": 0, "name": "fish", "supercategory": "animal"}, {"id": 3, "name": "shark"}]


def _write_fishextend(root: Path, split: str = "train") -> Path:
    images = {"f1.jpg": np.full((48, 64, 3), 30, np.uint8), "f2.jpg": np.full((40, 20, 3), 200, np.uint8)}
    annotations = [
        {"id": 0, "file_name": "f1.jpg", "bbox": [4, 5, 12, 7.5], "category_id": 0},
        {"id": 1, "file_name": "f2.jpg", "bbox": [0, 0, 10, 10], "category_id": 3},
        {"id": 2, "file_name": "f2.jpg", "bbox": [1, 2, 3, 4], "category_id": 0},
    ]
    return write_coco_dataset(root, f"annotations/{split}.json", "images", images, annotations, CATEGORIES)


def _spec(tmp_path: Path, root: Path, **keys: object) -> Path:
    return one_source_spec(tmp_path, "fishextend", root, **keys)


def _build(tmp_path: Path, root: Path, **keys: object) -> Manifest:
    build_manifest(load_spec(_spec(tmp_path, root, **keys)), tmp_path / "out")
    return load_manifest(tmp_path / "out")


def test_category_id_zero_and_default_train_split(tmp_path: Path) -> None:
    root = tmp_path / "FishExtend"
    _write_fishextend(root)
    manifest = _build(tmp_path, root)
    rows = {r["sequence"]: r for r in manifest.sequences.to_pylist()}
    assert manifest.rejects.num_rows == 0
    assert {s: (r["class_name"], r["major_class"]) for s, r in rows.items()} == {
        "0": ("fish", "animal"), "1": ("shark", None), "2": ("fish", "animal")}
    assert {(r["domain"], r["split"], r["kind"]) for r in rows.values()} == {("underwater", "train", "image")}
    assert (rows["1"]["width"], rows["1"]["height"]) == (20, 40)
    assert manifest.frame_path(manifest.find("fishextend", "2"), 0) == (root / "images" / "f2.jpg").resolve()
    np.testing.assert_array_equal(manifest.boxes(manifest.find("fishextend", "0")), [[4, 5, 12, 7.5]])


def test_val_split_reads_val_json(tmp_path: Path) -> None:
    root = tmp_path / "FishExtend"
    _write_fishextend(root, split="val")
    manifest = _build(tmp_path, root, split="val")
    assert len(manifest) == 3 and set(manifest.sequences.column("split").to_pylist()) == {"val"}


def test_missing_annotation_file_is_exit_2(tmp_path: Path) -> None:
    root = tmp_path / "FishExtend"
    _write_fishextend(root, split="val")
    result = CliRunner().invoke(app, ["build-manifest", str(_spec(tmp_path, root)), "--out", str(tmp_path / "o")],
                                env={"COLUMNS": "1000"})
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert f"{root / 'annotations' / 'train.json'}: annotation file not found" in result.output
