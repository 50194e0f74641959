"""RUOD reader: the official and the UOSTrack layout, `ignore` handling, underwater domain."""

from pathlib import Path

import numpy as np
import pytest
from conftest import one_source_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.layouts import write_coco_dataset
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import load_spec

CLASSES = ("holothurian", "echinus", "scallop", "starfish", "fish", "corals", "diver", "cuttlefish", "turtle",
           "jellyfish")
CATEGORIES = [{"id": i + 1, "name": name} for i, name in enumerate(CLASSES)]  # RUOD: no supercategory
LAYOUTS = {"official": ("RUOD_ANN/instances_{split}.json", "RUOD_pic/{split}"),
           "uostrack": ("annotations/instances_{split}.json", "images/{split}")}


def _write_ruod(root: Path, layout: str, split: str = "train") -> Path:
    annotation_file, image_dir = (p.format(split=split) for p in LAYOUTS[layout])
    images = {"000001.jpg": np.full((48, 64, 3), 40, np.uint8), "000002.jpg": np.full((24, 32, 3), 90, np.uint8)}
    annotations = [
        {"id": 11, "file_name": "000001.jpg", "bbox": [2, 3, 20, 10], "category_id": 5, "ignore": 0},
        {"id": 12, "file_name": "000001.jpg", "bbox": [30, 5, 8, 8], "category_id": 7, "ignore": 1},
        {"id": 13, "file_name": "000002.jpg", "bbox": [1, 1, 6, 9], "category_id": 10, "ignore": 0},
    ]
    return write_coco_dataset(root, annotation_file, image_dir, images, annotations, CATEGORIES,
                              extra={"type": "instances"})


def _spec(tmp_path: Path, root: Path, **keys: object) -> Path:
    return one_source_spec(tmp_path, "ruod", root, **keys)


def _build(tmp_path: Path, root: Path, **keys: object) -> Manifest:
    build_manifest(load_spec(_spec(tmp_path, root, **keys)), tmp_path / "out")
    return load_manifest(tmp_path / "out")


@pytest.mark.parametrize("layout", ["official", "uostrack"])
def test_both_layouts_give_the_same_sequences(tmp_path: Path, layout: str) -> None:
    root = tmp_path / "RUOD"
    _write_ruod(root, layout)
    manifest = _build(tmp_path, root)
    rows = {r["sequence"]: r for r in manifest.sequences.to_pylist()}
    assert sorted(rows) == ["11", "13"]  # ignore == 1 (annotation 12) is not a sequence, and not a reject
    assert manifest.rejects.num_rows == 0
    assert {s: r["class_name"] for s, r in rows.items()} == {"11": "fish", "13": "jellyfish"}
    assert {r["major_class"] for r in rows.values()} == {None}
    assert {r["domain"] for r in rows.values()} == {"underwater"}
    assert (rows["13"]["width"], rows["13"]["height"], rows["13"]["split"]) == (32, 24, "train")
    image_dir = LAYOUTS[layout][1].format(split="train")
    assert manifest.frame_path(manifest.find("ruod", "13"), 0) == (root / image_dir / "000002.jpg").resolve()
    np.testing.assert_array_equal(manifest.boxes(manifest.find("ruod", "11")), [[2, 3, 20, 10]])


def test_official_layout_wins_when_both_are_present(tmp_path: Path) -> None:
    root = tmp_path / "RUOD"
    _write_ruod(root, "official")
    stale = _write_ruod(root, "uostrack")
    stale.write_text("not json")  # never read: the official layout comes first
    manifest = _build(tmp_path, root)
    assert manifest.sequences.column("path_template").to_pylist() == ["RUOD_pic/train/000001.jpg",
                                                                      "RUOD_pic/train/000002.jpg"]


def test_test_split_and_spec_overrides(tmp_path: Path) -> None:
    root = tmp_path / "RUOD"
    write_coco_dataset(root, "my/ann.json", "my/pics", {"p.jpg": np.zeros((10, 12, 3), np.uint8)},
                       [{"id": 5, "file_name": "p.jpg", "bbox": [0, 0, 3, 3], "category_id": 4}], CATEGORIES)
    manifest = _build(tmp_path, root, split="test", annotations="my/ann.json", images="my/pics")
    [row] = manifest.sequences.to_pylist()
    assert (row["sequence"], row["class_name"], row["split"], row["width"]) == ("5", "starfish", "test", 12)


def test_no_layout_is_exit_2_naming_both(tmp_path: Path) -> None:
    root = tmp_path / "RUOD"
    root.mkdir()
    result = CliRunner().invoke(app, ["build-manifest", str(_spec(tmp_path, root)), "--out", str(tmp_path / "o")],
                                env={"COLUMNS": "1000"})
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "RUOD_ANN/instances_train.json" in result.output and "annotations/instances_train.json" in result.output
