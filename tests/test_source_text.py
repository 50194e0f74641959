"""Box-file parsing: comma, space and tab separated files in one batch, padding, CRLF, strict rejects."""

from pathlib import Path

import numpy as np

from uoht_data.sources._text import read_box_files, read_flags

EXPECTED = np.array([[1, 2, 3, 4], [-5.5, 6, 7, 8.25]], np.float32)


def _read(tmp_path: Path, files: dict[str, bytes]) -> dict[str, tuple[np.ndarray | None, int | None]]:
    paths = []
    for name, data in files.items():
        paths.append(tmp_path / f"{name}.txt")
        paths[-1].write_bytes(data)
    parsed = read_box_files(paths, list(files))
    return {name: (p.boxes, p.reject.line if p.reject else None) for name, p in zip(files, parsed, strict=True)}


SEPARATORS = {
    "comma": b"1,2,3,4\n-5.5,6,7,8.25\n",
    "padded_comma": b" 1, 2 ,3,\t4\r\n -5.5,6, 7,8.25\r\n\r\n",
    "space": b"1 2 3 4\n-5.5 6 7 8.25\n",
    "padded_space": b"  1   2 3  4 \r\n-5.5 6 7 8.25",
    "tab": b"1\t2\t3\t4\n-5.5\t6\t7\t8.25\n",
}


def test_comma_space_and_tab_files_in_one_batch(tmp_path: Path) -> None:
    for name, (boxes, line) in _read(tmp_path, SEPARATORS).items():
        assert line is None, name
        np.testing.assert_array_equal(boxes, EXPECTED, err_msg=name)


def test_space_file_beside_a_bad_file_still_parses(tmp_path: Path) -> None:
    # A bad file sends the batch down the per-file path, which must accept the same separators.
    result = _read(tmp_path, {**SEPARATORS, "bad": b"1,2,3,4\n1,2,3\n"})
    assert result["bad"] == (None, 2)
    for name in SEPARATORS:
        np.testing.assert_array_equal(result[name][0], EXPECTED, err_msg=name)


def test_spaces_inside_a_comma_field_are_an_error(tmp_path: Path) -> None:
    result = _read(tmp_path, {"merged": b"1,2,3,4\n12 34,2,3,4\n", "mixed": b"1,2,3,4\n1 2 3 4\n"})
    assert result["merged"] == (None, 2)  # not silently read as 1234
    assert result["mixed"] == (None, 2)


def test_space_file_with_wrong_field_count_names_the_line(tmp_path: Path) -> None:
    result = _read(tmp_path, {"short": b"1 2 3 4\n5 6 7\n", "word": b"1 2 3 4\n1 2 3 4\n1 two 3 4\n"})
    assert result == {"short": (None, 2), "word": (None, 3)}


def test_read_flags_per_line_and_comma(tmp_path: Path) -> None:
    lines = tmp_path / "cover.label"
    lines.write_bytes(b"8\r\n0\r\n5\r\n")
    values, reject = read_flags(lines, "s", 3, b"\n")
    assert reject is None and values.tolist() == [8, 0, 5]
    one_line = tmp_path / "full_occlusion.txt"
    one_line.write_bytes(b"0,1,0\n")
    values, reject = read_flags(one_line, "s", 4, b",")
    assert values is None and reject.reason == "3 flags for 4 boxes"
