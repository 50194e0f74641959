"""The OTB-style family: one folder per sequence holding a box file and a folder of numbered frames.

    <root>/<sequence>/groundtruth_rect.txt        x,y,w,h per frame (comma, tab or whitespace separated)
    <root>/<sequence>/imgs/0001.jpg ...           (`img/` for UOT100 and OTB-100)

One reader, with per-kind settings (`FAMILIES`): UTB180, UOT100, UVOT400, UW-COT220, VMAT (the layouts of the MMOT
toolkit's `got10k/datasets/{utb180,uot100,uwcot,vmat}.py` and UVOT400's `basit_codes/create_json.py`) and OTB-100.
- Frames are listed and ordered by their number, not as text: UTB180 pads to 3, 4 or 5 digits by sequence, UOT100
  not at all (`1.jpg`), and a text sort (the MMOT toolkit's `sorted(glob(...))`) puts `10.jpg` before `2.jpg`. The
  frames must run without a gap from the first, and their count must equal the box count, or the sequence is a
  reject that says which.
- OTB-100 is read from its package list (`data/otb100.json`, the facts of OSTrack's `otbdataset.py`, MIT): its
  two-target sequences (`Jogging/groundtruth_rect.1.txt` and `.2.txt` are `Jogging_1` and `Jogging_2` over the same
  frames), late starts (`David` 300-770, `BlurCar1` 247-988) and `Tiger1`, whose first 5 boxes are skipped.
- Visibility is `w > 0 and h > 0` (the family has no flag files); boxes are read by the shared strict parser
  (`_text`), which takes a file as comma- or whitespace-separated, as pytracking's `load_text` does.
- UW-COT220 and VMAT may hold `attributes.txt`: the MMOT toolkit's loaders read it and their experiments decode it
  with WebUOT-1M's 23-code `att_dict`, so it is kept under WebUOT-1M's names (`webuot1m.ATTRIBUTES`).
Splits: `all` (every sequence) for each kind; UVOT400's `train` / `test` are its two download folders, so a spec
points `root` at the one it wants.
"""

import json
import os
from dataclasses import dataclass
from functools import partial
from importlib import resources

from uoht_data.errors import SourceError
from uoht_data.sources._common import (
    Plan,
    Reject,
    ScanOptions,
    VideoSequence,
    VideoShard,
    assemble_videos,
    escape_template,
    split,
    visible_from_box,
)
from uoht_data.sources._frames import video_shard
from uoht_data.sources._listing import list_frames, sequence_folders
from uoht_data.sources._meta import Codes, read_codes, with_meta
from uoht_data.sources._text import read_box_files
from uoht_data.sources.webuot1m import ATTRIBUTES
from uoht_data.spec import SourceSpec

EXTENSIONS = ("jpg", "jpeg", "png")


@dataclass(frozen=True)
class Family:
    """Where one kind of the family keeps its frames and boxes."""

    title: str  # for messages
    frames: str  # frame folder inside a sequence folder
    box_file: str
    listed: str | None = None  # package list of sequences (OTB-100) instead of every folder under the root
    attributes: bool = False  # an optional attributes.txt of WebUOT-1M's 23 codes (the MMOT toolkit's loaders)


FAMILIES: dict[str, Family] = {
    "utb180": Family("UTB180", "imgs", "groundtruth_rect.txt"),
    "uot100": Family("UOT100", "img", "groundtruth_rect.txt"),
    "uvot400": Family("UVOT400", "imgs", "groundtruth_rect.txt"),
    "uwcot220": Family("UW-COT220", "imgs", "groundtruth_rect.txt", attributes=True),
    "vmat": Family("VMAT", "imgs", "groundtruth_rect.txt", attributes=True),
    "otb100": Family("OTB-100", "img", "groundtruth_rect.txt", listed="otb100.json"),
}


@dataclass(frozen=True)
class Listed:
    """One entry of a package sequence list: frames `first..last` of `path`, boxes of `anno` after `skip` rows."""

    name: str
    path: str
    first: int
    last: int
    digits: int
    ext: str
    anno: str
    skip: int = 0
    class_name: str | None = None


def listed_sequences(file: str) -> list[Listed]:
    """A package sequence list (`data/otb100.json`), in list order."""
    text = resources.files("uoht_data").joinpath(f"data/{file}").read_text(encoding="utf-8")
    return [Listed(name, e["path"], e["first"], e["last"], e["digits"], e["ext"], e["anno"], e.get("skip", 0),
                   e.get("class")) for name, e in json.loads(text).items()]


def plan(source: SourceSpec, options: ScanOptions) -> Plan:
    """The kind's sequences (its package list, or every folder holding a box file), cut into `options.shards`
    runs of whole sequences."""
    family = FAMILIES[source.kind]
    if not source.root.is_dir():
        raise SourceError(f"{family.title} root is not a folder", source.root)
    rejects: list[Reject] = []
    items: list[str] | list[Listed]
    items = listed_sequences(family.listed) if family.listed else sequence_folders(str(source.root), family.box_file,
                                                                                    "sequence", rejects)
    if options.set_total:
        options.set_total(len(items))
    shards = [(str(source.root), source.kind, part, source.verify_images, options.workers)
              for part in split(list(items), options.shards)]
    return Plan(shards, read_shard, partial(assemble_videos, rejects), [len(shard[2]) for shard in shards])


def read_shard(shard: tuple[str, str, list, bool, int]) -> VideoShard:
    """Read the sequences of one shard: boxes, the frame folder listing (or the package list's range), images when
    verified."""
    root, kind, items, verify, workers = shard
    family = FAMILIES[kind]
    rejects: list[Reject] = []
    if family.listed:
        parsed = _read_listed(root, items, rejects, workers)
    else:
        parsed = _read_found(root, family, items, rejects, workers)
    attributes = _attributes(root, [s.sequence for s in parsed], rejects) if family.attributes else {}
    result = video_shard(root, parsed, rejects, verify, workers)
    return VideoShard(with_meta(result.scan, attributes, {}), result.verify_rejects)


def _attributes(root: str, names: list[str], rejects: list[Reject]) -> Codes:
    """The 23 attribute codes of each sequence's `attributes.txt`, by WebUOT-1M's names: UW-COT220's and VMAT's
    experiments in the MMOT toolkit read them with WebUOT-1M's `att_dict`. A missing file is no attributes; a bad one
    a reject that keeps the sequence."""
    found = Codes([attribute for attribute, _ in ATTRIBUTES], {})
    for name in names:
        path = os.path.join(root, name, "attributes.txt")
        if not os.path.isfile(path):
            continue
        codes, bad = read_codes(path, name, len(ATTRIBUTES))
        if bad:
            rejects.append(bad)
        elif codes is not None:
            found.rows[name] = codes
    return found


def _read_found(root: str, family: Family, names: list[str], rejects: list[Reject], workers: int
                ) -> list[VideoSequence]:
    """Sequences discovered under the root: boxes checked against the listed frames one for one."""
    box_files = read_box_files([os.path.join(root, n, family.box_file) for n in names], names, threads=workers > 1)
    parsed: list[VideoSequence] = []
    for name, box_file in zip(names, box_files, strict=True):
        if box_file.reject or box_file.boxes is None:
            rejects.extend([box_file.reject] if box_file.reject else [])
            continue
        folder = os.path.join(root, name, family.frames)
        frames, bad = list_frames(folder, EXTENSIONS, name)
        if bad is None and frames is not None and not frames.contiguous():
            bad = Reject(name, folder, None, f"frame {frames.first_gap()} is missing between frames "
                                             f"{int(frames.numbers[0])} and {int(frames.numbers[-1])}")
        if bad is None and frames is not None and len(frames.numbers) != len(box_file.boxes):
            bad = Reject(name, str(box_file.path), None, f"{len(box_file.boxes)} boxes for {len(frames.numbers)} "
                                                         f"frames in {family.frames}/")
        if bad is not None or frames is None:
            rejects.extend([bad] if bad else [])
            continue
        parsed.append(VideoSequence(
            sequence=name, class_name=None, split="all",
            path_template=f"{escape_template(name)}/{family.frames}/{frames.template}",
            frame_base=int(frames.numbers[0]), boxes=box_file.boxes, visible=visible_from_box(box_file.boxes)))
    return parsed


def _read_listed(root: str, items: list[Listed], rejects: list[Reject], workers: int) -> list[VideoSequence]:
    """Sequences of a package list: boxes (after the list's skipped rows) one per listed frame."""
    box_files = read_box_files([os.path.join(root, item.anno) for item in items], [item.name for item in items],
                               threads=workers > 1)
    parsed: list[VideoSequence] = []
    for item, box_file in zip(items, box_files, strict=True):
        if box_file.reject or box_file.boxes is None:
            rejects.extend([box_file.reject] if box_file.reject else [])
            continue
        boxes = box_file.boxes[item.skip:]
        count = item.last - item.first + 1
        if len(boxes) != count:
            rejects.append(Reject(item.name, str(box_file.path), None, f"{len(boxes)} boxes"
                                  f"{f' after the first {item.skip}' if item.skip else ''} for frames {item.first}"
                                  f"..{item.last} ({count})"))
            continue
        digits = f":0{item.digits}d" if item.digits else ""
        parsed.append(VideoSequence(
            sequence=item.name, class_name=item.class_name, split="all",
            path_template=f"{escape_template(item.path)}/{{frame{digits}}}.{item.ext}", frame_base=item.first,
            boxes=boxes, visible=visible_from_box(boxes)))
    return parsed


__all__ = ["EXTENSIONS", "FAMILIES", "Family", "Listed", "listed_sequences", "plan", "read_shard"]
