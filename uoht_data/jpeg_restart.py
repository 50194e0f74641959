"""Restart intervals of a JPEG: decode a region from the intervals it needs alone, skipping the entropy decoding of
every other row and column.

A JPEG with restart markers (a DRI segment of N MCUs: RST0..RST7 after every N MCUs, and the DC predictions start
over after each) is a grid of independent pieces of entropy-coded data. When N MCUs divide an MCU row, the pieces
that cover a region (with one MCU of margin on each side, for the chroma upsampling) form a smaller JPEG of their
own: the same tables, a frame header of the smaller size, the pieces in raster order with their RST markers
renumbered. Decoding it gives the region the pixels of a whole decode of the file (the coefficients are the same,
the upsampling has its neighbours), at the cost of the region's intervals only; libjpeg-turbo's cropping region
instead entropy-decodes every row above the region and the full width of its rows.

`restart_layout(data)` reads where the intervals are, and only answers for files whose layout leaves no doubt: one
baseline Huffman scan (SOF0 or SOF1, 8-bit, every component in it), and between the scan header and a final
end-of-image marker exactly the RST markers the size and interval ask for, in sequence, with no other marker or
fill byte. Any other file (no restart markers, progressive, several scans, a marker lost or added by damage, cut
short) gets None and is decoded as before. Damage inside an interval's data leaves the other intervals as they are
for every libjpeg (each starts over at its marker), so a region whose intervals are whole has the whole decode's
pixels; damage inside the region's intervals makes libjpeg warn, and the file goes to the whole-file decoders.
"""

import struct
from typing import NamedTuple

import numpy as np

_SOF_HUFFMAN = (0xC0, 0xC1)  # baseline and extended sequential, Huffman-coded
_OTHER_SOF = frozenset(range(0xC2, 0xD0)) - {0xC4, 0xC8, 0xCC}  # progressive, lossless, arithmetic, hierarchical
_NO_SEGMENT = frozenset([0x01, *range(0xD0, 0xDA), 0xFF])  # TEM, RSTn, SOI, EOI stand alone; FF is a fill byte
_FULL_SCAN = b"\x00\x3f\x00"  # a sequential scan's Ss 0, Se 63, Ah 0 and Al 0
_RST0, _EOI = 0xD0, b"\xff\xd9"
# The share of a cropping-region decode's MCUs under which a region is decoded from its intervals: above it the
# marker scan of the whole file (~0.1 ms for 200 kB) costs about what the intervals save (benchmarks/pairs.py
# --decoders: a 640x480 frame's search regions, ~40 % of the frame, gain nothing; a 1280x720 frame's, 2x).
_SAVING = 0.5


class RestartLayout(NamedTuple):
    """Where the restart intervals of a JPEG lie: its `head` (SOI up to and including the scan header, the frame
    header at byte `sof_at`), its stored `size` (width, height), its MCU's (width, height) in pixels, the
    `interval` in MCUs (dividing an MCU row), and each interval's first byte (`starts`) and the byte after its data
    (`ends`, before its RST marker or the end-of-image marker)."""

    head: bytes
    sof_at: int
    size: tuple[int, int]
    mcu: tuple[int, int]
    interval: int
    starts: np.ndarray
    ends: np.ndarray

    @property
    def grid(self) -> tuple[int, int]:
        """(intervals per MCU row, MCU rows)."""
        return -(-self.size[0] // self.mcu[0]) // self.interval, -(-self.size[1] // self.mcu[1])


def _header(view: memoryview) -> tuple[int, int, tuple[int, int], tuple[int, int], int] | None:
    """(scan data start, SOF offset, size, MCU size, interval) from the segments of `view` up to its one scan
    header; None for any JPEG `restart_layout` does not take."""
    at, sof, interval, width, height, factors = 2, None, 0, 0, 0, []
    while at + 4 <= len(view):
        code = view[at + 1]
        length = struct.unpack_from(">H", view, at + 2)[0]
        end = at + 2 + length
        if view[at] != 0xFF or length < 2 or end > len(view) or code in _NO_SEGMENT or code in _OTHER_SOF:
            return None
        if code in _SOF_HUFFMAN:
            count = view[at + 9] if length >= 8 else 0
            if sof is not None or view[at + 4] != 8 or count not in (1, 3) or length != 8 + 3 * count:
                return None
            sof, (height, width) = at, struct.unpack_from(">HH", view, at + 5)
            factors = [(view[at + 11 + 3 * i] >> 4, view[at + 11 + 3 * i] & 0x0F) for i in range(count)]
        elif code == 0xDD:
            if length != 4:
                return None
            interval = struct.unpack_from(">H", view, at + 4)[0]
        elif code == 0xDA:
            if sof is None or not interval or not width or not height or min(min(f) for f in factors) < 1:
                return None
            count = view[at + 4] if length >= 8 else 0
            if count != len(factors) or length != 6 + 2 * count or view[end - 3 : end] != _FULL_SCAN:
                return None
            # a one-component scan's MCU is one block
            mcu = (8, 8) if len(factors) == 1 else (8 * max(h for h, _ in factors), 8 * max(v for _, v in factors))
            return (end, sof, (width, height), mcu, interval) if (-(-width // mcu[0])) % interval == 0 else None
        at = end
    return None


def _has_restart_interval(view: memoryview) -> bool:
    """Whether a DRI segment comes before the first scan header, walking the segments by their lengths only."""
    at, last = 2, len(view) - 4
    while at < last and view[at] == 0xFF:
        code = view[at + 1]
        if code == 0xDD:
            return True
        if code == 0xDA:
            return False
        at += 2 + (view[at + 2] << 8 | view[at + 3])
    return False


def restart_layout(data: np.ndarray) -> RestartLayout | None:
    """The restart intervals of the JPEG `data` (uint8, contiguous, starting with SOI) when N MCUs of restart
    interval divide an MCU row and the scan's markers are exactly those the layout asks for (module docstring);
    None otherwise; for most files (no DRI segment) after a walk over their segments' markers alone (3 us)."""
    view = memoryview(data).cast("B")
    header = _header(view) if view[-2:] == _EOI and _has_restart_interval(view) else None
    if header is None:
        return None
    start, sof_at, size, mcu, interval = header
    scan = data[start:-2]
    if scan.size and scan[-1] == 0xFF:
        return None
    marks = (scan == 0xFF).nonzero()[0]  # every FF but the last byte's, which is not one
    after = scan[marks + 1]
    restarts = marks[(after & 0xF8) == _RST0]
    per_row, rows = -(-size[0] // mcu[0]) // interval, -(-size[1] // mcu[1])
    if len(restarts) + np.count_nonzero(after == 0) != len(marks) or len(restarts) != per_row * rows - 1:
        return None  # another marker or a fill byte inside the scan, or an RST lost or added
    if not np.array_equal(scan[restarts + 1], (np.arange(len(restarts), dtype=np.uint8) & 7) + _RST0):
        return None
    starts = np.concatenate([[0], restarts + 2]) + start
    ends = np.concatenate([restarts, [scan.size]]) + start
    return RestartLayout(bytes(view[:start]), sof_at, size, mcu, interval, starts, ends)


def saves_work(size: tuple[int, int], mcu: tuple[int, int], box: tuple[int, int, int, int], reduce: int) -> bool:
    """Whether decoding `box` (at 1/reduce, not empty) of an image of stored `size` and `mcu` from its intervals
    alone is worth the file's marker scan (`restart_layout`): when the MCUs it needs, margins included, are at most
    `_SAVING` of those a cropping-region decode entropy-decodes (every row down to the region's, at full width)."""
    (mcu_w, mcu_h), (x0, y0, x1, y1) = mcu, box
    step_x, step_y = max(1, mcu_w // reduce), max(1, mcu_h // reduce)
    columns, rows = -(-size[0] // mcu_w), -(-size[1] // mcu_h)
    top, bottom = max(0, y0 // step_y - 1), min(rows, (y1 - 1) // step_y + 2)
    left, right = max(0, x0 // step_x - 1), min(columns, (x1 - 1) // step_x + 2)
    return (bottom - top) * (right - left) <= _SAVING * bottom * columns


def region_jpeg(layout: RestartLayout, data: np.ndarray, box: tuple[int, int, int, int],
                reduce: int) -> tuple[np.ndarray, tuple[int, int]]:
    """A JPEG of the intervals of `data` (laid out as `layout`) that `box` (x0, y0, x1, y1 at 1/reduce, not empty)
    needs, one MCU of margin on each side, and where its top-left pixel sits at 1/reduce in the whole image.

    Each MCU row's intervals lie side by side in the file, with their RST markers between them: one slice per row
    (the marker after its last interval included), then every marker renumbered from RST0 and the last one made
    the end-of-image marker."""
    (width, height), (mcu_w, mcu_h), n = layout.size, layout.mcu, layout.interval
    per_row, rows = layout.grid
    step_x, step_y = max(1, mcu_w // reduce), max(1, mcu_h // reduce)
    x0, y0, x1, y1 = box
    top, bottom = max(0, y0 // step_y - 1), min(rows, (y1 - 1) // step_y + 2)
    left, right = max(0, x0 // step_x - 1) // n, min(per_row, -(-((x1 - 1) // step_x + 2) // n))
    sub_w = width - left * n * mcu_w if right == per_row else (right - left) * n * mcu_w
    sub_h = height - top * mcu_h if bottom == rows else (bottom - top) * mcu_h
    head = bytearray(layout.head)
    head[layout.sof_at + 5 : layout.sof_at + 9] = struct.pack(">HH", sub_h, sub_w)
    first = np.arange(top, bottom) * per_row + left  # each row's first interval
    intervals = first[:, None] + np.arange(right - left)  # (rows, intervals) of the region
    begin = layout.starts[first].tolist()
    stop = (layout.ends[intervals[:, -1]] + 2).tolist()  # a row's data ends with the marker after its last interval
    raw = memoryview(data).cast("B")
    out = np.frombuffer(bytearray(b"".join([head, *(raw[a:b] for a, b in zip(begin, stop, strict=True))])), np.uint8)
    offset, at = [], len(head)  # where each row's first byte of `data` lands in `out`, minus that byte's position
    for a, b in zip(begin, stop, strict=True):
        offset.append(at - a)
        at += b - a
    markers = (layout.ends[intervals] + np.array(offset)[:, None]).reshape(-1)
    out[markers + 1] = (np.arange(markers.size, dtype=np.uint8) & 7) + _RST0
    out[markers[-1] + 1] = 0xD9
    return out, (left * n * mcu_w // reduce, top * mcu_h // reduce)


__all__ = ["RestartLayout", "region_jpeg", "restart_layout", "saves_work"]
