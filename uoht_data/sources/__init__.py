"""Dataset readers, one module per official on-disk layout, all with the shape `scan(source, options) -> SourceScan`."""

from collections.abc import Callable

from uoht_data.sources import coco, fishextend, got10k, lasot, ruod, trackingnet
from uoht_data.sources._common import Reject, ScanOptions, SourceScan
from uoht_data.spec import SourceSpec

Reader = Callable[[SourceSpec, ScanOptions], SourceScan]

READERS: dict[str, Reader] = {
    "lasot": lasot.scan,
    "got10k": got10k.scan,
    "trackingnet": trackingnet.scan,
    "coco": coco.scan,
    "ruod": ruod.scan,
    "fishextend": fishextend.scan,
}

# The on-disk layout each kind expects, for the error of a source that yields no sequence.
LAYOUTS: dict[str, str] = {
    "lasot": "<root>/<class>/<class>-<n>/groundtruth.txt with full_occlusion.txt, out_of_view.txt and img/",
    "got10k": "<root>/<train|val>/list.txt naming <root>/<train|val>/<sequence>/groundtruth.txt",
    "trackingnet": "<root>/TRAIN_<k>/anno/<sequence>.txt and <root>/TRAIN_<k>/frames/<sequence>/<i>.jpg",
    "coco": "<root>/annotations/instances_<split>.json and <root>/<split>/*.jpg",
    "ruod": "<root>/RUOD_ANN/instances_<split>.json and <root>/RUOD_pic/<split>/ (or annotations/ and images/)",
    "fishextend": "<root>/annotations/<split>.json and <root>/images/",
}

__all__ = ["LAYOUTS", "READERS", "Reader", "Reject", "ScanOptions", "SourceScan"]
