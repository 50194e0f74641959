"""What the benchmark scripts need from outside the repository, checked up front with one clear line (exit 2)."""

import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path

SHARED = Path(__file__).resolve().parents[2] / "shared"
LASOT_ARCHIVE = SHARED / "data" / "lasot-annotations.tar.xz"


def _stop(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def lasot_archive() -> Path:
    """The real LaSOT annotations in ../shared, or exit 2 saying where they were looked for."""
    if not LASOT_ARCHIVE.is_file():
        _stop(f"{LASOT_ARCHIVE}: not found; this benchmark needs the project's shared LaSOT annotations "
              "(../shared beside the repository) or a LaSOT copy at /tmp/LaSOT")
    return LASOT_ARCHIVE


def require(module: str, extra: str = "bench") -> None:
    """Exit 2 naming the extra to install when a baseline's library is missing."""
    if importlib.util.find_spec(module) is None:
        _stop(f"this benchmark's baseline needs {module}: pip install -e '.[{extra}]'")


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    """Fastest of `repeats` runs of `fn` (seconds): the run least disturbed by other processes."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
