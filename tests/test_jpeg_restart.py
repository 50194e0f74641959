"""Region decode from restart intervals (`uoht_data.jpeg_restart`, used by `jpeg_region.decode_region`): a region
cut from the intervals it needs has the pixels of OpenCV's whole decode, and files not laid out for it (or damaged)
are decoded as before, with the same pixels or the same error.

The JPEGs are written here by Pillow, whose encoder writes restart markers (`restart_marker_blocks`, in MCUs, and
`restart_marker_rows`), at sizes that are not multiples of 16.
"""

import io
import random

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from test_region_decode import photo

import uoht_data.jpeg_region as jpeg_region
from uoht_data.errors import ImageError
from uoht_data.images import REDUCED_FLAGS, decode_image_bytes
from uoht_data.jpeg_region import decode_region, turbojpeg
from uoht_data.jpeg_restart import restart_layout

pytestmark = pytest.mark.skipif(turbojpeg() is None, reason="no TurboJPEG 3 library in this environment")


def _jpeg(size: tuple[int, int], subsampling: str = "4:2:0", seed: int = 0, **options) -> np.ndarray:
    image = Image.fromarray(photo(size, seed))
    out = io.BytesIO()
    if subsampling == "gray":
        image.convert("L").save(out, "JPEG", quality=88, **options)
    else:
        image.save(out, "JPEG", quality=88, subsampling=subsampling, **options)
    return np.frombuffer(out.getvalue(), np.uint8)


def _regions(width: int, height: int, rng: np.random.Generator) -> list[tuple[int, int, int, int]]:
    fixed = [(0, 0, width, height), (0, 0, 1, 1), (width - 1, height - 1, width, height), (-9, 3, 5, height + 9),
             (width // 2, height // 3, width // 2 + 1, height // 3 + 1), (-30, -30, -1, -1)]
    drawn = []
    for _ in range(10):
        x0, x1 = sorted(int(v) for v in rng.integers(-10, width + 10, 2))
        y0, y1 = sorted(int(v) for v in rng.integers(-10, height + 10, 2))
        drawn.append((x0, y0, x1 + 1, y1 + 1))
    return fixed + drawn


def same_as_opencv(data: np.ndarray, region: tuple[int, int, int, int], reduce: int) -> None:
    """`decode_region` gives OpenCV's whole decode sliced (`images.decode_image_bytes`), or its error."""
    try:
        whole = decode_image_bytes(data, "frame.jpg", reduce)
    except ImageError as error:
        with pytest.raises(ImageError) as caught:
            decode_region(data, "frame.jpg", region, reduce)
        assert str(caught.value) == str(error)
        return
    got = decode_region(data, "frame.jpg", region, reduce)
    x, y = got.origin
    assert got.frame_size == (whole.shape[1], whole.shape[0])
    np.testing.assert_array_equal(got.image, whole[y : y + got.image.shape[0], x : x + got.image.shape[1]],
                                  err_msg=f"{region} 1/{reduce}")


@pytest.mark.parametrize("subsampling", ["4:2:0", "4:2:2", "4:4:4", "gray"])
@pytest.mark.parametrize("options", [{"restart_marker_blocks": 1}, {"restart_marker_blocks": 2},
                                     {"restart_marker_rows": 1}, {"restart_marker_rows": 3}])
def test_a_region_from_its_restart_intervals_has_the_whole_decodes_pixels(subsampling: str, options: dict) -> None:
    rng = np.random.default_rng(2)
    for size in [(333, 241), (17, 100), (9, 9), (200, 64)]:
        data = _jpeg(size, subsampling, **options)
        layout = restart_layout(data)
        mcu_row = -(-size[0] // (16 if subsampling in ("4:2:0", "4:2:2") else 8))
        interval = options.get("restart_marker_blocks", mcu_row * options.get("restart_marker_rows", 0))
        assert (layout is not None) == (mcu_row % interval == 0), (size, options)
        for reduce in (1, 2, 4, 8):
            whole = cv2.imdecode(data, REDUCED_FLAGS[reduce])
            for region in _regions(*size, rng):
                got = decode_region(data, "frame.jpg", region, reduce)
                x, y = got.origin
                assert got.frame_size == (whole.shape[1], whole.shape[0])
                np.testing.assert_array_equal(got.image, whole[y : y + got.image.shape[0], x : x + got.image.shape[1]],
                                              err_msg=f"{size} {region} 1/{reduce}")
                box = jpeg_region.scaled_box(region, size, reduce)
                if layout is not None and box[2] > box[0] and box[3] > box[1]:  # the intervals were decoded alone
                    part = jpeg_region._from_restart_intervals(turbojpeg(), data, reduce, box, "rgb")
                    np.testing.assert_array_equal(part, whole[box[1] : box[3], box[0] : box[2], ::-1])


def _without(data: bytes, at: int, count: int) -> np.ndarray:
    return np.frombuffer(data[:at] + data[at + count :], np.uint8)


def test_files_not_laid_out_for_it_are_decoded_as_before() -> None:
    """No DRI, an interval that does not divide an MCU row, progressive, a restart marker lost, renumbered or
    added, another marker or a fill byte inside the scan, a file cut short or with bytes after its end: no layout,
    and `decode_region` gives OpenCV's pixels (or its error) all the same."""
    base = _jpeg((333, 241), restart_marker_blocks=3)
    raw = base.tobytes()
    scan = raw.index(b"\xff\xda")
    rst = [i for i in range(scan, len(raw) - 1) if raw[i] == 0xFF and 0xD0 <= raw[i + 1] <= 0xD7]
    renumbered = bytearray(raw)
    renumbered[rst[5] + 1] = 0xD0 + (renumbered[rst[5] + 1] - 0xD0 + 1) % 8
    stuffed = raw.index(b"\xff\x00", scan + 20)
    hostile = {
        "no restarts": _jpeg((333, 241)),
        "interval 5 of 21 MCUs": _jpeg((333, 241), restart_marker_blocks=5),
        "progressive": _jpeg((333, 241), restart_marker_blocks=3, progressive=True),
        "a marker lost": _without(raw, rst[7], 2),
        "renumbered": np.frombuffer(bytes(renumbered), np.uint8),
        "one added": np.frombuffer(raw[: rst[3]] + b"\xff\xd0" + raw[rst[3] :], np.uint8),
        "a DHT inside the scan": np.frombuffer(raw[: stuffed + 1] + b"\xc4" + raw[stuffed + 2 :], np.uint8),
        "a fill byte": np.frombuffer(raw[: rst[2]] + b"\xff" + raw[rst[2] :], np.uint8),
        "cut short": base[: len(raw) * 2 // 3],
        "bytes after the end": np.frombuffer(raw + b"\x00\x01", np.uint8),
    }
    assert restart_layout(base) is not None
    for name, data in hostile.items():
        assert restart_layout(np.ascontiguousarray(data)) is None, name
        for region, reduce in (((20, 150, 120, 230), 1), ((0, 0, 333, 241), 2), ((300, 10, 333, 40), 4)):
            same_as_opencv(data, region, reduce)


def test_bit_flips_anywhere_give_the_whole_decodes_pixels_or_its_error() -> None:
    """A flipped byte in an interval the region does not need is not read, and changes no pixel of the region in
    OpenCV's whole decode either (each interval starts over at its marker); one in the region's intervals makes
    TurboJPEG warn and the file goes to OpenCV. Either way the pixels are OpenCV's, or its error."""
    rng = random.Random(4)
    base = _jpeg((333, 241), restart_marker_blocks=3, seed=1).tobytes()
    scan = base.index(b"\xff\xda") + 14
    for _ in range(60):
        flipped = bytearray(base)
        for _ in range(rng.choice([1, 3])):
            at = rng.randrange(scan, len(base) - 2)
            flipped[at] ^= 1 << rng.randrange(8)
        data = np.frombuffer(bytes(flipped), np.uint8)
        x0, y0 = rng.randrange(0, 300), rng.randrange(0, 220)
        same_as_opencv(data, (x0, y0, x0 + rng.randrange(1, 120), y0 + rng.randrange(1, 90)), rng.choice([1, 2]))


def test_a_truncated_file_laid_out_for_it_is_the_whole_decoders_error() -> None:
    data = _jpeg((333, 241), restart_marker_blocks=3)
    for cut in (len(data) - 1, len(data) - 2, len(data) // 2, 700):
        with pytest.raises(ImageError, match="truncated or corrupt") as caught:
            decode_region(data[:cut], "seq/00000007.jpg", (0, 0, 40, 16), 1)
        assert "seq/00000007.jpg" in str(caught.value)


_BASE = _jpeg((64, 48), restart_marker_blocks=2).tobytes()
_SCAN = _BASE.index(b"\xff\xda")


@settings(max_examples=300, deadline=None)
@given(cut=st.integers(2, _SCAN + 40), junk=st.binary(max_size=200), tail=st.booleans())
def test_the_layout_check_takes_any_bytes(cut: int, junk: bytes, tail: bool) -> None:
    """Any bytes after a JPEG's first `cut` bytes (a header cut anywhere, junk, an end-of-image marker or not): the
    layout check answers None or a layout without raising, and `decode_region` gives OpenCV's answer."""
    data = np.frombuffer(_BASE[:cut] + junk + (b"\xff\xd9" if tail else b""), np.uint8)
    layout = restart_layout(data)
    assert layout is None or layout.size == (64, 48)
    same_as_opencv(data, (10, 10, 40, 30), 1)
