"""Lossless copies laid out for region decode (`uoht_data.jpeg_relayout.with_restarts`): the copy decodes to the
original's pixels in OpenCV at every scale, keeps the original's APP segments, has a restart marker every few MCUs
that `jpeg_restart` takes, and its regions decode to the original's pixels; a file that cannot be copied so (CMYK,
cut short, damaged, not a JPEG) gets None and stays as it is.
"""

import io
import struct

import cv2
import numpy as np
import pytest
from PIL import Image

from uoht_data.images import REDUCED_FLAGS
from uoht_data.jpeg_region import decode_region, turbojpeg
from uoht_data.jpeg_relayout import with_restarts
from uoht_data.jpeg_restart import restart_layout

pytestmark = pytest.mark.skipif(turbojpeg() is None, reason="no TurboJPEG 3 library in this environment")


def _jpeg(kind: str, size: tuple[int, int], seed: int = 0) -> np.ndarray:
    width, height = size
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (height // 7 + 2, width // 7 + 2, 3)).astype(np.float32)
    pixels = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC) + rng.normal(0, 8, (height, width, 3))
    image = Image.fromarray(np.clip(pixels, 0, 255).astype(np.uint8))
    out = io.BytesIO()
    exif = b"Exif\x00\x00" + bytes(range(256)) * 3
    if kind == "gray":
        image.convert("L").save(out, "JPEG", quality=88, exif=exif)
    elif kind == "cmyk":
        image.convert("CMYK").save(out, "JPEG", quality=88)
    else:
        image.save(out, "JPEG", quality=88, subsampling=kind.split()[-1], progressive=kind.startswith("progressive"),
                   exif=exif, optimize=True)
    return np.frombuffer(out.getvalue(), np.uint8)


@pytest.mark.parametrize("kind", ["4:2:0", "4:2:2", "4:4:4", "gray", "progressive 4:2:0"])
def test_the_copy_has_the_originals_pixels_and_restart_intervals(kind: str) -> None:
    rng = np.random.default_rng(5)
    for size in [(333, 241), (53, 37), (17, 100), (9, 9), (640, 480)]:
        data = _jpeg(kind, size)
        copy = with_restarts(data)
        assert copy is not None, size
        relaid = np.frombuffer(copy, np.uint8)
        layout = restart_layout(relaid)
        assert layout is not None and layout.size == size and 1 <= layout.interval <= 8
        assert copy.count(b"Exif\x00\x00" + bytes(range(256))) == 1  # the APP1 segment came along
        for reduce in (1, 2, 4, 8):
            whole = cv2.imdecode(data, REDUCED_FLAGS[reduce])
            np.testing.assert_array_equal(cv2.imdecode(relaid, REDUCED_FLAGS[reduce]), whole)
            for _ in range(6):
                x0, x1 = sorted(int(v) for v in rng.integers(-5, size[0] + 5, 2))
                y0, y1 = sorted(int(v) for v in rng.integers(-5, size[1] + 5, 2))
                got = decode_region(relaid, "copy.jpg", (x0, y0, x1 + 1, y1 + 1), reduce, size)
                x, y = got.origin
                np.testing.assert_array_equal(got.image, whole[y : y + got.image.shape[0], x : x + got.image.shape[1]])


def test_the_interval_divides_an_mcu_row() -> None:
    """80 MCUs a row (1280 px of 4:2:0): 8; 21 (333 px): 7; 3 (40 px of 4:4:4, at most 2 asked): 1."""
    for size, kind, most, interval in (((1280, 32), "4:2:0", 8, 8), ((333, 20), "4:2:0", 8, 7),
                                       ((20, 40), "4:4:4", 2, 1)):
        copy = with_restarts(_jpeg(kind, size), most)
        assert restart_layout(np.frombuffer(copy, np.uint8)).interval == interval


def test_files_that_cannot_be_copied_losslessly_get_none() -> None:
    data = _jpeg("4:2:0", (333, 241))
    flipped = data.copy()
    flipped[len(data) // 2 : len(data) // 2 + 30] ^= 0x5A
    bomb = bytearray(data.tobytes())
    sof = bomb.find(b"\xff\xc0")
    bomb[sof + 5 : sof + 9] = struct.pack(">HH", 20_000, 20_000)  # a decompression bomb's header: never transformed
    for bad in (_jpeg("cmyk", (64, 48)), data[: len(data) // 2], data[:300], np.frombuffer(b"not a jpeg", np.uint8),
                np.zeros(0, np.uint8), np.frombuffer(bytes(bomb), np.uint8)):
        assert with_restarts(bad) is None
    copy = with_restarts(flipped)  # damaged scan data: no copy, or one with the damaged file's own pixels
    if copy is not None:
        np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(copy, np.uint8), cv2.IMREAD_COLOR),
                                      cv2.imdecode(flipped, cv2.IMREAD_COLOR))
