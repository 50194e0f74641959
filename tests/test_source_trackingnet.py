"""TrackingNet reader: chunked layout, float boxes with padding/CRLF/negative x, integer frame numbers, class map."""

from pathlib import Path

import numpy as np
import pytest
from conftest import write_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import SourceError
from uoht_data.layouts import write_trackingnet_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import load_spec


def _images(n: int) -> list[np.ndarray]:
    return [np.full((24, 32, 3), 20 * i % 255, np.uint8) for i in range(n)]


def _spec(tmp_path: Path, root: Path, split: str = "all", verify: bool = False, extra: str = "") -> Path:
    return write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "trackingnet"\nroot = "{root}"\n'
                                              f'split = "{split}"\nverify_images = {str(verify).lower()}\n{extra}')


def _build(tmp_path: Path, root: Path, **kwargs: object) -> Manifest:
    build_manifest(load_spec(_spec(tmp_path, root, **kwargs)), tmp_path / "out")
    return load_manifest(tmp_path / "out")


def test_padded_crlf_negative_floats(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    anno = root / "TRAIN_0" / "anno" / "seq_a.txt"
    anno.parent.mkdir(parents=True)
    anno.write_bytes(b" 10.5,-3.25,20.0,30.75\r\n-1.5, 2.0,0.0,4.0\r\n 0.0,0.0,1.5,2.5\r\n")
    m = _build(tmp_path, root)
    np.testing.assert_array_equal(m.boxes(0), np.array(
        [[10.5, -3.25, 20.0, 30.75], [-1.5, 2.0, 0.0, 4.0], [0.0, 0.0, 1.5, 2.5]], np.float32))
    assert m.visible(0).tolist() == [True, False, True]  # w = 0 is invisible; negative x is a valid box
    assert m.column("class_name").tolist() == [None]
    assert m.column("split").tolist() == ["TRAIN_0"]
    assert m.rejects.num_rows == 0


def test_frames_are_numbered_as_integers(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    boxes = np.column_stack([np.arange(13), np.zeros(13), np.full(13, 5), np.full(13, 5)]).astype(float)
    write_trackingnet_sequence(root, "TRAIN_0", "seq_a", boxes, images=_images(13))
    (root / "TRAIN_0" / "frames" / "seq_a" / "10.jpg").unlink()
    m = _build(tmp_path, root, verify=True)
    # Frame 10 (the 11th line) is the missing one, not the 3rd name in sorted order ('0', '1', '10', ...).
    assert np.flatnonzero(~m.visible(0)).tolist() == [10]
    assert m.boxes(0)[10, 0] == 10.0
    assert m.frame_path(0, 10) == root / "TRAIN_0" / "frames" / "seq_a" / "10.jpg"
    assert m.frame_path(0, 9).name == "9.jpg" and m.frame_path(0, 9).is_file()
    assert (m.column("width")[0], m.column("height")[0]) == (32, 24)
    rejects = m.rejects.to_pylist()
    assert [(r["path"], r["line"]) for r in rejects] == [(str(root / "TRAIN_0" / "frames" / "seq_a" / "10.jpg"), None)]


def test_sequence_without_frames_is_rejected_when_verifying(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    write_trackingnet_sequence(root, "TRAIN_0", "seq_a", np.ones((3, 4)), images=_images(3))
    write_trackingnet_sequence(root, "TRAIN_0", "seq_b", np.ones((3, 4)))
    m = _build(tmp_path, root, verify=True)
    assert m.column("sequence").tolist() == ["seq_a"]
    assert m.rejects.to_pylist()[0]["reason"] == "image folder missing"


def test_class_map_file_and_builtin(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    for seq in ("Nf1aqv5Fg5o_0", "AAB6lO-XiKE_0", "not_in_map"):
        write_trackingnet_sequence(root, "TRAIN_0", seq, np.ones((2, 4)))
    builtin = _build(tmp_path, root, extra='class_map = "builtin"\n')
    assert dict(zip(builtin.column("sequence"), builtin.column("class_name"), strict=True)) == {
        "AAB6lO-XiKE_0": "person", "Nf1aqv5Fg5o_0": "airplane", "not_in_map": None}
    (root / "classes.txt").write_text("not_in_map\tcat\n\nNf1aqv5Fg5o_0\tboat\n")
    own = _build(tmp_path, root, extra='class_map = "classes.txt"\n')  # relative to the source root
    assert dict(zip(own.column("sequence"), own.column("class_name"), strict=True)) == {
        "AAB6lO-XiKE_0": None, "Nf1aqv5Fg5o_0": "boat", "not_in_map": "cat"}


def test_malformed_class_map_is_a_source_error(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    write_trackingnet_sequence(root, "TRAIN_0", "seq_a", np.ones((2, 4)))
    (root / "classes.txt").write_text("seq_a\tcat\nseq_b cat\n")
    with pytest.raises(SourceError) as info:
        _build(tmp_path, root, extra='class_map = "classes.txt"\n')
    assert info.value.line == 2


def test_chunk_selection_in_numeric_order(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    for chunk in ("TRAIN_11", "TRAIN_2", "TRAIN_0"):
        write_trackingnet_sequence(root, chunk, f"seq_{chunk.lower()}", np.ones((2, 4)))
    (root / "TEST" / "anno").mkdir(parents=True)  # the test chunk is never part of a train split
    everything = _build(tmp_path, root)
    assert everything.column("split").tolist() == ["TRAIN_0", "TRAIN_2", "TRAIN_11"]
    some = _build(tmp_path, root, split="TRAIN_11,TRAIN_2")
    assert some.column("sequence").tolist() == ["seq_train_2", "seq_train_11"]
    assert some.frame_path(1, 0) == root / "TRAIN_11" / "frames" / "seq_train_11" / "0.jpg"
    with pytest.raises(SourceError, match="TRAIN_5"):
        _build(tmp_path, root, split="TRAIN_0,TRAIN_5")


def test_malformed_lines_leave_the_sequence_out(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    anno = root / "TRAIN_0" / "anno"
    write_trackingnet_sequence(root, "TRAIN_0", "good", np.array([[1.5, 2, 3, 4], [5, 6, 7, 8]]))
    anno.joinpath("fields.txt").write_text("1,2,3,4\n1,2,3\n")
    anno.joinpath("number.txt").write_text("1,2,3,4\n1,2,3,4\n1,2,abc,4\n")
    anno.joinpath("nan.txt").write_text("nan,2,3,4\n")
    anno.joinpath("merged.txt").write_text("1,2,3,4\n12 34,2,3,4\n")  # a space inside a field is not a separator
    m = _build(tmp_path, root)
    assert m.column("sequence").tolist() == ["good"]
    np.testing.assert_array_equal(m.boxes(0), np.array([[1.5, 2, 3, 4], [5, 6, 7, 8]], np.float32))
    found = {r["sequence"]: (Path(r["path"]).name, r["line"]) for r in m.rejects.to_pylist()}
    assert found == {"fields": ("fields.txt", 2), "number": ("number.txt", 3), "nan": ("nan.txt", 1),
                     "merged": ("merged.txt", 2)}


def test_cli_strict_exit_1_and_missing_chunk_exit_2(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    write_trackingnet_sequence(root, "TRAIN_0", "good", np.ones((2, 4)))
    (root / "TRAIN_0" / "anno" / "bad.txt").write_text("1,2,3\n")
    out = tmp_path / "out"
    strict = CliRunner().invoke(app, ["build-manifest", str(_spec(tmp_path, root)), "--out", str(out), "--strict"])
    assert strict.exit_code == 1, strict.output
    assert not out.exists()
    missing = CliRunner().invoke(app, ["build-manifest", str(_spec(tmp_path, root, split="TRAIN_3")), "--out",
                                       str(out)])
    assert missing.exit_code == 2, missing.output
    assert "TRAIN_3" in missing.output and "Traceback" not in missing.output
