"""`build_manifest`: read every source of a spec and write the Parquet manifest atomically."""

import json
import os
import shutil
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from uoht_data import __version__
from uoht_data.domain import assign_domains, read_overrides
from uoht_data.errors import CheckFailed, ManifestError
from uoht_data.manifest import schema
from uoht_data.sources import READERS, Reject, ScanOptions, SourceScan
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
                   on_source: OnSource | None = None) -> BuildResult:
    """Scan all sources and write `out` (sequences, frames, rejects, manifest.json).

    The output is written to a hidden folder beside `out` and renamed into place, so a failed or killed build
    leaves an earlier manifest at `out` untouched. With `strict`, any reject raises `StrictBuildError` and
    nothing is written. A source that cannot be read at all raises `SourceError`.
    """
    out = Path(out).resolve()
    _check_target(out)
    scans: list[tuple[SourceSpec, SourceScan]] = []
    for source in spec.sources:
        options = on_source(source) if on_source else ScanOptions(workers=workers)
        scans.append((source, _finish_source(source, READERS[source.kind](source, options))))
    rejects = _rejects_table(scans)
    if strict and rejects.num_rows:
        raise StrictBuildError(rejects, spec.path)
    summaries = tuple(_summary(source, scan) for source, scan in scans)
    _remove_stale(out)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        tmp.mkdir(parents=True)
        _write(tmp, spec, scans, rejects, summaries)
        _replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return BuildResult(out=out, summaries=summaries, rejects=rejects)


def _remove_stale(out: Path) -> None:
    """Delete the temporary folders of earlier builds of `out` that were killed (their process is gone)."""
    if not out.parent.is_dir():
        return
    for folder in out.parent.glob(f".{out.name}.tmp-*-*"):
        pid = folder.name.rsplit("-", 2)[-2]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _check_target(out: Path) -> None:
    """Refuse to replace a non-empty folder that is not a manifest: it may hold a user's data."""
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / schema.INFO_FILE).exists())):
        raise ManifestError("output exists and is not a uoht manifest; refusing to replace it", out)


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
    rows = [(source.name, r) for source, scan in scans for r in scan.rejects]
    return pa.table({
        "source": pa.array([s for s, _ in rows], pa.string()),
        "sequence": pa.array([r.sequence for _, r in rows], pa.string()),
        "path": pa.array([r.path for _, r in rows], pa.string()),
        "line": pa.array([r.line for _, r in rows], pa.int32()),
        "reason": pa.array([r.reason for _, r in rows], pa.string()),
    }, schema=schema.REJECTS)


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
        "format_version": schema.FORMAT_VERSION,
        "uoht_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "spec": spec.to_json(),
        "sources": {s.name: {"kind": s.kind, "root": str(s.root), "weight": s.weight, "pairing": s.pairing,
                             **{k: v for k, v in summary.__dict__.items() if k not in ("name", "kind")}}
                    for s, summary in zip(spec.sources, summaries, strict=True)},
    }
    (folder / schema.INFO_FILE).write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")


def _replace(tmp: Path, out: Path) -> None:
    """Move the finished build into place; the previous manifest is removed only after the new one is there."""
    if not out.exists():
        os.replace(tmp, out)
        return
    old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
    os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old)
