"""`--engine ray`: the shards of every source (runs of sequence folders, chunks of a COCO image list) are read as Ray
tasks, on whichever node of the cluster has a free CPU.

Only this module imports Ray (the `[ray]` extra), and only when the engine is asked for. The driver plans each
source as the local engine does (lists its sequences; decodes a COCO-format JSON) and hands its shards to Ray,
one task each (one CPU; image checks inside a task on `--workers` threads); a task runs the reader's own per-shard
function and returns its result (Arrow tables, image sizes, rejects) through Ray's object store. The driver
assembles the results in shard order and does everything after the scan exactly as the local engine does
(duplicate and escaping-path checks, domains, the write aside and the swap into place), so the tables are the
local engine's row for row. Every node must see the source roots at the same paths (shared storage) and have uoht
installed.
"""

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from uoht_data.errors import ShardFailed, UohtError
from uoht_data.sources import ShardMap

# Ray puts its sockets at <temp>/ray/session_<date>_<time>_<us>_<pid>/sockets/plasma_store: ~70 bytes below <temp>,
# and a Unix socket path has at most 107 (a job's long TMPDIR on a cluster overflows it).
_SESSION_PATH = 72
_SUN_PATH_MAX = 107
SHARDS_PER_CPU = 2  # shards per source and cluster CPU: enough to keep every CPU busy as sources of unequal size end


def local_temp_dir() -> str | None:
    """A temp folder for a Ray instance started here: None (Ray's own choice, under TMPDIR) when its socket paths fit,
    else `/tmp/ray` (Ray's usual default), so a long TMPDIR does not stop the build."""
    if len(os.fsencode(tempfile.gettempdir())) + len("/ray") + _SESSION_PATH <= _SUN_PATH_MAX:
        return None
    return "/tmp/ray"


@contextmanager
def ray_shard_map(address: str | None) -> Iterator[tuple[ShardMap, int]]:
    """(a `ShardMap` running each shard as a Ray task, shards per source) while connected to the cluster.

    Connects to the cluster at `address` ("auto": the one `ray start` made on this node; None: a new local
    instance) unless Ray is already initialised in this process, and disconnects afterwards if it connected. A
    reader's `UohtError` in a task comes back as itself (one line naming the file).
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
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        yield _task_map(ray), cpus * SHARDS_PER_CPU
    finally:
        if connect:
            ray.shutdown()


def _task_map(ray: Any) -> ShardMap:  # noqa: ANN401 - the ray module, imported only here
    """`map` over Ray tasks: every shard submitted at once, results fetched in shard order."""

    def mapped(read: Callable[[Any], Any], shards: list[Any]) -> Iterator[Any]:
        task = ray.remote(read).options(num_cpus=1)
        refs = [task.remote(shard) for shard in shards]
        return (_result(ray, ref) for ref in refs)

    return mapped


def _result(ray: Any, ref: Any) -> Any:  # noqa: ANN401
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, UohtError):
            raise exc.cause from None
        raise ShardFailed(f"a shard's Ray task failed: {exc.cause!r}") from None


__all__ = ["SHARDS_PER_CPU", "local_temp_dir", "ray_shard_map"]
