"""Decoding image files for pairs and tracking: the bytes are read by Python, then decoded by OpenCV.

`cv2.imread` prints a warning on stderr for every missing or unreadable file (a second, unformatted error line
beside uoht's own) and cannot open some non-UTF-8 file names; `np.fromfile` + `cv2.imdecode` has neither problem
and decodes the same pixels.
"""

from pathlib import Path

import cv2
import numpy as np


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """The decoded image (BGR uint8 for the default flags), or None if the file is missing, unreadable or not an
    image OpenCV can decode."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError:
        return None
    return cv2.imdecode(data, flags) if data.size else None


__all__ = ["read_image"]
