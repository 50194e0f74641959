"""`--engine ray`: each source of a spec is read by one Ray task, on whichever node of the cluster has a free CPU.

Only this module imports Ray (the `[ray]` extra), and only when the engine is asked for. A task runs the same reader
as the local engine (`READERS[kind](source, ScanOptions(workers))`) and returns its `SourceScan` (Arrow tables and
rejects) to the driver, which does everything after the scan exactly as the local engine does (duplicate and
escaping-path checks, domains, the write aside and the swap into place), so the tables are the local engine's row
for row. The unit of work is a whole source: sources run in parallel, a single source on one node (its
`--workers` threads). Every node must see the source roots at the same paths (shared storage) and have uoht
installed.
"""

import os
import tempfile

from uoht_data.errors import SourceError, UohtError
from uoht_data.sources import READERS, ScanOptions, SourceScan
from uoht_data.spec import SourceSpec

# Ray puts its sockets at <temp>/ray/session_<date>_<time>_<us>_<pid>/sockets/plasma_store: ~70 bytes below <temp>,
# and a Unix socket path has at most 107 (a job's long TMPDIR on a cluster overflows it).
_SESSION_PATH = 72
_SUN_PATH_MAX = 107


def local_temp_dir() -> str | None:
    """A temp folder for a Ray instance started here: None (Ray's own choice, under TMPDIR) when its socket paths fit,
    else `/tmp/ray` (Ray's usual default), so a long TMPDIR does not stop the build."""
    if len(os.fsencode(tempfile.gettempdir())) + len("/ray") + _SESSION_PATH <= _SUN_PATH_MAX:
        return None
    return "/tmp/ray"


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
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False,
                     **({"_temp_dir": local_temp_dir()} if address is None and local_temp_dir() else {}))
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


__all__ = ["local_temp_dir", "scan_sources"]
