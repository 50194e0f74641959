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
    values, reject = read_flags(lines, "s", 3, b"\n", max_value=8)
    assert reject is None and values.tolist() == [8, 0, 5]
    one_line = tmp_path / "full_occlusion.txt"
    one_line.write_bytes(b"0,1,0\n")
    values, reject = read_flags(one_line, "s", 4, b",")
    assert values is None and reject.reason == "3 flags for 4 boxes"


def _reasons(tmp_path: Path, files: dict[str, bytes]) -> dict[str, tuple[int | None, str | None]]:
    paths = []
    for name, data in files.items():
        paths.append(tmp_path / f"{name}.txt")
        paths[-1].write_bytes(data)
    parsed = read_box_files(paths, list(files))
    return {name: (p.reject.line, p.reject.reason) if p.reject else (None, None)
            for name, p in zip(files, parsed, strict=True)}


def test_values_not_finite_as_float32_are_rejected(tmp_path: Path) -> None:
    """LaSOT's `33,15,1e39,18` (integers elsewhere) and TrackingNet's `1e308` overflow float32."""
    result = _reasons(tmp_path, {"lasot": b"1,2,3,4\n33,15,1e39,18\n", "trackingnet": b"1.5,2,3,4\n1e308,2,3,4\n",
                                 "fine": b"1,2,3,4\n3.4e38,1,1,1\n"})
    assert result["lasot"][0] == 2 and "not finite as float32" in result["lasot"][1]
    assert result["trackingnet"][0] == 2 and "not finite as float32" in result["trackingnet"][1]
    assert result["fine"] == (None, None)


def test_number_grammar_is_decimal_only(tmp_path: Path) -> None:
    """Hexadecimal, digit separators, quoted fields, nan/inf are not numbers as the datasets write them."""
    bad = {"hex": b"1,2,3,4\n0x10,2,3,4\n", "hex_upper": b"1,2,3,4\n1,0X1F,3,4\n", "underscore": b"1_000,2,3,4\n",
           "quoted": b'1,2,3,4\n"17",2,3,4\n', "inf": b"1,2,3,4\n1,2,inf,4\n", "infinity": b"1,Infinity,3,4\n"}
    result = _reasons(tmp_path, {**bad, "ok": b"+1,-2.5,.5,1e3\n2.,3E-1,4,5\n"})
    for name in bad:
        assert result[name][1] is not None and "not a decimal number" in result[name][1], name
    assert result["hex"][0] == 2 and result["underscore"][0] == 1
    assert result["ok"] == (None, None)
    boxes = read_box_files([tmp_path / "ok.txt"], ["ok"])[0].boxes
    np.testing.assert_array_equal(boxes, np.array([[1, -2.5, 0.5, 1000], [2, 0.3, 4, 5]], np.float32))


def test_bom_is_ignored_at_the_start_of_every_file(tmp_path: Path) -> None:
    """A byte-order mark is accepted in the first file of a batch and in every later one alike."""
    files = {f"f{k}": b"\xef\xbb\xbf1,2,3,4\n-5.5,6,7,8.25\n" for k in range(3)}
    for name, (boxes, line) in _read(tmp_path, files).items():
        assert line is None, name
        np.testing.assert_array_equal(boxes, EXPECTED, err_msg=name)
    flags = tmp_path / "flags.txt"
    flags.write_bytes(b"\xef\xbb\xbf0,1,0")
    values, reject = read_flags(flags, "s", 3, b",")
    assert reject is None and values.tolist() == [0, 1, 0]
    inner = _reasons(tmp_path, {"inner": b"1,2,3,4\n\xef\xbb\xbf1,2,3,4\n"})
    assert inner["inner"][0] == 2


def test_a_huge_bad_line_gives_a_short_reason(tmp_path: Path) -> None:
    result = _reasons(tmp_path, {"huge": b"1,2,3,4\n1,2,3," + b"9" * 1_000_000 + b"z\n"})
    line, reason = result["huge"]
    assert line == 2 and len(reason) < 500 and "…" in reason


def test_flag_values_above_the_maximum_are_rejected(tmp_path: Path) -> None:
    """LaSOT `full_occlusion` 7 and `out_of_view` 300 are not read as true."""
    for data, value, index in ((b"0,7,0", 7, 2), (b"0,0,300", 300, 3)):
        path = tmp_path / "full_occlusion.txt"
        path.write_bytes(data)
        values, reject = read_flags(path, "s", 3, b",")
        assert values is None and reject.line == 1 and reject.reason == f"flag {index} is {value}, expected 0..1"
    path.write_bytes(b"8\n9\n")
    values, reject = read_flags(path, "s", 2, b"\n", max_value=8)
    assert reject.line == 2 and reject.reason == "flag 2 is 9, expected 0..8"


def test_float_boxes_round_as_a_direct_float32_parse_would(tmp_path: Path) -> None:
    """Float boxes are parsed as float64 and then rounded to float32 (faster than pyarrow's float32 parse). A double
    rounding could differ from the correctly rounded float32 by one ulp; on every value 0000.00 .. 9999.99 (the
    annotation files' kind of number) it does not: the boxes equal pyarrow's own float32 parse of the same file.
    (Checked beyond the suite on every ddd.dddd and dddd.ddd too, 10M values each.)"""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    values = np.char.mod("%.2f", np.arange(1_000_000) / 100).reshape(-1, 4)
    path = tmp_path / "boxes.txt"
    path.write_bytes(("\n".join(",".join(row) for row in values) + "\n").encode())
    (parsed,) = read_box_files([path], ["seq"])
    direct = pacsv.read_csv(path, read_options=pacsv.ReadOptions(column_names=list("xywh")),
                            convert_options=pacsv.ConvertOptions(column_types=dict.fromkeys("xywh", pa.float32())))
    assert parsed.reject is None and parsed.boxes.dtype == np.float32
    np.testing.assert_array_equal(parsed.boxes, np.column_stack([direct.column(c).to_numpy() for c in "xywh"]))
