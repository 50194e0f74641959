"""Image files for pairs and tracking: their header size, decoding (the bytes read by Python, then decoded by
OpenCV), and the numbered frames of a sequence folder (`1.jpg`, `00000002.jpg` ...) in frame order.

Two rules hold for every reader and decoder of uoht (docs/datasets.md, "Image files"):
- EXIF orientation is ignored: pixels are used as stored (`cv2.IMREAD_IGNORE_ORIENTATION`), the size is the stored
  one (the header's, as Pillow reports it), because the boxes of COCO-style sets and of the benchmarks are drawn on
  the stored pixels. A decoder that applied the tag would turn a 320 x 240 frame to 240 x 320 under its box.
- An image of more than `MAX_IMAGE_PIXELS` pixels is refused from its header, before a byte is decoded (a 20,000 x
  20,000 PNG of one colour is a few MB on disk and 1.2 GB decoded): a decompression bomb.

`cv2.imread` prints a warning on stderr for every missing or unreadable file (a second, unformatted error line
beside uoht's own) and cannot open some non-UTF-8 file names; `np.fromfile` + `cv2.imdecode` has neither problem
and decodes the same pixels.
"""

import io
import math
import os
import stat
import struct
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from uoht_data.errors import BenchmarkError, ImageError
from uoht_data.video import read_video_frame, video_frame

# Pillow's default Image.MAX_IMAGE_PIXELS (its decompression-bomb warning): a 9,459 x 9,459 image, 268 MB as BGR.
MAX_IMAGE_PIXELS = 89_478_485
IGNORE_ORIENTATION = cv2.IMREAD_IGNORE_ORIENTATION  # or-ed into every decode flag, see the module docstring
# The decode flag per reduction, for `decode_image` and the decoders beside it (`jpeg_region`).
REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                 8: cv2.IMREAD_REDUCED_COLOR_8}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (they carry the size): C0..CF but DHT (C4), JPG (C8) and DAC (CC).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_NO_LENGTH = frozenset([0x01, *range(0xD0, 0xD8)])  # TEM and RSTn stand alone


def _png_size(stream: BinaryIO) -> tuple[int, int] | None:
    head = stream.read(24)
    if len(head) < 24 or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def _png_complete(data: np.ndarray) -> bool:
    """Whether a PNG's chunks run whole up to IEND: a truncated PNG would make libpng print its own error lines on
    stderr while OpenCV fails to decode it, beside uoht's one line."""
    buffer = memoryview(data)
    at = len(_PNG_SIGNATURE)
    while at + 12 <= len(buffer):
        length = struct.unpack_from(">I", buffer, at)[0]
        if bytes(buffer[at + 4 : at + 8]) == b"IEND":
            return True
        at += 12 + length
    return False


def _jpeg_size(stream: BinaryIO) -> tuple[int, int] | None:
    """Walk the marker segments up to the first start-of-frame (after SOI); None at SOS, EOI or a broken segment.
    Stray bytes before a marker are skipped, as libjpeg does (with a warning)."""
    while True:
        byte = stream.read(1)
        while byte and byte != b"\xff":
            byte = stream.read(1)
        if not byte:
            return None
        marker = stream.read(1)
        while marker == b"\xff":  # fill bytes
            marker = stream.read(1)
        if not marker:
            return None
        code = marker[0]
        if code in _JPEG_NO_LENGTH:
            continue
        if code in (0xD8, 0xD9, 0xDA):
            return None
        length = stream.read(2)
        if len(length) < 2 or struct.unpack(">H", length)[0] < 2:
            return None
        if code in _JPEG_SOF:
            frame = stream.read(5)
            if len(frame) < 5:
                return None
            height, width = struct.unpack(">HH", frame[1:5])
            return (width, height) if height else None  # height 0: defined later by a DNL marker, not supported
        stream.seek(struct.unpack(">H", length)[0] - 2, os.SEEK_CUR)


def _open_regular(path: str | Path) -> BinaryIO | None:
    """`path` opened for reading if it is a regular file, else None: opening a FIFO would wait for a writer forever
    and /dev/zero never ends. OSError when it cannot be opened."""
    descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    if not stat.S_ISREG(os.fstat(descriptor).st_mode):
        os.close(descriptor)
        return None
    return open(descriptor, "rb")  # noqa: SIM115 - the caller closes it


def header_size(stream: BinaryIO) -> tuple[int, int] | None:
    """(width, height) as stored, from the header of the image at the stream's start; None when it is not an image
    (or Pillow refuses it as a decompression bomb: then it has more than twice Pillow's limit, over uoht's).

    PNG and JPEG (every dataset uoht reads) are parsed here; Pillow reads the other formats' headers, and those
    of the PNG and JPEG files this parser does not follow.
    """
    origin = stream.tell()
    start = stream.read(8)
    size = None
    if start == _PNG_SIGNATURE:
        stream.seek(origin)
        size = _png_size(stream)
    elif start[:2] == b"\xff\xd8":
        stream.seek(origin + 2)
        size = _jpeg_size(stream)
    if size is not None:
        return size
    stream.seek(origin)
    try:
        with Image.open(stream) as image:
            return image.size
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError, ValueError):
        return None


def size_problem(size: tuple[int, int], path: str | Path) -> ImageError | None:
    """The error for an image of `size` (width, height) at `path` that has no pixels or too many; None if usable."""
    width, height = size
    if width < 1 or height < 1:
        return ImageError(f"image header gives a size of {width}x{height}", path)
    if width * height > MAX_IMAGE_PIXELS:
        return ImageError(f"image is {width}x{height} = {width * height:,} pixels, over uoht's limit of "
                          f"{MAX_IMAGE_PIXELS:,} (uoht_data.images.MAX_IMAGE_PIXELS: a decompression bomb?)", path)
    return None


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) as stored, from the header, without decoding; None if the file is missing, not an image, or
    over the pixel limit (`unusable` says which)."""
    try:
        stream = _open_regular(path)
        if stream is None:
            return None
        with stream:
            size = header_size(stream)
    except OSError:
        return None
    return None if size is None or size_problem(size, path) else size


def unusable(path: str | Path) -> str:
    """Why `image_size` gave None for `path`: "unreadable image", or the pixel limit it is over."""
    try:
        stream = _open_regular(path)
        if stream is None:
            return "not a regular file (a FIFO, device or folder)"
        with stream:
            size = header_size(stream)
    except OSError as exc:
        return f"cannot open image: {exc.strerror}"
    problem = None if size is None else size_problem(size, path)
    return "unreadable image" if problem is None else problem.message


def _file_bytes(path: Path) -> np.ndarray | None:
    """The bytes of a regular file; None for anything else (`_open_regular`)."""
    stream = _open_regular(path)
    if stream is None:
        return None
    with stream:
        return np.fromfile(stream, dtype=np.uint8)


def decode_image(path: Path, reduce: int = 1, expected: tuple[int, int] | None = None) -> np.ndarray:
    """The BGR uint8 pixels of `path` as stored (EXIF orientation ignored), decoded at 1/`reduce` (1, 2, 4, 8).

    `expected` (width, height), when known (the manifest's), must be the stored size. ImageError naming the file
    when it is missing, empty, not an image, over `MAX_IMAGE_PIXELS`, or of another size than `expected`. A frame of
    a video (`clip.mp4#12`, `uoht_data.video`) is decoded from the video at full size.
    """
    frame = video_frame(path)
    if frame is not None:
        return _decode_video_frame(path, *frame, expected)
    return decode_image_bytes(read_image_bytes(path), path, reduce, expected)


def checked_size(data: np.ndarray, name: Path | str, expected: tuple[int, int] | None = None) -> tuple[int, int]:
    """The stored (width, height) from the header of the image whose bytes are `data` (file `name`), checked as
    `decode_image` checks it before decoding: ImageError naming `name` when the bytes are empty, not an image, over
    `MAX_IMAGE_PIXELS`, or not of the `expected` size (the manifest's)."""
    if not data.size:
        raise ImageError("image file is empty (0 bytes)", name)
    size = header_size(io.BytesIO(data))
    if size is None:
        raise ImageError("not an image OpenCV can decode (no PNG or JPEG header, nor one Pillow reads)", name)
    return check_size(size, name, expected)


def check_size(size: tuple[int, int], name: Path | str, expected: tuple[int, int] | None = None) -> tuple[int, int]:
    """`size` (width, height), read from the header of image `name` (by `checked_size`, or by a decoder's own header
    parse: `jpeg_region`), checked as `checked_size` checks it: ImageError naming `name` when it has no pixels or
    more than `MAX_IMAGE_PIXELS`, or is not the `expected` size."""
    problem = size_problem(size, name)
    if problem is not None:
        raise problem
    if expected is not None and tuple(expected) != tuple(size):
        raise ImageError(f"image is {size[0]}x{size[1]} but the manifest says {expected[0]}x{expected[1]}", name)
    return size


def decode_image_bytes(data: np.ndarray, name: Path | str, reduce: int = 1,
                       expected: tuple[int, int] | None = None) -> np.ndarray:
    """`decode_image` of an image already in memory (`data`, uint8, the bytes of file `name`): the same pixels and
    the same ImageErrors, naming `name`."""
    size = checked_size(data, name, expected)
    truncated = bytes(data[:8]) == _PNG_SIGNATURE and not _png_complete(data)
    image = None if truncated else cv2.imdecode(data, REDUCED_FLAGS[reduce] | IGNORE_ORIENTATION)
    if image is None:
        raise ImageError("image is truncated or corrupt: OpenCV cannot decode it", name)
    decoded = (image.shape[1], image.shape[0])
    if reduce > 1 and decoded == tuple(size):  # a lossless JPEG (SOF3): libjpeg has no scaled decode of it
        image = cv2.resize(image, tuple(-(-side // reduce) for side in size), interpolation=cv2.INTER_AREA)
        decoded = (image.shape[1], image.shape[0])
    if any(abs(got - want / reduce) >= 1 for got, want in zip(decoded, size, strict=True)):
        raise ImageError(f"image decoded at {decoded[0]}x{decoded[1]}, its header says {size[0]}x{size[1]}"
                         + (f" (decoded at 1/{reduce})" if reduce > 1 else ""), name)
    return image


def read_image_bytes(path: Path) -> np.ndarray:
    """The bytes of the image file `path` (uint8), read as `decode_image` reads them: ImageError naming the file when
    it cannot be read or is not a regular file (a FIFO would wait for a writer forever). An empty file gives 0
    bytes (the decoders refuse it)."""
    try:
        data = _file_bytes(path)
    except OSError as exc:
        raise ImageError(f"cannot read image: {exc.strerror}", path) from exc
    if data is None:
        raise ImageError("not a regular file (a FIFO, device or folder): images are read from files only", path)
    return data


def _decode_video_frame(path: Path, video: Path, index: int, expected: tuple[int, int] | None) -> np.ndarray:
    """Frame `index` of `video` for `decode_image`: ImageError naming `path` when it cannot be decoded or is not the
    size the manifest records."""
    image = read_video_frame(video, index)
    if image is None:
        raise ImageError(f"cannot decode frame {index} of the video", path)
    if expected is not None and (image.shape[1], image.shape[0]) != tuple(expected):
        raise ImageError(f"video frame is {image.shape[1]}x{image.shape[0]} but the manifest says "
                         f"{expected[0]}x{expected[1]}", path)
    return image


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """The decoded image (BGR uint8 for the default flags, EXIF orientation ignored), or None if the file is missing,
    unreadable or not an image OpenCV can decode; ImageError if its header is over `MAX_IMAGE_PIXELS`. A frame of a
    video (`clip.mp4#12`, `uoht_data.video`) is decoded from the video, in colour whatever the flags."""
    frame = video_frame(path)
    if frame is not None:
        return read_video_frame(*frame)
    try:
        data = _file_bytes(path)
    except OSError:
        return None
    if data is None or not data.size:
        return None
    size = header_size(io.BytesIO(data))
    if size is not None and math.prod(size) > MAX_IMAGE_PIXELS:
        raise size_problem(size, path)  # type: ignore[misc] - never None over the limit
    if bytes(data[:8]) == _PNG_SIGNATURE and not _png_complete(data):
        return None
    return cv2.imdecode(data, flags | IGNORE_ORIENTATION)


def list_frames(folder: Path, ext: str | tuple[str, ...]) -> list[Path]:
    """Images `<n>.<ext>` of a folder (`ext` one extension or several, without the dot, any case) sorted by the
    integer n; BenchmarkError when the folder is missing, a matching name is not an integer, or two files have one
    number (`1.jpg` and `0001.png`)."""
    try:
        entries = [e.name for e in os.scandir(folder) if e.is_file()]
    except OSError as exc:
        raise BenchmarkError(f"image folder missing or unreadable: {exc.strerror}", folder) from exc
    suffixes = {e.lower() for e in ((ext,) if isinstance(ext, str) else ext)}
    numbered: dict[int, str] = {}
    for file_name in entries:
        stem, dot, file_ext = file_name.rpartition(".")
        if not dot or file_ext.lower() not in suffixes:
            continue
        if not stem.isdigit():
            raise BenchmarkError("frame file name is not an integer", folder / file_name)
        number = int(stem)
        if number in numbered:
            raise BenchmarkError(f"two files for frame {number}: {numbered[number]} and {file_name}", folder)
        numbered[number] = file_name
    return [folder / numbered[n] for n in sorted(numbered)]


__all__ = ["IGNORE_ORIENTATION", "MAX_IMAGE_PIXELS", "REDUCED_FLAGS", "check_size", "checked_size", "decode_image",
           "decode_image_bytes", "header_size", "image_size", "list_frames", "read_image", "read_image_bytes",
           "size_problem", "unusable"]
