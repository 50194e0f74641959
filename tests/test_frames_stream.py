"""A video source's frames partition written shard by shard (`FramesStream`) holds the rows the whole write of the
assembled source gives: sequences dropped by the build's rule (a later duplicate id, a path template that leaves the
root) in any shard, shards that kept nothing, and a flag column that only some shards have (the stream steps aside
and the partition is written whole). Then end to end: a LaSOT source read in 8 shards builds the same tables
streamed and written whole."""

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import one_source_spec
from hypothesis import given, settings
from hypothesis import strategies as st

import uoht_data.manifest.frames_write as frames_write
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest import schema
from uoht_data.manifest.build import _finish_source, build_manifest
from uoht_data.manifest.frames_write import FramesStream
from uoht_data.manifest.load import load_manifest
from uoht_data.sources._common import VideoSequence, concat_video_scans, video_scan
from uoht_data.spec import load_spec


def _sequence(name: str, length: int, template: str, occluded: bool) -> VideoSequence:
    boxes = np.arange(length * 4, dtype=np.float32).reshape(length, 4) + len(name)
    flags = {"occluded": np.arange(length) % 2 == 0} if occluded else {}
    return VideoSequence(sequence=name, class_name="fish", split="train", path_template=template, frame_base=1,
                         boxes=boxes, visible=boxes[:, 2] > 3, flags=flags)


def _streamed(folder: Path, parts: list, rows: int) -> Path | None:
    """The partition the stream writes from `parts` (None when it steps aside, leaving nothing behind)."""
    with ThreadPoolExecutor(2) as writer:
        stream = FramesStream(folder, "s", writer)
        for part in parts:
            stream.add(part)
        done = stream.finish(rows)
        if done is None:
            return None
        done.result()
    return folder / schema.frames_file("s")


def _source(tmp_path: Path):  # noqa: ANN202 - a SourceSpec
    return load_spec(one_source_spec(tmp_path, "lasot", tmp_path)).sources[0]


sequences = st.lists(st.tuples(st.sampled_from(["a", "b", "c", "d", "e"]), st.integers(1, 6),
                               st.sampled_from(["ok/{frame}.jpg", "../up/{frame}.jpg", "x/{frame:08d}.jpg"])),
                     max_size=12)


@settings(max_examples=60, deadline=None)
@given(sequences, st.lists(st.integers(0, 12), max_size=4), st.booleans())
def test_the_streamed_partition_is_the_whole_write(tmp_path_factory: pytest.TempPathFactory, rows: list,
                                                  cuts: list[int], occluded: bool) -> None:
    folder = tmp_path_factory.mktemp("stream")
    made = [_sequence(name, length, template, occluded) for name, length, template in rows]
    bounds = [0, *sorted(min(c, len(made)) for c in cuts), len(made)]
    parts = [video_scan(made[a:b], []) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    whole = _finish_source(_source(folder), concat_video_scans(parts, []))
    path = _streamed(folder, parts, whole.frames.num_rows)
    if path is None:  # nothing kept: the partition is written whole (an empty table with the schema)
        assert whole.frames.num_rows == 0 and not (folder / schema.frames_file("s")).parent.exists()
        return
    written = pq.read_table(path)
    assert written.schema.equals(schema.FRAMES)
    assert written.to_pydict() == whole.frames.to_pydict()
    meta = pq.ParquetFile(path).metadata  # a row group per shard that kept frames
    assert 1 <= meta.num_row_groups <= len(parts) and all(meta.row_group(k).num_rows
                                                           for k in range(meta.num_row_groups))


def test_a_flag_column_only_some_shards_have_sends_the_partition_to_the_whole_write(tmp_path: Path) -> None:
    parts = [video_scan([_sequence("a", 3, "a/{frame}.jpg", True)], []),
             video_scan([_sequence("b", 2, "b/{frame}.jpg", False)], [])]
    whole = _finish_source(_source(tmp_path), concat_video_scans(parts, []))
    assert whole.frames.column("occluded").to_pylist() == [True, False, True, False, False]  # zeros for b
    assert _streamed(tmp_path, parts, whole.frames.num_rows) is None
    assert not (tmp_path / schema.frames_file("s")).parent.exists()  # what the stream wrote is gone


def test_rows_that_do_not_add_up_send_the_partition_to_the_whole_write(tmp_path: Path) -> None:
    parts = [video_scan([_sequence("a", 3, "a/{frame}.jpg", False)], [])]
    assert _streamed(tmp_path, parts, 4) is None and not (tmp_path / schema.frames_file("s")).parent.exists()


def _lasot(root: Path, count: int) -> None:
    for k in range(count):
        boxes = np.array([[k, 2, 10 + k, 8]] * (3 + k % 4), dtype=float)
        boxes[1] = 0  # an absent frame
        write_lasot_sequence(root, f"fish-{k + 1}", boxes)


def test_a_source_in_8_shards_builds_the_same_manifest_streamed_and_written_whole(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _lasot(tmp_path / "LaSOT", 20)
    spec = load_spec(one_source_spec(tmp_path, "lasot", tmp_path / "LaSOT", verify_images=False))
    build_manifest(spec, tmp_path / "streamed")
    parts = pq.ParquetFile(tmp_path / "streamed" / schema.frames_file(spec.sources[0].name))
    assert parts.metadata.num_row_groups == 8  # one per shard: written as each came back
    monkeypatch.setattr(frames_write.FramesStream, "finish", lambda self, rows: self.abandon())
    build_manifest(spec, tmp_path / "whole")
    streamed, whole = load_manifest(tmp_path / "streamed"), load_manifest(tmp_path / "whole")
    assert streamed.frames.to_pydict() == whole.frames.to_pydict()
    assert streamed.sequences.drop_columns([]).equals(whole.sequences)
    assert np.array_equal(streamed.boxes(5), whole.boxes(5))


def test_a_full_disk_during_a_streamed_write_is_one_error_line_and_keeps_the_earlier_manifest(tmp_path: Path) -> None:
    """The shards' row groups are written on a thread: a write that fails there (EFBIG under RLIMIT_FSIZE, as on a
    full disk) ends the build with one line naming the output, nothing half-written beside it."""
    root = tmp_path / "LaSOT"
    rng = np.random.default_rng(0)
    for k in range(16):
        write_lasot_sequence(root, f"fish-{k + 1}", rng.uniform(1, 500, (400, 4)).round(2))
    spec = one_source_spec(tmp_path, "lasot", root, verify_images=False)
    build_manifest(load_spec(spec), tmp_path / "m")
    before = {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()}
    beside = sorted(p.name for p in tmp_path.iterdir())  # with the build's lock file
    assert (tmp_path / "m" / schema.frames_file("lasot")).stat().st_size > 40_000
    code = ("import resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
            "from uoht_cli.entry import main\n"
            "sys.argv = ['uoht', 'build-manifest', sys.argv[1], '--out', sys.argv[2]]\n"
            "main()\n")
    done = subprocess.run([sys.executable, "-c", code, str(spec), str(tmp_path / "m")], capture_output=True,
                          text=True, env={**os.environ, "COLUMNS": "40"}, timeout=300)
    assert done.returncode == 2, done.stderr
    [line] = done.stderr.strip().splitlines()  # pyarrow's words after ours: "... Detail: [errno 27] File too large"
    assert line.startswith(f"error: {tmp_path / 'm'}: cannot write the manifest: ") and "File too large" in line
    assert {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == beside
