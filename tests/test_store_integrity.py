"""The frame store's integrity: a kill at any point of `uoht pack` leaves the old store or none (never a partial one
that loads), a bit flip or a truncated shard is one error naming the shard and the frame, in this process and in a
DataLoader worker, and a store of an earlier manifest build is refused."""

import json
import os
import pickle
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_store import build, frames_of, write_sources
from torch.utils.data import DataLoader, Dataset

from uoht_cli.output import error_message
from uoht_data.errors import StoreError
from uoht_data.jpeg_region import turbojpeg
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest.install import exchange, recover
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.store import FrameStore, pack_store
from uoht_data.store import format as layout
from uoht_data.store.install import STORE

OLD, NEW = (32, 24), (64, 48)  # frame 0's stored size in the old store (--max-side 32) and in the new one


@pytest.fixture
def manifest(tmp_path: Path) -> Manifest:
    return build(tmp_path, write_sources(tmp_path / "data")[:3])  # LaSOT, GOT-10k, TrackingNet: 28 frames


def _hidden(tmp_path: Path) -> list[Path]:
    return sorted(p for p in tmp_path.iterdir() if p.name.startswith(".store.") and "lock" not in p.name)


def _loads_whole_or_not_at_all(folder: Path, manifest: Manifest) -> tuple[int, int] | None:
    """frame 0's stored size when `folder` opens as a store whose every frame reads; None when it does not open."""
    try:
        store = FrameStore.open(folder, manifest)
    except StoreError:
        return None
    for row, frame in frames_of(manifest):
        store.frame_bytes(row, frame)  # raises on any frame a partial store would lack
    return store.frame_size(0, 0)


KILL = """
import os, signal, sys
from uoht_data.store import pack_store

def kill_at(step):
    if step == sys.argv[3]:
        os.kill(os.getpid(), signal.SIGKILL)

pack_store(sys.argv[1], sys.argv[2], workers=int(sys.argv[5]), use_exchange=sys.argv[4] == "1", on_step=kill_at)
"""

# (swap by exchange, step killed after, workers, frame 0's size at --out right after the kill (None: no store),
# after the next pack's recovery)
STEPS = [
    (True, "planned", 1, OLD, OLD),
    (True, "shard 0", 2, OLD, OLD),
    (True, "written", 1, OLD, OLD),
    (True, "exchanged", 1, NEW, NEW),
    (True, "old-removed", 1, NEW, NEW),
    (False, "moved-aside", 1, None, OLD),
    (False, "moved-in", 1, NEW, NEW),
]


@pytest.mark.parametrize(("use_exchange", "step", "workers", "at_kill", "recovered"), STEPS)
def test_pack_killed_at_each_step_leaves_the_old_store_or_the_new(tmp_path: Path, manifest: Manifest,
                                                                  use_exchange: bool, step: str, workers: int,
                                                                  at_kill: tuple | None, recovered: tuple) -> None:
    if use_exchange and not exchange(tmp_path, tmp_path):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not supported here")
    out = tmp_path / "store"
    pack_store(manifest.root, out, max_side=32)
    done = subprocess.run([sys.executable, "-c", KILL, str(manifest.root), str(out), step,
                           "1" if use_exchange else "0", str(workers)], capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert _loads_whole_or_not_at_all(out, manifest) == at_kill
    for folder in _hidden(tmp_path):  # what the kill left beside: a partial pack never opens
        assert _loads_whole_or_not_at_all(folder, manifest) in (None, OLD, NEW)
    recover(out, STORE)
    assert _hidden(tmp_path) == []
    assert _loads_whole_or_not_at_all(out, manifest) == recovered
    pack_store(manifest.root, out)
    assert _loads_whole_or_not_at_all(out, manifest) == NEW and _hidden(tmp_path) == []


def test_first_pack_killed_mid_way_leaves_no_store(tmp_path: Path, manifest: Manifest) -> None:
    out = tmp_path / "store"
    done = subprocess.run([sys.executable, "-c", KILL, str(manifest.root), str(out), "shard 0", "1", "2"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL
    assert not out.exists()
    with pytest.raises(StoreError, match="not a uoht frame store"):
        FrameStore.open(out, manifest)
    assert len(_hidden(tmp_path)) == 1 and _loads_whole_or_not_at_all(_hidden(tmp_path)[0], manifest) is None
    report = pack_store(manifest.root, out)
    assert report.recovered and "removed .store.tmp-" in report.recovered[0] and _hidden(tmp_path) == []


def test_uoht_pack_process_killed_while_it_writes(tmp_path: Path, manifest: Manifest) -> None:
    """The CLI itself (`--workers 2`, pool processes writing shards) killed as soon as its hidden folder holds a
    shard: whatever it had done by then, --out is the old store or the new one, and the next pack cleans up."""
    out = tmp_path / "store"
    pack_store(manifest.root, out, max_side=32)
    process = subprocess.Popen([sys.executable, "-c", "from uoht_cli.app import main; main()", "pack",
                                str(manifest.root), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while process.poll() is None and not any(layout.is_shard_name(name) for folder in _hidden(tmp_path)
                                             for name in os.listdir(folder)):
        time.sleep(0.002)  # a poll, not a timing: whenever the kill lands, the checks below must hold
    process.kill()
    process.wait(timeout=60)
    assert _loads_whole_or_not_at_all(out, manifest) in (OLD, NEW)
    pack_store(manifest.root, out)
    assert _loads_whole_or_not_at_all(out, manifest) == NEW and _hidden(tmp_path) == []


# ---- damage found at read time ------------------------------------------------------------------------------


def _packed(tmp_path: Path, manifest: Manifest) -> tuple[Path, FrameStore]:
    out = tmp_path / "store"
    pack_store(manifest.root, out)
    return out, FrameStore.open(out, manifest)


def _where(store: FrameStore, row: int, frame: int) -> tuple[Path, int, int]:
    at = int(store._starts[row]) + frame
    shard = int(store.index.column("shard")[at].as_py())
    return (store.root / layout.shard_name(shard), int(store.index.column("offset")[at].as_py()),
            int(store.index.column("length")[at].as_py()))


def _flip(path: Path, at: int) -> None:
    with open(path, "r+b") as file:
        file.seek(at)
        byte = file.read(1)[0]
        file.seek(at)
        file.write(bytes([byte ^ 0x10]))


def test_a_bit_flip_is_an_error_naming_the_shard_and_the_frame(tmp_path: Path, manifest: Manifest) -> None:
    out, store = _packed(tmp_path, manifest)
    shard, offset, length = _where(store, 1, 2)
    _flip(shard, offset + length // 2)
    for opened in (store, FrameStore.open(out, manifest)):  # a store opened before the damage, and one after
        with pytest.raises(StoreError) as caught:
            opened.frame_bytes(1, 2)
        message = str(caught.value)
        assert message.startswith(f"{shard}: frame 2 of lasot/fish-2: the frame's bytes fail their checksum")
        assert "\n" not in message
        assert bytes(opened.frame_bytes(1, 1)) == manifest.frame_path(1, 1).read_bytes()  # the others still read


def test_a_bit_flip_in_a_restart_store_is_one_error_naming_the_shard_and_the_frame(tmp_path: Path,
                                                                                     manifest: Manifest) -> None:
    """The CRC-32 covers the bytes stored (the restart copy), not the source file's: a flip in a relaid frame is
    found on read, and the other frames still read."""
    out = tmp_path / "store"
    assert pack_store(manifest.root, out, restarts=True).relaid > 0 or turbojpeg() is None
    store = FrameStore.open(out, manifest)
    before = bytes(store.frame_bytes(1, 1))
    shard, offset, length = _where(store, 1, 2)
    _flip(shard, offset + length // 2)
    with pytest.raises(StoreError) as caught:
        store.frame_bytes(1, 2)
    line = error_message(caught.value)
    assert line.startswith(f"{shard}: frame 2 of lasot/fish-2: the frame's bytes fail their checksum")
    assert "\n" not in line
    assert bytes(store.frame_bytes(1, 1)) == before


def test_a_flipped_padding_byte_harms_no_frame(tmp_path: Path, manifest: Manifest) -> None:
    out, store = _packed(tmp_path, manifest)
    shard, offset, length = _where(store, 0, 0)
    _flip(shard, offset + length)  # the zero padding after frame 0
    assert all(bytes(store.frame_bytes(r, f)) == manifest.frame_path(r, f).read_bytes()
               for r, f in frames_of(manifest))


@pytest.mark.parametrize("when", ["before-open", "while-open"])
def test_a_truncated_shard_is_an_error_not_a_crash(tmp_path: Path, manifest: Manifest, when: str) -> None:
    """Cut short before the store is opened, or after it mapped the shard (a read of a mapped page past the end of
    the file would be a SIGBUS: the size is checked first)."""
    out = tmp_path / "store"
    pack_store(manifest.root, out)
    store = FrameStore.open(out, manifest)
    shard, offset, length = _where(store, 1, 3)
    if when == "while-open":
        store.frame_bytes(1, 4)  # maps the shard
    os.truncate(shard, offset + length - 1)
    opened = FrameStore.open(out, manifest) if when == "before-open" else store
    with pytest.raises(StoreError, match=r"frame 3 of lasot/fish-2: the shard is truncated") as caught:
        opened.frame_bytes(1, 3)
    assert caught.value.path == shard
    with pytest.raises(StoreError, match="frame 4 of lasot/fish-2: the shard is truncated"):
        opened.frame_bytes(1, 4)
    assert bytes(opened.frame_bytes(1, 2)) == manifest.frame_path(1, 2).read_bytes()
    os.truncate(shard, 0)
    with pytest.raises(StoreError, match="truncated"):
        FrameStore.open(out, manifest).frame_bytes(0, 0)


def test_prefetch_reads_ahead_and_leaves_every_check_to_frame_bytes(tmp_path: Path, manifest: Manifest) -> None:
    """Prefetched frames, in any order and repeated, read back byte for byte; a frame the store lacks is an
    IndexError; a truncated shard's frames are prefetched without a crash (nothing is mapped) and refused by
    `frame_bytes`; a closed store refuses a prefetch."""
    out, store = _packed(tmp_path, manifest)
    frames = frames_of(manifest)[::-1] * 2
    store.prefetch(frames)
    assert all(bytes(store.frame_bytes(r, f)) == manifest.frame_path(r, f).read_bytes() for r, f in frames)
    with pytest.raises(IndexError, match="no frame 5 of row 1"):
        store.prefetch([(0, 0), (1, 5)])
    shard, offset, length = _where(store, 1, 3)
    os.truncate(shard, offset + length - 1)
    store.prefetch([(1, 3), (1, 4)])
    with pytest.raises(StoreError, match="frame 3 of lasot/fish-2: the shard is truncated"):
        store.frame_bytes(1, 3)
    store.close()
    with pytest.raises(StoreError, match="the store is closed"):
        store.prefetch([(0, 0)])
    with pytest.raises(StoreError, match="the store is closed"):  # after reads in this process: no stale map
        store.frame_bytes(0, 0)


class _Frames(Dataset):
    """Each frame's bytes as a tensor, read from a store in the DataLoader's worker."""

    def __init__(self, store: FrameStore, frames: list[tuple[int, int]]) -> None:
        self.store, self.frames = store, frames

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, item: int) -> torch.Tensor:
        return torch.from_numpy(self.store.frame_bytes(*self.frames[item]).copy())


@pytest.mark.parametrize("context", ["fork", "forkserver"])
@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_damage_found_in_a_dataloader_worker_is_one_line(tmp_path: Path, manifest: Manifest, context: str,
                                                         damage: str) -> None:
    """A forked worker maps the inherited descriptors itself; a forkserver worker unpickles the store (opened
    again, same pack). Either way the damaged frame is one error line naming the shard."""
    out, store = _packed(tmp_path, manifest)
    shard, offset, length = _where(store, 2, 1)
    if damage == "flip":
        _flip(shard, offset + 7)
    else:
        os.truncate(shard, offset + 10)
    frames = frames_of(manifest)
    loader = DataLoader(_Frames(store, frames), batch_size=None, num_workers=1, multiprocessing_context=context)
    got = []
    with pytest.raises(StoreError) as caught:
        for data in loader:
            got.append(bytes(data.numpy()))
    line = error_message(caught.value)
    assert line.count("\n") == 0 and line.endswith("(in DataLoader worker 0)")
    assert line.startswith(f"{shard}: frame 1 of got10k/GOT-10k_Train_000001: ")
    assert got == [manifest.frame_path(r, f).read_bytes() for r, f in frames[:len(got)]]
    assert len(got) == frames.index((2, 1))


# ---- stale and damaged stores ----------------------------------------------------------------------------------


def test_a_store_of_an_earlier_manifest_build_is_refused(tmp_path: Path, manifest: Manifest) -> None:
    out, _ = _packed(tmp_path, manifest)
    write_lasot_sequence(tmp_path / "data" / "lasot", "fish-3", np.ones((2, 4)), images=[np.zeros((48, 64, 3),
                                                                                                   np.uint8)] * 2)
    sources = [{"kind": "lasot", "name": "lasot", "root": str(tmp_path / "data" / "lasot"), "split": "all"},
               {"kind": "got10k", "name": "got10k", "root": str(tmp_path / "data" / "got10k")},
               {"kind": "trackingnet", "name": "trackingnet", "root": str(tmp_path / "data" / "trackingnet")}]
    rebuilt = build(tmp_path, sources)
    with pytest.raises(StoreError) as caught:
        FrameStore.open(out, rebuilt)
    message = str(caught.value)
    assert message.startswith(f"{out}: stale store: packed from another build of the manifest")
    assert f"uoht pack {rebuilt.root} --out {out}" in message and "\n" not in message
    pack_store(rebuilt.root, out)
    assert len(FrameStore.open(out, rebuilt)) == len(frames_of(rebuilt)) == len(frames_of(manifest)) + 2


def test_a_pickled_store_refuses_a_folder_packed_again(tmp_path: Path, manifest: Manifest) -> None:
    out, store = _packed(tmp_path, manifest)
    copy = pickle.loads(pickle.dumps(store))
    assert bytes(copy.frame_bytes(0, 1)) == bytes(store.frame_bytes(0, 1))
    data = pickle.dumps(store)
    pack_store(manifest.root, out, max_side=16)
    with pytest.raises(StoreError, match="packed again since this copy of it was opened"):
        pickle.loads(data)


@pytest.mark.parametrize("damage", ["index-byte", "store-json-edit", "store-json-garbage", "shard-missing",
                                    "not-a-store"])
def test_a_damaged_index_or_store_json_is_refused_at_open(tmp_path: Path, manifest: Manifest, damage: str) -> None:
    out, _ = _packed(tmp_path, manifest)
    info = json.loads((out / "store.json").read_text())
    if damage == "index-byte":
        _flip(out / "index.parquet", 100)
        expected = "index.parquet: the index does not match the SHA-256"
    elif damage == "store-json-edit":
        info["options"]["quality"] = 10
        (out / "store.json").write_text(json.dumps(info))
        expected = "store.json: not a usable uoht frame store: store.json's checksum does not match"
    elif damage == "store-json-garbage":
        (out / "store.json").write_bytes(b"\xff{")
        expected = "not a uoht frame store (store.json cannot be read"
    elif damage == "shard-missing":
        (out / layout.shard_name(0)).unlink()
        expected = "shard-00000.bin: cannot open the shard"
    else:
        expected = "not a uoht frame store (no such folder)"
        out = tmp_path / "nothing"
    with pytest.raises(StoreError, match=re.escape(expected)):
        FrameStore.open(out, manifest)


def test_a_manifest_made_in_memory_is_refused(tmp_path: Path, manifest: Manifest) -> None:
    out, _ = _packed(tmp_path, manifest)
    info = {key: value for key, value in manifest.info.items() if key != "checksum"}
    in_memory = Manifest(manifest.root, info, manifest.sequences)
    with pytest.raises(StoreError, match="not loaded from disk"):
        FrameStore.open(out, in_memory)
    assert load_manifest(manifest.root).info["checksum"] == manifest.info["checksum"]


def _rebuilt(tmp_path: Path, name: str = "manifest") -> Manifest:
    """The fixture's manifest built again with one more LaSOT sequence (2 frames): another build, at `name`."""
    write_lasot_sequence(tmp_path / "data" / "lasot", "fish-3", np.ones((2, 4)), images=[np.zeros((48, 64, 3),
                                                                                                   np.uint8)] * 2)
    return build(tmp_path, [{"kind": "lasot", "name": "lasot", "root": str(tmp_path / "data" / "lasot"),
                             "split": "all"},
                            {"kind": "got10k", "name": "got10k", "root": str(tmp_path / "data" / "got10k")},
                            {"kind": "trackingnet", "name": "trackingnet",
                             "root": str(tmp_path / "data" / "trackingnet")}], name)


def test_check_accepts_the_build_packed_and_refuses_another(tmp_path: Path, manifest: Manifest) -> None:
    out, store = _packed(tmp_path, manifest)
    store.check(manifest)
    store.check(load_manifest(manifest.root))  # the same build loaded again
    other = _rebuilt(tmp_path, "other")
    with pytest.raises(StoreError) as caught:
        store.check(other)
    assert str(caught.value).startswith(f"{out}: packed from another manifest")  # at another path
    assert caught.value.path == out
    assert bytes(store.frame_bytes(0, 0)) == manifest.frame_path(0, 0).read_bytes()  # a failed check closes nothing


def test_open_recorded_loads_the_manifest_store_json_names(tmp_path: Path, manifest: Manifest) -> None:
    out, _ = _packed(tmp_path, manifest)
    store, recorded = FrameStore.open_recorded(out)
    assert recorded.root == manifest.root and recorded.info["checksum"] == manifest.info["checksum"]
    assert all(bytes(store.frame_bytes(r, f)) == manifest.frame_path(r, f).read_bytes()
               for r, f in frames_of(recorded))
    rebuilt = _rebuilt(tmp_path)  # in place: store.json's path now holds another build
    with pytest.raises(StoreError, match=re.escape(f"{out}: stale store: packed from another build")):
        FrameStore.open_recorded(out)
    os.rename(rebuilt.root, tmp_path / "moved")
    with pytest.raises(StoreError) as caught:
        FrameStore.open_recorded(out)
    assert str(caught.value).startswith(f"{out}: the manifest it was packed from cannot be read (")
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("path", [None, "", "a\x00b", 7])
def test_open_recorded_refuses_a_store_json_without_a_manifest_path(tmp_path: Path, manifest: Manifest,
                                                                    path: object) -> None:
    out, _ = _packed(tmp_path, manifest)
    info = json.loads((out / "store.json").read_text())
    info["manifest"]["path"] = path
    info["checksum"] = layout.info_checksum(info)  # sealed again: a store.json that is consistent, with no path
    (out / "store.json").write_text(json.dumps(info))
    with pytest.raises(StoreError, match=re.escape(f"{out / 'store.json'}: store.json records no manifest path")):
        FrameStore.open_recorded(out)
    FrameStore.open(out, manifest)  # with its manifest given, the store still opens
