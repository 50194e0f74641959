"""A source's frames partition: written whole, or shard by shard while the build reads the next shards.

A video source's shards come back in order, each with its own tables (`VideoShard.scan`). `FramesStream` writes each
shard's frame rows as row groups of the partition as soon as the shard is assembled, on the build's writer thread:
pyarrow writes without the GIL, so the write (~70 ms for WebUOT-1M's 1.1M rows, most of what was left of the build
after the last clip, benchmarks/webuot_scale.py) runs beside the reading of the shards after it. The rows are those
the whole write would give: each shard's sequences are dropped by the build's rule (`bad_templates`, a sequence id
seen before), its frames cast to the manifest's schema. Where a shard's columns differ from the first's (a flag
column that only some shards have: `concat_video_scans` fills it with zeros, which the shards written earlier
lack), or the rows written do not add up to the source's frames, the streamed file is dropped and the caller writes
the partition whole.
"""

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from uoht_data.manifest import schema
from uoht_data.manifest.check import bad_templates
from uoht_data.sources import SourceScan

# Dictionary encoding only for the repeated sequence names. Float boxes: BYTE_STREAM_SPLIT + zstd, ~30 % faster to
# write and ~10 % smaller than plain + zstd (measured on the 3.5M LaSOT rows). Values handed to the column writers 64k
# at a time, not 1,024: ~20 % less time for WebUOT-1M's 1.1M rows (the table read back is the same).
_OPTIONS = {"compression": "zstd", "use_dictionary": ["sequence"],
            "column_encoding": {c: "BYTE_STREAM_SPLIT" for c in ("x", "y", "w", "h")},
            "write_statistics": ["sequence", "frame"], "write_page_checksum": True, "write_batch_size": 1 << 16}


def write_frames(folder: Path, name: str, frames: pa.Table) -> None:
    """Source `name`'s frames partition under the build folder `folder`, in one go."""
    path = folder / schema.frames_file(name)
    path.parent.mkdir(parents=True)
    pq.write_table(frames, path, **_OPTIONS)


class FramesStream:
    """Source `name`'s frames partition under `folder`, written shard by shard on `writer` (`add`), in order: each
    write waits for the one before it, so the pool may have any number of threads."""

    def __init__(self, folder: Path, name: str, writer: ThreadPoolExecutor) -> None:
        self._folder, self._name, self._writer = folder, name, writer
        self._path = folder / schema.frames_file(name)
        self._file: pq.ParquetWriter | None = None
        self._last: Future | None = None
        self._seen: set[str] = set()
        self._columns: list[str] | None = None
        self._rows = 0
        self.broken = False

    def add(self, part: SourceScan) -> None:
        """Queue the frame rows of one shard's tables (the next shard in order) for writing."""
        sequences = part.sequences
        if self.broken or not sequences.num_rows:
            return
        if self._columns is None:
            self._columns = part.frames.column_names
        elif part.frames.column_names != self._columns:
            self.broken = True
            return
        duplicate = []  # an id seen before, in this shard or an earlier one: `_later_duplicates` over the source
        for name in sequences.column("sequence").to_pylist():
            duplicate.append(name in self._seen)
            self._seen.add(name)
        drop = bad_templates(sequences.column("path_template")) | np.array(duplicate, dtype=bool)
        frames = part.frames
        if drop.any():
            frames = frames.filter(pa.array(~np.repeat(drop, sequences.column("num_frames").to_numpy())))
        if frames.num_rows:
            table = schema.conform(frames, schema.FRAMES)
            self._rows += table.num_rows
            self._last = self._writer.submit(self._write, self._last, table)

    def _write(self, before: Future | None, table: pa.Table) -> None:
        if before is not None:
            before.result()  # raises the earlier write's error: nothing is written after a failed write
        if self._file is None:
            self._path.parent.mkdir(parents=True)
            self._file = pq.ParquetWriter(self._path, schema.FRAMES, **_OPTIONS)
        self._file.write_table(table)

    def finish(self, rows: int) -> Future | None:
        """The write of the partition's end (a Future), when what was queued is the source's `rows` frame rows; else
        None, with nothing left behind: the caller writes the partition whole."""
        if not self.broken and self._rows == rows and self._last is not None:
            return self._writer.submit(self._close, self._last)
        self.abandon()
        return None

    def _close(self, before: Future) -> None:
        try:
            before.result()
        finally:
            if self._file is not None:
                self._file.close()

    def abandon(self) -> None:
        """Wait for what was queued, then remove what it wrote (its error too is dropped: the whole write follows)."""
        if self._last is not None:
            try:
                self._last.result()
            except Exception:  # noqa: BLE001, S110 - the partition is written again, whole, which reports it
                pass
        if self._file is not None:
            try:
                self._file.close()
            except Exception:  # noqa: BLE001, S110 - as above
                pass
        self._path.unlink(missing_ok=True)
        if self._path.parent.exists():
            self._path.parent.rmdir()
        self._file = None
        self._last = None
