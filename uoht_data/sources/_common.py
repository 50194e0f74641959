"""The contract every dataset reader follows: `scan(source) -> SourceScan`, plus the shared record types."""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

# Per-frame flag columns a reader may fill (null where the dataset has no such annotation).
FLAG_COLUMNS: dict[str, pa.DataType] = {
    "occluded": pa.bool_(),  # LaSOT full_occlusion.txt, GOT-10k absence.label
    "out_of_view": pa.bool_(),  # LaSOT out_of_view.txt
    "cover": pa.int8(),  # GOT-10k cover.label, 0 (fully covered) .. 8 (fully visible)
    "cut_by_image": pa.bool_(),  # GOT-10k cut_by_image.label
}


@dataclass(frozen=True)
class Reject:
    """One thing a reader dropped or downgraded, with where it is and why."""

    sequence: str | None
    path: str
    line: int | None
    reason: str


@dataclass
class VideoSequence:
    """One video sequence as a reader found it: boxes and flags per frame (0-based frame index)."""

    sequence: str
    class_name: str | None
    split: str
    path_template: str  # relative to the source root, `{frame}` = on-disk frame number
    frame_base: int  # on-disk number of frame 0 (1 for LaSOT/GOT-10k's 00000001.jpg, 0 for TrackingNet)
    boxes: np.ndarray  # (n, 4) float32 x, y, w, h
    visible: np.ndarray  # (n,) bool
    flags: dict[str, np.ndarray] = field(default_factory=dict)
    major_class: str | None = None
    width: int | None = None
    height: int | None = None


@dataclass
class SourceScan:
    """What a reader returns: sequence rows and frame rows (frames contiguous per sequence, in sequence order)."""

    sequences: pa.Table
    frames: pa.Table
    rejects: list[Reject]


Progress = Callable[[int], None]  # called with the number of newly processed items


@dataclass(frozen=True)
class ScanOptions:
    """How to run a scan: thread count for file I/O and a progress callback."""

    workers: int = 1
    progress: Progress | None = None
    set_total: Callable[[int], None] | None = None


def video_scan(sequences: list[VideoSequence], rejects: list[Reject]) -> SourceScan:
    """Assemble the tables of a video source from its parsed sequences."""
    counts = np.array([len(s.boxes) for s in sequences], dtype=np.int64)
    row_sequence, row_frame = _row_index(counts)
    frames: dict[str, pa.Array] = {
        # Dictionary-encoded: one string per sequence, not per frame (3.5M strings would dominate the build).
        "sequence": pa.DictionaryArray.from_arrays(pa.array(row_sequence),
                                                   pa.array([s.sequence for s in sequences], pa.string())),
        "frame": pa.array(row_frame),
        **{name: pa.array(_box_column(sequences, k)) for k, name in enumerate("xywh")},
        "visible": pa.array(np.concatenate([s.visible for s in sequences]) if sequences else [], pa.bool_()),
    }
    for name, dtype in FLAG_COLUMNS.items():
        if any(name in s.flags for s in sequences):
            parts = [s.flags[name] if name in s.flags else np.zeros(len(s.boxes)) for s in sequences]
            frames[name] = pa.array(np.concatenate(parts), dtype)
    table = pa.table({
        "sequence": pa.array([s.sequence for s in sequences], pa.string()),
        "kind": pa.array(["video"] * len(sequences), pa.string()),
        "class_name": pa.array([s.class_name for s in sequences], pa.string()),
        "major_class": pa.array([s.major_class for s in sequences], pa.string()),
        "split": pa.array([s.split for s in sequences], pa.string()),
        "num_frames": pa.array(counts, pa.int32()),
        "num_visible": pa.array([int(s.visible.sum()) for s in sequences], pa.int32()),
        "width": pa.array([s.width for s in sequences], pa.int32()),
        "height": pa.array([s.height for s in sequences], pa.int32()),
        "path_template": pa.array([s.path_template for s in sequences], pa.string()),
        "frame_base": pa.array([s.frame_base for s in sequences], pa.int32()),
    })
    return SourceScan(sequences=table, frames=pa.table(frames), rejects=rejects)


def _box_column(sequences: list[VideoSequence], k: int) -> np.ndarray:
    """Coordinate k of every box as one contiguous float32 array (pyarrow converts a strided numpy column ~30x
    slower than a contiguous one, and one concatenation per column copies the boxes only once)."""
    parts = [s.boxes[:, k] for s in sequences]
    return np.concatenate(parts).astype(np.float32, copy=False) if parts else np.zeros(0, np.float32)


def _row_index(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame row: its sequence's index and its 0-based frame number (int32), without a Python loop.

    A cumulative sum of sequence-start marks rather than `np.repeat`, which copies element by element and is ~5x
    slower on the 3.5M LaSOT rows; the marks are counted with `bincount` (empty sequences share a start), ~10x
    faster than `np.add.at` on TrackingNet's 14M rows.
    """
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    marks = np.bincount(starts[1:], minlength=total + 1)[:total] if len(starts) > 1 else np.zeros(total, np.int64)
    sequence = np.cumsum(marks, dtype=np.int32)
    frame = np.arange(total, dtype=np.int32) - starts.astype(np.int32)[sequence] if total else np.zeros(0, np.int32)
    return sequence, frame



QUOTE_LIMIT = 200  # characters of a file's text quoted in a reject reason (a 10 MB bad line stays one short row)


def quote(text: bytes | str, limit: int = QUOTE_LIMIT) -> str:
    """`repr` of file text for a reject reason, cut to `limit` characters with an ellipsis."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    return repr(text[:limit]) + ("…" if len(text) > limit else "")


def escape_template(relative: str) -> str:
    """A literal path usable as a `str.format` template (detection images have no frame number)."""
    return relative.replace("{", "{{").replace("}", "}}")


def visible_from_box(boxes: np.ndarray) -> np.ndarray:
    """w > 0 and h > 0: the box-size part of every dataset's visibility rule (False for NaN sizes too)."""
    return (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
