"""`build_manifest`: read every source of a spec and write the Parquet manifest atomically."""

import json
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from uoht_data import __version__
from uoht_data.domain import assign_domains, read_overrides
from uoht_data.errors import CheckFailed, SourceError, UohtError
from uoht_data.manifest import schema
from uoht_data.manifest.install import OnStep, check_replaceable, install, recover, temp_path
from uoht_data.names import printable
from uoht_data.sources import LAYOUTS, READERS, Reject, ScanOptions, SourceScan
from uoht_data.sources._common import QUOTE_LIMIT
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
    """`--strict` build with at least one reject: nothing was written."""

    def __init__(self, rejects: pa.Table, spec_path: Path | None) -> None:
        self.rejects = rejects
        first = rejects.slice(0, 1).to_pylist()[0]
        where = first["path"] + ("" if first["line"] is None else f":{first['line']}")
        super().__init__(f"{rejects.num_rows} rejected row(s) in strict mode, first: {where}: {first['reason']}",
                         spec_path)


OnSource = Callable[[SourceSpec], ScanOptions]


def build_manifest(spec: Spec, out: str | Path, strict: bool = False, workers: int = 1,
                   on_source: OnSource | None = None, use_exchange: bool = True,
                   on_step: OnStep | None = None, engine: str = "local", address: str | None = None) -> BuildResult:
    """Scan all sources and write `out` (sequences, frames, rejects, manifest.json).

    The output is written to a hidden folder beside `out` and renamed into place, so a failed or killed build
    leaves an earlier manifest at `out` untouched. With `strict`, any reject raises `StrictBuildError` and
    nothing is written. A source that cannot be read at all raises `SourceError`. An existing `out` is replaced
    only when it is a uoht manifest or an empty folder (else `ManifestError`); leftovers of killed builds of `out`
    are recovered first (`uoht_data.manifest.install`). `use_exchange` = False forces the two-rename swap used
    where renameat2 is missing; `on_step` is called after each step of the final swap (the crash tests kill there).
    `engine` "ray" reads the sources as Ray tasks (`uoht_data.manifest.ray_engine`, cluster at `address`; `on_source`
    is not called, progress stays on the nodes); everything after the scan runs here, as with "local".
    """
    out = Path(out).absolute()
    recovered = tuple(recover(out))
    check_replaceable(out)
    scans: list[tuple[SourceSpec, SourceScan]] = []
    for source, raw in zip(spec.sources, _scan_sources(spec, workers, on_source, engine, address), strict=True):
        scan = _finish_source(source, raw)
        if not scan.sequences.num_rows and not source.allow_empty:
            raise SourceError(f"source {source.name!r} ({source.kind}) yields no sequence ({len(scan.rejects)} "
                              f"reject(s)); expected {LAYOUTS[source.kind]}. Is the root right? Set "
                              "allow_empty = true in the spec to build it anyway", source.root)
        scans.append((source, scan))
    rejects = _rejects_table(scans)
    if strict and rejects.num_rows:
        raise StrictBuildError(rejects, spec.path)
    summaries = tuple(_summary(source, scan) for source, scan in scans)
    tmp = temp_path(out)
    try:
        tmp.mkdir(parents=True)
        _write(tmp, spec, scans, rejects, summaries)
        step = on_step or (lambda _: None)
        step("written")
        install(tmp, out, use_exchange=use_exchange, on_step=step)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return BuildResult(out=out, summaries=summaries, rejects=rejects, recovered=recovered)


def _scan_sources(spec: Spec, workers: int, on_source: OnSource | None, engine: str, address: str | None
                  ) -> Iterator[SourceScan]:
    """Each source's reader output, in spec order: one after the other here, or as Ray tasks."""
    if engine == "ray":
        from uoht_data.manifest.ray_engine import scan_sources  # Ray is imported only for this engine

        yield from scan_sources(spec.sources, workers, address)
    elif engine == "local":
        for source in spec.sources:
            yield READERS[source.kind](source, on_source(source) if on_source else ScanOptions(workers=workers))
    else:
        raise UohtError(f"unknown build engine {engine!r} (expected 'local' or 'ray')")


def _finish_source(source: SourceSpec, scan: SourceScan) -> SourceScan:
    """Add source, domain and frame offsets; drop duplicate ids and paths that escape the root."""
    seqs = scan.sequences
    rejects = list(scan.rejects)
    names = seqs.column("sequence")
    escapes = pc.or_(pc.starts_with(seqs.column("path_template"), "/"),
                     pc.match_substring_regex(seqs.column("path_template"), r"(^|/)\.\.(/|$)"))
    duplicate = _later_duplicates(names)
    drop = pc.or_(escapes, pa.array(duplicate)).to_numpy(zero_copy_only=False)
    if drop.any():
        for i in np.flatnonzero(drop):
            reason = "duplicate sequence id" if duplicate[i] else "image path escapes the source root"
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
    seqs = seqs.append_column("source", pa.array([source.name] * seqs.num_rows, pa.string()))
    seqs = seqs.append_column("domain", domains)
    seqs = seqs.append_column("frame_start", pa.array(np.cumsum(counts) - counts, pa.int64()))
    return SourceScan(sequences=schema.conform(seqs, schema.SEQUENCES),
                      frames=schema.conform(frames, schema.FRAMES), rejects=rejects)


def _later_duplicates(names: pa.ChunkedArray) -> np.ndarray:
    """True for every occurrence of a sequence id after its first."""
    values = names.to_numpy(zero_copy_only=False)
    _, first = np.unique(values, return_index=True)
    duplicate = np.ones(len(values), dtype=bool)
    duplicate[first] = False
    return duplicate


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
    limit = 2 * QUOTE_LIMIT  # a reason quotes at most a capped excerpt, plus its own words
    return reason if len(reason) <= limit else reason[:limit] + "…"


def _summary(source: SourceSpec, scan: SourceScan) -> SourceSummary:
    seqs = scan.sequences
    return SourceSummary(name=source.name, kind=source.kind, sequences=seqs.num_rows,
                         frames=int(pc.sum(seqs.column("num_frames")).as_py() or 0),
                         visible=int(pc.sum(seqs.column("num_visible")).as_py() or 0), rejects=len(scan.rejects))


def _write(folder: Path, spec: Spec, scans: list[tuple[SourceSpec, SourceScan]], rejects: pa.Table,
           summaries: tuple[SourceSummary, ...]) -> None:
    sequences = pa.concat_tables([scan.sequences for _, scan in scans])
    pq.write_table(sequences, folder / schema.SEQUENCES_FILE, compression="zstd")
    for source, scan in scans:
        path = folder / schema.frames_file(source.name)
        path.parent.mkdir(parents=True)
        # Dictionary encoding only for the repeated sequence names. Float boxes: BYTE_STREAM_SPLIT + zstd, ~30 % faster
        # to write and ~10 % smaller than plain + zstd (measured on the 3.5M LaSOT rows).
        pq.write_table(scan.frames, path, compression="zstd", use_dictionary=["sequence"],
                       column_encoding={c: "BYTE_STREAM_SPLIT" for c in ("x", "y", "w", "h")},
                       write_statistics=["sequence", "frame"])
    pq.write_table(rejects, folder / schema.REJECTS_FILE, compression="zstd")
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
    (folder / schema.INFO_FILE).write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")

