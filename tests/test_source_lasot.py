"""LaSOT reader: official layout, visibility from the flag files, splits, bad input, and the real annotations."""

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
from conftest import write_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.layouts import lasot_from_annotation_archive, write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.spec import load_spec


def _spec(tmp_path: Path, root: Path, split: str = "all", verify: bool = False, extra: str = "") -> Path:
    return write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "lasot"\nroot = "{root}"\nsplit = "{split}"\n'
                                              f"verify_images = {str(verify).lower()}\n{extra}")


def _boxes(n: int, x0: float = 10) -> np.ndarray:
    return np.array([[x0 + i, 20, 30, 40] for i in range(n)], dtype=float)


def test_visibility_comes_from_flag_files_not_boxes(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    boxes = _boxes(6)
    boxes[0, 0] = 0  # on the image edge: valid
    boxes[4] = 0  # all-zero box, not flagged: invisible by size
    write_lasot_sequence(root, "crab-3", boxes, full_occlusion=[0, 1, 0, 0, 0, 0], out_of_view=[0, 0, 1, 0, 0, 0])
    build_manifest(load_spec(_spec(tmp_path, root)), tmp_path / "m")
    m = load_manifest(tmp_path / "m")
    assert m.column("sequence").tolist() == ["crab-3"]
    assert m.visible(0).tolist() == [True, False, False, True, False, True]
    assert m.boxes(0)[1].tolist() == [11, 20, 30, 40]  # an occluded frame keeps its box
    frames = m.frames
    assert frames.column("occluded").to_pylist() == [False, True, False, False, False, False]
    assert frames.column("out_of_view").to_pylist() == [False, False, True, False, False, False]
    assert m.column("class_name").tolist() == ["crab"] and m.column("num_visible").tolist() == [3]


def test_splits_use_the_official_test_list(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    for name in ("airplane-1", "airplane-2", "airplane-9", "crab-10"):  # airplane-1 and -9 are official test
        write_lasot_sequence(root, name, _boxes(3))
    for split, expected in (("train", ["airplane-2", "crab-10"]), ("test", ["airplane-1", "airplane-9"]),
                            ("all", ["airplane-1", "airplane-2", "airplane-9", "crab-10"])):
        build_manifest(load_spec(_spec(tmp_path, root, split)), tmp_path / split)
        m = load_manifest(tmp_path / split)
        assert m.column("sequence").tolist() == expected
    assert set(load_manifest(tmp_path / "all").column("split")) == {"train", "test"}


def test_frame_paths_and_image_checks(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    images = [np.full((24, 32, 3), 100, np.uint8) for _ in range(4)]
    folder = write_lasot_sequence(root, "goldfish-2", _boxes(4), images=images)
    (folder / "img" / "00000003.jpg").unlink()
    result = build_manifest(load_spec(_spec(tmp_path, root, verify=True)), tmp_path / "m")
    m = load_manifest(tmp_path / "m")
    assert m.frame_path(0, 0) == folder / "img" / "00000001.jpg" and m.frame_path(0, 0).exists()
    assert (m.column("width")[0], m.column("height")[0]) == (32, 24)
    assert m.visible(0).tolist() == [True, True, False, True]  # missing frame kept, invisible
    assert result.rejects.column("path").to_pylist() == [str(folder / "img" / "00000003.jpg")]
    assert m.column("domain").tolist() == ["underwater"]  # goldfish is in LaSOT's default underwater classes


@pytest.mark.parametrize(("content", "line", "reason"), [
    (b"1,2,3,4\n1,2,3\n", 2, "expected 4 fields"),
    (b"1,2,3,4\n1,2,x,4\n", 2, "not a decimal number"),
    (b"1,2,3,4\n1,2,3,4\nnan,2,3,4\n", 3, "not a decimal number 'nan'"),
    (b"1,2,3,4\n1,2,,4\n", 2, "not a decimal number"),  # an empty field is not a null box
    (b"1,2,3,4\n\n1,2,3,4\n", 2, "expected 4 fields"),
    (b"", None, "empty box file"),
])
def test_malformed_box_lines_are_rejected_with_line(tmp_path: Path, content: bytes, line: int, reason: str) -> None:
    root = tmp_path / "LaSOT"
    bad = write_lasot_sequence(root, "bear-1", _boxes(3))
    (bad / "groundtruth.txt").write_bytes(content)
    write_lasot_sequence(root, "bear-2", _boxes(3))
    result = build_manifest(load_spec(_spec(tmp_path, root)), tmp_path / "m")
    rejects = result.rejects.to_pylist()
    assert len(rejects) == 1
    assert rejects[0]["path"] == str(bad / "groundtruth.txt") and rejects[0]["line"] == line
    assert reason in rejects[0]["reason"]
    assert load_manifest(tmp_path / "m").column("sequence").tolist() == ["bear-2"]


def test_flag_length_mismatch_drops_sequence(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    folder = write_lasot_sequence(root, "bear-1", _boxes(3))
    (folder / "out_of_view.txt").write_text("0,0\n")
    result = build_manifest(load_spec(_spec(tmp_path, root, extra="allow_empty = true\n")), tmp_path / "m")
    assert result.rejects.column("reason").to_pylist() == ["2 flags for 3 boxes"]
    assert len(load_manifest(tmp_path / "m")) == 0


def test_cli_strict_exit_codes_and_earlier_manifest_kept(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    write_lasot_sequence(root, "bear-1", _boxes(3))
    spec = _spec(tmp_path, root, extra="allow_empty = true\n")
    runner = CliRunner()
    ok = runner.invoke(app, ["build-manifest", str(spec), "--out", str(tmp_path / "m")])
    assert ok.exit_code == 0, ok.output
    before = {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()}
    (root / "bear" / "bear-1" / "groundtruth.txt").write_text("1,2,3\n1,2,3,4\n1,2,3,4\n")
    strict = runner.invoke(app, ["build-manifest", str(spec), "--out", str(tmp_path / "m"), "--strict"])
    assert strict.exit_code == 1
    assert "groundtruth.txt:1" in strict.output and "Traceback" not in strict.output
    assert {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()} == before
    lenient = runner.invoke(app, ["build-manifest", str(spec), "--out", str(tmp_path / "m")])
    assert lenient.exit_code == 0 and "rejected 1" in lenient.output
    missing = runner.invoke(app, ["build-manifest", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "m")])
    assert missing.exit_code == 2 and "file not found" in missing.output


def test_real_lasot_annotations(tmp_path: Path, shared_dir: Path) -> None:
    """The facts of ../shared/README.md, measured through the reader on the real annotations."""
    root = tmp_path / "LaSOT"
    assert lasot_from_annotation_archive(shared_dir / "data" / "lasot-annotations.tar.xz", root) == 1400
    build_manifest(load_spec(_spec(tmp_path, root, "all")), tmp_path / "m")
    m = load_manifest(tmp_path / "m")
    frames = m.frames
    assert len(m) == 1400 and frames.num_rows == 3_517_342
    lengths = m.column("num_frames")
    assert (lengths.min(), lengths.max()) == (1000, 11397)
    occluded = frames.column("occluded")
    assert pc.sum(occluded).as_py() == 97_968
    zero = pc.and_(pc.and_(pc.equal(frames["x"], 0), pc.equal(frames["y"], 0)),
                   pc.and_(pc.equal(frames["w"], 0), pc.equal(frames["h"], 0)))
    assert pc.sum(pc.and_(occluded, zero)).as_py() == 21_662
    le0 = [pc.less_equal(frames[c], 0) for c in "xywh"]
    edge = pc.and_(pc.invert(zero), pc.or_(pc.or_(le0[0], le0[1]), pc.or_(le0[2], le0[3])))
    assert pc.sum(edge).as_py() == 8_530
    sized = pc.and_(pc.greater(frames["w"], 0), pc.greater(frames["h"], 0))
    assert pc.sum(frames["visible"]).as_py() == pc.sum(pc.and_(sized, pc.invert(occluded))).as_py() == 3_419_367
    test = m.column("split") == "test"
    assert test.sum() == 280 and lengths[test].sum() == 685_360
    classes = m.column("class_name")
    for cls in np.unique(classes):
        assert (test & (classes == cls)).sum() == 4 and (~test & (classes == cls)).sum() == 16


def test_unreadable_first_image_drops_the_sequence(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    images = [np.full((24, 32, 3), 90, np.uint8) for _ in range(3)]
    bad = write_lasot_sequence(root, "shark-1", _boxes(3), images=images)
    (bad / "img" / "00000001.jpg").write_bytes(b"not a jpeg")
    write_lasot_sequence(root, "shark-2", _boxes(3), images=images)
    result = build_manifest(load_spec(_spec(tmp_path, root, verify=True)), tmp_path / "m")
    assert [(r["sequence"], r["reason"]) for r in result.rejects.to_pylist()] == [("shark-1", "unreadable image")]
    assert load_manifest(tmp_path / "m").column("sequence").tolist() == ["shark-2"]
