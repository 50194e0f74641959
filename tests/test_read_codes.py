"""`read_codes` (WebUOT-1M's and the OTB family's `attributes.txt`): its one-regex fast path gives what the
field-by-field rule gives, for any bytes a careless or hostile file holds (NUL, signs, `1e39`, non-ASCII digits,
odd whitespace, a byte-order mark, huge values)."""

from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from uoht_data.sources._meta import read_codes
from uoht_data.sources._text import BOM

COUNT = 3
PIECES = st.sampled_from([b"0", b"7", b"32767", b"32768", b"99999", b"123456", b"000001", b"-1", b"+2", b"1e39", b"nan",
                          b"\x00", b"\xff", "\u0663".encode(), b",", b", ", b" ", b"\t", b"\r\n", b"\n", b"\x0b",
                          b"\x0c", b"\x1c", b"x"])


def field_by_field(data: bytes) -> tuple[list[int] | None, str | None]:
    """The rule `read_codes` documents, one field at a time: fields split on commas and ASCII whitespace, each 1 to
    5 ASCII digits and at most 32767, and exactly `COUNT` of them."""
    fields = data.removeprefix(BOM).replace(b",", b" ").split()
    for index, field in enumerate(fields):
        if not (field.isdigit() and len(field) <= 5 and int(field) <= 32767):
            return None, f"attribute {index + 1} is not a small integer"
    if len(fields) != COUNT:
        return None, f"{len(fields)} attribute codes, expected {COUNT}"
    return [int(f) for f in fields], None


@settings(max_examples=400, deadline=None)
@given(st.booleans(), st.lists(PIECES, max_size=12))
@example(False, [b"1", b",", b"2", b",", b"3"])
@example(True, [b"1", b" ", b"2", b"\x00", b"3"])
@example(False, [b"1", b",", b"2", b",", b"32768"])
@example(False, [b"1", b",", b"2", b",", b"000001"])
@example(False, [])
def test_the_fast_path_gives_the_field_by_field_result(tmp_path_factory: pytest.TempPathFactory, bom: bool,
                                                       pieces: list[bytes]) -> None:
    data = (BOM if bom else b"") + b"".join(pieces)
    path = tmp_path_factory.mktemp("codes") / "attributes.txt"
    path.write_bytes(data)
    codes, reject = read_codes(str(path), "clip", COUNT)
    expected, reason = field_by_field(data)
    assert codes == expected
    if reason is None:
        assert reject is None
    else:
        assert reject is not None and reject.path == str(path) and reject.sequence == "clip"
        assert reject.reason.startswith(reason) and reject.reason.endswith("; kept, no attributes")


def test_a_huge_line_is_one_reject_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "attributes.txt"
    path.write_bytes(b"1," * 500_000 + b"1")
    codes, reject = read_codes(str(path), "clip", COUNT)
    assert codes is None and reject is not None and reject.path == str(path)
    assert reject.reason == "500001 attribute codes, expected 3; kept, no attributes"
