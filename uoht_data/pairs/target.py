"""OSTrack's centre heat-map target of a search crop's box: part of making a training sample, read by the loss."""

from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

KEPT_RADIUS = 64  # kernels up to this radius are kept (at most 65 of <= 130 KB); a larger one is built per call


def gaussian_radius(w: float, h: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius for a w x h box: the smallest corner shift keeping IoU >= `min_overlap` (3 cases)."""
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return float(min(r1, r2, r3))


def centre_heatmap(box_xywh_normalised: np.ndarray | Tensor, feat_sz: int = 16) -> np.ndarray | Tensor:
    """Gaussian centre target (feat_sz x feat_sz, peak exactly 1) for a box x, y, w, h normalised to the crop.

    OSTrack's `generate_heatmap`: the peak is the box centre scaled to the grid and rounded; the radius is
    CenterNet's `gaussian_radius` (min overlap 0.7) of the box size in cells, truncated to an int; sigma =
    (2r + 1) / 6. A (N, 4) input gives (N, S, S). Returns the input's kind (numpy float32 or a torch tensor).
    """
    as_torch = isinstance(box_xywh_normalised, Tensor)
    boxes = box_xywh_normalised.detach().cpu().numpy() if as_torch else np.asarray(box_xywh_normalised)
    single = boxes.ndim == 1
    if single and not as_torch and boxes.shape == (4,):  # a sample's one box, in Python floats (the same doubles)
        heat = np.zeros((feat_sz, feat_sz), dtype=np.float32)
        x, y, w, h = (v * feat_sz for v in boxes.astype(np.float64).tolist())
        _draw_gaussian(heat, int(round(x + w / 2)), int(round(y + h / 2)), max(int(gaussian_radius(w, h)), 0))
        return heat
    boxes = np.atleast_2d(boxes).astype(np.float64) * feat_sz
    maps = np.zeros((len(boxes), feat_sz, feat_sz), dtype=np.float32)
    for heat, (x, y, w, h) in zip(maps, boxes, strict=True):
        _draw_gaussian(heat, int(round(x + w / 2)), int(round(y + h / 2)), max(int(gaussian_radius(w, h)), 0))
    out = maps[0] if single else maps
    return torch.from_numpy(out).to(box_xywh_normalised.device) if as_torch else out


def _draw_gaussian(heat: np.ndarray, cx: int, cy: int, radius: int) -> None:
    """Write max(heat, Gaussian of `radius` at cell (cx, cy)) in place; cells outside the map are skipped."""
    size_y, size_x = heat.shape
    left, right = min(cx, radius), min(size_x - cx, radius + 1)
    top, bottom = min(cy, radius), min(size_y - cy, radius + 1)
    if left + right <= 0 or top + bottom <= 0:
        return
    g = _kept_gaussian(radius) if radius <= KEPT_RADIUS else _gaussian(radius)
    region = heat[cy - top : cy + bottom, cx - left : cx + right]
    np.maximum(region, g[radius - top : radius + bottom, radius - left : radius + right], out=region)


@lru_cache(maxsize=KEPT_RADIUS + 1)
def _kept_gaussian(radius: int) -> np.ndarray:
    """`_gaussian(radius)`, built once per process: a function of the radius alone, which is one of a few small
    integers for the boxes of a 16 x 16 map (building it was half the heat map's time)."""
    return _gaussian(radius)


def _gaussian(radius: int) -> np.ndarray:
    """The (2r + 1)^2 kernel of `radius` (sigma = (2r + 1) / 6, values below eps * peak set to 0), read-only."""
    side = 2 * radius + 1
    sigma = side / 6
    offsets = np.arange(-radius, radius + 1)
    g = np.exp(-(offsets[None, :] ** 2 + offsets[:, None] ** 2) / (2 * sigma * sigma))
    g[g < np.finfo(g.dtype).eps * g.max()] = 0
    g.flags.writeable = False
    return g


__all__ = ["centre_heatmap", "gaussian_radius"]
