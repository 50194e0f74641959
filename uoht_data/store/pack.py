"""`pack_store`: every frame a manifest references, copied (or encoded once) into a few large shard files.

The frames are cut into shards of whole sequences, in manifest row order (`FRAMES_PER_SHARD` frames each, at least
one per worker); each shard is written by one task, in this process, on a pool of processes
(`uoht_data.manifest.process_pool`) or as a Ray task (`uoht_data.manifest.ray_engine`), straight into the hidden
pack folder beside `--out`, and returns only its small index columns. The index and store.json are written here,
last, and the folder is swapped in (`uoht_data.store.install`): a kill at any point leaves the old store or none.

What a task does with a frame:
- an image file whose longer side is within `max_side` (or any, without it) is copied byte for byte: a JPEG stays
  the JPEG the dataset shipped, and decodes to the same pixels;
- a larger one is decoded, resized by `max_side / longer side` (OpenCV INTER_AREA, as FFCV's `max_resolution`
  caps it) and encoded again: a JPEG at `quality`, a PNG as PNG (lossless); the scale is recorded per frame, and a
  reader multiplies the manifest's boxes by it;
- a frame of a video (`clip.mp4#12`, `uoht_data.video`) is decoded in order, once per clip, and encoded as a JPEG
  at `quality` (capped at `max_side` too).

With `restarts`, every JPEG frame is stored laid out for region decode (`uoht_data.jpeg_restart`): a JPEG file is
replaced by its lossless restart copy (`jpeg_relayout.with_restarts`: the same coefficients, so the same pixels in
every decoder, other bytes), unless it already has a restart marker every `RESTART_INTERVAL` MCUs or fewer (then it
is copied); a JPEG encoded here is written with restart markers by OpenCV's encoder (its `IMWRITE_JPEG_RST_INTERVAL`
at an interval that divides an MCU row; `with_restarts` of it where its layout is not the one region decode takes).
A file `with_restarts` refuses (CMYK, 12-bit, broken, over `MAX_IMAGE_PIXELS`) is copied as it is. The index's
`copied` column stays true only for frames whose bytes are the source file's.
"""

import json
import os
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from uoht_data import __version__
from uoht_data._arrow import to_numpy
from uoht_data._files import NotRegularFile, open_regular
from uoht_data.errors import ImageError, StoreError, UohtError
from uoht_data.images import IGNORE_ORIENTATION, checked_size
from uoht_data.jpeg_relayout import with_restarts
from uoht_data.jpeg_restart import restart_layout
from uoht_data.locking import folder_lock
from uoht_data.manifest import schema as manifest_schema
from uoht_data.manifest.check import file_digest, map_file
from uoht_data.manifest.install import OnStep, check_replaceable, install, make_parent, recover, temp_path, writing
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.names import is_utf8
from uoht_data.store import format as layout
from uoht_data.store.install import STORE, make_build_folder, remove_pack
from uoht_data.video import video_frame

# Frames per shard: ~1-2 GB of LaSOT's 1280x720 JPEGs; 3.5M LaSOT frames make ~220 files instead of 3.5M.
FRAMES_PER_SHARD = 16_384
ENGINES = ("process", "local", "ray")  # "local" as `uoht build-manifest` names it: this machine's processes
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SIGNATURE = b"\xff\xd8\xff"
# MCUs per restart interval with `restarts` (at most: the largest count that divides an MCU row), as
# `with_restarts` makes them: a region's intervals then cover it with at most 7 MCUs of waste on each side.
RESTART_INTERVAL = 8
_OPENCV_MCU = 16  # OpenCV's encoder writes colour frames 4:2:0 (IMWRITE_JPEG_SAMPLING_FACTOR's default): 16x16 MCUs
_PAD = bytes(layout.ALIGN)


@dataclass(frozen=True)
class PackReport:
    """What a pack produced: where, how many frames and shards, its size against the source files'."""

    out: Path
    frames: int
    shards: int
    bytes: int  # the store's files (shards, index, store.json)
    source_bytes: int  # the source files the frames came from (image files; each video file once)
    copied: int  # frames copied byte for byte
    encoded: int  # frames decoded and encoded again (--max-side, videos)
    seconds: float
    recovered: tuple[str, ...] = ()  # what was cleaned up after earlier, killed packs of `out`
    relaid: int = 0  # with `restarts`: JPEG files stored as their lossless restart copy (same pixels, other bytes)
    refused: int = 0  # with `restarts`: JPEG frames left without restart markers (`with_restarts` refused them)


@dataclass(frozen=True)
class _Sequence:
    """One sequence for a shard task: where its frames are and the size the manifest records (None: not read)."""

    row: int
    root: str
    template: str
    frame_base: int
    frames: int
    expected: tuple[int, int] | None


@dataclass(frozen=True)
class _Task:
    """One shard: its file, its sequences, the encoding options."""

    path: str
    sequences: tuple[_Sequence, ...]
    max_side: int | None
    quality: int
    restarts: bool


def pack_store(manifest_dir: str | Path, out: str | Path, workers: int = 1, engine: str = "process",
               max_side: int | None = None, quality: int = 90, address: str | None = None,
               use_exchange: bool = True, on_step: OnStep | None = None,
               on_frames: Callable[[int], None] | None = None, restarts: bool = False) -> PackReport:
    """Pack every frame of the manifest at `manifest_dir` into a store at `out`; see the module docstring.

    `out` is written aside and renamed into place (a second pack of `out` meanwhile is refused: `FolderBusy`); an
    existing `out` is replaced only when it is a uoht store or an empty folder, and `out` may not lie inside the
    manifest or a source root. `workers` processes write the shards (`engine` "process"), or Ray tasks on the cluster
    at `address` (`engine` "ray": every node must see the source roots and `out` at the same paths). `on_step` is
    called after `planned`, each `shard N`, `written`, then the swap's steps (the crash tests kill there);
    `on_frames` with the frame count of each shard written (a progress bar). A frame file that is missing, not an
    image, or of another size than the manifest records is an `ImageError` naming it, and nothing is installed.
    `restarts` stores every JPEG frame with restart markers (see the module docstring); store.json's options
    record it (the interval) with the counts of frames relaid and refused.
    """
    started = time.perf_counter()
    if engine not in ENGINES:
        raise StoreError(f"unknown pack engine {engine!r} (expected 'process' or 'ray')")
    if workers < 1:
        raise StoreError(f"--workers must be at least 1, got {workers}")
    if max_side is not None and max_side < 1:
        raise StoreError(f"--max-side must be at least 1 pixel, got {max_side}")
    if not 1 <= quality <= 100:
        raise StoreError(f"--quality must be 1..100, got {quality}")
    manifest = load_manifest(manifest_dir)
    given = Path(out)
    out = _output_folder(given, manifest)
    step = on_step or (lambda _: None)
    with ExitStack() as held:
        with writing(given, "lock the output folder", STORE):
            held.enter_context(folder_lock(out, "a pack"))
        with writing(given, "clean up beside the output", STORE):
            recovered = tuple(recover(out, STORE))
        check_replaceable(out, STORE)
        tmp = temp_path(out)
        try:
            with writing(given, "write the store", STORE):
                make_build_folder(tmp)
            tasks = _tasks(manifest, tmp, workers, max_side, quality, restarts)
            step("planned")
            results = []
            with _task_map(engine, workers, address) as mapped:
                for number, result in enumerate(mapped(_pack_shard, tasks)):
                    results.append(result)
                    step(f"shard {number}")
                    if on_frames:
                        on_frames(len(result["length"]))
            with writing(given, "write the store", STORE):
                info = _write_index_and_info(tmp, manifest, tasks, results, max_side, quality, restarts)
            step("written")
            with writing(given, "replace the store", STORE):
                install(tmp, out, use_exchange=use_exchange, on_step=step, kind=STORE)
        finally:
            if os.path.lexists(tmp):
                remove_pack(tmp)
    size = info["bytes"] + info["index"]["size"] + (out / layout.INFO_FILE).stat().st_size
    copied, relaid, refused = (int(sum(int(r[name].sum()) for r in results))
                               for name in ("copied", "relaid", "refused"))
    return PackReport(out=out, frames=info["frames"], shards=len(tasks), bytes=size,
                      source_bytes=info["source_bytes"], copied=copied, encoded=info["frames"] - copied - relaid,
                      seconds=time.perf_counter() - started, recovered=recovered, relaid=relaid, refused=refused)


def _output_folder(given: Path, manifest: Manifest) -> Path:
    """`given` as an absolute path, its parents made; refused inside the manifest or a source root (a pack there
    would be read as data by the next build, or be replaced by it)."""
    out = Path(os.path.abspath(given))
    if not out.name:
        raise StoreError("the output must name a folder, not the file system's root", given)
    real = Path(os.path.realpath(out))
    for what, root in (("the manifest", manifest.root), *(
            (f"the root of source {name!r}", root) for name, root in manifest.source_roots.items())):
        inside = Path(os.path.realpath(root))
        if real == inside or inside in real.parents:
            raise StoreError(f"the output lies inside {what} ({root}); write the store elsewhere", given)
    for folder in out.parents:
        if os.path.lexists(folder) and not folder.is_dir():
            raise StoreError(f"{folder} is a file where a folder is expected", given)
    make_parent(out, given, STORE)
    return out


def _tasks(manifest: Manifest, folder: Path, workers: int, max_side: int | None, quality: int,
           restarts: bool) -> list[_Task]:
    """The shards: runs of whole sequences in row order, about `FRAMES_PER_SHARD` frames each, at least `workers`
    of them (when there are as many sequences)."""
    counts = manifest.column("num_frames").astype(np.int64)
    total = int(counts.sum())
    shards = max(1, min(len(counts), max(-(-total // FRAMES_PER_SHARD), workers)))
    ends = np.cumsum(counts)
    # Row k goes to the shard its middle frame falls in: cuts near equal frame counts, between sequences.
    cut = np.minimum((2 * ends - counts) * shards // max(2 * total, 1), shards - 1)
    widths, heights = manifest.column("width"), manifest.column("height")
    sequences = [
        _Sequence(row=row, root=str(manifest.source_roots[manifest.column("source")[row]]),
                  template=manifest.column("path_template")[row], frame_base=int(manifest.column("frame_base")[row]),
                  frames=int(counts[row]),
                  expected=None if np.isnan(widths[row]) or np.isnan(heights[row]) else
                  (int(widths[row]), int(heights[row])))
        for row in range(len(counts))]
    tasks = []
    for number in range(shards):
        rows = np.flatnonzero(cut == number)
        if len(rows):
            tasks.append(_Task(str(folder / layout.shard_name(len(tasks))), tuple(sequences[r] for r in rows),
                               max_side, quality, restarts))
    return tasks


@contextmanager
def _task_map(engine: str, workers: int, address: str | None) -> Iterator[Callable]:
    """`map` over the shard tasks for `engine`: here, on a pool of `workers` processes, or as Ray tasks."""
    if engine == "ray":
        from uoht_data.manifest.ray_engine import ray_shard_map  # Ray is imported only for this engine

        with ray_shard_map(address) as (mapped, _):
            yield mapped
    elif workers <= 1:
        yield map
    else:
        from uoht_data.manifest.process_pool import process_shard_map

        with process_shard_map(workers) as mapped:
            yield mapped


def _pack_shard(task: _Task) -> dict[str, np.ndarray | int]:
    """Write one shard file; its index columns (offset, length, crc32, width, height, scale, copied, in frame
    order), which of its frames were relaid and refused restart markers (`relaid`, `refused`: counted, not indexed)
    and the bytes of the source files read (`source_bytes`)."""
    columns: dict[str, list] = {name: [] for name in ("offset", "length", "crc32", "width", "height", "scale",
                                                      "copied", "relaid", "refused")}
    source_bytes = 0
    with open(task.path, "wb") as shard:
        at = 0
        for sequence in task.sequences:
            for frame in _frames(sequence, task.max_side, task.quality, task.restarts):
                data = frame.data
                shard.write(data)
                padding = layout.aligned(at + len(data)) - at - len(data)
                shard.write(_PAD[:padding])
                values = (at, len(data), zlib.crc32(data), frame.width, frame.height, frame.scale,
                          frame.how == "copied", frame.how == "relaid", frame.refused)
                for name, value in zip(columns, values, strict=True):
                    columns[name].append(value)
                at += len(data) + padding
                source_bytes += frame.read
    types = {"offset": np.int64, "length": np.int32, "crc32": np.uint32, "width": np.int32, "height": np.int32,
             "scale": np.float32, "copied": bool, "relaid": bool, "refused": bool}
    return {**{name: np.array(values, dtype=types[name]) for name, values in columns.items()},
            "source_bytes": source_bytes}


class _Frame(NamedTuple):
    """A frame as stored: its bytes, stored size and scale, how they were made, the source bytes read for it."""

    data: bytes
    width: int
    height: int
    scale: float
    how: str  # "copied": the source file's bytes; "relaid": its lossless restart copy; "encoded": decoded, encoded
    refused: bool  # restart markers were asked for and this JPEG frame is stored without them
    read: int


def _frames(sequence: _Sequence, max_side: int | None, quality: int, restarts: bool) -> Iterator[_Frame]:
    """The stored form of each frame of `sequence`, in frame order."""
    root = Path(sequence.root)
    paths = [root / sequence.template.format(frame=sequence.frame_base + k) for k in range(sequence.frames)]
    video = video_frame(paths[0]) if paths else None
    if video is not None:
        yield from _video_frames(paths, video[0], video[1], sequence.expected, max_side, quality, restarts)
        return
    for path in paths:
        yield _image_frame(path, sequence.expected, max_side, quality, restarts)


def _image_frame(path: Path, expected: tuple[int, int] | None, max_side: int | None, quality: int,
                 restarts: bool) -> _Frame:
    data = _read_file(path)
    width, height = checked_size(np.frombuffer(data, np.uint8), path, expected)
    if max_side is None or max(width, height) <= max_side:
        if restarts and data.startswith(_JPEG_SIGNATURE):
            laid = _restart_copy(data)
            if laid is None:  # refused: the file as it is, which reads (or fails) as it would from disk
                return _Frame(data, width, height, 1.0, "copied", True, len(data))
            return _Frame(laid[0], width, height, 1.0, laid[1], False, len(data))
        return _Frame(data, width, height, 1.0, "copied", False, len(data))
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | IGNORE_ORIENTATION)
    if image is None:
        raise ImageError("image is truncated or corrupt: OpenCV cannot decode it", path)
    png = data.startswith(_PNG_SIGNATURE)
    encoded, stored, scale, refused = _encode(image, max_side, quality, ".png" if png else ".jpg", path, restarts)
    return _Frame(encoded, *stored, scale, "encoded", refused, len(data))


def _restart_copy(data: bytes) -> tuple[bytes, str] | None:
    """The JPEG file `data` laid out for region decode: (`data`, "copied") when it already is, with a restart marker
    every `RESTART_INTERVAL` MCUs or fewer; (its lossless restart copy, "relaid"); None when `with_restarts`
    refuses it."""
    view = np.frombuffer(data, np.uint8)
    found = restart_layout(view)
    if found is not None and found.interval <= RESTART_INTERVAL:
        return data, "copied"
    relaid = with_restarts(view, RESTART_INTERVAL)
    return None if relaid is None else (relaid, "relaid")


def _video_frames(paths: list[Path], video: Path, first: int, expected: tuple[int, int] | None,
                  max_side: int | None, quality: int, restarts: bool) -> Iterator[_Frame]:
    """A clip's frames decoded in order from frame `first`, each encoded as a JPEG at `quality`."""
    if not video.is_file():  # VideoCapture prints its own warnings for a missing file
        raise ImageError("video file missing (or not a regular file)", video)
    if not is_utf8(str(video)):  # OpenCV's VideoCapture takes UTF-8 text only (a lone surrogate crashes it)
        raise ImageError("OpenCV cannot open a video whose path is not UTF-8; rename the folder", video)
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    try:
        if not capture.isOpened() or (first and not capture.set(cv2.CAP_PROP_POS_FRAMES, first)):
            raise ImageError("cannot open the video", video)
        size = video.stat().st_size
        for k, path in enumerate(paths):
            ok, image = capture.read()
            if not ok:
                raise ImageError(f"cannot decode frame {first + k} of the video", path)
            if expected is not None and (image.shape[1], image.shape[0]) != expected:
                raise ImageError(f"video frame is {image.shape[1]}x{image.shape[0]} but the manifest says "
                                 f"{expected[0]}x{expected[1]}", path)
            encoded, stored, scale, refused = _encode(image, max_side, quality, ".jpg", path, restarts)
            yield _Frame(encoded, *stored, scale, "encoded", refused, size if k == 0 else 0)
    finally:
        capture.release()


def _encode(image: np.ndarray, max_side: int | None, quality: int, suffix: str, path: Path, restarts: bool
            ) -> tuple[bytes, tuple[int, int], float, bool]:
    """`image` capped at `max_side` on its longer side and encoded: (bytes, stored (width, height), scale, whether
    `restarts` asked for restart markers that the JPEG lacks)."""
    height, width = image.shape[:2]
    scale = 1.0
    if max_side is not None and max(width, height) > max_side:
        scale = max_side / max(width, height)
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    jpeg = suffix == ".jpg"
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if jpeg else []
    if jpeg and restarts:
        params += [cv2.IMWRITE_JPEG_RST_INTERVAL, _dividing_interval(-(-image.shape[1] // _OPENCV_MCU))]
    ok, encoded = cv2.imencode(suffix, image, params)
    if not ok:
        raise ImageError("OpenCV cannot encode the frame", path)
    data, refused = encoded.tobytes(), False
    if jpeg and restarts and restart_layout(encoded.reshape(-1)) is None:  # another MCU than OpenCV's default
        relaid = with_restarts(encoded, RESTART_INTERVAL)
        data, refused = (data, True) if relaid is None else (relaid, False)
    return data, (image.shape[1], image.shape[0]), scale, refused


def _dividing_interval(columns: int) -> int:
    """The largest number of MCUs <= `RESTART_INTERVAL` that divides an MCU row of `columns` MCUs."""
    return max(n for n in range(1, min(RESTART_INTERVAL, columns) + 1) if columns % n == 0)


def _read_file(path: Path) -> bytes:
    """The bytes of the regular file `path`; `ImageError` naming it when it is missing, not a regular file, empty."""
    try:
        with os.fdopen(open_regular(path), "rb") as file:
            data = file.read()
    except NotRegularFile as exc:
        raise ImageError(f"frame {exc.strerror}", path) from None
    except OSError as exc:
        raise ImageError(f"cannot read the frame: {exc.strerror}", path) from None
    if not data:
        raise ImageError("image file is empty (0 bytes)", path)
    return data


def _write_index_and_info(folder: Path, manifest: Manifest, tasks: list[_Task], results: list[dict],
                          max_side: int | None, quality: int, restarts: bool) -> dict:
    """index.parquet (frames in manifest row order, as the shards hold them) and store.json, last."""
    counts = manifest.column("num_frames").astype(np.int64)
    rows = np.repeat(np.arange(len(counts), dtype=np.int32), counts)
    frames = (np.arange(len(rows)) - np.repeat(np.cumsum(counts) - counts, counts)).astype(np.int32)
    shard = np.concatenate([np.full(len(r["length"]), n, np.int32) for n, r in enumerate(results)] or
                           [np.zeros(0, np.int32)])
    columns = {name: np.concatenate([r[name] for r in results]) if results else np.zeros(0)
               for name in ("offset", "length", "crc32", "width", "height", "scale", "copied")}
    if len(shard) != len(rows):
        raise UohtError(f"the shards hold {len(shard)} frames, the manifest {len(rows)}")  # a bug, never data
    table = pa.table({
        "source": _by_row(manifest.sequences.column("source"), rows),
        "sequence": _by_row(manifest.sequences.column("sequence"), rows),
        "row": rows, "frame": frames, "shard": shard, **columns,
    }).cast(layout.INDEX)
    index_path = folder / layout.INDEX_FILE
    with open(index_path, "wb") as file:  # a file, not a path: pyarrow takes paths as UTF-8 text only
        pq.write_table(table, file, compression="zstd", write_page_checksum=True)
    fd = os.open(index_path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        digest = file_digest(map_file(fd))
    finally:
        os.close(fd)
    info = {
        "format": layout.FORMAT_MARKER,
        "format_version": layout.FORMAT_VERSION,
        "uoht_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "manifest": {"path": str(manifest.root), "name": manifest.name, "rows": len(counts),
                     "checksum": manifest.info[manifest_schema.CHECKSUM_KEY]},
        "options": {"max_side": max_side, "quality": quality, "restarts": {
            "interval": RESTART_INTERVAL, **{name: int(sum(int(r[name].sum()) for r in results))
                                             for name in ("relaid", "refused")}} if restarts else None},
        "align": layout.ALIGN,
        "shards": {layout.shard_name(n): {"size": os.path.getsize(task.path), "frames": len(r["length"])}
                   for n, (task, r) in enumerate(zip(tasks, results, strict=True))},
        "index": digest,
        "frames": len(rows),
        "bytes": int(sum(os.path.getsize(task.path) for task in tasks)),
        "source_bytes": int(sum(r["source_bytes"] for r in results)),
    }
    info[layout.CHECKSUM_KEY] = layout.info_checksum(info)
    (folder / layout.INFO_FILE).write_text(json.dumps(info, indent=2, ensure_ascii=True) + "\n", encoding="ascii")
    return info


def _by_row(column: pa.ChunkedArray, rows: np.ndarray) -> pa.DictionaryArray:
    """A sequence column repeated per frame, dictionary-encoded (one string per sequence, not per frame)."""
    encoded = pc.dictionary_encode(column.combine_chunks())
    indices = to_numpy(encoded.indices).astype(np.int32)[rows]
    return pa.DictionaryArray.from_arrays(pa.array(indices, pa.int32()), encoded.dictionary)


__all__ = ["ENGINES", "FRAMES_PER_SHARD", "PackReport", "pack_store"]
