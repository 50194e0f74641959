"""The contract every dataset reader follows, plus the shared record types.

A reader is `plan(source, options) -> Plan`: a cheap step on the driver (list the sequences; for COCO-format sets,
decode the JSON) that cuts the work into shards, a module-level (picklable) function that reads one shard, and an
assemble step that puts the shards' results together, in shard order, into the source's `SourceScan`. Who runs the
shards is the caller's choice, through `ScanOptions.map`: this process (`map`), a process pool's `map` or Ray tasks;
the tables are the same row for row whichever it is.
"""

from collections.abc import Callable, Iterable, Iterator
from contextlib import suppress
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from uoht_data._arrow import to_numpy
from uoht_data.names import ESCAPE_PATTERN, TEMPLATE_PATTERN  # the manifest's rule, which readers keep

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
# `ShardMap(read, shards)`: read(shard) for every shard, results in shard order. All shards are submitted when it is
# called (a pool's or Ray's map), or read lazily as the results are consumed (the builtin `map`).
ShardMap = Callable[[Callable[[Any], Any], list[Any]], Iterable[Any]]


@dataclass(frozen=True)
class ScanOptions:
    """How to run a scan: threads for file I/O inside a shard, how many shards a source is cut into and who reads
    them (`map`), and progress callbacks (called on the driver, as shards come back)."""

    workers: int = 1
    progress: Progress | None = None
    set_total: Callable[[int], None] | None = None
    shards: int = 1
    map: ShardMap = map


@dataclass(frozen=True)
class Plan:
    """A source cut into shards: `read(shard)` (module-level, so that a process or a Ray task can run it) and
    `assemble(results)` (results in shard order -> the source's scan). `sizes[k]` is shard k's progress count.

    A reader whose shard read starts work on a thread (a CSV pass) may also give it in two halves, `read(shard) ==
    finish(start(shard))`: read in this process, each shard's `start` then runs before the `finish` of the shard
    before it, so that the thread's work has a whole shard's time to end (`submit`)."""

    shards: list[Any]
    read: Callable[[Any], Any]
    assemble: Callable[[list[Any]], "SourceScan"]
    sizes: list[int] = field(default_factory=list)
    start: Callable[[Any], Any] | None = None
    finish: Callable[[Any], Any] | None = None


def split(items: list[Any], count: int) -> list[list[Any]]:
    """`items` cut into at most `count` contiguous runs of near-equal length (none empty; one run when count <= 1)."""
    count = max(1, min(count, len(items)))
    bounds = np.linspace(0, len(items), count + 1).round().astype(int)
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)] if items else []


def submit(plan: Plan, options: ScanOptions) -> Iterator[Any]:
    """Hand the plan's shards to `options.map` now; the returned iterator yields their results in shard order,
    reporting each shard's size to `options.progress` as it comes back. Read in this process (the builtin `map`), a
    plan with `start` and `finish` is read one shard ahead (`_ahead`)."""
    if options.map is map and plan.start is not None and plan.finish is not None:
        results = _ahead(plan.start, plan.finish, plan.shards)
    else:
        results = iter(options.map(plan.read, plan.shards))
    sizes = plan.sizes or [0] * len(plan.shards)

    def collect() -> Iterator[Any]:
        for size, result in zip(sizes, results, strict=True):
            if options.progress and size:
                options.progress(size)
            yield result

    return collect()


def _ahead(start: Callable[[Any], Any], finish: Callable[[Any], Any], shards: list[Any]) -> Iterator[Any]:
    """`finish(start(shard))` of every shard, in order and lazily, each shard started before the one before it is
    finished. An error is raised in shard order: a start that fails waits for the finish before it; a started shard
    is finished (its thread joined) when a later step fails or the results are dropped."""
    started = None
    try:
        for shard in shards:
            try:
                ahead, failed = start(shard), None
            except Exception as exc:  # noqa: BLE001 - raised after the shard before it is finished
                ahead, failed = None, exc
            current, started = started, ahead
            if current is not None:
                yield finish(current)
            if failed is not None:
                raise failed
        current, started = started, None
        if current is not None:
            yield finish(current)
    finally:
        if started is not None:
            with suppress(Exception):  # the error (or the dropped results) that brought us here is what counts
                finish(started)


def run(plan: Plan, options: ScanOptions) -> "SourceScan":
    """Read every shard of `plan` through `options.map` and assemble the source's scan."""
    return plan.assemble(list(submit(plan, options)))


@dataclass(frozen=True)
class VideoShard:
    """What reading one shard of a video source gives: the tables of its kept sequences with the rejects found
    while parsing, and apart from those the rejects of the image checks (a source lists all of its parse rejects
    first, as a one-shard read does)."""

    scan: SourceScan
    verify_rejects: list[Reject]


def assemble_videos(rejects: list[Reject], shards: list[VideoShard]) -> SourceScan:
    """One video source's scan from its shards' results (in shard order), after the plan's own `rejects`."""
    parse = [r for shard in shards for r in shard.scan.rejects]
    verify = [r for shard in shards for r in shard.verify_rejects]
    return concat_video_scans([shard.scan for shard in shards], [*rejects, *parse, *verify])


def video_scan(sequences: list[VideoSequence], rejects: list[Reject]) -> SourceScan:
    """Assemble the tables of a video source from its parsed sequences."""
    counts = np.array([len(s.boxes) for s in sequences], dtype=np.int64)
    row_sequence, row_frame = _row_index(counts)
    visible = np.concatenate([s.visible for s in sequences]).astype(bool, copy=False) if sequences else \
        np.zeros(0, bool)
    # Visible frames per sequence from one running count (a `sum` per sequence is ~3 us each, 1,500 of them for
    # WebUOT-1M): the count after a sequence's last frame less the count before its first. Summed as bytes into a
    # buffer with the leading zero: ~10x faster than a cumulative sum of bools joined to a [0].
    seen = np.zeros(len(visible) + 1, np.int64)
    np.cumsum(visible.view(np.uint8), out=seen[1:])
    ends = np.cumsum(counts)
    # Every box as one (4, n) array, a contiguous row per coordinate (pyarrow converts a strided numpy column ~30x
    # slower than a contiguous one): one concatenation copies the boxes once, ~3x faster than one per coordinate.
    boxes = np.concatenate([s.boxes.T for s in sequences], axis=1).astype(np.float32, copy=False) if sequences \
        else np.zeros((4, 0), np.float32)
    frames: dict[str, pa.Array] = {
        # Dictionary-encoded: one string per sequence, not per frame (3.5M strings would dominate the build).
        "sequence": pa.DictionaryArray.from_arrays(pa.array(row_sequence),
                                                   pa.array([s.sequence for s in sequences], pa.string())),
        "frame": pa.array(row_frame),
        **{name: pa.array(boxes[k]) for k, name in enumerate("xywh")},
        "visible": pa.array(visible, pa.bool_()),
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
        "num_visible": pa.array(seen[ends] - seen[ends - counts], pa.int32()),
        "width": pa.array([s.width for s in sequences], pa.int32()),
        "height": pa.array([s.height for s in sequences], pa.int32()),
        "path_template": pa.array([s.path_template for s in sequences], pa.string()),
        "frame_base": pa.array([s.frame_base for s in sequences], pa.int32()),
    })
    return SourceScan(sequences=table, frames=pa.table(frames), rejects=rejects)


def concat_video_scans(parts: list[SourceScan], rejects: list[Reject]) -> SourceScan:
    """The tables of shards of one video source (each from `video_scan`), as one `video_scan` of all their sequences
    makes them: the frames' dictionary codes are offset by the sequences of earlier shards, and a flag column that a
    shard lacks (it kept no sequence) is filled as `video_scan` fills it, with zeros."""
    if len(parts) == 1:
        return SourceScan(parts[0].sequences, parts[0].frames, rejects)
    if not parts:
        return video_scan([], rejects)
    offsets = np.cumsum([0] + [p.sequences.num_rows for p in parts[:-1]]).astype(np.int32)
    codes = [p.frames.column("sequence").combine_chunks() for p in parts]
    columns: dict[str, pa.Array | pa.ChunkedArray] = {"sequence": pa.DictionaryArray.from_arrays(
        pa.array(np.concatenate([to_numpy(c.indices) + offset for c, offset in zip(codes, offsets, strict=True)])),
        pa.concat_arrays([c.dictionary for c in codes]))}
    for name in parts[0].frames.column_names[1:]:  # the columns every shard has: frame, x, y, w, h, visible
        if name not in FLAG_COLUMNS:
            columns[name] = pa.chunked_array([c for p in parts for c in p.frames.column(name).chunks],
                                             parts[0].frames.schema.field(name).type)
    for name, dtype in FLAG_COLUMNS.items():
        if any(name in p.frames.column_names for p in parts):
            columns[name] = pa.chunked_array([c for p in parts for c in (
                p.frames.column(name).chunks if name in p.frames.column_names
                else [pa.array(np.zeros(p.frames.num_rows, dtype.to_pandas_dtype()))])], dtype)
    return SourceScan(sequences=pa.concat_tables([p.sequences for p in parts]), frames=pa.table(columns),
                      rejects=rejects)


def _row_index(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame row: its sequence's index and its 0-based frame number (int32), without a Python loop.

    `np.repeat` of each sequence's index and of its first row: ~3-4x faster than a cumulative sum of start marks
    (numpy 2: 0.9 vs 4.1 ms for WebUOT-1M's 1.1M rows, 32 vs 84 ms for TrackingNet's 14M).
    """
    starts = (np.cumsum(counts) - counts).astype(np.int32)
    sequence = np.repeat(np.arange(len(counts), dtype=np.int32), counts)
    frame = np.arange(int(counts.sum()), dtype=np.int32) - np.repeat(starts, counts)
    return sequence, frame



QUOTE_LIMIT = 200  # characters of a file's text quoted in a reject reason (a 10 MB bad line stays one short row)
PATH_LIMIT = 4096  # Linux's PATH_MAX: a file name in a reason is never cut below it (a longer one names no file)
# The most a reason holds: its own words, a quoted excerpt and up to two file names in full. A reason names the
# offending file whole, however long the folder it lies in (a cluster job's scratch folder); only data is capped.
REASON_LIMIT = 2 * QUOTE_LIMIT + 2 * PATH_LIMIT


def quote(text: bytes | str, limit: int = QUOTE_LIMIT) -> str:
    """`repr` of file text for a reject reason, at most `limit` characters of it and about as many of its escapes
    (a NUL shows as 4), with an ellipsis when cut."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    keep = min(len(text), limit)
    while keep > 1 and len(repr(text[:keep])) > limit + 2:  # escapes make the repr longer than the text
        keep = keep * 3 // 4
    return repr(text[:keep]) + ("…" if len(text) > keep else "")


def escape_template(relative: str) -> str:
    """A literal path usable as a `str.format` template (detection images have no frame number)."""
    return relative.replace("{", "{{").replace("}", "}}")


def bad_templates(templates: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """True where a path template breaks the manifest's rule (`TEMPLATE_PATTERN`, `ESCAPE_PATTERN`): what a reader
    must reject, so that whatever builds also loads."""
    bad = pc.or_(pc.invert(pc.match_substring_regex(templates, TEMPLATE_PATTERN)),
                 pc.match_substring_regex(templates, ESCAPE_PATTERN))
    return pc.fill_null(bad, True).to_numpy(zero_copy_only=False)


def confined(sequences: list["VideoSequence"], rejects: list[Reject]) -> list["VideoSequence"]:
    """The sequences whose path template the manifest accepts; each other one is a reject naming its template (a
    folder name like `a\\..\\b` or one with a NUL, which no escaping makes a path under the root)."""
    if not sequences:
        return sequences
    bad = bad_templates(pa.array([s.path_template for s in sequences], pa.string()))
    for k in np.flatnonzero(bad).tolist():
        rejects.append(Reject(sequences[k].sequence, sequences[k].path_template, None,
                              "folder name makes an image path that could leave the source root (a '..' between "
                              "separators, '/' or '\\', or a drive letter): not read"))
    return [s for s, b in zip(sequences, bad.tolist(), strict=True) if not b]


def visible_from_box(boxes: np.ndarray) -> np.ndarray:
    """w > 0 and h > 0: the box-size part of every dataset's visibility rule (False for NaN sizes too: `minimum`
    passes a NaN on). One comparison of the smaller size, not two and an `and`: ~1,500 calls for WebUOT-1M."""
    return np.minimum(boxes[:, 2], boxes[:, 3]) > 0
