"""Region decode (`uoht_data.jpeg_region`, `pairs.crop.source_region`): the pixels a crop reads, decoded alone, are
those of the whole frame's decode; and the crops and boxes of `PairDataset` are those of the whole-frame path.

Every JPEG here is written by the test (Pillow's encoder, which picks the chroma subsampling and can write
progressive and CMYK files), at sizes that are not multiples of 16. Each decoder is checked: TurboJPEG 3 (the
`turbojpeg` wheel's library, or a system one) where there is one, and the OpenCV fallback always.
"""

import io
import math
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

import uoht_data.jpeg_region as jpeg_region
import uoht_data.pairs.dataset as dataset_module
from uoht_data.errors import ImageError
from uoht_data.images import MAX_IMAGE_PIXELS, REDUCED_FLAGS
from uoht_data.jpeg_region import decode_region, turbojpeg
from uoht_data.layouts import write_coco_dataset, write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.crop import CropWindow, cut, cut_mask, jittered_window, source_region
from uoht_data.pairs.dataset import PairDataset
from uoht_data.spec import parse_spec

SIZES = [(53, 37), (333, 241), (17, 100), (9, 9), (640, 480)]  # (width, height)
KINDS = ["420", "422", "444", "gray", "progressive", "progressive 444"]


def photo(size: tuple[int, int], seed: int = 0) -> np.ndarray:
    """RGB uint8: smooth colour structure plus noise, so that chroma upsampling and every DCT band matter."""
    width, height = size
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (height // 7 + 2, width // 7 + 2, 3)).astype(np.float32)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC) + rng.normal(0, 8, (height, width, 3))
    return np.clip(image, 0, 255).astype(np.uint8)


def _jpeg(kind: str, size: tuple[int, int], seed: int = 0) -> bytes:
    image = Image.fromarray(photo(size, seed))
    out = io.BytesIO()
    if kind == "gray":
        image.convert("L").save(out, "JPEG", quality=88)
    elif kind == "cmyk":
        image.convert("CMYK").save(out, "JPEG", quality=88)
    else:
        subsampling = {"420": "4:2:0", "422": "4:2:2", "444": "4:4:4", "progressive": "4:2:0",
                       "progressive 444": "4:4:4"}[kind]
        image.save(out, "JPEG", quality=88, subsampling=subsampling, progressive=kind.startswith("progressive"))
    return out.getvalue()


@pytest.fixture(params=["turbojpeg", "opencv"])
def decoder(request, monkeypatch) -> str:
    """Each decoder in turn: TurboJPEG 3 (skipped where there is none), then the OpenCV fallback alone."""
    if request.param == "turbojpeg" and turbojpeg() is None:
        pytest.skip("no TurboJPEG 3 library in this environment (the OpenCV fallback is checked instead)")
    if request.param == "opencv":
        monkeypatch.setattr(jpeg_region, "turbojpeg", lambda: None)
    return request.param


def _regions(size: tuple[int, int], rng: np.random.Generator) -> list[tuple[int, int, int, int]]:
    """Regions touching every border, the whole image, one pixel, fully outside on each side, and random ones."""
    w, h = size
    fixed = [(0, 0, w, h), (-5, -5, w + 5, h + 5), (0, 0, 1, 1), (w - 1, h - 1, w, h), (0, h // 2, w, h),
             (w // 2, 0, w, h // 2 + 1), (-30, -30, -1, -1), (w, 0, w + 9, h), (0, h, w, h + 9), (3, 5, 3, 9)]
    drawn = []
    for _ in range(12):
        x0, x1 = sorted(int(v) for v in rng.integers(-20, w + 20, 2))
        y0, y1 = sorted(int(v) for v in rng.integers(-20, h + 20, 2))
        drawn.append((x0, y0, x1 + 1, y1 + 1))
    return fixed + drawn


@pytest.mark.parametrize("kind", KINDS)
def test_a_region_has_the_pixels_of_the_whole_decode_at_every_scale(kind: str, decoder: str) -> None:
    rng = np.random.default_rng(1)
    for size in SIZES:
        data = np.frombuffer(_jpeg(kind, size), np.uint8)
        for reduce in (1, 2, 4, 8):
            whole = cv2.imdecode(data, REDUCED_FLAGS[reduce])
            for region in _regions(size, rng):
                got = decode_region(data, "frame.jpg", region, reduce)
                x, y = got.origin
                assert got.frame_size == (whole.shape[1], whole.shape[0]) == tuple(math.ceil(v / reduce)
                                                                                   for v in size)
                # The region at 1/reduce, grown to whole pixels and clipped to the image.
                x0, y0, x1, y1 = region
                left, top = min(max(0, x0 // reduce), whole.shape[1]), min(max(0, y0 // reduce), whole.shape[0])
                right = min(whole.shape[1], max(left, -(-x1 // reduce)))
                bottom = min(whole.shape[0], max(top, -(-y1 // reduce)))
                assert (x, y, x + got.image.shape[1], y + got.image.shape[0]) == (left, top, right, bottom), region
                np.testing.assert_array_equal(got.image, whole[top:bottom, left:right], err_msg=f"{size} {region}")


@pytest.mark.parametrize("kind", KINDS)
def test_turbojpeg_decodes_these_files_itself(kind: str) -> None:
    """The fast path is taken (not the fallback) for baseline, progressive and grayscale files."""
    library = turbojpeg()
    if library is None:
        pytest.skip("no TurboJPEG 3 library in this environment")
    data = np.frombuffer(_jpeg(kind, (333, 241)), np.uint8)
    pixels = library.decode(data, 2, (40, 30, 120, 90))
    assert pixels is not None
    np.testing.assert_array_equal(pixels, cv2.imdecode(data, cv2.IMREAD_REDUCED_COLOR_2)[30:90, 40:120])


def test_a_cmyk_jpeg_falls_back_to_opencv_with_its_pixels() -> None:
    data = np.frombuffer(_jpeg("cmyk", (99, 61)), np.uint8)
    library = turbojpeg()
    if library is not None:
        assert library.decode(data, 1, (0, 0, 10, 10)) is None  # TurboJPEG gives no BGR of CMYK
    got = decode_region(data, "cmyk.jpg", (10, 5, 60, 40), 1)
    np.testing.assert_array_equal(got.image, cv2.imdecode(data, cv2.IMREAD_COLOR)[5:40, 10:60])


def test_a_truncated_jpeg_is_an_error_naming_the_file_even_when_the_region_is_whole(decoder: str) -> None:
    data = np.frombuffer(_jpeg("420", (320, 240)), np.uint8)
    cut_short = data[: len(data) * 2 // 3]  # the top rows' data are all there
    with pytest.raises(ImageError, match="truncated or corrupt") as caught:
        decode_region(cut_short, Path("seq/00000001.jpg"), (0, 0, 32, 16), 1)
    assert "seq/00000001.jpg" in str(caught.value)
    with pytest.raises(ImageError, match="truncated or corrupt"):
        decode_region(cut_short, "x.jpg", (-50, -50, -10, -10), 1)  # a region that misses the image too


def test_corrupt_scan_data_is_an_error_or_the_whole_decodes_pixels(decoder: str) -> None:
    """Bytes flipped inside the scan: OpenCV decides as before (an error, or its pixels), never other pixels."""
    data = np.frombuffer(_jpeg("420", (320, 240)), np.uint8).copy()
    scan = data.tobytes().rfind(b"\xff\xda")
    data[scan + 40 : scan + 60] ^= 0x5A
    whole = cv2.imdecode(data, cv2.IMREAD_COLOR)
    try:
        got = decode_region(data, "flipped.jpg", (20, 10, 200, 120), 1)
    except ImageError as error:
        assert whole is None and "flipped.jpg" in str(error)
    else:
        assert whole is not None
        np.testing.assert_array_equal(got.image, whole[10:120, 20:200])


@pytest.mark.parametrize(("content", "message"), [(b"", "image file is empty"),
                                                  (b"these are notes, not a JPEG\n", "not an image")])
def test_files_that_are_no_image_are_refused_in_words(content: bytes, message: str) -> None:
    with pytest.raises(ImageError, match=message):
        decode_region(np.frombuffer(content, np.uint8), "notes.jpg", (0, 0, 10, 10), 1)


def test_the_header_is_checked_before_decoding() -> None:
    data = bytearray(_jpeg("444", (40, 30)))
    with pytest.raises(ImageError, match="image is 40x30 but the manifest says 41x30"):
        decode_region(np.frombuffer(bytes(data), np.uint8), "a.jpg", (0, 0, 5, 5), 1, expected=(41, 30))
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", 20_000, 20_000)  # height, width: a decompression bomb's header
    with pytest.raises(ImageError, match=f"over uoht's limit of {MAX_IMAGE_PIXELS:,}"):
        decode_region(np.frombuffer(bytes(data), np.uint8), "bomb.jpg", (0, 0, 5, 5), 1)
    with pytest.raises(ValueError, match="reduce must be one of"):
        decode_region(np.frombuffer(bytes(data), np.uint8), "a.jpg", (0, 0, 5, 5), 3)


@pytest.mark.parametrize("kind", ["420", "gray", "progressive 444"])
def test_rgb_is_the_same_pixels_with_the_channels_reversed(kind: str, decoder: str) -> None:
    """`pixel_format="rgb"` gives the BGR decode's pixels in RGB order, bit for bit, at every scale, for regions
    inside, across the border and outside; the origin and frame size do not change."""
    rng = np.random.default_rng(3)
    size = (333, 241)
    data = np.frombuffer(_jpeg(kind, size), np.uint8)
    for reduce in (1, 2, 4, 8):
        whole = cv2.imdecode(data, REDUCED_FLAGS[reduce])
        for region in _regions(size, rng):
            bgr = decode_region(data, "frame.jpg", region, reduce)
            rgb = decode_region(data, "frame.jpg", region, reduce, pixel_format="rgb")
            assert (rgb.origin, rgb.frame_size) == (bgr.origin, bgr.frame_size)
            assert rgb.image.shape == bgr.image.shape
            x, y = rgb.origin
            np.testing.assert_array_equal(rgb.image, whole[y : y + rgb.image.shape[0], x : x + rgb.image.shape[1],
                                                           ::-1], err_msg=f"{region} 1/{reduce}")
    with pytest.raises(ValueError, match="pixel_format must be one of"):
        decode_region(data, "frame.jpg", (0, 0, 5, 5), 1, pixel_format="RGBA")


def test_a_cmyk_jpeg_in_rgb_falls_back_to_opencv_with_its_pixels() -> None:
    data = np.frombuffer(_jpeg("cmyk", (99, 61)), np.uint8)
    got = decode_region(data, "cmyk.jpg", (10, 5, 60, 40), 1, pixel_format="rgb")
    np.testing.assert_array_equal(got.image, cv2.imdecode(data, cv2.IMREAD_COLOR)[5:40, 10:60, ::-1])


def _handle() -> int | None:
    """The pointer of this thread's TurboJPEG handle after one decode on it."""
    library = turbojpeg()
    data = np.frombuffer(_jpeg("420", (64, 48)), np.uint8)
    assert library.decode(data, 1, (0, 0, 8, 8)) is not None
    return library.handles.current.pointer


def test_each_thread_decodes_on_a_handle_of_its_own() -> None:
    """Two threads never share a handle, and one thread's decodes leave the other's handle alone (each file gets a
    fresh handle in its own thread: `_TurboJpeg.header`)."""
    import threading  # noqa: PLC0415

    library = turbojpeg()
    if library is None:
        pytest.skip("no TurboJPEG 3 library in this environment")
    first = _handle()
    mine = library.handles.current
    others: list[int | None] = []
    thread = threading.Thread(target=lambda: others.extend([_handle(), _handle()]))
    thread.start()
    thread.join()
    assert None not in others and first not in others  # made while this thread's handle was alive
    assert library.handles.current is mine and mine.pointer == first  # not touched by the other thread
    assert _handle() is not None


def _child_handles(connection) -> None:
    """In a forked child: the handle inherited from the parent, then the one the child's decode ran on."""
    library = turbojpeg()
    inherited = library.handles.current
    connection.send((inherited.pid, inherited.pointer, _handle(), library.handles.current.pid))


def test_a_forked_worker_never_decodes_on_its_parents_handle() -> None:
    """A DataLoader worker forked after the parent decoded makes its own handle: the parent's copy is not used
    (nor destroyed) there, and the parent's own handle still decodes afterwards."""
    import multiprocessing  # noqa: PLC0415
    import os  # noqa: PLC0415

    if turbojpeg() is None:
        pytest.skip("no TurboJPEG 3 library in this environment")
    parent = _handle()
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_child_handles, args=(sender,))
    child.start()
    inherited_pid, inherited_pointer, used, child_pid = receiver.recv()
    child.join(timeout=60)
    assert child.exitcode == 0
    assert (inherited_pid, inherited_pointer) == (os.getpid(), parent)
    # The child's handle is a new one: the parent's copy stays allocated there, so it cannot have its address.
    assert child_pid == child.pid != os.getpid() and used is not None and used != parent
    assert _handle() is not None  # the parent still decodes (on a fresh handle: one per file)


def test_a_failed_decode_leaves_no_broken_handle_behind() -> None:
    """After files TurboJPEG refuses (a header cut short, a flipped scan, CMYK), the next file is still decoded by
    TurboJPEG (not by the fallback), with OpenCV's pixels."""
    library = turbojpeg()
    if library is None:
        pytest.skip("no TurboJPEG 3 library in this environment")
    good = np.frombuffer(_jpeg("420", (333, 241)), np.uint8)
    flipped = good.copy()
    scan = flipped.tobytes().rfind(b"\xff\xda")
    flipped[scan + 40 : scan + 60] ^= 0x5A
    for bad in (good[:100], flipped, np.frombuffer(_jpeg("cmyk", (99, 61)), np.uint8), good[:2]):
        library.decode(bad, 1, (0, 0, 8, 8))
        pixels = library.decode(good, 2, (40, 30, 120, 90))
        assert pixels is not None
        np.testing.assert_array_equal(pixels, cv2.imdecode(good, cv2.IMREAD_REDUCED_COLOR_2)[30:90, 40:120])


# ---- crops from a region --------------------------------------------------------------------------------------


def _windows(size: tuple[int, int], rng: np.random.Generator, convention: str) -> list[CropWindow]:
    """Jittered windows about boxes anywhere (half outside, far outside), flipped and turned."""
    w, h = size
    windows = []
    for _ in range(40):
        bw, bh = (float(v) for v in rng.uniform(4, 0.8 * min(size), 2))
        box = np.array([rng.uniform(-bw, w), rng.uniform(-bh, h), bw, bh])
        window = jittered_window(box, float(rng.choice([2.0, 4.0])), int(rng.choice([128, 256])), 0.25, 3.0, rng,
                                 convention)
        windows.append(CropWindow(window.cx, window.cy, window.side, window.out_size, bool(rng.random() < 0.5),
                                  float(rng.choice([0.0, 0.0, 90.0, -17.5])), convention))
    return windows


@pytest.mark.parametrize("convention", ["ostrack", "exact"])
@pytest.mark.parametrize("kind", ["420", "gray", "progressive 444"])
def test_a_crop_cut_from_its_region_is_the_crop_cut_from_the_whole_frame(convention: str, kind: str,
                                                                         decoder: str) -> None:
    """Pixel for pixel in "ostrack" (slices and resizes) and in unturned "exact" windows; a turned "exact" window
    may differ by 1 grey level on a few pixels: OpenCV rounds each warp coordinate to 1/1024 px, and a quarter
    turn puts coordinates on the ties of that rounding, which the region's whole-pixel shift tips either way."""
    rng = np.random.default_rng(7)
    for size in [(333, 241), (640, 480)]:
        data = np.frombuffer(_jpeg(kind, size, seed=3), np.uint8)
        for window in _windows(size, rng, convention):
            for reduce in (1, 2, 4) if convention == "exact" else (1, 2):
                whole = decode_image_bytes(data, reduce)
                region = decode_region(data, "frame.jpg", source_region([window], reduce), reduce)
                expected = cut(whole, window, reduce)
                got = cut(region.image, window, reduce, region.origin, region.frame_size)
                if convention == "ostrack" or window.angle == 0.0:
                    np.testing.assert_array_equal(got, expected, err_msg=f"{window} 1/{reduce}")
                else:
                    difference = np.abs(got.astype(np.int16) - expected)
                    assert difference.max() <= 1 and (difference > 0).mean() < 0.01, (window, reduce)
                hw = (region.frame_size[1], region.frame_size[0])
                np.testing.assert_array_equal(cut_mask(window, hw, reduce), cut_mask(window, whole.shape[:2], reduce))


def decode_image_bytes(data: np.ndarray, reduce: int) -> np.ndarray:
    return cv2.imdecode(data, REDUCED_FLAGS[reduce])


def test_a_window_far_larger_than_the_frame_is_cut_from_its_region_by_taps() -> None:
    """`ostrack_cut`'s tap resize (windows whose padded copy would pass PAD_BUDGET) reads the region too."""
    data = np.frombuffer(_jpeg("420", (333, 241)), np.uint8)
    window = CropWindow(cx=150.0, cy=100.0, side=9001.0, out_size=256, convention="ostrack")
    region = decode_region(data, "frame.jpg", source_region([window]), 1)
    whole = cv2.imdecode(data, cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(cut(region.image, window, 1, region.origin, region.frame_size), cut(whole, window))


# ---- PairDataset ----------------------------------------------------------------------------------------------


def _manifest(tmp_path: Path):
    """A LaSOT-layout sequence of 333x241 frames and a RUOD-layout set of 301x203 images, targets anywhere."""
    rng = np.random.default_rng(5)
    boxes = np.array([[rng.uniform(-10, 300), rng.uniform(-10, 220), rng.uniform(10, 90), rng.uniform(10, 90)]
                      for _ in range(16)]).round()
    frames = [cv2.cvtColor(photo((333, 241), seed=i), cv2.COLOR_RGB2BGR) for i in range(len(boxes))]
    write_lasot_sequence(tmp_path / "lasot", "fish-1", boxes, images=frames)
    images = {f"{i:06d}.jpg": cv2.cvtColor(photo((301, 203), seed=50 + i), cv2.COLOR_RGB2BGR) for i in range(6)}
    anns = [{"file_name": name, "bbox": [float(v) for v in rng.uniform(0, 150, 2)] + [40.0, 30.0], "category_id": 1}
            for name in images]
    write_coco_dataset(tmp_path / "ruod", "RUOD_ANN/instances_train.json", "RUOD_pic/train", images, anns,
                       [{"id": 1, "name": "fish"}], extra={"type": "instances"})
    sources = [{"kind": "lasot", "name": "lasot", "root": str(tmp_path / "lasot"), "split": "all"},
               {"kind": "ruod", "name": "ruod", "root": str(tmp_path / "ruod")}]
    build_manifest(parse_spec({"name": "t", "seed": 0, "sources": sources}, tmp_path / "spec.toml"), tmp_path / "m")
    return load_manifest(tmp_path / "m")


@pytest.mark.parametrize("convention", ["ostrack", "exact"])
def test_pairs_from_regions_equal_pairs_from_whole_frames(tmp_path: Path, monkeypatch, convention: str) -> None:
    """Every tensor of a sample (boxes, masks, heat map; the crops of "ostrack") is the whole-frame path's (the
    whole frame is what `source_region` gives when it names more than the frame); "exact" crops are within 1 grey
    level, on under 1 % of their values (turned windows, see above), their mean difference far below 1 level."""
    manifest = _manifest(tmp_path)
    config = PairConfig(crop_convention=convention, uoht_rotate=0.5, num_search=2)
    regional = [PairDataset(manifest, config).sample(row, seed) for row in range(len(manifest)) for seed in range(4)]
    monkeypatch.setattr(dataset_module, "source_region", lambda windows, reduce: (-10**9, -10**9, 10**9, 10**9))
    whole = [PairDataset(manifest, config).sample(row, seed) for row in range(len(manifest)) for seed in range(4)]
    for a, b in zip(regional, whole, strict=True):
        assert a["meta"].keys() == b["meta"].keys()
        for key, value in a["meta"].items():
            assert torch.equal(value, b["meta"][key]) if isinstance(value, torch.Tensor) else value == b["meta"][key]
        for key in ("template_box", "search_box", "template_mask", "search_mask", "heatmap"):
            assert torch.equal(a[key], b[key]), key
        for key in ("template", "search"):
            if convention == "ostrack":
                assert torch.equal(a[key], b[key]), key
            else:  # normalised values back to grey levels
                levels = (a[key] - b[key]).abs() * torch.tensor(config.std).view(3, 1, 1) * 255
                assert levels.max() <= 1.001 and (levels > 0.5).float().mean() < 0.01, key


def test_a_truncated_frame_is_one_error_naming_it_from_pair_dataset(tmp_path: Path) -> None:
    manifest = _manifest(tmp_path)
    frame = manifest.frame_path(0, 0)
    for i in range(len(manifest.boxes(0))):
        path = manifest.frame_path(0, i)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ImageError, match="truncated or corrupt") as caught:
        PairDataset(manifest, PairConfig()).sample(0, 0)
    assert str(frame.parent) in str(caught.value)


def test_a_truncated_png_named_jpg_is_the_whole_decoders_error(capfd) -> None:
    """The bytes decide, not the name: a PNG cut short is refused before libpng prints lines of its own."""
    ok, png = cv2.imencode(".png", photo((64, 48)))
    with pytest.raises(ImageError, match="truncated or corrupt"):
        decode_region(png[: len(png) // 2], "000000.jpg", (0, 0, 8, 8), 1)
    assert "libpng" not in capfd.readouterr().err


def test_bytes_in_any_layout_decode_alike() -> None:
    """A store may hand out a strided or read-only view: the decoder reads the bytes, not the memory behind them."""
    raw = np.frombuffer(_jpeg("420", (99, 61)), np.uint8)
    spaced = np.zeros(2 * raw.size, np.uint8)
    spaced[::2] = raw
    view = spaced[::2]
    view.flags.writeable = False
    got = decode_region(view, "view.jpg", (5, 5, 70, 50), 1)
    np.testing.assert_array_equal(got.image, cv2.imdecode(raw, cv2.IMREAD_COLOR)[5:50, 5:70])


def test_a_window_of_nan_names_no_region() -> None:
    window = CropWindow(cx=float("nan"), cy=10.0, side=64.0, out_size=128)
    assert source_region([window]) == (0, 0, 0, 0)
    far = CropWindow(cx=-500.0, cy=-500.0, side=64.0, out_size=128)
    assert source_region([window, far])[2] < 0  # the other window's region alone, outside the frame


def test_the_bundled_library_is_found_and_decodes_as_opencv_does() -> None:
    """Where the `turbojpeg` wheel is installed (the `fast` extra, on Linux x86_64), its library is the decoder: the
    fast path is not silently lost to the fallback."""
    import importlib.metadata  # noqa: PLC0415

    try:
        importlib.metadata.distribution("turbojpeg")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("the turbojpeg wheel is not installed here")
    library = turbojpeg()
    assert library is not None and "libturbojpeg" in jpeg_region.decoder_name()
    assert jpeg_region._agrees_with_opencv(library)


@settings(max_examples=150, deadline=None)
@given(width=st.integers(1, 90), height=st.integers(1, 90), cx=st.floats(-150, 250), cy=st.floats(-150, 250),
       side=st.floats(1, 400), out=st.sampled_from([16, 32]), hflip=st.booleans(),
       angle=st.sampled_from([0.0, 0.0, 90.0, 33.0, -170.0]), convention=st.sampled_from(["exact", "ostrack"]),
       reduce=st.sampled_from([1, 2, 4, 8]))
def test_any_window_cut_from_its_region_of_any_frame_is_the_whole_frames_crop(width, height, cx, cy, side, out, hflip,
                                                                             angle, convention, reduce) -> None:
    """`source_region` names every pixel `cut` reads, whatever the window (outside, larger than the frame, turned),
    the frame (1 px wide too) and the reduction: the frame sliced to it cuts the same crop (within the 1-level warp
    ties of turned "exact" windows)."""
    side = float(math.ceil(side))
    frame = np.random.default_rng(width * 131 + height).integers(0, 256, (height, width, 3), dtype=np.uint8)
    window = CropWindow(cx, cy, side, out, hflip, angle, convention)
    x0, y0, x1, y1 = jpeg_region.scaled_box(source_region([window], reduce), (width * reduce, height * reduce), reduce)
    got = cut(frame[y0:y1, x0:x1], window, reduce, (x0, y0), (width, height))
    expected = cut(frame, window, reduce)
    difference = np.abs(got.astype(np.int16) - expected)
    assert difference.max() <= (0 if convention == "ostrack" or angle == 0.0 else 1), (x0, y0, x1, y1)
