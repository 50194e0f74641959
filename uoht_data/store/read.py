"""`FrameStore`: the encoded bytes of any frame of a manifest from a packed store, checked on every read.

A store is opened once (`FrameStore.open`): store.json and index.parquet are read and checked, and every shard file
is opened then, so the store is pinned to the pack it opened (a later pack of the same folder, swapped in by rename,
never mixes with it). Each process memory-maps the shards from those descriptors on its first read; a DataLoader
worker started by fork inherits the descriptors and maps them itself (the process id tells it is another process),
one started by spawn or forkserver unpickles the store, which opens the folder again and refuses it if it holds
another pack by then. No read opens a file.

Every read checks the frame's bytes against the CRC-32 of the index and its extent against the shard's size on
disk, so a bit flip or a truncated shard is a `StoreError` naming the shard file and the frame, never wrong bytes,
and never a SIGBUS (touching a mapped page past the end of a file cut short kills the process).
"""

import mmap
import os
import weakref
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from uoht_data._arrow import to_numpy
from uoht_data._files import open_regular
from uoht_data.errors import ManifestError, StoreError
from uoht_data.manifest import schema as manifest_schema
from uoht_data.manifest.check import file_digest, map_file
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.names import printable
from uoht_data.store import format as layout
from uoht_data.store._crc import crc32
from uoht_data.store.install import read_info

_PAGE = mmap.PAGESIZE


class _Shards:
    """The open descriptors of one pack's shard files (by shard number), closed with the store."""

    def __init__(self, fds: list[int]) -> None:
        self.fds = fds

    def close(self) -> None:
        for fd in self.fds:
            os.close(fd)
        self.fds = []


class FrameStore:
    """A packed frame store opened for one manifest build. Frames are addressed as the manifest's are: the
    sequence's row in `manifest.sequences` and its 0-based frame."""

    def __init__(self, root: Path, info: dict, index: pa.Table, shards: _Shards) -> None:
        self.root = root
        self.info = info
        self.index = index  # index.parquet as read (source, sequence, row, frame, shard, offset, length, crc32, ...)
        self._shards = shards
        self._closer = weakref.finalize(self, shards.close)
        rows = to_numpy(index.column("row")).astype(np.int64)
        counts = np.bincount(rows, minlength=int(info["manifest"]["rows"]))
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._shard = to_numpy(index.column("shard")).astype(np.int32)
        self._offset = to_numpy(index.column("offset")).astype(np.int64)
        self._length = to_numpy(index.column("length")).astype(np.int64)
        self._crc = to_numpy(index.column("crc32")).astype(np.uint32)
        self._width = to_numpy(index.column("width")).astype(np.int32)
        self._height = to_numpy(index.column("height")).astype(np.int32)
        self._scale = to_numpy(index.column("scale")).astype(np.float64)
        self._names = [layout.shard_name(n) for n in range(len(info["shards"]))]
        self._pid = -1  # the process whose maps `_maps` holds (none yet)
        self._maps: list[mmap.mmap | None] = []

    @classmethod
    def open(cls, store: str | Path, manifest: Manifest) -> "FrameStore":
        """The store at `store`, checked against `manifest` (`check`). Any problem is one `StoreError` naming the
        store (or the file of it) and saying what to do."""
        opened = _load(Path(store))
        try:
            opened.check(manifest)
        except BaseException:
            opened.close()
            raise
        return opened

    @classmethod
    def open_recorded(cls, store: str | Path) -> tuple["FrameStore", Manifest]:
        """The store at `store` and the manifest it was packed from, loaded from the path store.json records and
        checked as `open` checks a manifest: a `StoreError` naming the store when it is no store, records no
        manifest, or its manifest is gone, unreadable or rebuilt since the pack."""
        opened = _load(Path(store))
        try:
            path = opened.info["manifest"].get("path")
            if not isinstance(path, str) or not path or "\x00" in path:
                raise StoreError("store.json records no manifest path; open the store with its manifest "
                                 "(FrameStore.open) or pack it again", opened.root / layout.INFO_FILE)
            try:
                manifest = load_manifest(path)
            except ManifestError as exc:
                raise StoreError(f"the manifest it was packed from cannot be read ({exc}); pack the store again",
                                 opened.root) from None
            opened.check(manifest)
        except BaseException:
            opened.close()
            raise
        return opened, manifest

    def check(self, manifest: Manifest) -> None:
        """Raise `StoreError` (naming the store) unless this store was packed from this very build of `manifest` and
        holds frames 0..n-1 of each of its sequences in row order. A build is told by manifest.json's checksum, a
        SHA-256 of its content, its Parquet files' digests and its creation time to the second: a rebuild that
        changes anything, or runs in another second, is another build; a rebuild within the same second that gives
        the same tables keeps the checksum, rightly: the store still holds exactly that manifest's frames."""
        _check_manifest(self, manifest)

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return _reopen, (str(self.root), self.info[layout.CHECKSUM_KEY])

    @property
    def restarts(self) -> bool:
        """True when the store was packed with restart markers (`pack_store(restarts=True)`): its JPEG frames then
        decode to the source files' pixels but are not their bytes (the index's `copied` says which frames are)."""
        options = self.info.get("options")
        return isinstance(options, dict) and isinstance(options.get("restarts"), dict)

    def close(self) -> None:
        """Close the shard files now (else when the store is collected); later reads then fail."""
        self._maps, self._pid = [], -1  # the next read finds no map of this process, and the store closed
        self._closer()

    def __len__(self) -> int:
        """The number of frames in the store."""
        return len(self._offset)

    def _position(self, row: int, frame: int) -> int:
        row, frame = int(row), int(frame)
        if not 0 <= row < len(self._starts) - 1 or not 0 <= frame < self._starts[row + 1] - self._starts[row]:
            raise IndexError(f"no frame {frame} of row {row} in the store {self.root}")
        return int(self._starts[row]) + frame

    def frame_bytes(self, row: int, frame: int) -> np.ndarray:
        """The encoded bytes of a sequence's 0-based `frame` (a complete JPEG or PNG file) as a read-only uint8 view
        of the shard's memory map; `StoreError` naming the shard and the frame when they fail their check."""
        at = self._position(row, frame)
        shard, offset, length = int(self._shard[at]), int(self._offset[at]), int(self._length[at])
        mapped = self._map(shard, at)
        size = os.fstat(self._shards.fds[shard]).st_size  # the size now: a file cut short since it was mapped
        if offset + length > min(size, len(mapped)):
            raise self._damaged(at, f"the shard is truncated: the frame's bytes {offset}..{offset + length} lie past "
                                    f"its end ({size} bytes, {self.info['shards'][self._names[shard]]['size']} "
                                    "when packed)")
        if length:
            start = offset - offset % _PAGE  # one read-ahead of exactly the frame's pages (MADV_RANDOM below)
            mapped.madvise(mmap.MADV_WILLNEED, start, offset + length - start)
        view = np.frombuffer(mapped, dtype=np.uint8, count=length, offset=offset)
        crc = crc32(view)
        if crc != self._crc[at]:
            raise self._damaged(at, f"the frame's bytes fail their checksum (CRC-32 {crc:08x}, the index records "
                                    f"{int(self._crc[at]):08x}): the shard is damaged")
        return view

    def prefetch(self, frames: Iterable[tuple[int, int]]) -> None:
        """Have the kernel start reading these (row, frame)s' bytes now, all at once, without waiting
        (`posix_fadvise(POSIX_FADV_WILLNEED)` on the shard files, in shard and offset order): a loader that knows
        its next frames overlaps their disk reads instead of waiting for each in turn, and `frame_bytes` then finds
        them in the page cache. On benchmarks/store.py's disk, 32 frames of 1280 x 720 at once already read about
        2x (1.8-2.6x) faster than one at a time; 64 or 128 read alike. Nothing is checked or mapped here (a row or
        frame the store lacks is an `IndexError`, as in `frame_bytes`); `frame_bytes` checks each frame when it is
        read."""
        if not self._shards.fds:
            raise StoreError("the store is closed; open it again", self.root)
        extents = []
        for row, frame in frames:
            at = self._position(row, frame)
            extents.append((int(self._shard[at]), int(self._offset[at]), int(self._length[at])))
        for shard, offset, length in sorted(extents):
            if length:
                os.posix_fadvise(self._shards.fds[shard], offset, length, os.POSIX_FADV_WILLNEED)

    def frame_size(self, row: int, frame: int) -> tuple[int, int]:
        """(width, height) of the frame as stored (after `--max-side`)."""
        at = self._position(row, frame)
        return int(self._width[at]), int(self._height[at])

    def scale(self, row: int, frame: int = 0) -> float:
        """Stored size / source size of the sequence's frames (1.0 unless `--max-side` made them smaller): the
        manifest's boxes times this are the boxes on the stored frames."""
        return float(self._scale[self._position(row, frame)])

    def _map(self, shard: int, at: int) -> mmap.mmap:
        """This process's map of `shard`, made on its first read here (a forked worker maps anew: see the module);
        `at` is the frame being read (named if the shard cannot be mapped)."""
        if self._pid != os.getpid():
            if not self._shards.fds:
                raise StoreError("the store is closed; open it again", self.root)
            self._maps = [None] * len(self._shards.fds)
            self._pid = os.getpid()
        mapped = self._maps[shard]
        if mapped is None:
            fd = self._shards.fds[shard]
            size = os.fstat(fd).st_size
            if not size:
                raise self._damaged(at, "the shard file is empty (truncated)")
            mapped = mmap.mmap(fd, size, access=mmap.ACCESS_READ)
            mapped.madvise(mmap.MADV_RANDOM)  # no read-around: a frame is read ahead exactly (`frame_bytes`)
            self._maps[shard] = mapped
        return mapped

    def _damaged(self, at: int, what: str) -> StoreError:
        """The error for frame `at` of the index: the shard file, the frame (source, sequence, 0-based frame)."""
        source = self.index.column("source")[at].as_py()
        sequence = self.index.column("sequence")[at].as_py()
        frame = int(self.index.column("frame")[at].as_py())
        return StoreError(f"frame {frame} of {source}/{sequence}: {what}; pack the store again (uoht pack)",
                          self.root / self._names[int(self._shard[at])])


def _load(root: Path) -> FrameStore:
    """The store at `root`, its store.json and index checked (the manifest is checked by the caller)."""
    root = Path(os.path.abspath(root))
    try:
        folder = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except (FileNotFoundError, NotADirectoryError):
        raise StoreError("not a uoht frame store (no such folder); make one with uoht pack", root) from None
    except OSError as exc:
        raise StoreError(f"cannot open: {exc.strerror}", root) from None
    shards = _Shards([])
    try:
        info = read_info(root, dir_fd=folder)
        if isinstance(info, str):
            raise StoreError(f"not a uoht frame store ({info}); make one with uoht pack", root)
        problem = layout.info_problem(info)
        if problem:
            raise StoreError(f"not a usable uoht frame store: {problem}", root / layout.INFO_FILE)
        index = _read_index(root, folder, info)
        for number in range(len(info["shards"])):
            name = layout.shard_name(number)
            if name not in info["shards"]:
                raise StoreError(f"store.json does not list {name} (shards are numbered from 0)",
                                 root / layout.INFO_FILE)
            try:
                shards.fds.append(open_regular(name, dir_fd=folder))
            except OSError as exc:
                raise StoreError(f"cannot open the shard: {exc.strerror}", root / name) from None
        _check_extents(index, info, root)
    except BaseException:
        shards.close()
        raise
    finally:
        os.close(folder)
    return FrameStore(root, info, index, shards)


def _read_index(root: Path, folder: int, info: dict) -> pa.Table:
    """index.parquet, checked against store.json's SHA-256 and the index schema."""
    path = root / layout.INDEX_FILE
    try:
        fd = open_regular(layout.INDEX_FILE, dir_fd=folder)
    except OSError as exc:
        raise StoreError(f"cannot open the index: {exc.strerror}", path) from None
    try:
        data = map_file(fd)
    finally:
        os.close(fd)
    if file_digest(data) != info["index"]:
        raise StoreError("the index does not match the SHA-256 store.json records (damaged or replaced); pack the "
                         "store again", path)
    try:
        table = pq.read_table(pa.BufferReader(data))
    except (pa.ArrowException, OSError) as exc:
        raise StoreError(f"cannot read the index: {exc}", path) from None
    if not table.schema.equals(layout.INDEX):
        raise StoreError("the index's columns are not a uoht store's", path)
    return table


def _check_extents(index: pa.Table, info: dict, root: Path) -> None:
    """Every frame's shard exists and its bytes lie inside the shard's size as packed; offsets are aligned."""
    shard = to_numpy(index.column("shard")).astype(np.int64)
    offset = to_numpy(index.column("offset")).astype(np.int64)
    length = to_numpy(index.column("length")).astype(np.int64)
    sizes = np.array([info["shards"][layout.shard_name(n)]["size"] for n in range(len(info["shards"]))],
                     dtype=np.int64)
    rows = to_numpy(index.column("row")).astype(np.int64)
    bad = (shard < 0) | (shard >= len(sizes)) | (offset < 0) | (length < 0) | (offset % info["align"] != 0) | \
        (rows < 0) | (rows >= info["manifest"]["rows"])
    if not bad.any() and len(shard):
        bad = offset + length > sizes[shard]
    if bad.any():
        raise StoreError(f"the index places frame {int(np.flatnonzero(bad)[0])} outside its shard",
                         root / layout.INDEX_FILE)


def _check_manifest(store: FrameStore, manifest: Manifest) -> None:
    """The store was packed from `manifest`'s build and holds frames 0..n-1 of each of its sequences, in row order."""
    packed = store.info["manifest"].get("checksum") if isinstance(store.info["manifest"], dict) else None
    current = manifest.info.get(manifest_schema.CHECKSUM_KEY)
    if current is None:
        raise StoreError(f"the manifest at {manifest.root} was not loaded from disk (load_manifest): a store is "
                         "checked against its build's fingerprint", store.root)
    recorded = store.info["manifest"].get("path") if isinstance(store.info["manifest"], dict) else None
    if packed != current and isinstance(recorded, str) and os.path.abspath(recorded) != os.path.abspath(manifest.root):
        raise StoreError(f"packed from another manifest ({printable(recorded)}), not the one at {manifest.root}: pack "
                         "this manifest into a store of its own (uoht pack MANIFEST --out NEW_STORE)", store.root)
    if packed != current:
        raise StoreError(f"stale store: packed from another build of the manifest (fingerprint {str(packed)[:12]}, "
                         f"the manifest at {manifest.root} is now {current[:12]}); pack it again: uoht pack "
                         f"{manifest.root} --out {store.root}", store.root)
    counts = manifest.column("num_frames").astype(np.int64)
    rows = to_numpy(store.index.column("row")).astype(np.int64)
    frames = to_numpy(store.index.column("frame")).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)])
    expected_rows = np.repeat(np.arange(len(counts)), counts)
    if len(rows) != starts[-1] or not np.array_equal(rows, expected_rows) or \
            not np.array_equal(frames, np.arange(len(rows)) - starts[rows]):
        raise StoreError("the store's index does not hold one row per frame of each of the manifest's sequences, in "
                         "order; pack it again", store.root / layout.INDEX_FILE)


def _reopen(root: str, checksum: str) -> FrameStore:
    """A pickled store opened again: the same pack, or a `StoreError` saying it was packed again."""
    store = _load(Path(root))
    if store.info[layout.CHECKSUM_KEY] != checksum:
        store.close()
        raise StoreError("the store was packed again since this copy of it was opened: open it again to use the new "
                         "pack", root)
    return store


__all__ = ["FrameStore"]
