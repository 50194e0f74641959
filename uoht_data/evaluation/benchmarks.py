"""Benchmark layouts (UOT100, UTB180, or any list in the same JSON schema): sequences, subsets, frames, ground truth.

The sequence lists and subsets ship as package data (`data/uostrack_benchmarks.json`, from the UOSTrack release,
MIT licence beside it). Schema: `{benchmark: {"sequences": {name: {"path", "first", "last", "digits", "ext",
"anno"}}, "subsets" | "subsets_from_uostrack_release": {subset: [names]}}}`, paths relative to the benchmark root.

Subset fix: the UOSTrack release puts UOT100's Rocketman in both its similar and its other subset and RedSeaReptile
in neither. The release's similar list is the paper's Appendix A list (28 names), so we keep it as "similar" and
always define "other" as the complement of "similar" in the sequence list: UOT100 gets 28 + 78 = 106 (Rocketman
only in similar, RedSeaReptile in other); UTB180's release lists (116 + 64 = 180) are already complementary.
"""

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from uoht_data.errors import BenchmarkError

PACKAGED_BENCHMARKS = ("uot100", "utb180")
_PACKAGE_FILE = "uostrack_benchmarks.json"

# Release subset keys -> our subset names. UTB180 attributes: scale variation, out of view, partial/full
# occlusion, deformation, low resolution, fast motion, motion blur (UTB180 paper's attribute list).
_SUBSET_NAMES: dict[str, str] = {
    "UOTDataset_SimSubset": "similar",
    "UOTDataset_unSimSubset": "other",
    "UTBSimDataset": "similar",
    "UTBunSimDataset": "other",
    "UTBSVDataset": "SV",
    "UTBOVDataset": "OV",
    "UTBPFODataset": "PFO",
    "UTBDADataset": "DA",
    "UTBLRDataset": "LR",
    "UTBFMDataset": "FM",
    "UTBMBDataset": "MB",
}


@dataclass(frozen=True)
class SequenceInfo:
    """Where one sequence lives under the benchmark root, as the list says."""

    name: str
    frames_dir: str  # folder of the images, relative to the root
    anno: str  # ground-truth file, relative to the root
    ext: str  # image file extension, without the dot
    length: int  # number of frames the list announces (last - first + 1)


@dataclass(frozen=True)
class BenchmarkSequence:
    """One sequence ready for a tracker loop: frame paths in frame order and their ground-truth boxes."""

    name: str
    frames: tuple[Path, ...]
    ground_truth: np.ndarray  # (n, 4) float64 x, y, w, h; frame i of `frames` is row i


@dataclass(frozen=True)
class Benchmark:
    """A benchmark's sequence list and subsets; `root`-taking methods read its files from disk."""

    name: str
    sequences: dict[str, SequenceInfo]  # in list order
    subsets: dict[str, tuple[str, ...]]  # "all" first, then "similar" / "other" and attributes when listed

    def names(self, subset: str = "all") -> list[str]:
        """Sequence names of a subset, in list order."""
        if subset not in self.subsets:
            raise BenchmarkError(f"benchmark {self.name} has no subset {subset!r} (has {', '.join(self.subsets)})")
        return list(self.subsets[subset])

    def info(self, name: str) -> SequenceInfo:
        """The list entry of one sequence."""
        if name not in self.sequences:
            raise BenchmarkError(f"benchmark {self.name} has no sequence {name!r}")
        return self.sequences[name]

    def present(self, root: str | Path, names: list[str] | None = None) -> list[str]:
        """The sequences (of `names`, default all) whose ground-truth file exists under `root`."""
        root = Path(root)
        return [n for n in (self.names() if names is None else names) if (root / self.info(n).anno).is_file()]

    def ground_truth(self, root: str | Path, name: str) -> np.ndarray:
        """(n, 4) float64 ground-truth boxes of a sequence; BenchmarkError naming it when missing or malformed."""
        path = Path(root) / self.info(name).anno
        if not path.is_file():
            raise BenchmarkError(f"sequence {name} of {self.name} is missing (no ground-truth file)", path)
        return read_boxes(path)

    def frames(self, root: str | Path, name: str) -> list[Path]:
        """Image paths of a sequence in integer order of their file names (whatever their zero padding)."""
        info = self.info(name)
        return list_frames(Path(root) / info.frames_dir, info.ext)

    def load_sequence(self, root: str | Path, name: str) -> BenchmarkSequence:
        """Frames and ground truth of one sequence, checked to have one box per frame."""
        boxes = self.ground_truth(root, name)
        frames = self.frames(root, name)
        if len(frames) != len(boxes):
            raise BenchmarkError(f"sequence {name}: {len(frames)} frames on disk for {len(boxes)} ground-truth boxes",
                                 Path(root) / self.info(name).frames_dir)
        return BenchmarkSequence(name, tuple(frames), boxes)

    def iter_sequences(self, root: str | Path, names: list[str] | None = None,
                       skip_missing: bool = False) -> Iterator[BenchmarkSequence]:
        """Load sequences one at a time (all, or `names`); `skip_missing` skips those absent from `root`."""
        wanted = self.names() if names is None else names
        for name in self.present(root, wanted) if skip_missing else wanted:
            yield self.load_sequence(root, name)


def load_benchmark(benchmark: str | Path) -> Benchmark:
    """`uot100` / `utb180` from the package data, or a JSON file in the same schema holding one benchmark."""
    key = str(benchmark).lower()
    if key in PACKAGED_BENCHMARKS:
        source = resources.files("uoht_data").joinpath("data", _PACKAGE_FILE)
        with resources.as_file(source) as path:
            return _parse(json.loads(path.read_text(encoding="utf-8"))[key], key, path)
    path = Path(benchmark)
    if not path.is_file():
        raise BenchmarkError(f"unknown benchmark {str(benchmark)!r}: expected {' or '.join(PACKAGED_BENCHMARKS)} "
                             "or a benchmark JSON file", path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchmarkError(f"cannot read benchmark JSON: {exc}", path) from exc
    if not isinstance(raw, dict) or len(raw) != 1:
        raise BenchmarkError("a benchmark JSON must hold exactly one benchmark: {name: {sequences, subsets}}", path)
    (name, body), = raw.items()
    return _parse(body, name, path)


def _parse(body: object, name: str, path: Path) -> Benchmark:
    """Validate one benchmark entry and build its subsets (with "other" = complement of "similar")."""
    if not isinstance(body, dict) or not isinstance(body.get("sequences"), dict):
        raise BenchmarkError(f"benchmark {name}: missing 'sequences' mapping", path)
    sequences: dict[str, SequenceInfo] = {}
    for seq, entry in body["sequences"].items():
        try:
            sequences[seq] = SequenceInfo(seq, str(entry["path"]), str(entry["anno"]), str(entry.get("ext", "jpg")),
                                          int(entry["last"]) - int(entry["first"]) + 1)
        except (KeyError, TypeError, ValueError) as exc:
            raise BenchmarkError(f"benchmark {name}: bad entry for sequence {seq}: {exc!r}", path) from exc
    raw_subsets = body.get("subsets", body.get("subsets_from_uostrack_release", {}))
    subsets: dict[str, tuple[str, ...]] = {"all": tuple(sequences)}
    for key, members in raw_subsets.items():
        unknown = sorted(set(members) - set(sequences))
        if unknown:
            raise BenchmarkError(f"benchmark {name}: subset {key} names unknown sequences {unknown[:5]}", path)
        subsets[_SUBSET_NAMES.get(key, key)] = tuple(n for n in sequences if n in set(members))
    if "similar" in subsets:
        similar = set(subsets["similar"])
        subsets["other"] = tuple(n for n in sequences if n not in similar)
        # Keep the conventional order: all, similar, other, then the attribute subsets.
        subsets = {k: subsets[k] for k in ("all", "similar", "other")} | subsets
    return Benchmark(name, sequences, subsets)


def list_frames(folder: Path, ext: str) -> list[Path]:
    """Images `<n>.<ext>` of a folder sorted by the integer n; BenchmarkError when the folder is missing."""
    try:
        entries = [e.name for e in os.scandir(folder) if e.is_file()]
    except OSError as exc:
        raise BenchmarkError(f"image folder missing or unreadable: {exc.strerror}", folder) from exc
    suffix = "." + ext.lower()
    numbered: dict[int, str] = {}
    for file_name in entries:
        stem, dot, file_ext = file_name.rpartition(".")
        if not dot or "." + file_ext.lower() != suffix:
            continue
        if not stem.isdigit():
            raise BenchmarkError("frame file name is not an integer", folder / file_name)
        number = int(stem)
        if number in numbered:
            raise BenchmarkError(f"two files for frame {number}: {numbered[number]} and {file_name}", folder)
        numbered[number] = file_name
    return [folder / numbered[n] for n in sorted(numbered)]


def read_boxes(path: Path, allow_empty: bool = False) -> np.ndarray:
    """(n, 4) float64 boxes of an x,y,w,h text file: tab-, comma- or space-separated, one box per line.

    Trailing blank lines are ignored; any other line without exactly four numbers is a BenchmarkError naming it,
    and so is an empty file unless `allow_empty`.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BenchmarkError(f"cannot read box file: {exc}", path) from exc
    rows = [line.split() for line in text.replace(",", " ").replace("\t", " ").rstrip().splitlines()]
    if not rows:
        if allow_empty:
            return np.zeros((0, 4))
        raise BenchmarkError("empty box file", path)
    for number, row in enumerate(rows, start=1):
        if len(row) != 4:
            raise BenchmarkError(f"expected 4 numbers x,y,w,h, found {len(row)}", path, number)
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError:
        return np.array([_parse_row(row, path, number) for number, row in enumerate(rows, start=1)])


def _parse_row(row: list[str], path: Path, number: int) -> list[float]:
    """The numbers of one line, or a BenchmarkError naming it (slow path, only after the fast parse failed)."""
    try:
        return [float(value) for value in row]
    except ValueError:
        raise BenchmarkError(f"not a number in {' '.join(row)!r}", path, number) from None
