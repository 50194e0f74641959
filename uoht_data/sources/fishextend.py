"""FishExtend: `images/` + `annotations/<split>.json` (default split `train`), COCO-format JSON merged from two
public fish sets. Category ids may start at 0. One one-frame sequence per annotation (see `uoht_data.sources.coco`).
"""

from uoht_data.errors import SourceError
from uoht_data.sources._common import Plan, ScanOptions
from uoht_data.sources.coco import plan_instances
from uoht_data.spec import SourceSpec


def plan(source: SourceSpec, options: ScanOptions) -> Plan:
    """Read the FishExtend split; the spec's `annotations` / `images` override the default paths."""
    if not source.root.is_dir():
        raise SourceError("FishExtend root is not a folder", source.root)
    annotations = source.annotations or source.root / "annotations" / f"{source.split}.json"
    images = source.images or source.root / "images"
    return plan_instances(source, annotations, images, options)



__all__ = ["plan"]
