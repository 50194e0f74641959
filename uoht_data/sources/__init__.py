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

__all__ = ["READERS", "Reader", "Reject", "ScanOptions", "SourceScan"]
