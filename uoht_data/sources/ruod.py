"""RUOD (Real-world Underwater Object Detection): COCO-format JSON with `"type": "instances"` and an `ignore` key.

Two layouts are accepted, detected in this order (the spec's `annotations` / `images` override either part):
official `RUOD_pic/<split>/*.jpg` + `RUOD_ANN/instances_<split>.json`, and UOSTrack's `images/<split>/` +
`annotations/instances_<split>.json`. One one-frame sequence per annotation (see `uoht_data.sources.coco`);
`ignore == 1` is treated like COCO's `iscrowd == 1`: a region not to be used as a target, so not a sequence (and
not a reject). RUOD has no supercategory, so major_class is null. Ten classes: holothurian, echinus, scallop,
starfish, fish, corals, diver, cuttlefish, turtle, jellyfish.
"""

from pathlib import Path

from uoht_data.errors import SourceError
from uoht_data.sources._common import Plan, ScanOptions
from uoht_data.sources.coco import plan_instances
from uoht_data.spec import SourceSpec

# (name, annotation file, image folder), in detection order.
LAYOUTS: tuple[tuple[str, str, str], ...] = (
    ("official", "RUOD_ANN/instances_{split}.json", "RUOD_pic/{split}"),
    ("UOSTrack", "annotations/instances_{split}.json", "images/{split}"),
)


def find_layout(root: Path, split: str) -> tuple[Path, Path] | None:
    """(annotation file, image folder) of the first layout with either part present under `root`, else None."""
    for _, annotations, images in LAYOUTS:
        pair = (root / annotations.format(split=split), root / images.format(split=split))
        if pair[0].is_file() or pair[1].is_dir():
            return pair
    return None


def plan(source: SourceSpec, options: ScanOptions) -> Plan:
    """Read the RUOD split from whichever layout is present."""
    if not source.root.is_dir():
        raise SourceError("RUOD root is not a folder", source.root)
    found = find_layout(source.root, source.split)
    annotations = source.annotations or (found[0] if found else None)
    images = source.images or (found[1] if found else None)
    if annotations is None or images is None:
        tried = "; ".join(f"{a.format(split=source.split)} + {i.format(split=source.split)}/ ({name})"
                          for name, a, i in LAYOUTS)
        raise SourceError(f"no RUOD layout found; expected {tried}", source.root)
    return plan_instances(source, annotations, images, options)



__all__ = ["LAYOUTS", "find_layout", "plan"]
