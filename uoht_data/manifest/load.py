"""`load_manifest`: open a built manifest; per-sequence boxes and visibility are views into one array."""

import json
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa

from uoht_data._arrow import to_numpy
from uoht_data.errors import ManifestError
from uoht_data.manifest import schema
from uoht_data.manifest.check import check_frames, check_info, check_schema, check_sequences, read_table


class Manifest:
    """A built manifest. Sequence rows are addressed by their 0-based index in `sequences`.

    Only `sequences.parquet` and `manifest.json` are read on open; the frames are read on first use of
    `frames`, `boxes` or `visible` (a sampler needs the sequence table only).
    """

    def __init__(self, root: Path, info: dict, sequences: pa.Table,
                 source_rows: dict[str, np.ndarray] | None = None) -> None:
        self.root = root
        self.info = info
        self.sequences = sequences
        self.source_roots: dict[str, Path] = {name: Path(s["root"]) for name, s in info["sources"].items()}
        self._source_rows = source_rows or {}  # name -> bool mask of its sequence rows, as `load_manifest` found
        self._columns: dict[str, np.ndarray] = {}

    @property
    def name(self) -> str:
        return self.info["spec"]["name"]

    @property
    def weights(self) -> dict[str, float]:
        """The spec's sampling weight per source."""
        return {name: float(s["weight"]) for name, s in self.info["sources"].items()}

    @property
    def pairing(self) -> dict[str, str]:
        """The spec's pairing recipe ("uoht" | "ostrack") per source."""
        return {name: s["pairing"] for name, s in self.info["sources"].items()}

    def __len__(self) -> int:
        return self.sequences.num_rows

    def column(self, name: str) -> np.ndarray:
        """One sequence column as numpy (strings as an object array), cached."""
        if name not in self._columns:
            self._columns[name] = to_numpy(self.sequences.column(name))
        return self._columns[name]

    @cached_property
    def frames(self) -> pa.Table:
        """All frames, source partitions concatenated in manifest.json's source order.

        The `source` partition key is not a column here (use `frame_offsets` with `sequences`, or read
        DIR/frames with hive partitioning, e.g. `pyarrow.dataset` or DuckDB); adding it would cost a pandas import.
        """
        return pa.concat_tables([self.frames_of(name) for name in self.info["sources"]])

    def frames_of(self, source: str) -> pa.Table:
        """One source's frames partition, checked: every sequence's slice holds its own frames 0..n-1."""
        path = self.root / schema.frames_file(source)
        frames = read_table(path)
        mask = self._source_rows[source] if source in self._source_rows else self.column("source") == source
        check_frames(frames, self.column("sequence")[mask], self.column("frame_start")[mask],
                     self.column("num_frames")[mask].astype(np.int64), path)
        return frames

    @cached_property
    def frame_offsets(self) -> np.ndarray:
        """Global row of each sequence's first frame in `frames`."""
        counts = self.column("num_frames").astype(np.int64)
        sources = self.column("source")
        base = {}
        total = 0
        for name in self.info["sources"]:
            base[name] = total
            total += int(counts[sources == name].sum())
        return self.column("frame_start") + np.array([base[s] for s in sources], dtype=np.int64)

    @cached_property
    def _boxes(self) -> np.ndarray:
        frames = self.frames
        return np.stack([to_numpy(frames.column(c)) for c in ("x", "y", "w", "h")], axis=1)

    @cached_property
    def _visible(self) -> np.ndarray:
        return to_numpy(self.frames.column("visible"))

    def _slice(self, index: int) -> slice:
        start = int(self.frame_offsets[index])
        return slice(start, start + int(self.column("num_frames")[index]))

    def boxes(self, index: int) -> np.ndarray:
        """(num_frames, 4) float32 x, y, w, h of a sequence: a view, not a copy."""
        return self._boxes[self._slice(index)]

    def visible(self, index: int) -> np.ndarray:
        """(num_frames,) bool visibility of a sequence: a view, not a copy."""
        return self._visible[self._slice(index)]

    def frame_path(self, index: int, frame: int) -> Path:
        """Absolute path of a sequence's 0-based `frame` on disk."""
        template = self.column("path_template")[index]
        number = int(self.column("frame_base")[index]) + frame
        return self.source_roots[self.column("source")[index]] / template.format(frame=number)

    @cached_property
    def rejects(self) -> pa.Table:
        path = self.root / schema.REJECTS_FILE
        table = read_table(path)
        check_schema(table.schema, schema.REJECTS, path)
        return table

    def find(self, source: str, sequence: str) -> int:
        """Row index of a (source, sequence) pair."""
        hits = np.flatnonzero((self.column("source") == source) & (self.column("sequence") == sequence))
        if not len(hits):
            raise KeyError(f"{source}/{sequence} not in manifest {self.root}")
        return int(hits[0])


def load_manifest(path: str | Path) -> Manifest:
    """Open a manifest folder written by `build_manifest`, checking it first (`uoht_data.manifest.check`): format
    marker and version, table schemas, row counts and offsets against the frames partitions, weights, and path
    templates confined to their source root. Any problem is a `ManifestError` naming the file."""
    root = Path(path).resolve()
    info_path = root / schema.INFO_FILE
    if not info_path.exists():
        raise ManifestError("not a uoht manifest (no manifest.json)", root)
    try:
        info = json.loads(info_path.read_bytes())
    except json.JSONDecodeError as exc:
        raise ManifestError(f"broken manifest.json: {exc}", info_path) from None
    except (ValueError, RecursionError) as exc:  # ValueError: not UTF-8
        raise ManifestError(f"broken manifest.json: {type(exc).__name__}", info_path) from None
    except OSError as exc:
        raise ManifestError(f"cannot read manifest.json: {exc.strerror}", info_path) from None
    check_info(info, info_path)
    sequences = read_table(root / schema.SEQUENCES_FILE)
    source_rows = check_sequences(sequences, info, root)
    return Manifest(root, info, sequences, source_rows)
