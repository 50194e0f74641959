"""`build_manifest`: read every source of a spec and write the Parquet manifest atomically."""

import json
import os
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from uoht_data import __version__
from uoht_data._arrow import to_numpy
from uoht_data.domain import assign_domains, read_overrides
from uoht_data.errors import CheckFailed, ManifestError, ShardFailed, SourceError, UohtError
from uoht_data.locking import folder_lock
from uoht_data.manifest import schema
from uoht_data.manifest.check import bad_templates, seal_info
from uoht_data.manifest.frames_write import FramesStream, write_frames
from uoht_data.manifest.install import (
    OnStep,
    check_replaceable,
    install,
    make_build_folder,
    make_parent,
    recover,
    remove_build,
    temp_path,
    writing,
)
from uoht_data.manifest.process_pool import process_shard_map
from uoht_data.names import printable
from uoht_data.sources import LAYOUTS, READERS, Plan, Reject, ScanOptions, ShardMap, SourceScan, submit
from uoht_data.sources._common import REASON_LIMIT, VideoShard
from uoht_data.spec import SourceSpec, Spec


@dataclass(frozen=True)
class SourceSummary:
    """Counts of one built source, for the CLI table and manifest.json."""

    name: str
    kind: str
    sequences: int
    frames: int
    visible: int
    rejects: int


@dataclass(frozen=True)
class BuildResult:
    """What a build produced: where, per-source counts, and every reject."""

    out: Path
    summaries: tuple[SourceSummary, ...]
    rejects: pa.Table
    recovered: tuple[str, ...] = ()  # what was cleaned up after earlier, killed builds of `out`


class StrictBuildError(CheckFailed):
    """`--strict` build with at least one reject: nothing was installed (what was written aside is removed)."""

    def __init__(self, rejects: pa.Table, spec_path: Path | None) -> None:
        self.rejects = rejects
        first = rejects.slice(0, 1).to_pylist()[0]
        where = first["path"] + ("" if first["line"] is None else f":{first['line']}")
        super().__init__(f"{rejects.num_rows} rejected row(s) in strict mode, first: {where}: {first['reason']}",
                         spec_path)


OnSource = Callable[[SourceSpec], ScanOptions]
SHARDS_PER_WORKER = 4  # shards per source and pool process: small enough to balance sources of unequal size
# Shards per source in this process: bounds the parse's memory (one shard's joined file bytes and parsed columns at a
# time, ~1/8 of TrackingNet's 14M rows) while each CSV pass stays long (a pass costs ~1 ms to start).
SHARDS_IN_PROCESS = 8


def build_manifest(spec: Spec, out: str | Path, strict: bool = False, workers: int = 1,
                   on_source: OnSource | None = None, use_exchange: bool = True,
                   on_step: OnStep | None = None, engine: str = "local", address: str | None = None) -> BuildResult:
    """Scan all sources and write `out` (sequences, frames, rejects, manifest.json).

    The output is written to a hidden folder beside `out` and renamed into place, so a failed or killed build
    leaves an earlier manifest at `out` untouched; a second build of the same `out` while this one runs is refused
    (`uoht_data.locking.FolderBusy`). Errors about the output name `out` as given, never the hidden folder. With
    `strict`, any reject raises `StrictBuildError` and
    nothing is installed. A source that cannot be read at all raises `SourceError`. An existing `out` is replaced
    only when it is a uoht manifest or an empty folder (else `ManifestError`); leftovers of killed builds of `out`
    are recovered first (`uoht_data.manifest.install`). `use_exchange` = False forces the two-rename swap used
    where renameat2 is missing; `on_step` is called after each step: `planned <source>`, `scanned <source>` (its
    shards read and assembled), `frames <source>` (checked, its frames written or handed to the writer thread; the
    benchmarks time the stages by these), `written`, then the final swap's (`rechecked` when `out` exists, then
    `exchanged` or `moved-aside`, ...: the crash tests kill there).

    Every reader plans its source here (lists its sequences, cuts them into shards) and the engine reads the
    shards: with `workers` 1 in this process, `SHARDS_IN_PROCESS` per source, one after the other; with more, on a
    pool of `workers` processes created for this build, `SHARDS_PER_WORKER` shards per source and process (at least
    `SHARDS_IN_PROCESS`), all sources' shards submitted before any is awaited; with `engine` "ray" as Ray tasks
    (`uoht_data.manifest.ray_engine`, cluster at `address`). The shards' results are assembled here in shard order,
    so the tables are the same row for row whichever engine ran them. `workers` is also the thread count of the
    image checks inside a shard and of the Parquet writes.
    """
    given = Path(out)
    out = _output_folder(given)
    with ExitStack() as held:
        with writing(given, "lock the output folder"):
            held.enter_context(folder_lock(out, "a build"))
        with writing(given, "clean up beside the output"):
            recovered = tuple(recover(out))
        check_replaceable(out)
        step = on_step or (lambda _: None)
        tmp = temp_path(out)
        try:
            with writing(given):
                make_build_folder(tmp)
            # Writer threads: pyarrow writes without the GIL, beside the next source's assembly (workers > 1) and,
            # for the last source's frames, beside the sequences' and rejects' write (any workers: nothing is read
            # after it, so the thread holds no more in memory than this one would).
            with ThreadPoolExecutor(max(1, workers)) as writer:
                scans, writes = _scan_and_write_frames(spec, tmp, workers, on_source, engine, address, step, writer,
                                                       given)
                rejects = _rejects_table(scans)
                if strict and rejects.num_rows:
                    raise StrictBuildError(rejects, spec.path)
                summaries = tuple(_summary(source, scan) for source, scan in scans)
                with writing(given):
                    _write_tables(tmp, scans, rejects)
                    for write in writes:
                        write.result()
                    _write_info(tmp, spec, summaries)
            step("written")
            with writing(given, "replace the manifest"):
                install(tmp, out, use_exchange=use_exchange, on_step=step)
        finally:
            if os.path.lexists(tmp):
                remove_build(tmp)
    return BuildResult(out=out, summaries=summaries, rejects=rejects, recovered=recovered)


def _output_folder(given: Path) -> Path:
    """`given` as an absolute path, its parent folders made; a file in the way is a `ManifestError` naming it."""
    out = Path(os.path.abspath(given))
    if not out.name:
        raise ManifestError("the output must name a folder, not the file system's root", given)
    for depth, folder in enumerate(out.parents):
        if os.path.lexists(folder) and not folder.is_dir():
            shown = given.parents[depth] if depth < len(given.parents) - (not given.is_absolute()) else folder
            raise ManifestError(f"{shown} is a file where a folder is expected", given)
    make_parent(out, given)
    return out


def _scan_and_write_frames(spec: Spec, folder: Path, workers: int, on_source: OnSource | None, engine: str,
                           address: str | None, step: OnStep, writer: ThreadPoolExecutor, given: Path
                           ) -> tuple[list[tuple[SourceSpec, SourceScan]], list[Future]]:
    """Scan every source, writing each one's frames into `folder`: a video source's shard by shard as they come back
    (`FramesStream`, on `writer`), any other's once checked (on `writer` with `workers` > 1 and for the last source,
    else here); returns the scans in spec order without their frames, which are freed once written (the build never
    holds all sources' frames), and the pending writes."""
    scans: dict[int, tuple[SourceSpec, SourceScan]] = {}
    writes: list[Future] = []
    with _shard_map(engine, workers, address) as (shard_map, shards):
        for index, raw, stream in _scan_sources(spec, workers, on_source, shard_map, shards, step, folder, writer):
            source = spec.sources[index]
            scan = _finish_source(source, raw)
            del raw
            if not scan.sequences.num_rows and not source.allow_empty:
                raise SourceError(f"source {source.name!r} ({source.kind}) yields no sequence ({len(scan.rejects)} "
                                  f"reject(s)); expected {LAYOUTS[source.kind]}. Is the root right? Set "
                                  "allow_empty = true in the spec to build it anyway", source.root)
            streamed = stream.finish(scan.frames.num_rows)
            if streamed is not None:
                writes.append(streamed)
            elif workers > 1 or index == len(spec.sources) - 1:
                writes.append(writer.submit(write_frames, folder, source.name, scan.frames))
            else:
                with writing(given):
                    write_frames(folder, source.name, scan.frames)
            step(f"frames {source.name}")
            scans[index] = (source, SourceScan(scan.sequences, scan.frames.slice(0, 0), scan.rejects))
            del scan
    return [scans[index] for index in range(len(spec.sources))], writes


def _scan_sources(spec: Spec, workers: int, on_source: OnSource | None, shard_map: ShardMap, shards: int,
                  step: OnStep, folder: Path, writer: ThreadPoolExecutor
                  ) -> Iterator[tuple[int, SourceScan, FramesStream]]:
    """(index in the spec, scan, its frames stream) of every source: each is planned and its shards handed to
    `shard_map` in spec order; a source without shards (an unverified COCO-format set, read whole by its plan) is
    assembled at once, beside the shards of the sources before it, and the others are assembled in spec order as
    their shards come back, each video shard's frames handed to the source's stream as it does."""
    pending: deque[tuple[int, Plan, Iterator[object]]] = deque()  # popped: results not held once assembled
    for index, source in enumerate(spec.sources):
        options = replace(on_source(source) if on_source else ScanOptions(workers=workers), map=shard_map,
                          shards=shards)
        plan = READERS[source.kind](source, options)
        step(f"planned {source.name}")
        if plan.shards:
            pending.append((index, plan, submit(plan, options)))
        else:
            stream = FramesStream(folder, source.name, writer)
            yield index, _assembled(plan, iter(()), source, step, stream), stream
    while pending:
        index, plan, results = pending.popleft()
        stream = FramesStream(folder, spec.sources[index].name, writer)
        yield index, _assembled(plan, results, spec.sources[index], step, stream), stream


def _assembled(plan: Plan, results: Iterator[object], source: SourceSpec, step: OnStep, stream: FramesStream
               ) -> SourceScan:
    """The source's scan from its shards' results (waiting for them), reported as `scanned <source>`; the frames of
    each video shard go to `stream` as it comes back."""
    parts = []
    try:
        for result in results:
            if isinstance(result, VideoShard):
                stream.add(result.scan)
            parts.append(result)
        scan = plan.assemble(parts)
    except ShardFailed as exc:
        raise SourceError(f"source {source.name!r} ({source.kind}): {exc.message}", source.root) from None
    step(f"scanned {source.name}")
    return scan


@contextmanager
def _shard_map(engine: str, workers: int, address: str | None) -> Iterator[tuple[ShardMap, int]]:
    """(how shards are read, how many shards a source is cut into) for `engine`, open for one build."""
    if engine == "ray":
        from uoht_data.manifest.ray_engine import ray_shard_map  # Ray is imported only for this engine

        with ray_shard_map(address) as mapped:
            yield mapped
    elif engine != "local":
        raise UohtError(f"unknown build engine {engine!r} (expected 'local' or 'ray')")
    elif workers <= 1:
        yield map, SHARDS_IN_PROCESS
    else:
        with process_shard_map(workers) as mapped:
            yield mapped, max(SHARDS_IN_PROCESS, workers * SHARDS_PER_WORKER)


def _finish_source(source: SourceSpec, scan: SourceScan) -> SourceScan:
    """Add source, domain and frame offsets; drop duplicate ids and image paths that `load_manifest` would refuse
    (`bad_templates`: one rule at build and at load, so that what builds, loads)."""
    seqs = scan.sequences
    rejects = list(scan.rejects)
    names = seqs.column("sequence")
    escapes = bad_templates(seqs.column("path_template"))
    duplicate = _later_duplicates(names)
    drop = pc.or_(escapes, pa.array(duplicate)).to_numpy(zero_copy_only=False)
    if drop.any():
        for i in np.flatnonzero(drop):
            reason = "duplicate sequence id" if duplicate[i] else (
                "image path escapes the source root or is not a frame path (a name with unescaped braces)")
            rejects.append(Reject(names[int(i)].as_py(), seqs.column("path_template")[int(i)].as_py(), None, reason))
        keep_rows = ~np.repeat(drop, seqs.column("num_frames").to_numpy())
        seqs = seqs.filter(pa.array(~drop))
        frames = scan.frames.filter(pa.array(keep_rows))
    else:
        frames = scan.frames
    overrides = read_overrides(source.domain_overrides) if source.domain_overrides else {}
    domains = assign_domains(source.kind, source.domain, seqs.column("class_name").combine_chunks(),
                             seqs.column("sequence").combine_chunks(), source.underwater_classes, overrides)
    counts = seqs.column("num_frames").to_numpy().astype(np.int64)
    seqs = seqs.append_column("source", pa.repeat(pa.scalar(source.name, pa.string()), seqs.num_rows))
    seqs = seqs.append_column("domain", domains)
    seqs = seqs.append_column("frame_start", pa.array(np.cumsum(counts) - counts, pa.int64()))
    return SourceScan(sequences=schema.conform(seqs, schema.SEQUENCES),
                      frames=schema.conform(frames, schema.FRAMES), rejects=rejects)


def _later_duplicates(names: pa.ChunkedArray) -> np.ndarray:
    """True for every occurrence of a sequence id after its first.

    On dictionary codes, which Arrow assigns in order of first appearance: an id is new exactly where its code
    exceeds every earlier one (no Python string per row: 860k COCO ids).
    """
    codes = to_numpy(pc.dictionary_encode(names.combine_chunks()).indices)
    if not len(codes):
        return np.zeros(0, dtype=bool)
    seen = np.maximum.accumulate(codes)
    return np.concatenate([[False], codes[1:] <= seen[:-1]])


def _rejects_table(scans: list[tuple[SourceSpec, SourceScan]]) -> pa.Table:
    """All rejects as one table; text is made valid UTF-8 and reasons are capped (a last guard for the readers)."""
    rows = [(source.name, r) for source, scan in scans for r in scan.rejects]
    return pa.table({
        "source": pa.array([s for s, _ in rows], pa.string()),
        "sequence": pa.array([None if r.sequence is None else printable(r.sequence) for _, r in rows], pa.string()),
        "path": pa.array([printable(r.path) for _, r in rows], pa.string()),
        "line": pa.array([r.line for _, r in rows], pa.int32()),
        "reason": pa.array([_cap(printable(r.reason)) for _, r in rows], pa.string()),
    }, schema=schema.REJECTS)


def _cap(reason: str) -> str:
    return reason if len(reason) <= REASON_LIMIT else reason[:REASON_LIMIT] + "…"


def _summary(source: SourceSpec, scan: SourceScan) -> SourceSummary:
    seqs = scan.sequences
    return SourceSummary(name=source.name, kind=source.kind, sequences=seqs.num_rows,
                         frames=int(pc.sum(seqs.column("num_frames")).as_py() or 0),
                         visible=int(pc.sum(seqs.column("num_visible")).as_py() or 0), rejects=len(scan.rejects))


def _write_tables(folder: Path, scans: list[tuple[SourceSpec, SourceScan]], rejects: pa.Table) -> None:
    """The sequences and rejects tables (the frames are written as each source is scanned)."""
    sequences = pa.concat_tables([scan.sequences for _, scan in scans])
    pq.write_table(sequences, folder / schema.SEQUENCES_FILE, compression="zstd", write_page_checksum=True)
    pq.write_table(rejects, folder / schema.REJECTS_FILE, compression="zstd", write_page_checksum=True)


def _write_info(folder: Path, spec: Spec, summaries: tuple[SourceSummary, ...]) -> None:
    """manifest.json, last: sealed with every table file's SHA-256 and its own checksum (`seal_info`)."""
    info = {
        "format": schema.FORMAT_MARKER,
        "format_version": schema.FORMAT_VERSION,
        "uoht_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "spec": spec.to_json(),
        "sources": {s.name: {"kind": s.kind, "root": str(s.root), "weight": s.weight, "pairing": s.pairing,
                             **{k: v for k, v in summary.__dict__.items() if k not in ("name", "kind")}}
                    for s, summary in zip(spec.sources, summaries, strict=True)},
    }
    sealed = seal_info(info, folder)
    (folder / schema.INFO_FILE).write_text(json.dumps(sealed, indent=2) + "\n", encoding="utf-8")

