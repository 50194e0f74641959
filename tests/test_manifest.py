"""Manifest build and load: schema, atomic replacement, safety of the output folder, zero-copy slices."""

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import parquet_tables, six_sources, write_spec

from uoht_data.errors import ManifestError, SourceError
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest import schema
from uoht_data.manifest.build import StrictBuildError, build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.spec import load_spec


def _two_sources(tmp_path: Path) -> Path:
    for name, count in (("a", 3), ("b", 2)):
        for k in range(count):
            boxes = np.array([[k, k + 1, 10 + k, 20 + name.count("b")]] * (5 + k), dtype=float)
            write_lasot_sequence(tmp_path / name, f"bird-{k + 1}", boxes)
    body = "".join(f'[[sources]]\nkind = "lasot"\nname = "{n}"\nroot = "{tmp_path / n}"\nsplit = "all"\n'
                   f"verify_images = false\nweight = {w}\n" for n, w in (("a", 1), ("b", 3)))
    return write_spec(tmp_path / "spec.toml", body)


def test_layout_schema_and_slices(tmp_path: Path) -> None:
    result = build_manifest(load_spec(_two_sources(tmp_path)), tmp_path / "m")
    out = tmp_path / "m"
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.parquet")) == [
        "frames/source=a/part-0.parquet", "frames/source=b/part-0.parquet", "rejects.parquet", "sequences.parquet"]
    info = json.loads((out / "manifest.json").read_text())
    assert info["sources"]["b"]["weight"] == 3.0 and info["sources"]["a"]["sequences"] == 3
    assert info["spec"]["name"] == "test" and "uoht_version" in info and "created" in info
    meta = pq.ParquetFile(out / "frames/source=a/part-0.parquet").metadata
    columns = {meta.schema.column(i).name: meta.row_group(0).column(i) for i in range(meta.num_columns)}
    assert columns["x"].compression == "ZSTD"
    assert not any("DICT" in e for e in columns["x"].encodings)  # no dictionary on float columns
    m = load_manifest(out)
    assert m.weights == {"a": 1.0, "b": 3.0} and len(m) == 5
    assert [s.frames for s in result.summaries] == [5 + 6 + 7, 5 + 6]
    index = m.find("b", "bird-2")
    boxes = m.boxes(index)
    assert boxes.tolist() == [[1, 2, 11, 21]] * 6
    assert boxes.base is not None and boxes.base is m.boxes(m.find("a", "bird-1")).base  # views of one array
    assert m.frame_path(index, 5) == tmp_path / "b" / "bird" / "bird-2" / "img" / "00000006.jpg"


def test_failed_build_leaves_earlier_manifest(tmp_path: Path) -> None:
    spec_path = _two_sources(tmp_path)
    build_manifest(load_spec(spec_path), tmp_path / "m")
    before = {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()}
    spec = load_spec(spec_path)
    for child in (tmp_path / "b").iterdir():  # source b becomes unreadable as a whole
        child.rename(tmp_path / f"moved-{child.name}")
    (tmp_path / "b").rmdir()
    with pytest.raises(SourceError):
        build_manifest(spec, tmp_path / "m")
    assert {p: p.read_bytes() for p in (tmp_path / "m").rglob("*") if p.is_file()} == before
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".m.") and p.name != ".m.uoht-lock"]
    assert leftovers == []  # no temporary left behind


def test_strict_raises_and_writes_nothing(tmp_path: Path) -> None:
    spec_path = _two_sources(tmp_path)
    (tmp_path / "a" / "bird" / "bird-1" / "groundtruth.txt").write_text("1,2,3,4\n1,2\n")
    with pytest.raises(StrictBuildError, match=r"groundtruth.txt:2"):
        build_manifest(load_spec(spec_path), tmp_path / "m", strict=True)
    assert not (tmp_path / "m").exists()


def test_refuses_to_replace_a_folder_that_is_not_a_manifest(tmp_path: Path) -> None:
    precious = tmp_path / "m"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    with pytest.raises(ManifestError, match="not a uoht manifest"):
        build_manifest(load_spec(_two_sources(tmp_path)), precious)
    assert (precious / "thesis.tex").read_text() == "years of work"


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ManifestError, match="no manifest.json"):
        load_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(ManifestError, match="broken manifest.json"):
        load_manifest(tmp_path)


def test_domain_overrides_and_class_lists(tmp_path: Path) -> None:
    root = tmp_path / "LaSOT"
    for name in ("turtle-1", "turtle-2", "crab-1", "bird-1"):
        write_lasot_sequence(root, name, np.array([[1, 1, 5, 5]] * 3, dtype=float))
    (root / "domains.txt").write_text("# land turtle\nturtle-2,open-air\nbird-1\tunderwater\n")
    spec = write_spec(tmp_path / "s.toml", f'[[sources]]\nkind = "lasot"\nroot = "{root}"\nsplit = "all"\n'
                                           'verify_images = false\ndomain_overrides = "domains.txt"\n'
                                           'underwater_classes = ["turtle"]\n')
    build_manifest(load_spec(spec), tmp_path / "m")
    m = load_manifest(tmp_path / "m")
    assert dict(zip(m.column("sequence"), m.column("domain"), strict=True)) == {
        "bird-1": "underwater", "crab-1": "open-air", "turtle-1": "underwater", "turtle-2": "open-air"}


def test_cli_os_error_is_one_line(tmp_path: Path) -> None:
    """An unwritable output (here: under a file) is exit 2 with one line, not a traceback."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = subprocess.run([sys.executable, "-c", "from uoht_cli.app import main; main()", "build-manifest",
                           str(_two_sources(tmp_path)), "--out", str(blocker / "m")], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert f"error: {blocker / 'm'}: {blocker} is a file where a folder is expected" in done.stderr



def test_loading_and_indexing_a_manifest_imports_neither_pandas_nor_torch(tmp_path: Path) -> None:
    """The load checks stay in Arrow and numpy (a pyarrow scalar from a Python value would import pandas)."""
    for k in range(3):
        write_lasot_sequence(tmp_path / "a", f"bird-{k + 1}", np.tile([5, 5, 10, 10], (30, 1)))
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "lasot"\nroot = "{tmp_path / "a"}"\n'
                      'split = "all"\nverify_images = false\n')
    build_manifest(load_spec(spec), tmp_path / "m")
    code = ("import sys; from uoht_data import HybridSampler, load_manifest; "
            f"HybridSampler(load_manifest({str(tmp_path / 'm')!r}), num_samples=100); "
            "print('pandas' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_a_process_pool_build_writes_the_in_process_tables_row_for_row(tmp_path: Path) -> None:
    """--workers 2: every source cut into shards read by a process pool (one sequence or image list per shard here,
    some shards rejected whole), assembled into the tables --workers 1 writes in one shard per source."""
    spec = load_spec(six_sources(tmp_path / "data"))
    one = build_manifest(spec, tmp_path / "one", workers=1)
    pool = build_manifest(spec, tmp_path / "pool", workers=2)
    assert pool.summaries == one.summaries and [s.sequences for s in one.summaries] == [1, 2, 3, 2, 3, 2]
    assert pool.rejects.equals(one.rejects) and one.rejects.num_rows >= 6
    expected, got = parquet_tables(tmp_path / "one"), parquet_tables(tmp_path / "pool")
    assert sorted(got) == sorted(expected) and len(expected) == 8 and schema.REJECTS_FILE in got
    for name, table in expected.items():
        assert got[name].equals(table), name


def test_large_shard_results_come_back_from_the_pool_through_files_intact(tmp_path: Path) -> None:
    """Columns of 64 KiB and more come back from a pool process through memory-mapped files (not the pipe): a
    TrackingNet source with 20,000-frame sequences gives the boxes --workers 1 gives, to the bit."""
    from uoht_data.layouts import write_trackingnet_sequence

    rng = np.random.default_rng(3)
    for i in range(3):
        boxes = rng.uniform([0, 0, 1, 1], [600, 400, 90, 90], size=(20_000, 4))
        write_trackingnet_sequence(tmp_path / "tn", f"TRAIN_{i}", f"long-{i}", boxes)
    body = f'[[sources]]\nkind = "trackingnet"\nroot = "{tmp_path / "tn"}"\nverify_images = false\n'
    spec = load_spec(write_spec(tmp_path / "spec.toml", body))
    build_manifest(spec, tmp_path / "one", workers=1)
    build_manifest(spec, tmp_path / "pool", workers=2)
    expected, got = parquet_tables(tmp_path / "one"), parquet_tables(tmp_path / "pool")
    frames = expected["frames/source=trackingnet/part-0.parquet"]
    assert frames.num_rows == 60_000 and frames.column("x").nbytes >= 3 * 2**16
    for name, table in expected.items():
        assert got[name].equals(table), name


def test_a_pool_process_that_dies_is_one_error_naming_the_source(tmp_path: Path) -> None:
    """A pool process killed mid-shard (here it exits at once) ends the pool's map with ShardFailed, not
    BrokenProcessPool, and the build re-raises it as a SourceError that names the source and its root."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    from uoht_data.errors import ShardFailed
    from uoht_data.manifest.build import _assembled
    from uoht_data.manifest.frames_write import FramesStream
    from uoht_data.manifest.process_pool import process_shard_map
    from uoht_data.sources import Plan

    with process_shard_map(2) as mapped, pytest.raises(ShardFailed, match="pool process died"):
        list(mapped(os._exit, [3]))
    source = load_spec(_two_sources(tmp_path)).sources[0]

    def died() -> Iterator[object]:
        raise ShardFailed("a pool process died while reading a shard")
        yield

    plan = Plan(shards=[0], read=abs, assemble=lambda results: results)
    with ThreadPoolExecutor(1) as writer, pytest.raises(SourceError, match=r"source 'a' \(lasot\): a pool process "
                                                                          "died") as caught:
        _assembled(plan, died(), source, lambda _: None, FramesStream(tmp_path, source.name, writer))
    assert caught.value.path == source.root and not isinstance(caught.value, ShardFailed)


@pytest.mark.skipif(not hasattr(os, "pidfd_open"), reason="pidfd_open is Linux-only")
def test_a_pool_process_ends_with_a_killed_build_and_removes_its_spill_folder(tmp_path: Path) -> None:
    """A build killed with SIGKILL cannot shut its pool down: each pool process watches the build's process and
    ends, removing the shard spill folder, once it is gone (else it waits on its call queue forever)."""
    import signal

    folder = tmp_path / "spill"
    folder.mkdir()
    (folder / "shard.bin").write_bytes(b"x")
    driver = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    code = ("import sys, time\nfrom uoht_data.manifest.process_pool import _exit_with\n"
            "_exit_with(int(sys.argv[1]), sys.argv[2])\nprint('watching', flush=True)\ntime.sleep(600)\n")
    pool_process = subprocess.Popen([sys.executable, "-c", code, str(driver.pid), str(folder)], stdout=subprocess.PIPE,
                                    text=True)
    try:
        assert pool_process.stdout.readline() == "watching\n"
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        assert pool_process.wait(timeout=60) == 1  # a hang guard, not a time limit: it ends at once
        assert not folder.exists()
    finally:
        for process in (driver, pool_process):
            process.kill()
            process.wait()
