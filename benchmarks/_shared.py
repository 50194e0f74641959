"""What the benchmark scripts need from outside the repository, checked up front with one clear line (exit 2)."""

import importlib.util
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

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


def jpeg_pool(rng: np.random.Generator, size: tuple[int, int], count: int) -> list[bytes]:
    """`count` JPEGs of `size` (width, height) at quality 90, like photographs to a JPEG coder (at 1280 x 720
    ~100-200 KB each, as LaSOT's are): blurred noise on a gradient, a light grain. Benchmarks write their frame files
    as copies of these: a read's cost does not depend on the pixels."""
    width, height = size
    frames = []
    ramp = np.linspace(0, 160, width, dtype=np.float32)[None, :, None]
    for _ in range(count):
        noise = rng.normal(0, 40, (height // 16, width // 16, 3)).astype(np.float32)
        image = cv2.resize(noise, size, interpolation=cv2.INTER_CUBIC) + ramp + rng.uniform(20, 60)
        image += rng.normal(0, 2, image.shape).astype(np.float32)
        _, data = cv2.imencode(".jpg", np.clip(image, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])
        frames.append(data.tobytes())
    return frames


def evict(paths: list[Path]) -> None:
    """Drop the files' data from the page cache (written pages are flushed first, so that they can be dropped)."""
    for path in paths:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fdatasync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)
