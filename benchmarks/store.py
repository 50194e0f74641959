"""The packed frame store (issue 23): random frame reads against per-frame files, the store's size, pack throughput.

Data: a stated fraction of LaSOT at its real layout, <root>/<class>/<class>-<n>/img/%08d.jpg with the real frame
count per sequence (the real annotations from ../shared; whole sequences, spread over the classes), every frame a
1280 x 720 JPEG file (LaSOT's usual size) at quality 90. The full 3.5M frames (~500 GB of JPEGs) fit neither this
disk nor the time: `--fraction` says how much is written (default 0.4 %, ~14k frames, ~2 GB). `--frames-per-sequence
N` keeps the first N frames of each sequence (its annotations cut to match) so that the same number of frames spreads
over more sequence folders, and `--frame-size` writes smaller JPEGs to keep the disk use down: the read figures are
about how many files and folders a read touches, not their size. The frame files are copies of `POOL` distinct
synthetic frames (smooth noise and gradients, JPEG sizes like LaSOT's): a copy's throughput does not depend on the
pixels.

In one run:
1. `uoht pack` (`pack_store`) of the manifest with `--workers 1` and `--workers 2`, the source files evicted from
   the page cache before each (`posix_fadvise(POSIX_FADV_DONTNEED)`, a pack reads the dataset once from disk):
   MB/s of source bytes and frames/s (`--reads-only`: one warm pack, no figures); `--restarts` adds warm packs
   with `--restarts` (every JPEG stored as its lossless restart copy, `jpeg_relayout.with_restarts`: the CPU's work,
   not the disk's) beside warm byte-copy packs, with this process's CPU time per frame at `--workers 1`, and the
   restart store's size against the byte-copy store's (use a small `--fraction`: a copy costs ~15-35 ms a frame);
2. the store's size against the source files' (goal <= 1.05x: frames copied byte for byte, 4096-aligned);
3. random frame reads, the encoded bytes only (no decode): `FrameStore.frame_bytes` (CRC-32 checked) against
   opening, reading and closing each frame's file (what `uoht_data.images` does today), on a cold page cache
   (every frame file and shard evicted first) and on a warm one (the same frames again). Goal: >= 5x faster cold.
   `FrameStore.prefetch` gets a row per depth of `--prefetch` (frames asked for at once; default 32). The two rows
   "the disk alone" read exactly the shard's byte ranges of those frames, in the same order, and check nothing: one
   through the page cache (posix_fadvise WILLNEED batches, then a pread each), one past it (O_DIRECT from 16
   threads); the faster is the most this disk gives for the pattern, so the "ceiling" line says what ratio to the
   files the hardware allows at all and how far the store's fastest read is from it. Every row gives this process's
   CPU time per frame too (user and system): on a few shared cores a cold read through the page cache costs mostly
   the kernel's CPU, and cold passes move with other processes' disk use and load: compare rows of one run.
   posix_fadvise evicts file data only: the kernel's dentry and inode caches stay warm (evicting a file opens it),
   so the files' "cold" reads pay no metadata I/O. `--drop-caches` adds a truly cold pass for each reader: after
   the fadvise, `sync` and `echo 2 > /proc/sys/vm/drop_caches` (the kernel frees its unused dentries and inodes;
   root only, and it costs every process on the machine its cached metadata: use it in a few runs, never in tests);
   where that is not permitted the run says so and gives the fadvise figures alone. Level 2 leaves the disk's
   directory and inode-table blocks in the page cache, so a dropped inode is rebuilt without a disk read;
   `--drop-caches 3` drops those too (and every other process's cached files: rarer still) for a cold start's
   metadata reads. A store opened before the drop
   keeps its shards open, as a DataLoader worker does: its reads need no metadata at all.

Run: python benchmarks/store.py [--work /tmp/uoht-store-bench] [--fraction 0.004] [--reads 3000] [--keep]
     python benchmarks/store.py --reads-only --drop-caches --fraction 0.015 --frames-per-sequence 400 \
         --frame-size 320x180   (~53k frame files in ~130 sequence folders, ~1 GB)
     python benchmarks/store.py --pack-only --stores /dev/shm/uoht-stores   (the packs' CPU part: no disk writes)
     python benchmarks/store.py --pack-only --restarts --fraction 0.0005   (the cost of --restarts)
"""

import argparse
import mmap
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
from _shared import evict, jpeg_pool, lasot_archive

POOL = 48  # distinct frames the files are copies of
SIZE = (1280, 720)  # LaSOT's usual frame size (width, height)
DROP_CACHES = Path("/proc/sys/vm/drop_caches")
PREFETCH = 32  # frames asked for at once: a batch of 16 pairs
DISK_BATCH = 128  # the page-cache disk-alone reads asked for at once
DISK_THREADS = 16  # the disk-alone reads in flight (1, 4, 8, 16, 32, 64 measured: 16 and 32 read fastest)


def _cut(folder: Path, frames: int) -> None:
    """Keep the first `frames` of a LaSOT sequence's annotations (a box per line, flags comma-separated)."""
    lines = (folder / "groundtruth.txt").read_bytes().splitlines(keepends=True)
    (folder / "groundtruth.txt").write_bytes(b"".join(lines[:frames]))
    for name in ("full_occlusion.txt", "out_of_view.txt"):
        flags = (folder / name).read_bytes().strip().split(b",")
        (folder / name).write_bytes(b",".join(flags[:frames]) + b"\n")


def generate(work: Path, fraction: float, per_sequence: int, size: tuple[int, int]) -> tuple[Path, int, int, int]:
    """LaSOT at `fraction` of its frames (whole sequences, or their first `per_sequence` frames: a little more)
    under work/lasot, frames of `size`, reused when there; (root, frames, bytes, all of LaSOT's frames)."""
    from uoht_data.layouts import lasot_from_annotation_archive

    root = work / "lasot"
    done = work / f".generated-{fraction}-{per_sequence}-{size[0]}x{size[1]}"
    if not (done.exists() and done.read_text().isdigit()):
        shutil.rmtree(work, ignore_errors=True)
        started = time.perf_counter()
        everything = work / "annotations"
        lasot_from_annotation_archive(lasot_archive(), everything)
        sequences = sorted(p for cls in everything.iterdir() for p in cls.iterdir())
        full = [sum(1 for _ in open(p / "groundtruth.txt", "rb")) for p in sequences]
        counts = [min(n, per_sequence) if per_sequence else n for n in full]
        want = fraction * sum(full)
        wanted = want / (sum(counts) / len(counts))  # sequences needed, about
        step = max(1, round(len(sequences) / (wanted * 1.2)))  # every k-th sequence first: spread over the classes
        order = list(range(0, len(sequences), step)) + [k for k in range(len(sequences)) if k % step]
        chosen, total = [], 0
        for k in order:
            if total >= want:
                break
            chosen.append(k)
            total += counts[k]
        rng = np.random.default_rng(0)
        pool = jpeg_pool(rng, size, POOL)
        for k in chosen:
            target = root / sequences[k].parent.name / sequences[k].name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.rename(sequences[k], target)
            if counts[k] < full[k]:
                _cut(target, counts[k])
            (target / "img").mkdir()
            for n, pick in enumerate(rng.integers(0, POOL, counts[k]).tolist()):
                (target / "img" / f"{n + 1:08d}.jpg").write_bytes(pool[pick])
        shutil.rmtree(everything)
        done.write_text(str(sum(full)))  # all of LaSOT's frames, for the fraction printed
        print(f"generated {len(chosen)} LaSOT sequences, {total:,} frames of {size[0]}x{size[1]} in "
              f"{time.perf_counter() - started:.0f} s under {work}")
    files = list(root.rglob("*.jpg"))
    return root, len(files), sum(p.stat().st_size for p in files), int(done.read_text())


def drop_caches(level: int) -> str | None:
    """Write back dirty pages, then have the kernel free its unused dentries and inodes (`level` 2: `echo 2 >
    /proc/sys/vm/drop_caches`), or those and every clean cached page (3), the disk's cached directory and
    inode-table blocks among them; None when done, else why not (not root, or a read-only /proc in a container)."""
    os.sync()
    try:
        DROP_CACHES.write_text(f"{level}\n")
    except OSError as exc:
        return f"{DROP_CACHES}: {exc.strerror}"
    return None


def read_files(paths: list[Path]) -> int:
    """Today's way: open each frame's file, read it whole, close it."""
    total = 0
    for path in paths:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            total += len(os.read(fd, os.fstat(fd).st_size))
        finally:
            os.close(fd)
    return total


def read_store(store, frames: list[tuple[int, int]]) -> int:  # noqa: ANN001 - a FrameStore
    return sum(len(store.frame_bytes(row, frame)) for row, frame in frames)


def read_store_prefetched(store, frames: list[tuple[int, int]], depth: int) -> int:  # noqa: ANN001 - a FrameStore
    """As a loader that knows its next `depth` frames: their reads asked for at once, then each frame checked."""
    total = 0
    for start in range(0, len(frames), depth):
        batch = frames[start:start + depth]
        store.prefetch(batch)
        total += sum(len(store.frame_bytes(row, frame)) for row, frame in batch)
    return total


def read_with_pyarrow(root: Path, frames: list[tuple[int, int]], counts: np.ndarray) -> int:
    """docs/training.md's reader without uoht, each shard opened once: the index by pyarrow, a pread per frame, no
    checksum (what the check costs is the difference to frame_bytes)."""
    import pyarrow.parquet as pq

    index = pq.read_table(root / "index.parquet", columns=["shard", "offset", "length"])
    shard, offset, length = (index.column(name).to_numpy() for name in ("shard", "offset", "length"))
    starts = np.concatenate([[0], np.cumsum(counts)])
    fds: dict[int, int] = {}
    total = 0
    try:
        for row, frame in frames:
            at = starts[row] + frame
            number = int(shard[at])
            if number not in fds:
                fds[number] = os.open(root / f"shard-{number:05d}.bin", os.O_RDONLY | os.O_CLOEXEC)
            total += len(os.pread(fds[number], int(length[at]), int(offset[at])))
    finally:
        for fd in fds.values():
            os.close(fd)
    return total


def extents(root: Path, frames: list[tuple[int, int]], counts: np.ndarray) -> list[tuple[Path, int, int]]:
    """(shard file, offset, length) of each frame, in the order read, from the index alone."""
    import pyarrow.parquet as pq

    index = pq.read_table(root / "index.parquet", columns=["shard", "offset", "length"])
    shard, offset, length = (index.column(name).to_numpy() for name in ("shard", "offset", "length"))
    starts = np.concatenate([[0], np.cumsum(counts)])
    at = [int(starts[row] + frame) for row, frame in frames]
    return [(root / f"shard-{int(shard[k]):05d}.bin", int(offset[k]), int(length[k])) for k in at]


def read_disk(ranges: list[tuple[Path, int, int]]) -> int:
    """The disk alone, past the page cache: the frames' byte ranges (each rounded up to whole 4 KB pages, as a
    page-cache read also reads them; the offsets are aligned already) read with O_DIRECT, nothing checked, by
    `DISK_THREADS` threads, the k-th taking every `DISK_THREADS`-th range in order into one buffer of its own. At
    150 KB frames the fastest of the stdlib's ways measured here: a pread loop (queue depth 1), preads from 8 or 32
    threads, posix_fadvise or madvise WILLNEED batches of 32 or 128 then reads all read them slower, paying the page
    cache's CPU; at small frames its own threads' CPU bounds it (`read_disk_batched` then reads as fast)."""
    fds = {path: os.open(path, os.O_RDONLY | os.O_DIRECT | os.O_CLOEXEC) for path in {path for path, _, _ in ranges}}
    page = mmap.PAGESIZE

    def part(first: int) -> int:
        buffer = mmap.mmap(-1, 1 << 20)  # page-aligned, as O_DIRECT needs
        total = 0
        for path, offset, length in ranges[first::DISK_THREADS]:
            size = -(-(offset % page + length) // page) * page
            if len(buffer) < size:
                buffer = mmap.mmap(-1, size)
            total += os.preadv(fds[path], [memoryview(buffer)[:size]], offset - offset % page)
        return total

    try:
        with ThreadPoolExecutor(DISK_THREADS) as pool:
            return sum(pool.map(part, range(DISK_THREADS)))
    finally:
        for fd in fds.values():
            os.close(fd)


def read_disk_batched(ranges: list[tuple[Path, int, int]]) -> int:
    """The disk alone through the page cache: the same byte ranges asked for `DISK_BATCH` at a time
    (posix_fadvise WILLNEED, no read-ahead past them: FADV_RANDOM), then each read into one reused buffer, nothing
    checked. One thread: the least CPU a read through the page cache costs."""
    fds = {path: os.open(path, os.O_RDONLY | os.O_CLOEXEC) for path in {path for path, _, _ in ranges}}
    buffer = bytearray(max(length for _, _, length in ranges))
    total = 0
    try:
        for fd in fds.values():
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_RANDOM)
        for start in range(0, len(ranges), DISK_BATCH):
            batch = ranges[start:start + DISK_BATCH]
            for path, offset, length in batch:
                os.posix_fadvise(fds[path], offset, length, os.POSIX_FADV_WILLNEED)
            for path, offset, length in batch:
                total += os.preadv(fds[path], [memoryview(buffer)[:length]], offset)
    finally:
        for fd in fds.values():
            os.close(fd)
    return total


def direct_reads(folder: Path) -> str | None:
    """None when files under `folder` can be read with O_DIRECT, else why not (a tmpfs such as /dev/shm)."""
    try:
        os.close(os.open(next(folder.glob("shard-*.bin")), os.O_RDONLY | os.O_DIRECT))
    except OSError as exc:
        return exc.strerror
    return None


def timed(fn) -> tuple[float, float]:  # noqa: ANN001
    """(wall seconds, this process's CPU seconds: user and system, its threads' too) of `fn()`."""
    started, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - started, time.process_time() - cpu


def _size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    if not (width.isdigit() and height.isdigit() and int(width) >= 16 and int(height) >= 16):
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT of at least 16x16")
    return int(width), int(height)


def _pack_figures(manifest, stores: Path, files: list[Path], source_bytes: int, reads_only: bool,  # noqa: ANN001
                  restarts: bool):  # noqa: ANN202
    """Section 1: the packs' throughput (or, `reads_only`, one warm pack); the `--workers 1` warm pack's report."""
    from uoht_data.store import pack_store

    if reads_only:
        return pack_store(manifest.root, stores / "store-1", workers=1)
    print("\n1. pack throughput: source files evicted from the page cache first (cold: a pack reads the dataset "
          "from disk), and again with them cached (warm: no disk reads)")
    rates = {}
    for cache in ("cold", "warm"):
        for workers in (1, 2):
            os.sync()  # the previous pack's output written back first: no pack waits on another's dirty pages
            if cache == "cold":
                evict(files)
            report = pack_store(manifest.root, stores / f"store-{workers}", workers=workers)
            rates[workers, cache] = report
            print(f"  {cache} --workers {workers}: {report.seconds:6.1f} s  {source_bytes / 1e6 / report.seconds:7.1f} "
                  f"MB/s  {report.frames / report.seconds:7.0f} frames/s  ({report.shards} shards)")
    for cache in ("cold", "warm"):
        print(f"  {cache}: workers 2 / workers 1: {rates[1, cache].seconds / rates[2, cache].seconds:.2f}x")
    if restarts:
        _restart_figures(manifest, stores, rates[1, "warm"])
    shutil.rmtree(stores / "store-2")  # the benchmark's own output
    return rates[1, "warm"]


def _restart_figures(manifest, stores: Path, copied) -> None:  # noqa: ANN001 - a Manifest and a PackReport
    """`--restarts`: warm packs with restart copies against warm byte-copy packs in turn (frames/s; CPU ms a frame of
    this process at --workers 1), and the restart store's size against the byte-copy store's."""
    from uoht_data.store import pack_store

    print("\n1b. pack with --restarts (warm; each JPEG relaid by with_restarts, its two checking decodes included), "
          "beside byte-copy packs in the same run")
    for workers in (1, 2):
        figures = {}
        for restarts in (False, True):
            os.sync()
            started, cpu = time.perf_counter(), time.process_time()
            report = figures[restarts] = pack_store(manifest.root, stores / f"store-r{workers}", workers=workers,
                                                    restarts=restarts)
            wall, cpu = time.perf_counter() - started, time.process_time() - cpu
            per_frame = f"  {1e3 * cpu / report.frames:6.2f} CPU ms a frame" if workers == 1 else ""
            print(f"  --workers {workers}{' --restarts' if restarts else '           '}: {wall:6.1f} s  "
                  f"{report.frames / wall:7.0f} frames/s{per_frame}  ({report.relaid:,} relaid, "
                  f"{report.refused:,} refused)")
        print(f"  --workers {workers}: --restarts packs at {figures[False].seconds / figures[True].seconds:.3f}x the "
              f"byte copy's rate; its store is {figures[True].bytes / figures[False].bytes:.4f}x the byte copy's "
              f"({figures[True].bytes / copied.source_bytes:.4f}x the source files)")
        shutil.rmtree(stores / f"store-r{workers}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-store-bench"))
    parser.add_argument("--fraction", type=float, default=0.004, help="fraction of LaSOT's 3.5M frames written")
    parser.add_argument("--frames-per-sequence", type=int, default=0, help="keep each sequence's first N frames "
                        "(default: all): the same frames over more folders")
    parser.add_argument("--frame-size", type=_size, default=SIZE, metavar="WxH", help="the JPEGs' size "
                        "(default 1280x720)")
    parser.add_argument("--reads", type=int, default=3000, help="random frames read per measurement")
    parser.add_argument("--prefetch", type=int, nargs="+", default=[PREFETCH], metavar="N", help="the frames "
                        f"FrameStore.prefetch is given at once, one row each (default {PREFETCH}: a batch of 16 pairs)")
    parser.add_argument("--keep", action="store_true", help="keep the generated data and stores")
    parser.add_argument("--stores", type=Path, help="where the packs write their stores (default: --work); a "
                        "tmpfs such as /dev/shm takes the disk's write speed out of the pack figures")
    parser.add_argument("--pack-only", action="store_true", help="sections 1 and 2 only")
    parser.add_argument("--reads-only", action="store_true", help="one pack, no pack figures: sections 2 and 3")
    parser.add_argument("--restarts", action="store_true", help="also warm packs with --restarts beside byte copies")
    parser.add_argument("--drop-caches", type=int, nargs="?", const=2, choices=(2, 3), metavar="2|3",
                        help="also read after `echo 2 > /proc/sys/vm/drop_caches` (the dentry and inode caches; "
                        "root; every process on the machine loses its cached metadata), or 3 (also every cached "
                        "page: the metadata blocks too, and every other process's cached files)")
    args = parser.parse_args()

    from uoht_data.manifest.build import build_manifest
    from uoht_data.manifest.load import load_manifest
    from uoht_data.spec import parse_spec
    from uoht_data.store import FrameStore
    from uoht_data.store._crc import crc32

    root, frames, source_bytes, lasot_frames = generate(args.work, args.fraction, args.frames_per_sequence,
                                                        args.frame_size)
    spec = parse_spec({"name": "lasot-part", "sources": [{"kind": "lasot", "root": str(root), "split": "all",
                                                          "verify_images": False}]}, args.work / "spec.toml")
    build_manifest(spec, args.work / "manifest")
    manifest = load_manifest(args.work / "manifest")
    files = sorted(root.rglob("*.jpg"))
    folders = len({path.parent for path in files})
    print(f"LaSOT part: {len(manifest)} sequences ({folders} img folders), {frames:,} frames, "
          f"{source_bytes / 1e9:.2f} GB of JPEG files ({frames / lasot_frames:.2%} of LaSOT's {lasot_frames:,}); "
          f"cores: {os.cpu_count()}, load {os.getloadavg()[0]:.1f}; CRC-32 by {crc32.__module__}")

    stores = args.stores or args.work
    report = _pack_figures(manifest, stores, files, source_bytes, args.reads_only, args.restarts)
    store_root = stores / "store-1"
    ratio = report.bytes / report.source_bytes
    print(f"\n2. store size: {report.bytes / 1e9:.3f} GB for {report.source_bytes / 1e9:.3f} GB of source files = "
          f"{ratio:.4f}x (goal <= 1.05x: {'met' if ratio <= 1.05 else 'NOT met'})")

    if args.pack_only:
        shutil.rmtree(store_root)
        return
    caches = ["cold", "warm"]
    if args.drop_caches:
        refused = drop_caches(args.drop_caches)
        if refused:
            print(f"\n--drop-caches: NOT permitted here ({refused}): the cold figures below are fadvise-only (the "
                  "kernel's dentry and inode caches stay warm)")
        else:
            caches.insert(1, "dropped")
    dropped = {2: "the dentry and inode caches", 3: "the dentry and inode caches and the whole page cache"}
    print(f"\n3. random frame reads, bytes only ({args.reads:,} frames, the same set for each); cold: page cache "
          "evicted (fadvise)" + (f"; dropped: that, then sync and {dropped[args.drop_caches]} dropped (echo "
                                 f"{args.drop_caches} > {DROP_CACHES})" if "dropped" in caches else ""))
    rng = np.random.default_rng(1)
    counts = manifest.column("num_frames").astype(np.int64)
    rows = rng.choice(len(counts), args.reads, p=counts / counts.sum())
    picks = [(int(r), int(rng.integers(counts[r]))) for r in rows]
    paths = [manifest.frame_path(r, f) for r, f in picks]
    shards = sorted(store_root.glob("shard-*.bin"))
    def opened() -> FrameStore:
        return FrameStore.open(store_root, manifest)  # a fresh one: pages another one maps cannot be evicted

    readers = {  # name: (files evicted first, what is made before (untimed), the read)
        "files (today: open, read, close)": (files, lambda: None, lambda _: read_files(paths)),
        "store, frame_bytes one at a time": (shards, opened, lambda store: read_store(store, picks)),
    }
    for depth in args.prefetch:
        readers[f"store, prefetch({depth}) then frame_bytes"] = (
            shards, opened, partial(lambda depth, store: read_store_prefetched(store, picks, depth), depth))
    readers["pyarrow index + pread, no check"] = (shards, lambda: None,
                                                  lambda _: read_with_pyarrow(store_root, picks, counts))
    ranges = extents(store_root, picks, counts)
    disks = [f"the disk alone (fadvise {DISK_BATCH}, pread)"]  # the hardware's figures: cold only
    readers[disks[0]] = (shards, lambda: None, lambda _: read_disk_batched(ranges))
    refused = direct_reads(store_root)
    if refused:
        print(f"  (the disk alone by O_DIRECT: not measured, refused here: {refused})")
    else:
        disks.append(f"the disk alone (O_DIRECT, {DISK_THREADS} threads)")
        readers[disks[1]] = (shards, lambda: None, lambda _: read_disk(ranges))
    best: dict[tuple[str, str], float] = {}
    cpus: dict[tuple[str, str], float] = {}  # the CPU time of the fastest run
    for _ in range(2):
        for name, (evicted, setup, read) in readers.items():
            for cold in [cache for cache in caches if cache != "warm"]:
                state = setup()
                evict(evicted)
                if cold == "dropped":
                    drop_caches(args.drop_caches)
                for cache in (cold, "warm") if name not in disks else (cold,):
                    seconds, cpu = timed(partial(read, state))
                    if seconds < best.get((name, cache), np.inf):
                        best[name, cache], cpus[name, cache] = seconds, cpu
                del state
    for cache in caches:
        base = best[next(iter(readers)), cache]
        for name in readers:
            if (name, cache) not in best:
                continue
            seconds = best[name, cache]
            print(f"  {cache:<7}  {name:<40} {args.reads / seconds:8.0f} frames/s  {seconds / args.reads * 1e6:7.1f} "
                  f"us each ({cpus[name, cache] / args.reads * 1e6:5.1f} CPU)  {base / seconds:5.2f}x the files")
    stored = [name for name in readers if name.startswith("store, ")]
    for cold in [cache for cache in caches if cache != "warm"]:
        files_time = best[next(iter(readers)), cold]
        for name in stored:
            speedup = files_time / best[name, cold]
            print(f"  goal ({cold}), {name}: >= 5x faster than the files: {'met' if speedup >= 5 else 'NOT met'} "
                  f"({speedup:.2f}x, best of 2)")
        disk = min(best[name, cold] for name in disks)
        ceiling = files_time / disk
        fastest = min(best[name, cold] for name in stored)
        print(f"  ceiling ({cold}): the disk alone, its faster way, reads these bytes {ceiling:.2f}x faster than the "
              f"files (5x {'within' if ceiling >= 5 else 'beyond'} what the hardware gave in this run); the fastest "
              f"store read takes {fastest / disk:.2f}x its time")
    print("  load averages at the end (1, 5, 15 min): " + ", ".join(f"{load:.1f}" for load in os.getloadavg()))
    if not args.keep:
        shutil.rmtree(store_root)


if __name__ == "__main__":
    sys.exit(main())
