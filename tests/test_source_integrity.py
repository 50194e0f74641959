"""The bad inputs of issue 11 for the video readers (LaSOT, TrackingNet, GOT-10k), each through a real build:
the exact input, the reject or exit code expected, and an earlier manifest at `--out` left as it was."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import write_spec

from uoht_data.errors import SourceError
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest.build import StrictBuildError, build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.spec import load_spec


def _boxes(n: int) -> np.ndarray:
    return np.array([[10 + i, 20, 30, 40] for i in range(n)], dtype=float)


def _lasot_spec(tmp_path: Path, root: Path, extra: str = "") -> Path:
    return write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "lasot"\nroot = "{root}"\nsplit = "all"\n'
                                              f"verify_images = false\n{extra}")


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _with_earlier_manifest(tmp_path: Path, root: Path) -> tuple[Path, dict[str, bytes]]:
    """A good build at tmp_path/m of `root` as it is now; returns its spec and files."""
    spec = _lasot_spec(tmp_path, root)
    build_manifest(load_spec(spec), tmp_path / "m")
    return spec, _files(tmp_path / "m")


@pytest.mark.parametrize(("file", "content", "line", "reason"), [
    ("groundtruth.txt", "1,2,3,4\n33,15,1e39,18\n1,2,3,4\n", 2, "not finite as float32"),
    ("groundtruth.txt", "1,2,3,4\n0x10,15,12,18\n1,2,3,4\n", 2, "not a decimal number '0x10'"),
    ("groundtruth.txt", "1,2,3,4\n1_000,15,12,18\n1,2,3,4\n", 2, "not a decimal number '1_000'"),
    ("groundtruth.txt", '1,2,3,4\n"17",15,12,18\n1,2,3,4\n', 2, "not a decimal number"),
    ("full_occlusion.txt", "0,7,0\n", 1, "flag 2 is 7, expected 0..1"),
    ("out_of_view.txt", "0,0,300\n", 1, "flag 3 is 300, expected 0..1"),
])
def test_lasot_bad_values_are_strict_rejects_and_keep_the_earlier_manifest(
        tmp_path: Path, file: str, content: str, line: int, reason: str) -> None:
    root = tmp_path / "LaSOT"
    bad = write_lasot_sequence(root, "bear-1", _boxes(3))
    write_lasot_sequence(root, "bear-2", _boxes(3))
    spec, before = _with_earlier_manifest(tmp_path, root)
    (bad / file).write_text(content)
    with pytest.raises(StrictBuildError, match=re.escape(f"{file}:{line}: ")) as info:
        build_manifest(load_spec(spec), tmp_path / "m", strict=True)
    assert reason in str(info.value)
    assert _files(tmp_path / "m") == before
    result = build_manifest(load_spec(spec), tmp_path / "m")
    [reject] = result.rejects.to_pylist()
    assert (reject["path"], reject["line"]) == (str(bad / file), line) and reason in reject["reason"]
    assert load_manifest(tmp_path / "m").column("sequence").tolist() == ["bear-2"]


def test_lasot_folders_off_the_layout_are_rejects(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    write_lasot_sequence(root, "airplane-1", _boxes(3))
    write_lasot_sequence(root, "shark-1", _boxes(3))
    (root / "shark" / "shark-1").rename(root / "airplane" / "shark-1")
    write_lasot_sequence(root, "goldfish-1", _boxes(3))
    (root / "goldfish" / "goldfish-1").rename(root / "goldfish" / "goldfish_1")
    (root / "README.txt").write_text("a file at the root is not a class")
    (root / "airplane" / ".cache").mkdir()
    result = build_manifest(load_spec(_lasot_spec(tmp_path, root)), tmp_path / "m")
    rejects = {(r["sequence"], Path(r["path"]).relative_to(root).as_posix()) for r in result.rejects.to_pylist()}
    assert rejects == {("shark-1", "airplane/shark-1"), ("goldfish_1", "goldfish/goldfish_1")}
    assert all("not <class>/<class>-<n>" in r for r in result.rejects.column("reason").to_pylist())
    assert load_manifest(tmp_path / "m").column("sequence").tolist() == ["airplane-1"]


def test_lasot_non_utf8_folder_names_are_rejects(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    write_lasot_sequence(root, "bear-1", _boxes(3))
    write_lasot_sequence(root, "cat-1", _boxes(3))
    os.rename(os.fsencode(root / "cat" / "cat-1"), os.fsencode(root / "cat") + b"/caf\xe9-1")
    os.mkdir(os.fsencode(root) + b"/\xff\xfe")
    result = build_manifest(load_spec(_lasot_spec(tmp_path, root)), tmp_path / "m")
    found = {(r["sequence"], r["path"].rsplit("/", 1)[-1], r["reason"]) for r in result.rejects.to_pylist()}
    assert found == {("caf\\xe9-1", "caf\\xe9-1", "folder is not <class>/<class>-<n> (class folder 'cat')"),
                     (None, "\\xff\\xfe", "class folder name is not UTF-8")}
    assert load_manifest(tmp_path / "m").column("sequence").tolist() == ["bear-1"]


def test_a_root_one_level_off_is_exit_2_naming_root_and_layout(tmp_path: Path) -> None:
    """Root at the parent of the dataset: 0 sequences used to be exit 0, even under --strict."""
    root = tmp_path / "data" / "LaSOT"
    write_lasot_sequence(root, "bear-1", _boxes(3))
    spec = _lasot_spec(tmp_path, tmp_path / "data")
    for strict in ([], ["--strict"]):
        done = subprocess.run([sys.executable, "-c", "from uoht_cli.app import main; main()", "build-manifest",
                               str(spec), "--out", str(tmp_path / "m"), *strict], capture_output=True, text=True)
        assert done.returncode == 2 and "Traceback" not in done.stderr
        message = " ".join(done.stderr.split())
        assert "yields no sequence" in message and "<class>/<class>-<n>" in message and "allow_empty" in message
    assert not (tmp_path / "m").exists()
    allowed = _lasot_spec(tmp_path, tmp_path / "data", extra="allow_empty = true\n")
    result = build_manifest(load_spec(allowed), tmp_path / "m")
    assert result.summaries[0].sequences == 0 and result.rejects.num_rows == 1  # data/LaSOT/bear: off the layout


def test_trackingnet_huge_value_non_utf8_name_and_duplicate_across_chunks(tmp_path: Path) -> None:
    root = tmp_path / "TrackingNet"
    for chunk in ("TRAIN_0", "TRAIN_1"):
        (root / chunk / "anno").mkdir(parents=True)
    (root / "TRAIN_0" / "anno" / "good.txt").write_text("1.5,2,3,4\n2.5,2,3,4\n")
    (root / "TRAIN_0" / "anno" / "huge.txt").write_text("1.5,2,3,4\n1e308,2,3,4\n")
    (root / "TRAIN_1" / "anno" / "good.txt").write_text("9,9,9,9\n")
    with open(os.fsencode(root / "TRAIN_1" / "anno") + b"/bad\xff.txt", "w") as file:
        file.write("1,2,3,4\n")
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "trackingnet"\nroot = "{root}"\n'
                                              "verify_images = false\n")
    result = build_manifest(load_spec(spec), tmp_path / "m")
    found = {(Path(r["path"]).relative_to(root).as_posix(), r["line"], r["reason"].split(":")[0].split(" (")[0])
             for r in result.rejects.to_pylist()}
    assert found == {("TRAIN_0/anno/huge.txt", 2, "value not finite as float32"),
                     ("TRAIN_1/anno/good.txt", None, "duplicate sequence id"),
                     ("TRAIN_1/anno/bad\\xff.txt", None, "anno file name is not UTF-8")}
    m = load_manifest(tmp_path / "m")
    assert m.column("sequence").tolist() == ["good"] and m.boxes(0).tolist() == [[1.5, 2, 3, 4], [2.5, 2, 3, 4]]


def test_got10k_duplicate_names_the_list_line(tmp_path: Path) -> None:
    from uoht_data.layouts import write_got10k_sequence

    root = tmp_path / "GOT10k"
    write_got10k_sequence(root, "train", "GOT-10k_Train_000001", _boxes(3), meta={"object_class": "bear"})
    (root / "train" / "list.txt").write_text("GOT-10k_Train_000001\nGOT-10k_Train_000001\n")
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "got10k"\nroot = "{root}"\n'
                                              "verify_images = false\n")
    result = build_manifest(load_spec(spec), tmp_path / "m")
    [reject] = result.rejects.to_pylist()
    assert (reject["path"], reject["line"]) == (str(root / "train" / "list.txt"), 2)
    assert reject["reason"] == "duplicate sequence id (first listed at line 1)"


def test_non_utf8_override_file_is_one_error(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    write_lasot_sequence(root, "bear-1", _boxes(3))
    (root / "domains.txt").write_bytes(b"bear-1,underwater # caf\xe9\n")
    spec = _lasot_spec(tmp_path, root, extra='domain_overrides = "domains.txt"\n')
    with pytest.raises(Exception, match="not UTF-8") as info:
        build_manifest(load_spec(spec), tmp_path / "m")
    assert str(root / "domains.txt") in str(info.value) and not isinstance(info.value, UnicodeError)


def test_missing_root_of_a_source_is_still_a_source_error(tmp_path: Path) -> None:
    spec = load_spec(_lasot_spec(tmp_path, tmp_path / "gone"), check_roots=False)
    with pytest.raises(SourceError, match="not a folder"):
        build_manifest(spec, tmp_path / "m")
