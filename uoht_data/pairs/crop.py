"""Where a pair is cut: OSTrack's jittered square crop, with resize, flip and rotation folded into one affine warp.

Coordinates are continuous image coordinates (pixel i spans [i, i + 1]), as in `uoht_data.tracker.inference`;
`warp` converts to OpenCV's pixel-centre convention. The same 2x3 matrix moves the image, the box and the
padding mask, so they cannot disagree.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CropWindow:
    """A square window of `side` source pixels centred on (cx, cy), turned and mirrored, resized to `out_size`.

    Flip is a mirror about the window's vertical centre line, then `angle` (degrees) turns the result
    counter-clockwise as displayed, about the window centre: the order in which the paper augments a crop.
    """

    cx: float
    cy: float
    side: float
    out_size: int
    hflip: bool = False
    angle: float = 0.0

    def matrix(self, reduce: int = 1) -> np.ndarray:
        """2x3 affine from continuous source coordinates to crop coordinates; `reduce` = source decoded 1/reduce."""
        theta = math.radians(self.angle)
        c, s = math.cos(theta), math.sin(theta)
        # y points down, so [[c, s], [-s, c]] turns counter-clockwise on screen (OpenCV's getRotationMatrix2D).
        linear = (self.out_size / self.side) * np.array([[c, s], [-s, c]]) @ np.diag([-1.0 if self.hflip else 1.0,
                                                                                      1.0])
        offset = 0.5 * self.out_size - linear @ np.array([self.cx, self.cy])
        return np.concatenate([linear * reduce, offset[:, None]], axis=1)


def crop_side(w: float, h: float, factor: float) -> int:
    """OSTrack's crop side: ceil(sqrt(w h) * factor) source pixels (0 for an empty box)."""
    return math.ceil(math.sqrt(max(w, 0.0) * max(h, 0.0)) * factor)


def jittered_window(box: np.ndarray, factor: float, out_size: int, scale_jitter: float, center_jitter: float,
                    rng: np.random.Generator) -> CropWindow:
    """OSTrack's jitter: w, h each scaled by exp(N(0, 1) * scale_jitter), the centre moved by
    U(-0.5, 0.5) * center_jitter * sqrt(w' h') on each axis, side = ceil(sqrt(w' h') * factor).

    With both jitters 0 (the template) no random number is drawn.
    """
    x, y, w, h = (float(v) for v in box)
    cx, cy = x + 0.5 * w, y + 0.5 * h
    if scale_jitter:
        w, h = (v * math.exp(z * scale_jitter) for v, z in zip((w, h), rng.standard_normal(2), strict=True))
    if center_jitter:
        reach = center_jitter * math.sqrt(max(w * h, 0.0))
        dx, dy = (rng.random(2) - 0.5) * reach
        cx, cy = cx + dx, cy + dy
    return CropWindow(cx=cx, cy=cy, side=crop_side(w, h, factor), out_size=out_size)


def reduction(windows: list[CropWindow], allowed: tuple[int, ...] = (8, 4, 2)) -> int:
    """The largest JPEG decode reduction (8, 4, 2 or 1) at which every window is still downscaled, never upscaled."""
    shrink = min(w.side / w.out_size for w in windows)
    return next((r for r in allowed if r <= shrink), 1)


def warp(image: np.ndarray, matrix: np.ndarray, out_size: int) -> np.ndarray:
    """The crop: one bilinear `cv2.warpAffine`, zero outside the image."""
    linear, offset = matrix[:, :2], matrix[:, 2]
    # Continuous u = A X + t; with pixel centres at i + 0.5 on both sides the offset becomes A 0.5 + t - 0.5.
    cv_matrix = np.concatenate([linear, (linear @ np.array([0.5, 0.5]) + offset - 0.5)[:, None]], axis=1)
    return cv2.warpAffine(image, cv_matrix, (out_size, out_size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def transform_box(box: np.ndarray, matrix: np.ndarray, rotated_box: str = "ellipse") -> np.ndarray:
    """x, y, w, h of `box` (source pixels, full resolution) in crop pixels under `matrix` (reduce = 1).

    "ellipse": bounding box of the mapped inscribed ellipse; "corners": of the four mapped corners. Both are
    exact for flips and scaling; they differ only under rotation.
    """
    x, y, w, h = (float(v) for v in box)
    linear, offset = matrix[:, :2], matrix[:, 2]
    centre = linear @ np.array([x + 0.5 * w, y + 0.5 * h]) + offset
    half = np.array([0.5 * w, 0.5 * h])
    if rotated_box == "ellipse":
        extent = np.sqrt((linear**2) @ (half**2))
    else:
        extent = np.abs(linear) @ half
    return np.array([*(centre - extent), *(2 * extent)], dtype=np.float32)


def padding_mask(matrix: np.ndarray, image_hw: tuple[int, int], out_size: int) -> np.ndarray:
    """(out_size, out_size) bool, True where a crop pixel's centre falls outside the source image (padding)."""
    linear, offset = matrix[:, :2], matrix[:, 2]
    inverse = np.linalg.inv(linear)
    source_offset = -inverse @ offset
    centres = np.arange(out_size, dtype=np.float64) + 0.5
    height, width = image_hw
    if inverse[0, 1] == 0 and inverse[1, 0] == 0:  # no rotation: outside columns | outside rows
        xs = inverse[0, 0] * centres + source_offset[0]
        ys = inverse[1, 1] * centres + source_offset[1]
        return np.logical_or.outer((ys < 0) | (ys >= height), (xs < 0) | (xs >= width))
    mask = np.zeros((out_size, out_size), dtype=bool)
    for axis, limit in ((0, width), (1, height)):
        coord = inverse[axis, 0] * centres[None, :] + inverse[axis, 1] * centres[:, None] + source_offset[axis]
        mask |= (coord < 0) | (coord >= limit)
    return mask


__all__ = ["CropWindow", "crop_side", "jittered_window", "padding_mask", "reduction", "transform_box", "warp"]
