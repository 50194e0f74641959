"""Decode only the part of a JPEG that a crop needs: libjpeg-turbo's partial decompression, or the whole image.

`decode_region(data, name, region, reduce, expected, pixel_format)` gives the BGR (or RGB) pixels of `region`
(full-resolution pixels, clipped to the image) decoded at 1/`reduce`, and where they sit in the image decoded whole
at that scale. The pixels are the same as `cv2.imdecode` of the whole file, sliced (tests/test_region_decode.py
checks it on 4:2:0, 4:2:2, 4:4:4, grayscale and progressive JPEGs of sizes that are not multiples of 16). These
decoders give them:

- TurboJPEG 3's cropping region (`tj3SetCroppingRegion`: libjpeg-turbo's `jpeg_crop_scanline` and
  `jpeg_skip_scanlines`), through ctypes on the `libturbojpeg` that the `turbojpeg` wheel bundles, or on a system
  one of version 3 or later. Rows above the region are entropy-decoded only, rows below are never read, and only
  the region's iMCU columns are transformed and colour-converted. Its edge columns and rows differ from a whole
  decode (the chroma upsampling there has no neighbours), so the region asked of it is widened by one iMCU on
  each side and the widening sliced off.
- TurboJPEG of a smaller JPEG made of the restart intervals the region needs (`jpeg_restart`), for a file with a
  restart marker every N MCUs (N dividing an MCU row, as `jpeg_relayout.with_restarts` lays a copy out) where that
  saves work: no row above the region nor column beside it is entropy-decoded. Any other file, or a failure,
  goes to the cropping region above.
- `cv2.imdecode` of the whole image at 1/`reduce` (OpenCV's own libjpeg-turbo, IMREAD_REDUCED_*), sliced: when
  no TurboJPEG 3 is found, and for every file it does not decode cleanly (CMYK, 12-bit, lossless, a progressive
  file missing its last scans, a warning such as corrupt data, a missing end-of-image marker). OpenCV then
  decides, as it did before, whether the file is broken, so a truncated or corrupt JPEG is the same `ImageError`
  naming the file, even when the rows the crop needs are whole.

Both ignore EXIF orientation (docs/datasets.md, "Image files"). The file's header is checked as `images.decode_image`
checks it (size, `MAX_IMAGE_PIXELS`, the manifest's size) before a byte is decoded: the size TurboJPEG's header
parse read, else the one `images.checked_size` reads (the two agree on every file TurboJPEG's parse accepts).
docs/training.md, "Region decode", gives the measurements behind the choice.
"""

import ctypes
import ctypes.util
import importlib.metadata
import math
import os
import re
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from uoht_data.images import IGNORE_ORIENTATION, REDUCED_FLAGS, check_size, checked_size, decode_image_bytes
from uoht_data.jpeg_restart import region_jpeg, restart_layout, saves_work

# TurboJPEG 3 (turbojpeg.h): tj3Init's TJINIT_DECOMPRESS, the TJPARAMs read and set, the pixel formats (TJPF_*).
_TJINIT_DECOMPRESS = 1
_TJPARAM_STOPONWARNING, _TJPARAM_SUBSAMP, _TJPARAM_JPEGWIDTH, _TJPARAM_JPEGHEIGHT = 0, 4, 5, 6
_TJPARAM_PRECISION, _TJPARAM_PROGRESSIVE, _TJPARAM_LOSSLESS = 7, 12, 15
_TJPF = {"rgb": 0, "bgr": 1}
# iMCU width and height in pixels per TJSAMP (444, 422, 420, GRAY, 440, 411, 441): the grid a cropping region's
# left edge must sit on, and the reach of the chroma upsampling across a region's edge.
_IMCU = {0: (8, 8), 1: (16, 8), 2: (16, 16), 3: (8, 8), 4: (8, 16), 5: (32, 8), 6: (8, 32)}
_SOI, _EOI = b"\xff\xd8", b"\xff\xd9"
_TAIL = 1 << 16
# The next marker after entropy-coded data: FF not followed by 00 (a stuffed FF) nor D0-D7 (RSTn).
_MARKER_AFTER_SCAN = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")


class _Scaling(ctypes.Structure):
    _fields_ = [("num", ctypes.c_int), ("denom", ctypes.c_int)]


class _Region(ctypes.Structure):
    _fields_ = [("x", ctypes.c_int), ("y", ctypes.c_int), ("w", ctypes.c_int), ("h", ctypes.c_int)]


class DecodedRegion(NamedTuple):
    """BGR (or RGB, as asked) uint8 pixels of a region of an image decoded at 1/reduce, their top-left `origin`
    (x, y) in the image decoded whole at that scale, and that whole image's `frame_size` (width, height):
    ceil(stored / reduce)."""

    image: np.ndarray
    origin: tuple[int, int]
    frame_size: tuple[int, int]


class _Header(NamedTuple):
    """What `_TurboJpeg.header` read of a JPEG that TurboJPEG decodes as OpenCV does: its stored (width, height),
    and its iMCU (width, height) in pixels at full scale."""

    size: tuple[int, int]
    imcu: tuple[int, int]


class _Handle:
    """One TurboJPEG decompression handle (tj3Init), made and used by one thread of one process only: TurboJPEG
    handles are not thread-safe, and one copied into a forked child (a DataLoader worker) would share its parent's
    state. Destroyed with the object, in the process that made it."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self.lib, self.pid = lib, os.getpid()
        self.pointer = lib.tj3Init(_TJINIT_DECOMPRESS)
        if self.pointer and lib.tj3Set(self.pointer, _TJPARAM_STOPONWARNING, 1):
            self.close()

    def close(self, getpid: Callable[[], int] = os.getpid) -> None:
        """Destroy the handle if this process made it (`getpid` is bound at definition: `__del__` may run at
        interpreter exit, after the `os` module's globals are gone)."""
        if self.pointer and self.pid == getpid():
            self.lib.tj3Destroy(self.pointer)
        self.pointer = None

    def __del__(self) -> None:
        self.close()


@dataclass(frozen=True)
class _TurboJpeg:
    """The TurboJPEG 3 functions `decode_region` calls, from one loaded `libturbojpeg`, and this process's handles.

    `handles` keeps one `_Handle` per thread (a `threading.local`, read only through `_handle`), made anew for each
    file (`header`: one tj3Init / tj3Destroy, 2-5 us of a 0.8-1.3 ms decode), and a handle is never
    shared by two threads, nor used in a process forked after it was made (its pid is checked on every use). It is
    a cache of this one loaded library, invisible in the API: a handle left in an error state is dropped and the
    next decode makes a new one, so no decode depends on the ones before it."""

    lib: ctypes.CDLL
    path: str
    handles: threading.local = field(default_factory=threading.local, compare=False, repr=False)

    @classmethod
    def load(cls, path: str) -> "_TurboJpeg | None":
        """The library at `path` with its argument types declared; None if it cannot be loaded or is older than
        TurboJPEG 3 (no cropping region)."""
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            return None
        if not hasattr(lib, "tj3SetCroppingRegion"):
            return None
        handle, size, buffer = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p
        lib.tj3Init.restype, lib.tj3Init.argtypes = handle, [ctypes.c_int]
        lib.tj3Destroy.restype, lib.tj3Destroy.argtypes = None, [handle]
        lib.tj3Set.argtypes = [handle, ctypes.c_int, ctypes.c_int]
        lib.tj3Get.argtypes = [handle, ctypes.c_int]
        lib.tj3DecompressHeader.argtypes = [handle, buffer, size]
        lib.tj3SetScalingFactor.argtypes = [handle, _Scaling]
        lib.tj3SetCroppingRegion.argtypes = [handle, _Region]
        lib.tj3Decompress8.argtypes = [handle, buffer, size, buffer, ctypes.c_int, ctypes.c_int]
        return cls(lib, path)

    def _handle(self) -> int | None:
        """This thread's handle (made on first use in this thread and process); None if tj3Init failed."""
        current = getattr(self.handles, "current", None)
        if current is None or current.pid != os.getpid() or not current.pointer:
            current = self.handles.current = _Handle(self.lib)
        return current.pointer

    def _drop_handle(self) -> None:
        """Forget this thread's handle after a failed call: the next decode starts from a fresh one."""
        current = getattr(self.handles, "current", None)
        if current is not None:
            current.close()

    def header(self, data: np.ndarray) -> _Header | None:
        """The header of the JPEG `data` as TurboJPEG reads it; None when this library cannot decode the file as
        OpenCV does (a header error or warning, CMYK, not 8-bit, lossless, a progressive file missing scans).

        Each file starts on a fresh handle: a libjpeg decompressor keeps the quantisation and Huffman tables of the
        files it read before, so a file missing a table (a DQT damaged, OpenCV's "cannot decode") would be decoded
        with another file's."""
        self._drop_handle()
        lib, tj = self.lib, self._handle()
        if not tj or lib.tj3DecompressHeader(tj, data.ctypes.data, data.size):
            self._drop_handle()
            return None
        imcu = _IMCU.get(lib.tj3Get(tj, _TJPARAM_SUBSAMP))
        if imcu is None or lib.tj3Get(tj, _TJPARAM_PRECISION) != 8 or lib.tj3Get(tj, _TJPARAM_LOSSLESS):
            return None  # lossless: TurboJPEG ignores the scaling factor and writes past a scaled buffer
        if lib.tj3Get(tj, _TJPARAM_PROGRESSIVE) and not _scans_complete(data):
            return None
        return _Header((lib.tj3Get(tj, _TJPARAM_JPEGWIDTH), lib.tj3Get(tj, _TJPARAM_JPEGHEIGHT)), imcu)

    def decode(self, data: np.ndarray, reduce: int, box: tuple[int, int, int, int], pixel_format: str = "bgr",
               header: _Header | None = None) -> np.ndarray | None:
        """`pixel_format` ("bgr" or "rgb") pixels of `box` (x0, y0, x1, y1 at 1/reduce, inside the scaled image)
        of the JPEG `data` (whose `header` this library read, or None to read it here), the same as a whole decode
        sliced; None when this library cannot give them cleanly (any error or warning)."""
        header = self.header(data) if header is None else header
        if header is None:
            return None
        lib, tj = self.lib, self._handle()
        width, height = (-(-side // reduce) for side in header.size)
        step_x, step_y = max(1, header.imcu[0] // reduce), max(1, header.imcu[1] // reduce)
        x0, y0, x1, y1 = box
        # One iMCU more on each side than the grid asks (left edge on it, as TurboJPEG requires).
        left, top = max(0, (x0 // step_x - 1) * step_x), max(0, (y0 // step_y - 1) * step_y)
        right, bottom = min(width, (x1 // step_x + 2) * step_x), min(height, (y1 // step_y + 2) * step_y)
        whole = left == 0 and top == 0 and right == width and bottom == height
        out = np.empty((bottom - top, right - left, 3), dtype=np.uint8)
        if (not tj or lib.tj3SetScalingFactor(tj, _Scaling(1, reduce))
                or lib.tj3SetCroppingRegion(tj, _Region(0, 0, 0, 0) if whole else
                                            _Region(left, top, right - left, bottom - top))
                or lib.tj3Decompress8(tj, data.ctypes.data, data.size, out.ctypes.data, out.strides[0],
                                      _TJPF[pixel_format])):
            self._drop_handle()
            return None
        return out[y0 - top : y1 - top, x0 - left : x1 - left]


def _scans_complete(data: np.ndarray) -> bool:
    """Whether the progressive JPEG `data` has scans that bring every coefficient of every component to its last bit
    (Al 0). A file whose last scans are missing (cut short at a scan, then given an end-of-image marker: no warning)
    is decoded with libjpeg's block smoothing, which differs between TurboJPEG 3.0 and OpenCV's libjpeg-turbo 3.1 and
    between a cropped and a whole decode; such a file is decoded whole by OpenCV. False when a segment is broken."""
    view = memoryview(data).cast("B")
    components: dict[int, set[int]] = {}
    at = 2
    while at + 4 <= len(view):
        if view[at] != 0xFF:
            return False
        code = view[at + 1]
        if code == 0xFF:
            at += 1
            continue
        if code == 0xD9:
            break
        length = struct.unpack(">H", view[at + 2 : at + 4])[0]
        segment = view[at + 4 : at + 2 + length]
        if length < 2 or len(segment) != length - 2:
            return False
        at += 2 + length
        if code in (0xC2, 0xC6, 0xCA, 0xCE) and len(segment) >= 6:
            components = {segment[6 + 3 * i]: set() for i in range(min(segment[5], (len(segment) - 6) // 3))}
        elif code == 0xDA:
            count = segment[0] if segment else 0
            if len(segment) != 4 + 2 * count or count < 1:
                return False
            start, end, low = segment[1 + 2 * count], segment[2 + 2 * count], segment[3 + 2 * count] & 0x0F
            for i in range(count):
                if low == 0 and segment[1 + 2 * i] in components:
                    components[segment[1 + 2 * i]].update(range(start, min(end, 63) + 1))
            found = _MARKER_AFTER_SCAN.search(view, at)
            if found is None:
                return False
            at = found.start()
    return bool(components) and all(len(done) == 64 for done in components.values())


def _bundled_libraries() -> list[str]:
    """`libturbojpeg` files that installed wheels bundle (the `turbojpeg` distribution's, found without importing
    its module: PyTurboJPEG installs a module of the same name)."""
    try:
        files = importlib.metadata.files("turbojpeg") or []
    except importlib.metadata.PackageNotFoundError:
        return []
    return [str(f.locate()) for f in files if f.name.startswith("libturbojpeg")]


@cache
def turbojpeg() -> _TurboJpeg | None:
    """The TurboJPEG 3 library this process decodes regions with: the bundled one, else the system's
    (`libturbojpeg.so.0` of libjpeg-turbo 3 or later); None when there is neither (then every region is cut from a
    whole `cv2.imdecode`), or a library that does not decode as OpenCV does (`_agrees_with_opencv`). Loaded once per
    process; its decompression handles are one per thread and process (`_TurboJpeg.handles`)."""
    system = ctypes.util.find_library("turbojpeg")
    for path in [*_bundled_libraries(), *([system] if system else [])]:
        library = _TurboJpeg.load(path)
        if library is not None and _agrees_with_opencv(library):
            return library
    return None


def _agrees_with_opencv(library: _TurboJpeg) -> bool:
    """Whether `library` decodes a small 4:2:0 JPEG (made here, noise) as this OpenCV does, whole and cropped, at
    full and half scale: a library that did not (an OpenCV built on IJG libjpeg 9, whose upsampling differs) would
    make the region decode's pixels depend on which decoder ran, so it is not used."""
    image = np.random.default_rng(0).integers(0, 256, (45, 61, 3), dtype=np.uint8)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        return False
    data = encoded.reshape(-1)
    for reduce, box in ((1, (0, 0, 61, 45)), (1, (17, 9, 40, 30)), (2, (5, 3, 25, 20))):
        pixels = library.decode(data, reduce, box)
        whole = cv2.imdecode(data, REDUCED_FLAGS[reduce] | IGNORE_ORIENTATION)
        if pixels is None or whole is None or not np.array_equal(pixels, whole[box[1] : box[3], box[0] : box[2]]):
            return False
    return True


def decoder_name() -> str:
    """Which decoder `decode_region` uses in this process: "turbojpeg (PATH)" or "opencv"."""
    library = turbojpeg()
    return f"turbojpeg ({library.path})" if library is not None else "opencv"


def scaled_box(region: tuple[float, float, float, float], size: tuple[int, int],
               reduce: int) -> tuple[int, int, int, int]:
    """`region` (x0, y0, x1, y1 in full-resolution pixels, x1 and y1 exclusive) at 1/`reduce`, grown outward to
    whole pixels and clipped to the scaled image of stored `size` (width, height); x0 >= x1 or y0 >= y1 when the
    region misses the image."""
    width, height = (-(-v // reduce) for v in size)
    x0, y0, x1, y1 = region
    left, top = min(max(0, math.floor(x0 / reduce)), width), min(max(0, math.floor(y0 / reduce)), height)
    right, bottom = min(width, math.ceil(x1 / reduce)), min(height, math.ceil(y1 / reduce))
    return left, top, max(left, right), max(top, bottom)


def _has_end(data: np.ndarray) -> bool:
    """Whether the JPEG `data` ends with an end-of-image marker (in its last `_TAIL` bytes; trailing bytes after it
    are allowed). A file cut short has none, and the region decode, which stops after the region's rows, would not
    notice the loss. Entropy-coded data never holds FF D9 (an FF there is followed by 00)."""
    return _EOI in data[-16:].tobytes() or _EOI in data[-_TAIL:].tobytes()  # most files end with it


def _from_restart_intervals(library: _TurboJpeg, data: np.ndarray, reduce: int, box: tuple[int, int, int, int],
                            pixel_format: str, header: _Header | None = None) -> np.ndarray | None:
    """The pixels of `box` (at 1/reduce) decoded from the restart intervals it needs alone (`jpeg_restart`), for a
    JPEG laid out for it; None when it is not, when that saves too little (`saves_work`, from its `header` when
    given), or when TurboJPEG does not decode those intervals cleanly."""
    if header is not None and not saves_work(header.size, header.imcu, box, reduce):
        return None
    layout = restart_layout(data)
    if layout is None:
        return None
    part, (left, top) = region_jpeg(layout, data, box, reduce)
    x0, y0, x1, y1 = box
    return library.decode(part, reduce, (x0 - left, y0 - top, x1 - left, y1 - top), pixel_format)


def decode_region(data: np.ndarray, name: Path | str, region: tuple[float, float, float, float], reduce: int = 1,
                  expected: tuple[int, int] | None = None, pixel_format: str = "bgr") -> DecodedRegion:
    """The pixels of `region` (x0, y0, x1, y1 in full-resolution pixels, exclusive ends; clipped to the image) of
    the JPEG whose bytes are `data` (uint8, file `name` for errors), decoded at 1/`reduce` (1, 2, 4, 8): the same
    as `cv2.imdecode(data, IMREAD_REDUCED_*)[y0:y1, x0:x1]` at that scale, from fewer decoded pixels.

    `pixel_format` "bgr" (OpenCV's order) or "rgb" (the same pixels, the channels reversed: TurboJPEG writes them in
    that order itself, so a caller that wants RGB saves a `cv2.cvtColor`). A region that misses the image gives a
    0-pixel-wide or -high array. ImageError naming `name` as `images.decode_image` raises it (empty, not an image,
    over the pixel limit, not the `expected` size, truncated or corrupt, decoded at another size than its header
    says).
    """
    if reduce not in REDUCED_FLAGS:
        raise ValueError(f"reduce must be one of {sorted(REDUCED_FLAGS)}, got {reduce!r}")
    if pixel_format not in _TJPF:
        raise ValueError(f"pixel_format must be one of {sorted(_TJPF)}, got {pixel_format!r}")
    if not all(math.isfinite(v) for v in region):
        raise ValueError(f"region must be 4 finite numbers, got {region!r}")
    data = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)  # TurboJPEG reads it through a pointer
    library = turbojpeg()
    if library is not None and data[:2].tobytes() == _SOI and _has_end(data):
        header = library.header(data)
        if header is not None:  # its size is the one `checked_size` reads, without a second header walk
            size = check_size(header.size, name, expected)
            x0, y0, x1, y1 = scaled_box(region, size, reduce)
            # A region that misses the image still decodes its first iMCU: the file's tables and first scan are read.
            probe = (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else (0, 0, 1, 1)
            pixels = _from_restart_intervals(library, data, reduce, probe, pixel_format, header)
            if pixels is None:
                pixels = library.decode(data, reduce, probe, pixel_format, header)
            if pixels is not None:
                if probe != (x0, y0, x1, y1):
                    pixels = np.zeros((y1 - y0, x1 - x0, 3), dtype=np.uint8)  # no pixel: one side is 0
                return DecodedRegion(pixels, (x0, y0), (-(-size[0] // reduce), -(-size[1] // reduce)))
    x0, y0, x1, y1 = scaled_box(region, checked_size(data, name, expected), reduce)
    image = decode_image_bytes(data, name, reduce, expected)  # a PNG named .jpg too; OpenCV judges broken files
    pixels = image[y0:y1, x0:x1]
    if pixel_format == "rgb":
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB) if pixels.size else pixels[..., ::-1].copy()
    return DecodedRegion(pixels, (x0, y0), (image.shape[1], image.shape[0]))


__all__ = ["DecodedRegion", "decode_region", "decoder_name", "scaled_box", "turbojpeg"]
