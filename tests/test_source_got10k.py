"""GOT-10k reader: official layout, visibility from absence/cover, meta_info by key, VOT splits, bad input."""

from pathlib import Path

import numpy as np
import pytest
from conftest import write_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import SourceError
from uoht_data.layouts import write_got10k_list, write_got10k_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.sources.got10k import parse_meta_info
from uoht_data.spec import load_spec

# Keys deliberately not in the official order: the reader must find them by name.
GOLDFISH_META = {"root_class": "animal", "url": "https://youtu.be/x?t=1:02", "major_class": "fish",
                 "motion_class": "swimming", "object_class": "goldfish", "resolution": "(1920, 1080)"}
PERSON_META = {"object_class": "person", "motion_class": "walking", "major_class": "human", "root_class": "person"}


def _images(n: int) -> list[np.ndarray]:
    return [np.full((24, 32, 3), 40 * i % 255, np.uint8) for i in range(n)]


def _name(i: int) -> str:
    """The official name at 0-based index i of train/list.txt."""
    return f"GOT-10k_Train_{i + 1:06d}"


def _build(tmp_path: Path, root: Path, split: str = "train", verify: bool = False, strict: bool = False) -> Manifest:
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "got10k"\nroot = "{root}"\nsplit = "{split}"\n'
                                              f"verify_images = {str(verify).lower()}\n")
    build_manifest(load_spec(spec), tmp_path / "out", strict=strict)
    return load_manifest(tmp_path / "out")


def _rejects(manifest: Manifest) -> list[dict]:
    return manifest.rejects.to_pylist()


def test_visibility_flags_meta_and_image_size(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    fish, person = _name(0), _name(1)
    write_got10k_list(root, "train", [fish, person])
    boxes = np.array([[0, 5, 10, 8], [1, 2, 3, 4], [2, 2, 3, 4], [3, 3, 0, 4], [4, 4, 5, 5]], float)
    write_got10k_sequence(root, "train", fish, boxes, absence=[0, 1, 0, 0, 0], cover=[8, 8, 0, 5, 8],
                          cut_by_image=[0, 0, 0, 0, 1], meta=GOLDFISH_META, images=_images(5))
    write_got10k_sequence(root, "train", person, np.array([[1, 1, 4, 4]] * 3, float), meta=PERSON_META,
                          images=_images(3))
    m = _build(tmp_path, root, verify=True)

    assert list(m.column("sequence")) == [fish, person]
    i = m.find("got10k", fish)
    # x = 0 on the edge is valid; absent with a non-zero box, cover 0 and w = 0 are not visible; cut stays visible.
    assert m.visible(i).tolist() == [True, False, False, False, True]
    assert m.column("num_visible").tolist() == [2, 3]
    np.testing.assert_array_equal(m.boxes(i), boxes.astype(np.float32))
    frames = m.frames.slice(0, 5)
    assert frames.column("cover").to_pylist() == [8, 8, 0, 5, 8]
    assert frames.column("occluded").to_pylist() == [False, True, False, False, False]
    assert frames.column("cut_by_image").to_pylist() == [False, False, False, False, True]
    assert m.column("class_name").tolist() == ["goldfish", "person"]
    assert m.column("major_class").tolist() == ["fish", "human"]
    assert m.column("domain").tolist() == ["underwater", "open-air"]  # goldfish is in the default underwater list
    assert m.column("split").tolist() == ["train", "train"]
    assert (m.column("width").tolist(), m.column("height").tolist()) == ([32, 32], [24, 24])
    assert m.frame_path(i, 0) == root / "train" / fish / "00000001.jpg"
    assert m.frame_path(i, 4).is_file()
    assert _rejects(m) == []


def test_parse_meta_info_by_key(tmp_path: Path) -> None:
    path = tmp_path / "meta_info.ini"
    path.write_text("[METAINFO]\nmajor_class: fish\nurl: https://a/b?t=0:01\n\nObject_Class : sea turtle\n")
    meta = parse_meta_info(path)
    assert meta["object_class"] == "sea turtle"
    assert meta["major_class"] == "fish"
    assert meta["url"] == "https://a/b?t=0:01"
    assert "[metainfo]" not in meta


def test_val_split_reads_the_val_folder(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    write_got10k_list(root, "train", [_name(0)])
    write_got10k_sequence(root, "train", _name(0), np.ones((2, 4)), meta=PERSON_META)
    write_got10k_list(root, "val", ["GOT-10k_Val_000001"])
    write_got10k_sequence(root, "val", "GOT-10k_Val_000001", np.ones((4, 4)), meta=PERSON_META)
    m = _build(tmp_path, root, split="val")
    assert m.column("sequence").tolist() == ["GOT-10k_Val_000001"]
    assert m.column("split").tolist() == ["val"]
    assert m.frame_path(0, 3) == root / "val" / "GOT-10k_Val_000001" / "00000004.jpg"


@pytest.fixture
def vot_root(tmp_path: Path) -> Path:
    """The full 9335-name train/list.txt, with folders for six names chosen around the VOT split traps."""
    root = tmp_path / "GOT-10k"
    write_got10k_list(root, "train", [_name(i) for i in range(9335)])
    # index 0: vottrain, kept clean; 8277: vottrain, VOT-excluded; 1349: votval, kept clean;
    # 9333: votval, VOT-excluded; 93: excluded, in neither list; 9334: in neither list.
    for index in (0, 8277, 1349, 9333, 93, 9334):
        write_got10k_sequence(root, "train", _name(index), np.ones((2, 4)), meta=PERSON_META)
    return root


@pytest.mark.parametrize(("split", "selected", "listed"), [
    ("vottrain", [_name(0), _name(8277)], 7086),
    ("vottrain-clean", [_name(0)], 7086 - 765),
    ("votval", [_name(1349), _name(9333)], 1249),
    ("votval-clean", [_name(1349)], 1249 - 125),
])
def test_vot_splits_index_list_txt_from_zero_and_clean_by_name(tmp_path: Path, vot_root: Path, split: str,
                                                             selected: list[str], listed: int) -> None:
    m = _build(tmp_path, vot_root, split=split)
    assert sorted(m.column("sequence").tolist()) == sorted(selected)
    assert set(m.column("split").tolist()) == {split}
    missing = [r for r in _rejects(m) if r["reason"] == "listed sequence folder is missing"]
    # Every other listed name is a missing folder, reported at its list.txt line (index + 1).
    assert len(missing) == listed - len(selected)
    assert all(r["path"] == str(vot_root / "train" / "list.txt") for r in missing)
    assert all(r["line"] == int(r["sequence"][-6:]) for r in missing)


def test_vot_split_on_a_short_list_is_a_source_error(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    write_got10k_list(root, "train", [_name(i) for i in range(20)])
    with pytest.raises(SourceError, match="list.txt has 20 names"):
        _build(tmp_path, root, split="vottrain")


def _write_bad_dataset(root: Path) -> dict[str, str]:
    """One good sequence and one per kind of bad input; returns name -> what is wrong."""
    names = {_name(0): "good", _name(1): "fields", _name(2): "number", _name(3): "nan", _name(4): "short-label",
             _name(5): "cover-range", _name(6): "missing-folder", _name(7): "no-meta"}
    write_got10k_list(root, "train", list(names))
    for name, case in names.items():
        if case != "missing-folder":
            write_got10k_sequence(root, "train", name, np.arange(16, dtype=float).reshape(4, 4) + 1,
                                  meta=None if case == "no-meta" else PERSON_META)
    bad_lines = {"fields": (3, "1,2,3"), "number": (2, "1,2,x,4"), "nan": (4, "1,2,nan,4")}
    for name, case in names.items():
        seq = root / "train" / name
        if case in bad_lines:
            number, text = bad_lines[case]
            lines = (seq / "groundtruth.txt").read_text().splitlines()
            lines[number - 1] = text
            (seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
        elif case == "short-label":
            (seq / "absence.label").write_text("0\n0\n0\n")
        elif case == "cover-range":
            (seq / "cover.label").write_text("8\n9\n8\n8\n")
    return names


def test_bad_input_is_rejected_with_file_and_line(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    names = _write_bad_dataset(root)
    m = _build(tmp_path, root)
    assert m.column("sequence").tolist() == [_name(0), _name(7)]  # the good one and the one without meta info
    np.testing.assert_array_equal(m.boxes(0), np.arange(16, dtype=np.float32).reshape(4, 4) + 1)
    assert m.column("class_name").tolist() == ["person", None]
    found = {r["sequence"]: (Path(r["path"]).name, r["line"], r["reason"]) for r in _rejects(m)}
    assert len(_rejects(m)) == len(names) - 1
    by_case = {case: found[name] for name, case in names.items() if name in found}
    assert by_case["fields"][:2] == ("groundtruth.txt", 3) and "found 3" in by_case["fields"][2]
    assert by_case["number"][:2] == ("groundtruth.txt", 2) and "not a decimal number" in by_case["number"][2]
    assert by_case["nan"][:2] == ("groundtruth.txt", 4) and "not a decimal number 'nan'" in by_case["nan"][2]
    assert by_case["short-label"] == ("absence.label", None, "3 flags for 4 boxes")
    assert by_case["cover-range"] == ("cover.label", 2, "flag 2 is 9, expected 0..8")
    assert by_case["missing-folder"] == ("list.txt", 7, "listed sequence folder is missing")
    assert by_case["no-meta"][:2] == ("meta_info.ini", None) and "class" in by_case["no-meta"][2]


def test_missing_frame_is_invisible_and_rejected(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    write_got10k_list(root, "train", [_name(0), _name(1)])
    seq = write_got10k_sequence(root, "train", _name(0), np.ones((4, 4)), meta=PERSON_META, images=_images(4))
    write_got10k_sequence(root, "train", _name(1), np.ones((3, 4)), meta=PERSON_META)  # no images at all
    (seq / "00000003.jpg").unlink()
    m = _build(tmp_path, root, verify=True)
    assert m.column("sequence").tolist() == [_name(0)]
    assert m.visible(0).tolist() == [True, True, False, True]
    rejects = {r["sequence"]: r for r in _rejects(m)}
    assert rejects[_name(0)]["path"] == str(seq / "00000003.jpg")
    assert rejects[_name(1)]["reason"] == "no annotated frame found on disk"


def test_cli_strict_fails_and_writes_nothing(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    _write_bad_dataset(root)
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "got10k"\nroot = "{root}"\nverify_images = false\n')
    out = tmp_path / "out"
    strict = CliRunner().invoke(app, ["build-manifest", str(spec), "--out", str(out), "--strict"])
    assert strict.exit_code == 1, strict.output
    assert not out.exists()
    lenient = CliRunner().invoke(app, ["build-manifest", str(spec), "--out", str(out)])
    assert lenient.exit_code == 0, lenient.output
    assert len(load_manifest(out)) == 2


def test_cli_missing_list_is_exit_2(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    (root / "train").mkdir(parents=True)
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "got10k"\nroot = "{root}"\n')
    result = CliRunner().invoke(app, ["build-manifest", str(spec), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "cannot read GOT-10k sequence list" in result.output and "Traceback" not in result.output
