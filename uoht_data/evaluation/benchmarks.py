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
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from uoht_data.errors import BenchmarkError
from uoht_data.images import list_frames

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
    """`uot100` / `utb180` from the package data, or a JSON file in the same schema holding one benchmark.

    A user's file is validated key by key: any departure from the schema (module docstring) is one BenchmarkError
    naming the file, the key path (e.g. `mine.subsets.similar[2]`) and what is wrong.
    """
    key = str(benchmark).lower()
    if key in PACKAGED_BENCHMARKS:
        source = resources.files("uoht_data").joinpath("data", _PACKAGE_FILE)
        with resources.as_file(source) as path:
            return _parse(json.loads(path.read_text(encoding="utf-8"))[key], key, path)
    path = Path(benchmark)
    if not path.is_file():
        raise BenchmarkError(f"unknown benchmark {str(benchmark)!r}: expected {' or '.join(PACKAGED_BENCHMARKS)} "
                             "or a benchmark JSON file", path)
    raw = _read_json(path)
    if not isinstance(raw, dict) or len(raw) != 1:
        raise BenchmarkError("a benchmark JSON must hold exactly one benchmark: {name: {sequences, subsets}}, "
                             f"found {_kind(raw) if not isinstance(raw, dict) else f'{len(raw)} top-level keys'}",
                             path)
    (name, body), = raw.items()
    return _parse(body, name, path)


def _read_json(path: Path) -> object:
    """A JSON file's content; BenchmarkError for unreadable bytes (naming the offset), bad JSON (naming the line)
    and duplicate keys (which JSON would otherwise resolve silently to the last one)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BenchmarkError(f"cannot read benchmark JSON: {exc.strerror}", path) from exc
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise BenchmarkError(f"benchmark JSON is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                             f"{exc.start}); save it as UTF-8", path, line) from None

    def no_duplicates(pairs: list[tuple[str, object]]) -> dict[str, object]:
        seen: dict[str, object] = {}
        for k, v in pairs:
            if k in seen:
                raise BenchmarkError(f"duplicate key {k!r} in benchmark JSON", path)
            seen[k] = v
        return seen

    try:
        return json.loads(text, object_pairs_hook=no_duplicates)
    except json.JSONDecodeError as exc:
        raise BenchmarkError(f"cannot read benchmark JSON: {exc.msg} (column {exc.colno})", path, exc.lineno) from None


_BODY_KEYS = ("sequences", "subsets", "subsets_from_uostrack_release")
_ENTRY_KEYS = ("path", "first", "last", "digits", "ext", "anno")


def _kind(value: object) -> str:
    """How a JSON value reads in an error: its JSON type and a short repr."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "a number",
             float: "a number", type(None): "null"}
    text = repr(value)
    return f"{names.get(type(value), type(value).__name__)} {text if len(text) <= 40 else text[:37] + '...'}"


def _expect(value: object, kind: type, what: str, where: str, path: Path) -> None:
    """BenchmarkError naming key path `where` unless `value` is of `kind` (a bool is never taken for a number)."""
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise BenchmarkError(f"{where}: expected {what}, found {_kind(value)}", path)


def _sequence_info(seq: str, entry: object, where: str, path: Path) -> SequenceInfo:
    """One validated sequence entry: path/anno non-empty strings, integer first <= last, optional digits and ext."""
    _expect(entry, dict, 'an object {"path", "first", "last", "anno", ...}', where, path)
    assert isinstance(entry, dict)
    unknown = [k for k in entry if k not in _ENTRY_KEYS]
    if unknown:
        raise BenchmarkError(f"{where}.{unknown[0]}: unknown key (expected {', '.join(_ENTRY_KEYS)})", path)
    for key in ("path", "first", "last", "anno"):
        if key not in entry:
            raise BenchmarkError(f"{where}: missing key {key!r}", path)
    for key in ("path", "anno", "ext"):
        if key in entry:
            _expect(entry[key], str, "a non-empty string", f"{where}.{key}", path)
            if not entry[key].strip():
                raise BenchmarkError(f"{where}.{key}: expected a non-empty string, found an empty one", path)
    for key in ("first", "last", "digits"):
        if key in entry:
            _expect(entry[key], int, "a whole number", f"{where}.{key}", path)
            if entry[key] < 0:
                raise BenchmarkError(f"{where}.{key}: expected a whole number >= 0, found {entry[key]}", path)
    if entry["last"] < entry["first"]:
        raise BenchmarkError(f"{where}.last: {entry['last']} is before first = {entry['first']}", path)
    return SequenceInfo(seq, entry["path"], entry["anno"], entry.get("ext", "jpg").lstrip("."),
                        entry["last"] - entry["first"] + 1)


def _parse(body: object, name: str, path: Path) -> Benchmark:
    """Validate one benchmark entry and build its subsets (with "other" = complement of "similar")."""
    _expect(body, dict, 'an object {"sequences": {...}, "subsets": {...}}', name, path)
    assert isinstance(body, dict)
    unknown = [k for k in body if k not in _BODY_KEYS]
    if unknown:
        raise BenchmarkError(f"{name}.{unknown[0]}: unknown key (expected sequences, subsets)", path)
    if "sequences" not in body:
        raise BenchmarkError(f"{name}: missing key 'sequences'", path)
    _expect(body["sequences"], dict, "an object {sequence: {path, first, last, anno}}", f"{name}.sequences", path)
    if not body["sequences"]:
        raise BenchmarkError(f"{name}.sequences: no sequence listed", path)
    sequences = {seq: _sequence_info(seq, entry, f"{name}.sequences.{seq}", path)
                 for seq, entry in body["sequences"].items()}
    subsets_key = "subsets" if "subsets" in body else "subsets_from_uostrack_release"
    raw_subsets = body.get(subsets_key, {})
    where = f"{name}.{subsets_key}"
    _expect(raw_subsets, dict, "an object {subset: [sequence names]}", where, path)
    subsets: dict[str, tuple[str, ...]] = {"all": tuple(sequences)}
    for key, members in raw_subsets.items():
        subset = _SUBSET_NAMES.get(key, key)
        if subset == "all":
            raise BenchmarkError(f"{where}.{key}: 'all' is reserved (every listed sequence)", path)
        _expect(members, list, "a list of sequence names", f"{where}.{key}", path)
        for i, member in enumerate(members):
            _expect(member, str, "a sequence name (a string)", f"{where}.{key}[{i}]", path)
        unknown = [m for m in members if m not in sequences]
        if unknown:
            raise BenchmarkError(f"{where}.{key}: names unknown sequences {unknown[:5]}", path)
        wanted = set(members)
        subsets[subset] = tuple(n for n in sequences if n in wanted)
    if "similar" in subsets:
        similar = set(subsets["similar"])
        subsets["other"] = tuple(n for n in sequences if n not in similar)
        # Keep the conventional order: all, similar, other, then the attribute subsets.
        subsets = {k: subsets[k] for k in ("all", "similar", "other")} | subsets
    return Benchmark(name, sequences, subsets)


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
