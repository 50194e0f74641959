"""Fast, strict parsing of the per-sequence text annotations (box files, 0/1 flag files).

Box files of all sequences of a source are parsed in one pyarrow CSV call over their concatenated bytes (one
per-file read costs ~1 ms with pandas; one CSV pass over 3.5M rows ~0.3 s). Only when that strict pass fails are
the files parsed one by one, to name the bad file and line.

Number grammar of a box field (what the datasets write): an optional sign, decimal digits with an optional
fraction, an optional decimal exponent, e.g. `12`, `-3.5`, `.5`, `1e3`, `+2.0E-1`; padding spaces are trimmed.
Hexadecimal (`0x10`), digit separators (`1_000`), quoted fields (`"17"`), `nan` and `inf` are rejected, and so is
any value that is not finite once cast to float32 (`1e39`). A UTF-8 byte-order mark at the start of any
annotation file (box or flag file) is ignored; anywhere else it is an error.

Only regular files are read (`read_bytes`): a FIFO would block the build forever and /dev/zero never ends, so
either is an `OSError` saying what the path is, which the readers turn into a reject or an error naming the file.
"""

import errno
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from uoht_data._arrow import to_numpy
from uoht_data.sources._common import Reject, quote

_BOX_NAMES = ["x", "y", "w", "h"]
_NUMBER = re.compile(rb"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")  # no nested repeats: linear time
BOM = b"\xef\xbb\xbf"
_FIRST_READ = 1 << 16  # bytes: holds most annotation files whole (one read call); longer ones are read on
_NEXT_READ = 1 << 20
# Largest per-sequence annotation file read: a 1M-frame box file is ~25 MB; anything beyond is not an annotation.
MAX_ANNOTATION_BYTES = 1 << 28
_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a folder"}


@dataclass(frozen=True)
class BoxFile:
    """A parsed box file: (n, 4) float32 boxes, or `reject` saying why it could not be used."""

    path: Path | str
    boxes: np.ndarray | None
    reject: Reject | None


def _normalise(data: bytes) -> bytes:
    """Drop CR and trailing blank lines (and the last newline) so the joined CSV pass sees `a,b,c,d` rows.

    Comma files keep their padding spaces (the CSV reader trims them, and `12 34` stays an error rather than
    becoming 1234); files without a comma are whitespace-separated and get their runs of spaces/tabs turned
    into single commas.
    """
    if data.startswith(BOM):
        data = data[len(BOM):]
    if b"\r" in data:
        data = data.replace(b"\r", b"")
    data = data.rstrip(b" \t\n")
    if data and b"," not in data:
        data = b"\n".join(b",".join(line.split()) for line in data.split(b"\n"))
    return data


def read_bytes(path: Path | str, limit: int | None = MAX_ANNOTATION_BYTES) -> bytes:
    """A regular file's bytes (at most `limit` of them: a longer file is an OSError). `os.open` + `os.read`, not
    `open().read()`: no buffered file object is built, half the time per file (~8 us vs ~17 us on the 30k
    TrackingNet anno files).

    Opened without blocking (a FIFO with no writer would block the open itself) and refused unless it is a regular
    file: an OSError whose `strerror` says what it is ("not a regular file: a FIFO")."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = _KINDS.get(stat.S_IFMT(info.st_mode), "not a plain file")
            raise OSError(errno.EINVAL, f"not a regular file: {kind}", str(path))
        if limit is not None and info.st_size > limit:
            raise OSError(errno.EFBIG, f"file is {info.st_size:,} bytes, more than the {limit:,} an annotation "
                                       "file can be", str(path))
        # O_NONBLOCK stays set: it does nothing to a regular file's reads (open(2)), and clearing it would cost two
        # fcntl calls per file (9,000 over WebUOT-1M's 4,500 annotation files).
        data = os.read(fd, _FIRST_READ)
        if len(data) < _FIRST_READ:
            return data
        parts = [data]
        while part := os.read(fd, _NEXT_READ):
            parts.append(part)
        return b"".join(parts)
    finally:
        os.close(fd)


def read_box_files(paths: list[Path] | list[str], sequences: list[str], threads: bool = False) -> list[BoxFile]:
    """Parse `x,y,w,h` files (comma, tab or space separated; CRLF and leading spaces allowed).

    `threads` lets the one CSV pass use pyarrow's thread pool (the pass is most of the time: 14M TrackingNet rows
    take ~3 s on one core). Memory: the files are held once, as one joined buffer (each file is a slice of it),
    beside the float32 boxes.
    """
    return parse_box_files(gather_box_files(paths, sequences), threads)


@dataclass(frozen=True)
class BoxBytes:
    """Box files read and normalised (`gather_box_files`), not yet parsed: `joined` holds the readable ones one
    after the other, each followed by a newline (empty ones left out); `unreadable` maps the index of each other one
    to its reject."""

    paths: list[Path] | list[str]
    sequences: list[str]
    unreadable: dict[int, BoxFile]
    good: list[int]  # indices of the files read, in order
    sizes: np.ndarray  # (len(good),) int64 bytes of each, as normalised
    counts: np.ndarray  # (len(good),) int64 lines of each
    joined: bytearray


def gather_box_files(paths: list[Path] | list[str], sequences: list[str]) -> BoxBytes:
    """The first half of `read_box_files`: every file read and normalised into one buffer. Apart from the parse, so
    that a reader can run the parse (which holds no GIL) on a thread beside its own per-sequence work."""
    unreadable: dict[int, BoxFile] = {}
    good: list[int] = []
    sizes: list[int] = []
    counts: list[int] = []
    # Appended to one buffer as read, each with the newline a normalised file lacks (empty files left out): the
    # files are never held twice (a list of them joined afterwards would be, ~400 MB for TrackingNet).
    joined = bytearray()
    for i, path in enumerate(paths):
        try:
            part = _normalise(read_bytes(path))
        except OSError as exc:
            unreadable[i] = BoxFile(path, None, Reject(sequences[i], str(path), None, f"cannot read: {exc.strerror}"))
            continue
        good.append(i)
        sizes.append(len(part))
        counts.append(part.count(b"\n") + 1 if part else 0)
        if part:
            joined += part
            joined += b"\n"
    return BoxBytes(paths, sequences, unreadable, good, np.array(sizes, dtype=np.int64),
                    np.array(counts, dtype=np.int64), joined)


def parse_box_files(gathered: BoxBytes, threads: bool = False) -> list[BoxFile]:
    """The second half of `read_box_files`: one strict CSV pass over the joined files, each file that fails it (or
    that the pass cannot vouch for) parsed alone to name its bad line; one result per path, in order."""
    paths, sequences, good, counts, joined = (gathered.paths, gathered.sequences, gathered.good, gathered.counts,
                                              gathered.joined)
    results = dict(gathered.unreadable)
    size = gathered.sizes
    stride = np.where(size > 0, size + 1, 0)
    begin = np.cumsum(stride) - stride
    blob_ends = begin + size

    def blob(k: int) -> bytes:
        return bytes(joined[begin[k]:blob_ends[k]])  # file k, as read and normalised

    table = _parse_csv(joined, threads) if len(joined) else None
    if table is not None and table.num_rows == int(counts.sum()):
        # Column-major: each file's boxes are a (n, 4) view whose columns are contiguous, which is how the
        # manifest stores them (one array per coordinate), so the boxes are converted and copied once each.
        columns = np.empty((4, table.num_rows), dtype=np.float32)
        integers = pa.types.is_integer(table.schema.field("x").type)  # integers cannot be NaN or infinite
        for k, name in enumerate(_BOX_NAMES):
            with np.errstate(over="ignore"):  # beyond float32 becomes inf, rejected below
                columns[k] = to_numpy(table.column(name))
            table = table.drop_columns([name])  # each parsed column freed once copied: not all held twice
        boxes = columns.T
        bad_rows = [] if integers else np.flatnonzero(~np.isfinite(columns).all(axis=0))
        ends = np.cumsum(counts)
        bad_files = {int(np.searchsorted(ends, r, side="right")) for r in bad_rows}
        if b"x" in joined or b"X" in joined:  # the CSV reader's integers accept hexadecimal 0x10; the grammar does not
            bad_files |= {k for k in range(len(good)) if b"x" in blob(k) or b"X" in blob(k)}
        start = 0
        for k, i in enumerate(good):
            stop = int(ends[k])
            if k in bad_files or stop == start:  # an empty file is reported by the slow parse
                results[i] = _parse_slow(paths[i], sequences[i], blob(k))
            else:
                results[i] = BoxFile(paths[i], boxes[start:stop], None)
            start = stop
    else:
        for k, i in enumerate(good):
            results[i] = _parse_slow(paths[i], sequences[i], blob(k))
    return [results[i] for i in range(len(paths))]


def _parse_csv(data: bytes, threads: bool = False) -> pa.Table | None:
    """One strict CSV pass; None when any row is malformed (the caller then finds which).

    Integer boxes (LaSOT) parse ~1.4x faster as int32; float files fail that at their first block and are re-read
    as float64 (~15 % faster than pyarrow's float32 parse), which the caller rounds to float32 as the one-by-one
    parse does. The bytes are wrapped, not copied.
    """
    for column_type in (pa.int32(), pa.float64()):
        try:
            return pacsv.read_csv(
                pa.BufferReader(pa.py_buffer(data)),
                read_options=pacsv.ReadOptions(column_names=_BOX_NAMES, use_threads=threads),
                parse_options=pacsv.ParseOptions(delimiter=",", quote_char=False, ignore_empty_lines=False),
                convert_options=pacsv.ConvertOptions(column_types={n: column_type for n in _BOX_NAMES},
                                                     null_values=[], strings_can_be_null=False,
                                                     quoted_strings_can_be_null=False),
            )
        except pa.ArrowInvalid:
            continue
    return None


def _parse_slow(path: Path | str, sequence: str, data: bytes) -> BoxFile:
    """Line-by-line parse of one file, to report its first bad line."""
    rows: list[list[float]] = []
    for number, line in enumerate(data.split(b"\n") if data else [], start=1):
        fields = line.split(b",") if line.strip() else []  # as the CSV pass: commas only, padding trimmed
        if len(fields) != 4:
            return BoxFile(path, None, Reject(sequence, str(path), number,
                                              f"expected 4 fields x,y,w,h, found {len(fields)}"))
        bad = next((f for f in fields if not _NUMBER.fullmatch(f.strip(b" \t"))), None)
        if bad is not None:
            return BoxFile(path, None, Reject(sequence, str(path), number, f"not a decimal number {quote(bad)} in "
                                              f"line {quote(line)}"))
        with np.errstate(over="ignore"):
            values = np.array([float(f) for f in fields], dtype=np.float32)
        if not np.isfinite(values).all():
            return BoxFile(path, None, Reject(sequence, str(path), number,
                                              f"value not finite as float32: {quote(line)}"))
        rows.append(values)
    if not rows:
        return BoxFile(path, None, Reject(sequence, str(path), None, "empty box file"))
    return BoxFile(path, np.stack(rows), None)


def read_flags(path: Path | str, sequence: str, expected: int, separator: bytes, max_value: int = 1
               ) -> tuple[np.ndarray | None, Reject | None]:
    """Parse a file of small integers (0/1 flags, GOT-10k cover 0-8) separated by `separator` (b',' or b'\\n').

    Returns the uint8 values, or a reject when the file is unreadable, malformed, its length differs from the
    number of boxes (`expected`) or a value is above `max_value` (a LaSOT flag of 7 is not "true").
    """
    try:
        data = read_bytes(path)
    except OSError as exc:
        return None, Reject(sequence, str(path), None, f"cannot read flag file: {exc.strerror}")
    data = (data[len(BOM):] if data.startswith(BOM) else data).strip()
    if data[1::2] == separator * (len(data) // 2):  # strict "d,d,d": every other byte a separator, no copies
        digits, count = data[0::2], (len(data) + 1) // 2
    else:
        data = data.replace(b"\r", b"")
        if separator == b",":
            data = data.replace(b"\n", b"").replace(b" ", b"")
        digits = data.replace(separator, b"")
        count = data.count(separator) + 1 if data else 0
    values = np.frombuffer(digits, dtype=np.uint8) - np.uint8(ord("0"))  # bytes below '0' wrap to > 9
    # Fast path: one digit per field (every official flag file); anything else is parsed to find the bad field.
    if len(digits) != count or (values.size and values.max() > 9):
        fields = data.split(separator)
        for index, text in enumerate(fields):
            if not text.strip().isdigit():
                line = index + 1 if separator == b"\n" else 1
                return None, Reject(sequence, str(path), line, f"flag {index + 1} is not an integer: "
                                                               f"{quote(text, 20)}")
        values = np.array([min(int(f), 255) for f in fields], dtype=np.uint8)
        count = len(fields)
    if count != expected:
        return None, Reject(sequence, str(path), None, f"{count} flags for {expected} boxes")
    high = np.flatnonzero(values > max_value)
    if high.size:
        index = int(high[0])
        value = int(data.split(separator)[index])
        return None, Reject(sequence, str(path), index + 1 if separator == b"\n" else 1,
                            f"flag {index + 1} is {value}, expected 0..{max_value}")
    return values, None
