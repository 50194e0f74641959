"""Hostile JPEGs against the region decode (`uoht_data.jpeg_region`): each decode runs in a forked child, so that a
crash inside libturbojpeg fails the test instead of killing pytest, and its answer must be OpenCV's whole-frame
decode sliced (the same pixels, the same frame size) or the ImageError that `images.decode_image_bytes` raises.

The lossless and progressive files are written by TurboJPEG 3 itself (tj3Compress8) or by OpenCV: Pillow writes
neither lossless JPEGs nor a progressive file cut at a scan.
"""

import ctypes
import multiprocessing
import random

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uoht_data.jpeg_region as jpeg_region
from uoht_data.errors import ImageError
from uoht_data.images import decode_image_bytes
from uoht_data.jpeg_region import decode_region, turbojpeg

# TurboJPEG 3 (turbojpeg.h): TJINIT_COMPRESS and the TJPARAMs set when compressing.
_TJINIT_COMPRESS, _TJPARAM_QUALITY, _TJPARAM_SUBSAMP, _TJPARAM_LOSSLESS = 0, 3, 4, 15
_TJPF_BGR, _TJSAMP_420 = 1, 2

needs_turbojpeg = pytest.mark.skipif(turbojpeg() is None, reason="no TurboJPEG 3 library in this environment")


def _image(height: int = 45, width: int = 61, seed: int = 0) -> np.ndarray:
    noise = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (5, 5), 0)


def _tj3_compress(image: np.ndarray, params: dict[int, int]) -> bytes:
    """`image` (BGR uint8) compressed by the TurboJPEG 3 library `decode_region` uses, with TJPARAMs `params`."""
    lib = turbojpeg().lib
    lib.tj3Init.restype = ctypes.c_void_p
    handle = ctypes.c_void_p(lib.tj3Init(_TJINIT_COMPRESS))
    try:
        for param, value in {_TJPARAM_QUALITY: 90, _TJPARAM_SUBSAMP: _TJSAMP_420, **params}.items():
            assert lib.tj3Set(handle, param, value) == 0
        buffer, size = ctypes.c_void_p(), ctypes.c_size_t()
        source = np.ascontiguousarray(image)
        assert lib.tj3Compress8(handle, source.ctypes.data_as(ctypes.c_void_p), source.shape[1], 0, source.shape[0],
                                _TJPF_BGR, ctypes.byref(buffer), ctypes.byref(size)) == 0
        return ctypes.string_at(buffer, size.value)
    finally:
        lib.tj3Destroy(handle)


def _outcome(data: bytes, region: tuple[float, float, float, float], reduce: int) -> str | None:
    """None when `decode_region` agrees with OpenCV's whole decode of `data` (pixels, origin, frame size, or the
    ImageError), else what differs."""
    array = np.frombuffer(data, np.uint8)
    try:
        got = decode_region(array, "hostile.jpg", region, reduce)
    except ImageError as exc:
        got = exc
    try:
        whole = decode_image_bytes(array, "hostile.jpg", reduce)
    except ImageError as exc:
        whole = exc
    if isinstance(got, ImageError) or isinstance(whole, ImageError):
        if not (isinstance(got, ImageError) and isinstance(whole, ImageError)):
            return f"region decode gave {got!r}, OpenCV {whole!r}"
        return None if str(got.path) == str(whole.path) == "hostile.jpg" else f"{got!r} does not name the file"
    (x0, y0), pixels = got.origin, got.image
    expected = whole[y0 : y0 + pixels.shape[0], x0 : x0 + pixels.shape[1]]
    if got.frame_size != (whole.shape[1], whole.shape[0]):
        return f"frame size {got.frame_size}, OpenCV's {whole.shape[1]}x{whole.shape[0]}"
    return None if np.array_equal(pixels, expected) else "pixels differ from OpenCV's"


def _child(queue: multiprocessing.Queue, data: bytes, region: tuple, reduce: int) -> None:
    queue.put(_outcome(data, region, reduce))


def _in_child(data: bytes, region: tuple[float, float, float, float], reduce: int) -> str | None:
    """`_outcome` in a forked process: "crashed (exit N)" when it died (a segfault is exit -11)."""
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    process = context.Process(target=_child, args=(queue, data, region, reduce))
    process.start()
    process.join(60)
    if process.exitcode is None:
        process.kill()
        process.join()
        return "hung"
    return f"crashed (exit {process.exitcode})" if process.exitcode else queue.get(timeout=10)


REGIONS = [(0, 0, 61, 45), (17, 9, 40, 30), (-5, -5, 3, 3), (50, 40, 90, 90)]


@needs_turbojpeg
@pytest.mark.parametrize("reduce", [1, 2, 8])
def test_lossless_jpeg_never_overruns_the_scaled_buffer(reduce):
    """A lossless JPEG (SOF3): TurboJPEG ignores the scaling factor for it, so a whole-frame decode at 1/2 wrote the
    full-size image into the half-size buffer (heap overflow: SIGSEGV or abort) and at 1/8 returned garbage of the
    scaled size, where OpenCV refuses the file. Now it is left to OpenCV."""
    data = _tj3_compress(_image(), {_TJPARAM_LOSSLESS: 1})
    for region in REGIONS:
        assert _in_child(data, region, reduce) is None, region


@needs_turbojpeg
@pytest.mark.parametrize("reduce", [2, 4, 8])
def test_a_lossless_jpeg_decodes_at_a_reduced_size_too(reduce):
    """OpenCV ignores the reduced-decode flag for a lossless JPEG (libjpeg has no scaled decode of it): the whole
    frame is decoded and resized to the size a scaled decode gives, so pairs cut from such a frame work."""
    image = _image()
    data = np.frombuffer(_tj3_compress(image, {_TJPARAM_LOSSLESS: 1}), np.uint8)
    full = decode_image_bytes(data, "lossless.jpg", 1)
    assert np.array_equal(full, image)  # lossless
    scaled = decode_image_bytes(data, "lossless.jpg", reduce)
    assert scaled.shape == (-(-image.shape[0] // reduce), -(-image.shape[1] // reduce), 3)
    np.testing.assert_array_equal(scaled, cv2.resize(full, scaled.shape[1::-1], interpolation=cv2.INTER_AREA))


def _scan_cuts(data: bytes) -> list[bytes]:
    """`data` (a progressive JPEG) cut before each of its scans but the first, each given an end-of-image marker: a
    valid file with fewer scans, which libjpeg decodes without a warning (with block smoothing)."""
    starts = [i for i in range(len(data) - 1) if data[i : i + 2] == b"\xff\xda"]
    return [data[:start] + b"\xff\xd9" for start in starts[1:]]


@needs_turbojpeg
@pytest.mark.parametrize("sampling", [cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
def test_progressive_jpeg_missing_scans_gives_opencvs_pixels(sampling):
    """Before: a progressive JPEG ending after a scan (its last scans missing, EOI present) came back from TurboJPEG
    3.0 with pixels off by 1-2 levels from OpenCV's (block smoothing differs between versions, and between a cropped
    and a whole decode) in about a quarter of regions. Now such a file is decoded whole by OpenCV."""
    image = _image(97, 131, seed=3)
    data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                        sampling])[1].tobytes()
    rng = random.Random(0)
    for cut in _scan_cuts(data):
        array = np.frombuffer(cut, np.uint8)
        for reduce in (1, 2):
            whole = decode_image_bytes(array, "p.jpg", reduce)
            for _ in range(6):
                x0, y0 = rng.randint(0, 130), rng.randint(0, 96)
                got = decode_region(array, "p.jpg", (x0, y0, x0 + rng.randint(1, 60), y0 + rng.randint(1, 60)), reduce)
                (ox, oy), pixels = got.origin, got.image
                assert np.array_equal(pixels, whole[oy : oy + pixels.shape[0], ox : ox + pixels.shape[1]])


@needs_turbojpeg
def test_complete_progressive_jpeg_keeps_the_fast_path():
    """The check on the scan script passes a whole progressive file: it is still decoded by region."""
    data = cv2.imencode(".jpg", _image(), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1]
    assert jpeg_region._scans_complete(data)
    assert not any(jpeg_region._scans_complete(np.frombuffer(cut, np.uint8)) for cut in _scan_cuts(data.tobytes()))


def _bases() -> list[bytes]:
    image = _image()
    params = [[cv2.IMWRITE_JPEG_QUALITY, 80], [cv2.IMWRITE_JPEG_PROGRESSIVE, 1], [cv2.IMWRITE_JPEG_RST_INTERVAL, 1],
              [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422]]
    return [cv2.imencode(".jpg", image, p)[1].tobytes() for p in params] + [cv2.imencode(".jpg", image[:, :, 0])[1]
                                                                             .tobytes()]


BASES = _bases()


@st.composite
def _mutated(draw) -> bytes:
    """One of BASES with bytes overwritten, inserted or deleted, or cut (with or without an end-of-image marker)."""
    data = bytearray(draw(st.sampled_from(BASES)))
    kind = draw(st.sampled_from(["flip", "cut", "insert", "delete"]))
    at = draw(st.integers(2, len(data) - 5))
    if kind == "flip":
        data[at] = draw(st.integers(0, 255))
    elif kind == "cut":
        data = data[:at] + (b"\xff\xd9" if draw(st.booleans()) else b"")
    elif kind == "insert":
        data[at:at] = draw(st.binary(min_size=1, max_size=8))
    else:
        del data[at : at + draw(st.integers(1, 20))]
    return bytes(data)


@needs_turbojpeg
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=_mutated(), reduce=st.sampled_from([1, 2, 4, 8]), x=st.integers(-10, 60), y=st.integers(-10, 40),
       w=st.integers(0, 40), h=st.integers(0, 40))
def test_mutated_jpegs_agree_with_opencv_or_raise(data, reduce, x, y, w, h):
    """Corrupt, cut and padded JPEGs: never a crash, the pixels OpenCV gives, or ImageError naming the file."""
    assert _in_child(data, (x, y, x + w, y + h), reduce) is None


@pytest.mark.parametrize("region", [(float("nan"), 0, 10, 10), (0, 0, float("inf"), 10)])
def test_non_finite_region_is_a_value_error(region):
    """A NaN or infinite region is refused by name (before: "cannot convert float NaN to integer", or OverflowError
    for infinity); a huge finite one is clipped to the image."""
    data = np.frombuffer(BASES[0], np.uint8)
    with pytest.raises(ValueError, match="region must be 4 finite numbers"):
        decode_region(data, "a.jpg", region, 1)
    assert decode_region(data, "a.jpg", (-1e39, -1e39, 1e39, 1e39), 1).image.shape == (45, 61, 3)


def test_read_only_and_strided_bytes_decode_as_contiguous():
    data = np.frombuffer(BASES[1], np.uint8)  # read-only
    strided = np.repeat(data, 2)[::2]
    expected = decode_region(data.copy(), "a.jpg", (3, 4, 30, 20), 1).image
    for variant in (data, strided):
        assert np.array_equal(decode_region(variant, "a.jpg", (3, 4, 30, 20), 1).image, expected)
    with pytest.raises(ImageError, match="empty"):
        decode_region(np.zeros(0, np.uint8), "a.jpg", (0, 0, 5, 5), 1)


def _with_size(data: bytes, width: int, height: int) -> bytes:
    """`data` with its SOF0 claiming `width` x `height`."""
    at = data.index(b"\xff\xc0") + 5
    return data[:at] + height.to_bytes(2, "big") + width.to_bytes(2, "big") + data[at + 4 :]


@pytest.mark.parametrize(("width", "height", "match"), [(65535, 65535, "over uoht's limit"), (0, 45, "size of 0x45"),
                                                        (61, 0, "not an image")])
def test_hostile_header_sizes_are_image_errors(width, height, match):
    """A header claiming 65535 x 65535 is refused before a byte is decoded; 0 x N, or a height left to a DNL
    marker, is refused by name (in a child: a decoder that trusted the header would crash or allocate 12 GiB)."""
    data = _with_size(BASES[0], width, height)
    assert _in_child(data, (0, 0, 10, 10), 1) is None
    with pytest.raises(ImageError, match=match):
        decode_region(np.frombuffer(data, np.uint8), "hostile.jpg", (0, 0, 10, 10), 1)


def test_huge_app_segments_before_the_frame():
    """100 APP1 (EXIF-sized, 64 KiB) segments before the frame header: the header walk and the decoders agree."""
    app1 = b"\xff\xe1\xff\xff" + b"Exif\x00\x00" + bytes(65533 - 6)
    data = BASES[0][:2] + app1 * 100 + BASES[0][2:]
    for reduce, region in ((1, (17, 9, 40, 30)), (2, (0, 0, 61, 45))):
        assert _in_child(data, region, reduce) is None
    assert decode_region(np.frombuffer(data, np.uint8), "exif.jpg", (17, 9, 40, 30), 1).image.shape == (21, 23, 3)


@needs_turbojpeg
def test_threads_and_forked_workers_decode_alike():
    """Each thread decodes on a TurboJPEG handle of its own: 8 threads at once, and a process forked after the
    library was loaded (a DataLoader worker), give the serial decode's pixels."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(1)
    data = cv2.imencode(".jpg", _image(300, 400, seed=2))[1]
    regions = [(int(x), int(y), int(x) + 50, int(y) + 40) for x, y in rng.integers(0, 350, (200, 2))]
    serial = [decode_region(data, "a.jpg", r, 1).image for r in regions]
    with ThreadPoolExecutor(8) as pool:
        threaded = list(pool.map(lambda r: decode_region(data, "a.jpg", r, 1).image, regions))
    assert all(np.array_equal(a, b) for a, b in zip(serial, threaded, strict=True))
    for region in regions[:5]:  # forked after `turbojpeg()` was loaded in this process
        assert _in_child(data.tobytes(), region, 1) is None


@settings(max_examples=200, deadline=None)
@given(prefix=st.sampled_from([b"", BASES[1][:200]]), junk=st.binary(max_size=300))
def test_scan_script_check_takes_any_bytes(prefix, junk):
    """The progressive scan-script walk (`_scans_complete`) answers True or False for any bytes, never raises or
    loops: it runs on files TurboJPEG's header parse accepted, which may hold anything after the header."""
    assert jpeg_region._scans_complete(np.frombuffer(b"\xff\xd8" + prefix + junk, np.uint8)) in (True, False)
