"""Hostile JPEGs through `jpeg_relayout.with_restarts` (one tj3Transform call into the bundled TurboJPEG, on every
frame `uoht pack --restarts` reads): files TurboJPEG itself writes in every coding it has (arithmetic, 12-bit,
16-bit and 8-bit lossless, progressive, CMYK, 4:4:0, 4:1:1, 4:4:1, restart markers already there), each with its
frame header edited (odd sampling factors, other SOF markers, precisions, sizes), a second SOF, DRI and DNL
segments, cuts at every segment and bit flips. Each file runs in a child process, so a crash in the C library is a
signal seen here, not a dead pytest; a copy that comes back must be laid out for region decode and decode to the
original's pixels in OpenCV.
"""

import ctypes
import multiprocessing
import signal
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_jpeg_restart import same_as_opencv
from test_store import build, frames_of, write_sources

from uoht_data.errors import ImageError, StoreError
from uoht_data.images import IGNORE_ORIENTATION
from uoht_data.jpeg_region import decode_region, turbojpeg
from uoht_data.jpeg_relayout import with_restarts
from uoht_data.jpeg_restart import restart_layout
from uoht_data.store import FrameStore, pack_store

pytestmark = pytest.mark.skipif(turbojpeg() is None, reason="no TurboJPEG 3 library in this environment")

# TurboJPEG 3's parameters and pixel formats (turbojpeg.h): what each encoded file is made with.
_QUALITY, _SUBSAMP, _PROGRESSIVE, _ARITHMETIC, _LOSSLESS, _PSV, _RESTARTBLOCKS = 3, 4, 12, 14, 15, 16, 18
_RGB, _GRAY, _CMYK = 0, 6, 11
_CHANNELS = {_RGB: 3, _GRAY: 1, _CMYK: 4}


def _encoded(size: tuple[int, int], pixel_format: int, subsampling: int, precision: int = 8,
             **params: int) -> bytes | None:
    """A JPEG that this TurboJPEG writes of noise of `size`, or None where it refuses the combination."""
    lib = turbojpeg().lib
    lib.tj3Init.restype = ctypes.c_void_p
    lib.tj3Set.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    lib.tj3Destroy.argtypes = lib.tj3Free.argtypes = [ctypes.c_void_p]
    width, height = size
    dtype = np.uint8 if precision == 8 else np.uint16
    pixels = np.random.default_rng(width + height).integers(0, 1 << precision, (height, width,
                                                                               _CHANNELS[pixel_format])).astype(dtype)
    compress = getattr(lib, f"tj3Compress{precision}")
    compress.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                         ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_size_t)]
    handle = ctypes.c_void_p(lib.tj3Init(0))  # TJINIT_COMPRESS
    buffer, length = ctypes.c_void_p(), ctypes.c_size_t()
    try:
        names = {"quality": _QUALITY, "progressive": _PROGRESSIVE, "arithmetic": _ARITHMETIC, "lossless": _LOSSLESS,
                 "psv": _PSV, "restarts": _RESTARTBLOCKS}
        for param, value in {"quality": 90, **params}.items():
            lib.tj3Set(handle, names[param], value)
        lib.tj3Set(handle, _SUBSAMP, subsampling)
        if compress(handle, pixels.ctypes.data, width, 0, height, pixel_format, ctypes.byref(buffer),
                    ctypes.byref(length)):
            return None
        return ctypes.string_at(buffer, length.value)
    finally:
        if buffer:
            lib.tj3Free(buffer)
        lib.tj3Destroy(handle)


def _originals() -> dict[str, bytes]:
    found = {}
    for size in ((1, 1), (61, 45), (33, 130)):
        for pixel_format in (_RGB, _GRAY, _CMYK):
            for subsampling in (0, 1, 2, 4, 5, 6) if pixel_format != _GRAY else (3,):
                for precision in (8, 12):
                    for progressive, arithmetic in ((0, 0), (1, 0), (0, 1), (1, 1)):
                        name = f"{size} pf{pixel_format} s{subsampling} {precision}-bit p{progressive} a{arithmetic}"
                        found[name] = _encoded(size, pixel_format, subsampling, precision, progressive=progressive,
                                               arithmetic=arithmetic, restarts=size[0] % 3)
            for precision in (8, 12, 16):
                found[f"{size} pf{pixel_format} lossless {precision}-bit"] = _encoded(size, pixel_format, 0, precision,
                                                                                      lossless=1, psv=7)
    found["65500x1"] = _encoded((65500, 1), _RGB, 2)
    found["1x65500 progressive"] = _encoded((1, 65500), _RGB, 0, progressive=1)
    return {name: data for name, data in found.items() if data is not None}


def _frame_header(data: bytes) -> int | None:
    at = 2
    while at + 4 <= len(data) and data[at] == 0xFF:
        if data[at + 1] in (0xC0, 0xC1, 0xC2, 0xC3, 0xC9, 0xCA, 0xCB):
            return at
        if data[at + 1] == 0xDA:
            return None
        at += 2 + struct.unpack_from(">H", data, at + 2)[0]
    return None


def _hostile(name: str, data: bytes, rng: np.random.Generator) -> dict[str, bytes]:
    """`data` edited as a damaged or hostile file would be."""
    out = {name: data}
    sof = _frame_header(data)
    if sof is not None:
        for k in range(data[sof + 9]):
            for factors in (0x31, 0x13, 0x44, 0x41, 0x14, 0x32, 0x23, 0x00, 0x55, 0xFF):
                edited = bytearray(data)
                edited[sof + 11 + 3 * k] = factors
                out[f"{name} sampling{k}={factors:02x}"] = bytes(edited)
        for marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC9, 0xCA, 0xCB):
            out[f"{name} SOF{marker:02x}"] = data[:sof + 1] + bytes([marker]) + data[sof + 2:]
        for precision in (0, 1, 7, 9, 12, 16, 255):
            out[f"{name} precision {precision}"] = data[:sof + 4] + bytes([precision]) + data[sof + 5:]
        for width, height in ((65500, 65500), (0, 9), (9, 0), (65535, 1), (1, 65535), (44000, 2), (3000, 2000)):
            out[f"{name} {width}x{height}"] = data[:sof + 5] + struct.pack(">HH", height, width) + data[sof + 9:]
        frame = data[sof : sof + 2 + struct.unpack_from(">H", data, sof + 2)[0]]
        out[f"{name} two SOFs"] = data[:sof] + frame + data[sof:]
    for interval in (0, 1, 7, 65535):
        out[f"{name} DRI {interval}"] = data[:2] + b"\xff\xdd\x00\x04" + struct.pack(">H", interval) + data[2:]
    out[f"{name} DNL"] = data[:-2] + b"\xff\xdc\x00\x04\x00\x10" + data[-2:]
    at = 2
    while at + 4 <= len(data) and data[at] == 0xFF and data[at + 1] != 0xDA:
        out[f"{name} cut at {at}"], out[f"{name} cut at {at}+3"] = data[:at], data[:at + 3]
        at += 2 + struct.unpack_from(">H", data, at + 2)[0]
    out[f"{name} cut in half"], out[f"{name} no EOI"] = data[: len(data) // 2], data[:-2]
    for k in range(3):
        flipped = bytearray(data)
        for at in rng.integers(2, len(data), 3):
            flipped[at] ^= 1 << int(rng.integers(0, 8))
        out[f"{name} flips {k}"] = bytes(flipped)
    return out


def _copy_all(files: list[tuple[str, bytes]], connection) -> None:
    """In the child: each file's copy checked as a caller would, its name sent before (the last one sent names a
    crash), its problem (if any) after."""
    for name, data in files:
        connection.send(("start", name))
        copy = with_restarts(np.frombuffer(data, np.uint8))
        problem = None
        if copy is not None:
            relaid = np.frombuffer(copy, np.uint8)
            original = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED | IGNORE_ORIENTATION)
            if restart_layout(relaid) is None:
                problem = "copy not laid out for region decode"
            elif not np.array_equal(original, cv2.imdecode(relaid, cv2.IMREAD_UNCHANGED | IGNORE_ORIENTATION)):
                problem = "copy decodes to other pixels"
        connection.send(("done", name, problem, copy is not None))
    connection.close()


@pytest.mark.slow
def test_hostile_jpegs_never_crash_the_copy_and_copies_keep_the_pixels() -> None:
    rng = np.random.default_rng(28)
    files = [item for name, data in _originals().items()
             for item in (_hostile(name, data, rng) if name.startswith("(61, 45)") else {name: data}).items()]
    context = multiprocessing.get_context("spawn")
    crashed, problems, copied = [], [], 0
    while files:
        receiver, sender = context.Pipe(duplex=False)
        child = context.Process(target=_copy_all, args=(files, sender))
        child.start()
        sender.close()
        last, finished = None, set()
        while True:
            try:
                message = receiver.recv()
            except EOFError:
                break
            if message[0] == "start":
                last = message[1]
            else:
                finished.add(message[1])
                last = None
                copied += message[3]
                if message[2]:
                    problems.append((message[1], message[2]))
        child.join()
        if child.exitcode:
            crashed.append((last, child.exitcode))
            finished.add(last)
        files = [item for item in files if item[0] not in finished]
    assert crashed == []
    assert problems == []
    assert copied > 0


def _restart_copy(subsampling: int, size: tuple[int, int]) -> bytes:
    copy = with_restarts(np.frombuffer(_encoded(size, _RGB, subsampling, quality=70), np.uint8), interval=2)
    assert copy is not None
    return copy


# Copies as `uoht pack --restarts` writes them: 4:2:0, 4:4:0 (MCU 8x16) and 4:1:1 (MCU 32x8), sizes off the MCU grid.
_COPIES = [_restart_copy(subsampling, size) for subsampling, size in ((2, (99, 70)), (4, (70, 99)), (5, (130, 41)))]


def _mutated(data: bytes, edits: list[tuple[int, int, int]]) -> bytes:
    """`data` with each edit (kind, where, value) applied: a restart marker renumbered, dropped or doubled, an RST
    put in the header, a bit flipped anywhere, the DRI interval or the frame's size rewritten."""
    out = bytearray(data)
    for kind, where, value in edits:
        markers = [m for m in range(out.find(b"\xff\xda") + 2, len(out) - 1)
                   if out[m] == 0xFF and 0xD0 <= out[m + 1] <= 0xD7]
        if kind == 0 and markers:
            out[markers[where % len(markers)] + 1] = 0xD0 + value % 8
        elif kind == 1 and markers:
            del out[markers[where % len(markers)] : markers[where % len(markers)] + 2]
        elif kind == 2 and markers:
            at = markers[where % len(markers)]
            out[at:at] = out[at : at + 2]
        elif kind == 3:
            at = 2 + where % max(1, out.find(b"\xff\xda") - 2)
            out[at:at] = bytes((0xFF, 0xD0 + value % 8))
        elif kind == 4:
            out[where % len(out)] ^= 1 << value % 8
        elif kind == 5 and (dri := out.find(b"\xff\xdd\x00\x04")) > 0:
            out[dri + 4 : dri + 6] = struct.pack(">H", value % 9)
        elif kind == 6 and (sof := _frame_header(bytes(out))) is not None:
            out[sof + 5 + 2 * (where % 2) : sof + 7 + 2 * (where % 2)] = struct.pack(">H", 1 + value % 300)
    return bytes(out)


@settings(max_examples=300, deadline=None)
@given(copy=st.sampled_from(range(len(_COPIES))), reduce=st.sampled_from([1, 2, 4]),
       edits=st.lists(st.tuples(st.integers(0, 6), st.integers(0, 10_000), st.integers(0, 255)), min_size=1,
                      max_size=3),
       corner=st.tuples(st.integers(-20, 140), st.integers(-20, 110)), extent=st.tuples(st.integers(1, 80),
                                                                                         st.integers(1, 80)))
def test_a_damaged_restart_copy_gives_the_whole_decodes_pixels_or_its_error(
        copy: int, reduce: int, edits: list[tuple[int, int, int]], corner: tuple[int, int],
        extent: tuple[int, int]) -> None:
    data = np.frombuffer(_mutated(_COPIES[copy], edits), np.uint8)
    region = (corner[0], corner[1], corner[0] + extent[0], corner[1] + extent[1])
    same_as_opencv(data, region, reduce)


@pytest.mark.parametrize("restarts", [False, True])
def test_a_file_missing_its_quantisation_table_is_opencvs_error_after_any_other_decode(restarts: bool) -> None:
    """A DQT segment whose table number is damaged (0 -> 2) leaves the frame's table 0 undefined: OpenCV cannot
    decode the file. TurboJPEG's handle, reused from the decode before, still held that file's table 0 and decoded
    this one with it (found by the property test above); each file now starts on a fresh handle."""
    good = np.frombuffer(_encoded((99, 70), _RGB, 2), np.uint8)
    data = bytearray(_COPIES[0] if restarts else good.tobytes())
    data[data.find(b"\xff\xdb") + 4] ^= 0x02
    damaged = np.frombuffer(bytes(data), np.uint8)
    assert cv2.imdecode(damaged, cv2.IMREAD_COLOR) is None
    assert (restart_layout(damaged) is not None) == restarts
    decode_region(good, "seq/00000001.jpg", (24, 55, 48, 70), 1)
    with pytest.raises(ImageError, match="OpenCV cannot decode it") as caught:
        decode_region(damaged, "seq/00000002.jpg", (24, 55, 48, 70), 1)
    assert str(caught.value).startswith("seq/00000002.jpg: ")


_KILL_RESTART_PACK = """
import os, signal, sys
from uoht_data.store import pack_store

def kill_at(step):
    if step == sys.argv[3]:
        os.kill(os.getpid(), signal.SIGKILL)

pack_store(sys.argv[1], sys.argv[2], workers=int(sys.argv[4]), restarts=True, on_step=kill_at)
"""


@pytest.mark.parametrize(("step", "workers"), [("planned", 1), ("shard 0", 2), ("written", 1)])
def test_a_restart_pack_killed_before_its_swap_leaves_the_old_store(tmp_path: Path, step: str, workers: int) -> None:
    """SIGKILL during `uoht pack --restarts` (relaying frames in one or two workers, or with its shards written):
    the plain store packed before still opens with every frame, a partial store left beside never opens, and the
    next restart pack replaces it with a store of restart copies."""
    manifest = build(tmp_path, write_sources(tmp_path / "data")[:3])
    out = tmp_path / "store"
    pack_store(manifest.root, out)
    done = subprocess.run([sys.executable, "-c", _KILL_RESTART_PACK, str(manifest.root), str(out), step,
                           str(workers)], capture_output=True, text=True, timeout=300)
    assert done.returncode == -signal.SIGKILL, done.stderr
    old = FrameStore.open(out, manifest)
    assert not old.restarts
    for row, frame in frames_of(manifest):
        old.frame_bytes(row, frame)
    for left in (p for p in tmp_path.iterdir() if p.name.startswith(".store.") and "lock" not in p.name):
        try:  # the pack's folder beside: a partial store never opens, a whole one (shards written) reads every frame
            beside = FrameStore.open(left, manifest)
        except StoreError:
            continue
        assert step == "written" and beside.restarts
        for row, frame in frames_of(manifest):
            beside.frame_bytes(row, frame)
    report = pack_store(manifest.root, out, restarts=True)
    store = FrameStore.open(out, manifest)
    assert store.restarts and report.relaid > 0
    for row, frame in frames_of(manifest):
        assert restart_layout(np.frombuffer(store.frame_bytes(row, frame), np.uint8)) is not None
