"""Benchmark layouts: packaged UOT100 / UTB180 lists and subsets, frame listing, ground-truth reading, errors."""

import json
from pathlib import Path

import numpy as np
import pytest

from uoht_data.errors import BenchmarkError
from uoht_data.evaluation.benchmarks import load_benchmark, read_boxes
from uoht_data.images import list_frames


def test_uot100_subsets_are_fixed_to_28_plus_78() -> None:
    bench = load_benchmark("uot100")
    similar, other = set(bench.names("similar")), set(bench.names("other"))
    assert (len(bench.names()), len(similar), len(other)) == (106, 28, 78)
    assert not similar & other and similar | other == set(bench.names())
    # The release had Rocketman in both lists and RedSeaReptile in neither.
    assert "Rocketman" in similar and "Rocketman" not in other
    assert "RedSeaReptile" in other


def test_utb180_lists_and_attribute_subsets() -> None:
    bench = load_benchmark("UTB180")
    counts = {name: len(members) for name, members in bench.subsets.items()}
    assert counts == {"all": 180, "similar": 116, "other": 64, "SV": 88, "OV": 7, "PFO": 92, "DA": 24, "LR": 12,
                      "FM": 33, "MB": 8}
    assert bench.info("Video_0001").frames_dir == "Video_0001/imgs"
    assert sum(info.length for info in bench.sequences.values()) == 58963


def _touch_frames(folder: Path, numbers: list[int], digits: int) -> None:
    folder.mkdir(parents=True)
    for n in numbers:
        (folder / f"{n:0{digits}d}.jpg").write_bytes(b"")


def test_frames_sort_by_integer_whatever_the_padding(tmp_path: Path) -> None:
    folder = tmp_path / "Rocketman" / "img"
    _touch_frames(folder, [1, 2, 9, 10, 100], digits=0)
    (folder / "notes.txt").write_text("not a frame")
    assert [p.name for p in list_frames(folder, "jpg")] == ["1.jpg", "2.jpg", "9.jpg", "10.jpg", "100.jpg"]
    (folder / "cover.jpg").write_bytes(b"")
    with pytest.raises(BenchmarkError, match="not an integer"):
        list_frames(folder, "jpg")


def test_two_files_for_one_frame_is_an_error(tmp_path: Path) -> None:
    folder = tmp_path / "imgs"
    _touch_frames(folder, [1, 2], digits=3)
    (folder / "0002.jpg").write_bytes(b"")
    with pytest.raises(BenchmarkError, match="two files for frame 2"):
        list_frames(folder, "jpg")


@pytest.mark.parametrize("separator", ["\t", ",", " ", ", "])
def test_ground_truth_separators(tmp_path: Path, separator: str) -> None:
    path = tmp_path / "groundtruth_rect.txt"
    path.write_text(f"1{separator}2{separator}3.5{separator}4\n5{separator}6{separator}7{separator}8\n\n")
    np.testing.assert_allclose(read_boxes(path), [[1, 2, 3.5, 4], [5, 6, 7, 8]])


def test_bad_ground_truth_lines_are_named(tmp_path: Path) -> None:
    path = tmp_path / "groundtruth_rect.txt"
    path.write_text("1,2,3,4\n5,6,7\n")
    with pytest.raises(BenchmarkError, match="found 3") as info:
        read_boxes(path)
    assert info.value.line == 2 and info.value.path == path
    path.write_text("1,2,3,4\n5,6,7,8\n1,x,3,4\n")
    with pytest.raises(BenchmarkError, match="not a number") as info:
        read_boxes(path)
    assert info.value.line == 3
    path.write_text("\n")
    with pytest.raises(BenchmarkError, match="empty"):
        read_boxes(path)


def _utb_sequence(root: Path, name: str, frames: int, digits: int) -> None:
    _touch_frames(root / name / "imgs", list(range(1, frames + 1)), digits)
    rows = [f"{10 + i}\t{20 + i}\t30\t40" for i in range(frames)]
    (root / name / "groundtruth_rect.txt").write_text("\n".join(rows) + "\n")


def test_load_sequence_in_utb180_layout(tmp_path: Path) -> None:
    bench = load_benchmark("utb180")
    _utb_sequence(tmp_path, "Video_0001", 12, digits=4)
    _utb_sequence(tmp_path, "Video_02", 3, digits=3)
    seq = bench.load_sequence(tmp_path, "Video_0001")
    assert [p.name for p in seq.frames[:2]] == ["0001.jpg", "0002.jpg"] and len(seq.frames) == 12
    np.testing.assert_allclose(seq.ground_truth[11], [21, 31, 30, 40])
    loaded = [s.name for s in bench.iter_sequences(tmp_path, ["Video_0001", "Video_0003", "Video_02"],
                                                   skip_missing=True)]
    assert loaded == ["Video_0001", "Video_02"]
    with pytest.raises(BenchmarkError, match="Video_0003 of utb180 is missing"):
        list(bench.iter_sequences(tmp_path, ["Video_0001", "Video_0003"]))


def test_frame_count_must_match_ground_truth(tmp_path: Path) -> None:
    bench = load_benchmark("uot100")
    _touch_frames(tmp_path / "Rocketman" / "img", [1, 2, 3], digits=0)
    (tmp_path / "Rocketman" / "groundtruth_rect.txt").write_text("1 2 3 4\n1 2 3 4\n")
    with pytest.raises(BenchmarkError, match="3 frames on disk for 2 ground-truth boxes"):
        bench.load_sequence(tmp_path, "Rocketman")


def test_benchmark_json_files(tmp_path: Path) -> None:
    entry = {"path": "A/imgs", "first": 1, "last": 5, "digits": 3, "ext": "jpg", "anno": "A/groundtruth_rect.txt"}
    path = tmp_path / "benchmark.json"
    path.write_text(json.dumps({"mine": {"sequences": {"A": entry, "B": entry | {"path": "B/imgs"}},
                                         "subsets": {"similar": ["B"]}}}))
    bench = load_benchmark(path)
    assert bench.name == "mine" and bench.subsets == {"all": ("A", "B"), "similar": ("B",), "other": ("A",)}
    path.write_text(json.dumps({"mine": {"sequences": {"A": entry}, "subsets": {"similar": ["Z"]}}}))
    with pytest.raises(BenchmarkError, match="unknown sequences"):
        load_benchmark(path)
    path.write_text("{not json")
    with pytest.raises(BenchmarkError, match="cannot read benchmark JSON"):
        load_benchmark(path)
    with pytest.raises(BenchmarkError, match="unknown benchmark"):
        load_benchmark("lasot")
    with pytest.raises(BenchmarkError, match="no subset 'FM'"):
        load_benchmark("uot100").names("FM")


@pytest.mark.parametrize(("body", "message"), [
    ({"sequences": {"A": "A/imgs"}}, r"mine\.sequences\.A: expected an object .*found a string 'A/imgs'"),
    ({"sequences": {"A": {"path": "A/imgs", "first": 1, "last": 5}}}, r"mine\.sequences\.A: missing key 'anno'"),
    ({"sequences": {"A": {"path": "A", "first": "1", "last": 5, "anno": "a"}}},
     r"mine\.sequences\.A\.first: expected a whole number, found a string '1'"),
    ({"sequences": {"A": {"path": "A", "first": True, "last": 5, "anno": "a"}}},
     r"mine\.sequences\.A\.first: expected a whole number, found a boolean True"),
    ({"sequences": {"A": {"path": "A", "first": 9, "last": 5, "anno": "a"}}}, r"mine\.sequences\.A\.last: 5 is before"),
    ({"sequences": {"A": {"path": 3, "first": 1, "last": 5, "anno": "a"}}}, r"A\.path: expected a non"),
    ({"sequences": {"A": {"path": "A", "first": 1, "last": 5, "anno": "a", "fps": 30}}},
     r"mine\.sequences\.A\.fps: unknown key"),
    ({"sequences": {}}, r"mine\.sequences: no sequence listed"),
    ({"sequences": ["A"]}, r"mine\.sequences: expected an object"),
    ({"subset": {}}, r"mine\.subset: unknown key"),
    ({"subsets": {"x": 5}}, r"mine\.subsets\.x: expected a list of sequence names, found a number 5"),
    ({"subsets": [1, 2]}, r"mine\.subsets: expected an object \{subset: \[sequence names\]\}, found a list \[1, 2\]"),
    ({"subsets": {"x": ["A", 2]}}, r"mine\.subsets\.x\[1\]: expected a sequence name \(a string\), found a number 2"),
    ({"subsets": {"all": ["A"]}}, r"mine\.subsets\.all: 'all' is reserved"),
    ({"subsets": {"similar": ["Z"]}}, r"mine\.subsets\.similar: names unknown sequences \['Z'\]"),
])
def test_malformed_benchmark_json_names_the_key(tmp_path: Path, body: dict, message: str) -> None:
    good = {"A": {"path": "A/imgs", "first": 1, "last": 5, "anno": "A/groundtruth_rect.txt"}}
    path = tmp_path / "benchmark.json"
    path.write_text(json.dumps({"mine": {"sequences": good} | body}), encoding="utf-8")
    with pytest.raises(BenchmarkError, match=message) as info:
        load_benchmark(path)
    assert info.value.path == path and "\n" not in str(info.value)


def test_unreadable_benchmark_json_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "benchmark.json"
    text = '{"mine": {\n "sequences": {"Bl\u00e5haj": {"path": "x", "first": 1, "last": 2, "anno": "a"}}}}'
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(BenchmarkError, match=r"not UTF-8 text \(byte 0xe5 at offset 29\); save it as UTF-8") as info:
        load_benchmark(path)
    assert info.value.line == 2
    path.write_bytes(text.encode("utf-8"))
    assert load_benchmark(path).names() == ["Bl\u00e5haj"]
    path.write_text('{"mine": {"sequences": {},\n "sequences": {}}}')
    with pytest.raises(BenchmarkError, match="duplicate key 'sequences'"):
        load_benchmark(path)
    path.write_text('{"mine": {\n "sequences": {,}}}')
    with pytest.raises(BenchmarkError, match=r"cannot read benchmark JSON: .*\(column 16\)") as info:
        load_benchmark(path)
    assert info.value.line == 2
    path.write_text('{"mine": {"subsets": {}}}')
    with pytest.raises(BenchmarkError, match="mine: missing key 'sequences'"):
        load_benchmark(path)
    path.write_text("[1, 2]")
    with pytest.raises(BenchmarkError, match=r"exactly one benchmark.*found a list \[1, 2\]"):
        load_benchmark(path)


def test_benchmark_scripts_without_shared_data_say_so_in_one_line(tmp_path: Path) -> None:
    """benchmarks/_shared.py in a checkout with no ../shared beside it: one error line naming the file, exit 2."""
    import shutil
    import subprocess
    import sys

    scripts = tmp_path / "checkout" / "benchmarks"
    scripts.mkdir(parents=True)
    shutil.copy(Path(__file__).resolve().parents[1] / "benchmarks" / "_shared.py", scripts)
    for call in ("lasot_archive()", "require('no_such_baseline_library')"):
        done = subprocess.run([sys.executable, "-c", f"import _shared; _shared.{call}"], cwd=scripts,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and "Traceback" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("error: ")
    assert str(tmp_path / "shared" / "data" / "lasot-annotations.tar.xz") in subprocess.run(
        [sys.executable, "-c", "import _shared; _shared.lasot_archive()"], cwd=scripts, capture_output=True,
        text=True, timeout=60).stderr
