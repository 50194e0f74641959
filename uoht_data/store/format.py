"""On-disk layout of a packed frame store, its index schema, and what tells a store folder from any other folder.

    STORE/shard-00000.bin ...   the frames' encoded bytes (complete JPEG / PNG files) concatenated, each frame
                                starting at a multiple of `ALIGN` bytes (zero padding between frames)
    STORE/index.parquet         one row per frame of the manifest, in manifest row order then frame order (INDEX)
    STORE/store.json            format marker and version, the manifest's fingerprint, the pack's options (with
                                "restarts": null, or the restart interval and the counts of frames relaid and
                                refused), each shard's size, the index's SHA-256, and its own checksum

Anyone opens it with pyarrow and a file slice (docs/training.md, "Packed frame store"). The shard names are the
store's own (`shard_name`): no name from data ever becomes a file name here.
"""

import hashlib
import json
import os
import stat

import pyarrow as pa

FORMAT_MARKER = "uoht-store"  # store.json's "format": what tells a uoht store from any other folder
FORMAT_VERSION = 1
INFO_FILE = "store.json"
INDEX_FILE = "index.parquet"
SHARD_PREFIX = "shard-"
SHARD_SUFFIX = ".bin"
# A frame starts on a page boundary: a read touches ceil(length / 4096) pages, never one more for a frame that
# straddles one, and the store can be read with O_DIRECT. The padding costs ~2 KB a frame (~1.5 % of a LaSOT JPEG).
ALIGN = 4096
# First file of a pack folder, removed just before the swap: it marks a hidden `.NAME.tmp-*` folder as a pack's own
# before store.json exists (the clean-up after a killed pack removes nothing without a marker).
BUILD_MARKER = ".uoht-pack"
BUILD_MARKER_TEXT = "uoht frame store pack in progress\n"
CHECKSUM_KEY = "checksum"  # SHA-256 of store.json's canonical JSON without this key
INFO_KEYS = ("format", "format_version", "uoht_version", "created", "manifest", "options", "align", "shards",
             "index", "frames", "bytes", "source_bytes")

INDEX = pa.schema([
    ("source", pa.dictionary(pa.int32(), pa.string())),
    ("sequence", pa.dictionary(pa.int32(), pa.string())),
    ("row", pa.int32()),  # the sequence's 0-based row in the manifest's sequences table
    ("frame", pa.int32()),  # 0-based frame of the sequence
    ("shard", pa.int32()),  # shard number: its file is `shard_name(shard)`
    ("offset", pa.int64()),  # first byte in the shard (a multiple of ALIGN)
    ("length", pa.int32()),  # bytes of the encoded frame
    ("crc32", pa.uint32()),  # zlib.crc32 of those bytes
    ("width", pa.int32()),  # stored size (after --max-side)
    ("height", pa.int32()),
    ("scale", pa.float32()),  # stored size / source size: boxes of the manifest times this fit the stored frame
    # The source file's bytes as they are; else decoded and encoded again, or (store.json's options.restarts) the
    # file's lossless restart copy: the same pixels, other bytes.
    ("copied", pa.bool_()),
])


def shard_name(number: int) -> str:
    """File name of shard `number`."""
    return f"{SHARD_PREFIX}{number:05d}{SHARD_SUFFIX}"


def is_shard_name(name: str) -> bool:
    return name.startswith(SHARD_PREFIX) and name.endswith(SHARD_SUFFIX) and \
        name[len(SHARD_PREFIX):-len(SHARD_SUFFIX)].isdigit() and name.isascii()


def aligned(offset: int) -> int:
    """The first multiple of `ALIGN` at or after `offset`."""
    return -(-offset // ALIGN) * ALIGN


def info_checksum(info: dict) -> str:
    """SHA-256 of `info`'s canonical JSON without its checksum key."""
    body = {key: value for key, value in info.items() if key != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True, ensure_ascii=True).encode("ascii")).hexdigest()


def info_problem(info: object) -> str | None:
    """Why a parsed store.json is not a uoht store's (marker, version, keys, its own checksum), or None."""
    if not isinstance(info, dict) or info.get("format") != FORMAT_MARKER:
        return f"store.json has no \"format\": \"{FORMAT_MARKER}\" marker"
    if info.get("format_version") != FORMAT_VERSION:
        return f"store format version {info.get('format_version')!r}, this uoht reads {FORMAT_VERSION}"
    missing = [key for key in (*INFO_KEYS, CHECKSUM_KEY) if key not in info]
    if missing:
        return f"store.json lacks {', '.join(missing)}"
    if info[CHECKSUM_KEY] != info_checksum(info):
        return "store.json's checksum does not match its content (edited or damaged)"
    shards, source = info["shards"], info["manifest"]
    if not isinstance(shards, dict) or not all(isinstance(n, str) and is_shard_name(n) and isinstance(s, dict)
                                               and _count(s.get("size")) for n, s in shards.items()):
        return "store.json's shards are not shard-NNNNN.bin files with their sizes"
    if not isinstance(source, dict) or not isinstance(source.get("checksum"), str) or not _count(source.get("rows")):
        return "store.json's manifest record lacks its checksum or row count"
    if info["align"] != ALIGN or not isinstance(info["index"], dict):
        return f"store.json's alignment is not {ALIGN} or its index record is missing"
    return None


def _count(value: object) -> bool:
    """True for a non-negative integer (not a bool, which JSON's true would give)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def folder_problem(folder: os.PathLike | str, info: dict) -> str | None:
    """Why `folder` (whose store.json is `info`, already checked) holds something else than exactly its store's
    files as regular files, or None."""
    expected = {INFO_FILE, INDEX_FILE, *info["shards"]}
    present = set(os.listdir(folder))
    if present != expected:
        extra = sorted(present - expected)
        return f"it holds files that are not the store's: {', '.join(extra[:3])}" if extra else \
            f"{', '.join(sorted(expected - present)[:3])} missing"
    for name in expected:
        if not stat.S_ISREG(os.lstat(os.path.join(folder, name)).st_mode):
            return f"{name} is not a regular file"
    return None


__all__ = ["ALIGN", "BUILD_MARKER", "BUILD_MARKER_TEXT", "CHECKSUM_KEY", "FORMAT_MARKER", "FORMAT_VERSION", "INDEX",
           "INDEX_FILE", "INFO_FILE", "aligned", "folder_problem", "info_checksum", "info_problem", "is_shard_name",
           "shard_name"]
