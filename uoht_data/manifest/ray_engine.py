"""`--engine ray`: each source of a spec is read by one Ray task, on whichever node of the cluster has a free CPU.

Only this module imports Ray (the `[ray]` extra), and only when the engine is asked for. A task runs the same reader
as the local engine (`READERS[kind](source, ScanOptions(workers))`) and returns its `SourceScan` (Arrow tables and
rejects) to the driver, which does everything after the scan exactly as the local engine does (duplicate and
escaping-path checks, domains, the write aside and the swap into place), so the tables are the local engine's row
for row. The unit of work is a whole source: sources run in parallel, a single source on one node (its
`--workers` threads). Every node must see the source roots at the same paths (shared storage) and have uoht
installed.
"""

from uoht_data.errors import SourceError, UohtError
from uoht_data.sources import READERS, ScanOptions, SourceScan
from uoht_data.spec import SourceSpec


def _scan(source: SourceSpec, workers: int) -> SourceScan:
    return READERS[source.kind](source, ScanOptions(workers=workers))


def scan_sources(sources: tuple[SourceSpec, ...] | list[SourceSpec], workers: int, address: str | None
                 ) -> list[SourceScan]:
    """Scan every source as a Ray task (each asking for `workers` CPUs); results in the spec's order.

    Connects to the cluster at `address` ("auto": the one `ray start` made on this node; None: a new local
    instance) unless Ray is already initialised in this process, and disconnects afterwards if it connected. A
    reader's `UohtError` comes back as itself (one line naming the file), the first in spec order.
    """
    try:
        import ray
    except ImportError:
        raise UohtError("--engine ray needs Ray: pip install 'uoht[ray]'") from None
    connect = not ray.is_initialized()
    if connect:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        except ConnectionError as exc:
            raise UohtError(f"cannot reach the Ray cluster at --address {address}: {exc}") from None
    try:
        task = ray.remote(_scan).options(num_cpus=max(1, workers))
        refs = [task.remote(source, workers) for source in sources]
        scans = []
        for source, ref in zip(sources, refs, strict=True):
            try:
                scans.append(ray.get(ref))
            except ray.exceptions.RayTaskError as exc:
                if isinstance(exc.cause, UohtError):
                    raise exc.cause from None
                raise SourceError(f"source {source.name!r}: its Ray task failed: {exc.cause!r}", source.root) from None
        return scans
    finally:
        if connect:
            ray.shutdown()


__all__ = ["scan_sources"]
