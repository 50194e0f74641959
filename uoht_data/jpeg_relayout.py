"""A lossless copy of a JPEG laid out for region decode: the same DCT coefficients and quantisation tables (so the
same pixels in every decoder), entropy-coded again with a restart marker every few MCUs, which lets
`jpeg_region.decode_region` decode a region from the restart intervals it needs alone (`jpeg_restart`).

`with_restarts(data)` makes it (of a baseline or a progressive file; the copy is baseline) with one `tj3Transform`
call of the TurboJPEG 3 library `jpeg_region` loads: a lossless crop (`TJXOPT_CROP`, as jpegtran's `-crop`) of
every tile of `interval` MCUs by one MCU row, all from one read of the coefficients; each tile's entropy-coded data
starts with its DC predictions at zero, exactly as a restart interval does, and all of them use libjpeg's standard
Huffman tables, so they join under one header with RST markers between them. (jpegtran's `-restart` does the same
in one pass, but TurboJPEG 3.0's tj3Transform ignores TJPARAM_RESTARTBLOCKS and jpegtran is no Python package.) The
copy is checked before it is returned: its layout must be the one asked for, and OpenCV's whole decode of it must be
the original's, pixel for pixel.
"""

import ctypes
import struct

import cv2
import numpy as np

from uoht_data.images import IGNORE_ORIENTATION, size_problem
from uoht_data.jpeg_region import _IMCU, turbojpeg
from uoht_data.jpeg_restart import restart_layout

_TJINIT_TRANSFORM, _TJXOPT_CROP, _TJXOPT_COPYNONE = 2, 4, 64
_TJPARAM_SUBSAMP, _TJPARAM_JPEGWIDTH, _TJPARAM_JPEGHEIGHT = 4, 5, 6
_TJPARAM_PRECISION, _TJPARAM_LOSSLESS = 7, 15
_TJPARAM_OPTIMIZE, _TJPARAM_PROGRESSIVE, _TJPARAM_ARITHMETIC = 11, 12, 14
_KEPT = frozenset([*range(0xE0, 0xF0), 0xFE])  # APPn and COM segments of the original stay in the copy


class _Region(ctypes.Structure):
    _fields_ = [("x", ctypes.c_int), ("y", ctypes.c_int), ("w", ctypes.c_int), ("h", ctypes.c_int)]


class _Transform(ctypes.Structure):
    """TurboJPEG's tjtransform: a region, an operation (0: none), options, and a custom filter (none)."""

    _fields_ = [("r", _Region), ("op", ctypes.c_int), ("options", ctypes.c_int), ("data", ctypes.c_void_p),
                ("customFilter", ctypes.c_void_p)]


def _segments(data: bytes) -> tuple[list[tuple[int, bytes]], int] | None:
    """(marker code, whole segment) up to and including the first scan header, and where its data starts."""
    at, found = 2, []
    while at + 4 <= len(data) and data[at] == 0xFF:
        code, length = data[at + 1], struct.unpack_from(">H", data, at + 2)[0]
        if length < 2:
            return None
        found.append((code, data[at : at + 2 + length]))
        at += 2 + length
        if code == 0xDA:
            return found, at
    return None


def _interval(columns: int, most: int) -> int:
    """The largest number of MCUs <= `most` that divides an MCU row of `columns` MCUs."""
    return max(n for n in range(1, min(most, columns) + 1) if columns % n == 0)


def with_restarts(data: np.ndarray, interval: int = 8) -> bytes | None:
    """The JPEG `data` (uint8) with a restart marker every `interval` MCUs or fewer (the largest count that divides
    an MCU row), its coefficients, tables, APPn and COM segments unchanged; None when there is no TurboJPEG 3, the
    file is not an 8-bit lossy JPEG TurboJPEG reads cleanly, its header is over `images.MAX_IMAGE_PIXELS`, or the
    copy does not decode to the original's pixels (then the original is kept as it is)."""
    library = turbojpeg()
    data = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    if library is None or interval < 1 or data.size < 4:
        return None
    lib = library.lib
    handle = lib.tj3Init(_TJINIT_TRANSFORM)
    if not handle:
        return None
    try:
        pieces = _tiles(lib, handle, data, interval)
    finally:
        lib.tj3Destroy(handle)
    if pieces is None:
        return None
    copy = np.frombuffer(pieces, np.uint8)
    if restart_layout(copy) is None:
        return None
    original, relaid = (cv2.imdecode(d, cv2.IMREAD_UNCHANGED | IGNORE_ORIENTATION) for d in (data, copy))
    if original is None or relaid is None or not np.array_equal(original, relaid):
        return None
    return pieces


def _tiles(lib: ctypes.CDLL, handle: int, data: np.ndarray, most: int) -> bytes | None:
    """The copy `with_restarts` returns, before its checks: every tile cropped losslessly by one tj3Transform call,
    their entropy-coded data joined by RST markers under the first tile's tables and the original's APPn/COM."""
    if lib.tj3DecompressHeader(handle, data.ctypes.data, data.size):
        return None
    imcu = _IMCU.get(lib.tj3Get(handle, _TJPARAM_SUBSAMP))
    if imcu is None or lib.tj3Get(handle, _TJPARAM_PRECISION) != 8 or lib.tj3Get(handle, _TJPARAM_LOSSLESS):
        return None  # a progressive file is copied as a baseline one: the same coefficients, whole
    # The header parse sets these from the original; the tiles are written baseline, Huffman, standard tables.
    if any(lib.tj3Set(handle, param, 0) for param in (_TJPARAM_OPTIMIZE, _TJPARAM_PROGRESSIVE, _TJPARAM_ARITHMETIC)):
        return None
    width, height = lib.tj3Get(handle, _TJPARAM_JPEGWIDTH), lib.tj3Get(handle, _TJPARAM_JPEGHEIGHT)
    if size_problem((width, height), "") is not None:
        return None  # over MAX_IMAGE_PIXELS: its coefficients alone would take gigabytes
    columns, rows = -(-width // imcu[0]), -(-height // imcu[1])
    n = _interval(columns, most)
    span = n * imcu[0]
    corners = [(x * span, y * imcu[1]) for y in range(rows) for x in range(columns // n)]
    transforms = (_Transform * len(corners))()
    for transform, (x, y) in zip(transforms, corners, strict=True):
        transform.r = _Region(x, y, min(span, width - x), min(imcu[1], height - y))
        transform.options = _TJXOPT_CROP | _TJXOPT_COPYNONE
    buffers, sizes = (ctypes.c_void_p * len(corners))(), (ctypes.c_size_t * len(corners))()
    lib.tj3Transform.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.tj3Free.argtypes = [ctypes.c_void_p]
    failed = lib.tj3Transform(handle, data.ctypes.data, data.size, len(corners), buffers, sizes, transforms)
    tiles = [ctypes.string_at(b, s) if b else b"" for b, s in zip(buffers, sizes, strict=True)]
    for buffer in buffers:
        if buffer:
            lib.tj3Free(buffer)
    if failed:
        return None
    return _joined(data.tobytes(), tiles, (width, height), n)


def _joined(original: bytes, tiles: list[bytes], size: tuple[int, int], n: int) -> bytes | None:
    """One JPEG of `size` from the tiles (each a JPEG of one restart interval), RST markers between them."""
    source, first = _segments(original), _segments(tiles[0]) if tiles else None
    if source is None or first is None:
        return None
    tables = [segment for code, segment in first[0] if code in (0xDB, 0xC4)]
    body: list[bytes] = []
    for k, tile in enumerate(tiles):
        parsed = _segments(tile)
        if parsed is None or [s for c, s in parsed[0] if c in (0xDB, 0xC4)] != tables or tile[-2:] != b"\xff\xd9":
            return None  # a tile with tables of its own: its data would not decode under the first one's
        if k:
            body.append(bytes((0xFF, 0xD0 + (k - 1) % 8)))
        body.append(tile[parsed[1] : -2])
    head = [b"\xff\xd8", *(segment for code, segment in source[0] if code in _KEPT)]
    for code, segment in first[0]:
        if code in (0xC0, 0xC1):
            segment = segment[:5] + struct.pack(">HH", size[1], size[0]) + segment[9:]
        if code == 0xDA:
            head.append(b"\xff\xdd\x00\x04" + struct.pack(">H", n))
        if code not in _KEPT:
            head.append(segment)
    return b"".join([*head, *body, b"\xff\xd9"])


__all__ = ["with_restarts"]
