"""Image verification (`verify_images = true`): files/s of the header-only check with 1, 2 and 8 threads.

Writes placeholder JPEGs (COCO-like 640x480 by default, one copy per file so that every read is a distinct file)
and times, in one process:
- the library's check, `coco.check_images` (one shard's thread pool over files, PIL reads the header only),
  with workers 1/2/8;
- the baseline of a loader that decodes every image (`cv2.imread`, what a training loader does per frame).
The figures are for warm files (dropping the page cache needs root);
on shared storage the per-file latency dominates and more threads help more than on this local disk.

Run: python benchmarks/verify_images.py [--work /tmp/uoht-verify] [--files 4000] [--size 640x480]
"""

import argparse
import time
from pathlib import Path

import numpy as np


def write_images(folder: Path, count: int, width: int, height: int) -> list[str]:
    """`count` distinct JPEG files (a noise image, so that the encoder writes a realistic size)."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    names = [f"{i:012d}.jpg" for i in range(count)]
    done = folder / f".written-{count}-{width}x{height}"
    if not done.exists():
        pixels = np.random.default_rng(0).integers(0, 255, size=(height, width, 3), dtype=np.uint8)
        ok, data = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        for name in names:
            (folder / name).write_bytes(data.tobytes())
        done.write_text("")
    return names


def time_verify(root: Path, names: list[str], workers: int) -> tuple[float, int]:
    """Seconds of `coco.check_images` over the files and the number it found unreadable (0 expected)."""
    from uoht_data.sources import coco

    paths = [str(root / "images" / n) for n in names]
    start = time.perf_counter()
    sizes = coco.check_images((paths, workers))
    return time.perf_counter() - start, sum(size is None for size in sizes)


def time_decode(folder: Path, names: list[str]) -> float:
    import cv2

    start = time.perf_counter()
    for name in names:
        assert cv2.imread(str(folder / name)) is not None
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/uoht-verify"))
    parser.add_argument("--files", type=int, default=4000)
    parser.add_argument("--size", default="640x480")
    args = parser.parse_args()
    width, height = map(int, args.size.split("x"))
    names = write_images(args.work / "images", args.files, width, height)
    time_verify(args.work, names[:200], 1)  # imports and a first touch of the files, not timed
    decode = time_decode(args.work / "images", names)
    print(f"{args.files} JPEG files of {width}x{height} (warm page cache), "
          f"{len(__import__('os').sched_getaffinity(0))} cores")
    print(f"baseline, full decode (cv2.imread, one thread): {args.files / decode:,.0f} files/s")
    for workers in (1, 2, 8):
        seconds, bad = time_verify(args.work, names, workers)
        print(f"uoht header check, --workers {workers}: {args.files / seconds:,.0f} files/s "
              f"({decode / seconds:.1f}x the decode; {bad} unusable)")


if __name__ == "__main__":
    main()
