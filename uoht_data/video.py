"""Frames straight from a video file, for datasets shipped as clips (WebUOT-1M's `<clip>/<clip>.mp4`).

A manifest names such a frame `<clip>.mp4#<index>` (0-based decode order), so that `Manifest.frame_path` and every
image reader keep one path per frame. Decoding is OpenCV's, the library WebUOT-1M's own `Videos2Frames.py` extracts
`imgs/%08d.jpg` with: frame k of the video is `imgs/<k+1>.jpg` of the official extraction, decoded the same way
(before its JPEG re-encoding). A read opens the file and seeks (`CAP_PROP_POS_FRAMES`), which decodes from the
previous key frame: its cost is in benchmarks/webuot_scale.py and docs/datasets.md.
"""

import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uoht_data._files import opencv_name

VIDEO_SUFFIXES = (".mp4",)
_FRAME = re.compile(r"(?P<video>.+\.mp4)#(?P<index>[0-9]{1,9})", re.IGNORECASE)
_CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl"}  # the ISO-BMFF boxes on the way to a track's stsz
_MOOV_LIMIT = 1 << 28  # bytes: a moov larger than 256 MB is not a WebUOT-1M clip's (theirs are tens of KB)
_HEAD = 1 << 16  # bytes read at once from a file's start
_HEADER = struct.Struct(">I4s")  # an ISO-BMFF box header: 32-bit size, 4-byte type
_COUNT = struct.Struct(">I")
_LARGE = struct.Struct(">Q")  # a 64-bit box size


@dataclass(frozen=True)
class VideoInfo:
    """What an MP4 file's header says: the number of frames of its video track, or the problem that stops it."""

    frames: int
    problem: str | None = None


def video_frame(path: Path | str) -> tuple[Path, int] | None:
    """(video file, 0-based frame index) when `path` names a frame of a video (`clip.mp4#12`), else None."""
    match = _FRAME.fullmatch(str(path))
    return None if match is None else (Path(match["video"]), int(match["index"]))


def _open(path: Path) -> cv2.VideoCapture | None:
    if not path.is_file():  # VideoCapture prints its own warnings for a missing file
        return None
    try:
        with opencv_name(path) as name:  # FFmpeg opens the file while the capture is made
            capture = cv2.VideoCapture(name, cv2.CAP_FFMPEG)
    except OSError:
        return None
    if not capture.isOpened():
        capture.release()
        return None
    return capture


def probe(path: Path | str) -> VideoInfo:
    """The frame count of an MP4's video track from its header (the `stsz` sample count of the track whose handler
    is `vide`, the number FFmpeg reports as `nb_frames`), read without a decoder: a file that is not an MP4, is cut
    short or has no video track gets a `problem` instead, and never makes FFmpeg print its own warnings.

    The file's first `_HEAD` bytes come in one read: a clip's top-level box headers (and, for a small or fast-start
    file, its moov) are in that buffer, so a probe costs an open and one or two reads rather than a seek and a read
    per box. Opened without blocking: a FIFO named like a clip fails at the seek instead of waiting for a writer."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        return VideoInfo(0, f"cannot read the video: {exc.strerror}")
    try:
        size = os.lseek(fd, 0, os.SEEK_END)
        head = os.pread(fd, min(size, _HEAD), 0) if size else b""
        if size and head[4:8] != b"ftyp":
            return VideoInfo(0, "not an MP4 (no ftyp box at its start)")
        moov = _moov(fd, head, size)
    except (_Broken, struct.error) as exc:  # struct.error: a 64-bit box size cut short
        return VideoInfo(0, f"broken MP4 box: {exc}" if isinstance(exc, struct.error) else str(exc))
    except OSError as exc:
        return VideoInfo(0, f"cannot read the video: {exc.strerror}")
    finally:
        os.close(fd)
    if not isinstance(moov, bytes):
        return moov or VideoInfo(0, "no moov box in the MP4 (cut short, or not a video)")
    try:
        counts = _video_tracks(moov)
    except (_Broken, struct.error) as exc:
        return VideoInfo(0, f"broken moov box: {exc}")
    if not counts:
        return VideoInfo(0, "no video track in the MP4")
    return VideoInfo(counts[0])


class _Broken(Exception):
    """An MP4 box that runs past its parent's end."""


def _read(fd: int, head: bytes, position: int, count: int) -> bytes:
    """Up to `count` bytes from byte `position` of the file (fewer at its end), from `head` when it holds them."""
    if position + count <= len(head):
        return head[position:position + count]
    return os.pread(fd, count, position)


def _moov(fd: int, head: bytes, end: int) -> bytes | VideoInfo | None:
    """The body of the file's moov box (its first child at byte 0), after walking every top-level box up to byte
    `end` (a box running past it is `_Broken`); a `VideoInfo` with the problem for an oversized moov; None without
    one. One loop, not a generator of boxes: ~1.3x faster a probe over WebUOT-1M's 1,500 clips."""
    position, moov, unpack, buffered = 0, None, _HEADER.unpack_from, len(head)
    while position + 8 <= end:
        if position + 8 <= buffered:  # most headers: straight from the first read
            size, kind = unpack(head, position)
        else:
            data = os.pread(fd, 8, position)
            if len(data) < 8:
                raise _Broken(f"box header at byte {position} cut short")
            size, kind = _HEADER.unpack(data)
        header = 8
        if size == 1:
            (size,), header = _LARGE.unpack(_read(fd, head, position + 8, 8)), 16
        elif size == 0:
            size = end - position
        if size < header or position + size > end:
            raise _Broken(f"box {kind.decode('latin-1')!r} at byte {position} runs past the end of the file "
                          f"({position + size} > {end}): cut short")
        if kind == b"moov":
            if size - header > _MOOV_LIMIT:
                return VideoInfo(0, f"moov box of {size - header} bytes")
            moov = _read(fd, head, position + header, size - header)
        position += size
    return moov


def _past_parent(kind: bytes, position: int) -> str:
    return f"box {kind.decode('latin-1')!r} at byte {position} of the moov box runs past its parent"


def _video_tracks(moov: bytes) -> list[int]:
    """The `stsz` sample count of every track of a moov box (its body) whose handler is `vide`, in track order.

    The boxes of each level are walked in file order and every container's children after its siblings (the last
    `hdlr` and `stsz` seen in a track count); a box smaller than its header or running past its parent is `_Broken`.
    Loops rather than a generator per container: ~3x faster over WebUOT-1M's 1,500 clips (~20 boxes each)."""
    unpack, counts, total, position = _HEADER.unpack_from, [], len(moov), 0
    while position + 8 <= total:
        size, kind = unpack(moov, position)
        if size < 8 or position + size > total:
            raise _Broken(_past_parent(kind, position))
        if kind == b"trak":
            handler, samples = None, None
            stack = [(position + 8, position + size)]
            while stack:
                at, stop = stack.pop()
                while at + 8 <= stop:
                    child_size, child = unpack(moov, at)
                    if child_size < 8 or at + child_size > stop:
                        raise _Broken(_past_parent(child, at))
                    if child == b"hdlr":
                        handler = moov[at + 16:at + 20]  # version/flags, pre_defined, then the handler type
                    elif child == b"stsz":
                        samples = _COUNT.unpack_from(moov, at + 16)[0]  # after version/flags and sample_size
                    elif child in _CONTAINERS:
                        stack.append((at + 8, at + child_size))
                    at += child_size
            if handler == b"vide" and samples is not None:
                counts.append(samples)
        position += size
    return counts


def read_video_frame(path: Path, index: int) -> np.ndarray | None:
    """BGR uint8 frame `index` (0-based) of a video, or None when the file or that frame cannot be decoded."""
    capture = _open(path)
    if capture is None:
        return None
    try:
        if index and not capture.set(cv2.CAP_PROP_POS_FRAMES, index):
            return None
        ok, frame = capture.read()
        return frame if ok else None
    finally:
        capture.release()


__all__ = ["VIDEO_SUFFIXES", "VideoInfo", "probe", "read_video_frame", "video_frame"]
