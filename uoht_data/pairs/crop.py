"""Where a pair is cut: OSTrack's jittered square crop, in one of two crop conventions (training and tracking alike).

Coordinates are continuous image coordinates (pixel i spans [i, i + 1]), as in `uoht_data.tracker.inference`;
`warp` converts to OpenCV's pixel-centre convention.

- "exact": the crop is centred on the box exactly; resize, flip and rotation are one affine warp, and the same
  2x3 matrix moves the image, the box and the padding mask, so they cannot disagree.
- "ostrack": OSTrack's `sample_target` and `transform_image_to_crop`, re-implemented from their formulas. The crop
  origin is rounded, x1 = round(cx - side / 2) (Python's round, half to even); the frame is sliced, zero-padded
  and `cv2.resize`d; the padding on the right and bottom starts one pixel early (OSTrack's x2_pad = x2 - W + 1:
  the crop never sees the frame's last column and row). Box labels are taken about the unrounded centre,
  c' = out * (c - cx) / side + (out - 1) / 2: a label sits at its pixels' position - 0.5 + out / side *
  (x1 - (cx - side / 2)) crop pixels, i.e. up to 0.5 + out / side / 2 off. A flip or rotation then turns
  the finished crop about its centre (the crop's own zero padding fills the corners) and the box with it; a
  flip alone is OSTrack's per-crop mirror, x' = out - x - w.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

from uoht_data.errors import PairError
from uoht_data.pairs.convention import DEFAULT_CROP_CONVENTION, check_convention

# Bytes of the zero-padded "ostrack" window cut with OpenCV itself (side 4,729 px at 3 channels); larger windows
# are resized from their taps (`ostrack_cut`): the same pixels, in memory of the crop's size. Near this size both
# take ~50 ms a crop; below it OpenCV is faster, above it the taps (8,000 px: 60 ms against 380 ms).
PAD_BUDGET = 1 << 26
# Largest crop side cut: OpenCV's image dimensions are 32-bit ints, so OSTrack itself could not cut a larger one.
MAX_CROP_SIDE = (1 << 31) - 1
# A 2x3 affine's six numbers, row by row: (a, b, tx, d, e, ty) for u = a X + b Y + tx, v = d X + e Y + ty.
Affine = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class CropWindow:
    """A square window of `side` source pixels about (cx, cy), turned and mirrored, resized to `out_size`.

    Flip is a mirror about the window's vertical centre line, then `angle` (degrees) turns the result
    counter-clockwise as displayed, about the window centre: the order in which the paper augments a crop.
    (cx, cy) is the centre asked for (the jittered box's); under "ostrack" the pixels are cut from the rounded
    `origin` and flip and rotation act on the finished crop (`turn`), see the module docstring.
    """

    cx: float
    cy: float
    side: float
    out_size: int
    hflip: bool = False
    angle: float = 0.0
    convention: str = "exact"  # a geometric primitive: runs take theirs from PairConfig / TrackingParams

    def __post_init__(self) -> None:
        check_convention(self.convention)

    @property
    def turned(self) -> bool:
        return self.hflip or self.angle != 0.0

    def origin(self) -> tuple[float, float]:
        """Top-left source corner of the cut: cx - side / 2 ("exact"), rounded to a whole pixel ("ostrack")."""
        x1, y1 = self.cx - 0.5 * self.side, self.cy - 0.5 * self.side
        return (float(round(x1)), float(round(y1))) if self.convention == "ostrack" else (x1, y1)

    def matrix(self, reduce: int = 1) -> np.ndarray:
        """2x3 affine from continuous source coordinates to the cut's crop coordinates; source decoded 1/reduce.

        "exact": resize, flip and rotation in one. "ostrack": the resize of the rounded window only (OpenCV's
        resize samples pixel centres, so its continuous map is u = out / side * (X - x1)); `turn` follows.
        """
        return _array(self.terms(reduce))

    def terms(self, reduce: int = 1) -> Affine:
        """`matrix(reduce)` as its six numbers (`Affine`)."""
        if self.convention == "ostrack":
            x1, y1 = self.origin()
            return _affine(self.side, self.out_size, x1 + 0.5 * self.side, y1 + 0.5 * self.side, False, 0.0, reduce)
        return _affine(self.side, self.out_size, self.cx, self.cy, self.hflip, self.angle, reduce)

    def turn(self) -> np.ndarray | None:
        """2x3 affine that mirrors / turns the finished "ostrack" crop about its centre; None when there is none
        (always None under "exact", where the warp does it)."""
        terms = self.turn_terms()
        return None if terms is None else _array(terms)

    def turn_terms(self) -> Affine | None:
        """`turn()` as its six numbers (`Affine`)."""
        if self.convention != "ostrack" or not self.turned:
            return None
        half = 0.5 * self.out_size
        return _affine(self.out_size, self.out_size, half, half, self.hflip, self.angle, 1)

    def box_matrix(self) -> np.ndarray:
        """2x3 affine from source coordinates to the box label's crop coordinates (`transform_box`).

        "exact": the pixels' own map. "ostrack": OSTrack's label, c' = out / side * (c - cx) + (out - 1) / 2 about
        the unrounded centre, then `turn`.
        """
        return _array(self.box_terms())

    def box_terms(self) -> Affine:
        """`box_matrix()` as its six numbers (`Affine`)."""
        if self.convention != "ostrack":
            return self.terms()
        scale = self.out_size / self.side
        centre = 0.5 * (self.out_size - 1)
        label = (scale, 0.0, centre - scale * self.cx, 0.0, scale, centre - scale * self.cy)
        turn = self.turn_terms()
        return label if turn is None else _compose(turn, label)

    def crop_box(self, box: Sequence[float], rotated_box: str = "ellipse") -> np.ndarray:
        """`transform_box(box, self.box_matrix(), rotated_box)`, without the matrix: the label of `box` (source
        x, y, w, h at full resolution) in this window's crop pixels, float32."""
        return _transform_box(box, self.box_terms(), rotated_box)


def _array(terms: Affine) -> np.ndarray:
    """The 2x3 float64 matrix of `terms`."""
    return np.array([terms[:3], terms[3:]])


def _terms(matrix: np.ndarray) -> Affine:
    """The six numbers of a 2x3 matrix, as float64 (what numpy's arithmetic on it would promote them to)."""
    return tuple(np.asarray(matrix, dtype=np.float64).ravel().tolist())


def _diagonal(terms: Affine) -> bool:
    """Whether the affine neither turns nor shears (b = d = 0). Then each product of its linear part with a vector
    or a matrix is a sum with a zero term, exact in any order and with or without a fused multiply-add, and this
    module computes it in Python floats. numpy's `@` on 2x2 matrices is OpenBLAS's, which fuses (on this machine
    gemv gives fma(a, x, b * y)): Python's a * x + b * y differs from it in the last bit for about half of all
    inputs, so the turned affines keep numpy's `@`, bit for bit what they were."""
    return terms[1] == 0 and terms[3] == 0


def _affine(side: float, out_size: int, cx: float, cy: float, hflip: bool, angle: float, reduce: int) -> Affine:
    """Source (decoded 1/reduce) -> crop: scale out/side about (cx, cy) to the crop centre, mirrored, then turned."""
    # In scalars, not numpy 2x2 products: small numpy arrays cost microseconds each, and a pair reads ~10 of these.
    theta = math.radians(angle)
    scale = out_size / side
    c, s = scale * math.cos(theta), scale * math.sin(theta)
    mirror = -1.0 if hflip else 1.0
    # y points down, so [[c, s], [-s, c]] turns counter-clockwise on screen (OpenCV's getRotationMatrix2D);
    # the mirror negates the first column.
    a, b, d, e = c * mirror, s, -s * mirror, c
    half = 0.5 * out_size
    return a * reduce, b * reduce, half - (a * cx + b * cy), d * reduce, e * reduce, half - (d * cx + e * cy)


def _compose(outer: Affine, inner: Affine) -> Affine:
    """The affine `outer` after `inner`."""
    oa, ob, otx, od, oe, oty = outer
    ia, ib, itx, id_, ie, ity = inner
    if _diagonal(outer):
        return (oa * ia + ob * id_, oa * ib + ob * ie, (oa * itx + ob * ity) + otx,
                od * ia + oe * id_, od * ib + oe * ie, (od * itx + oe * ity) + oty)
    o, i = _array(outer), _array(inner)
    return _terms(np.concatenate([o[:, :2] @ i[:, :2], (o[:, :2] @ i[:, 2] + o[:, 2])[:, None]], axis=1))


def _pixel_centre_form(terms: Affine) -> np.ndarray:
    """OpenCV's 2x3 matrix of the continuous affine `terms`: with pixel centres at i + 0.5 on both sides, the offset
    becomes A 0.5 + t - 0.5 (its products by 0.5 are exact, so any order of the sum gives numpy's bits)."""
    a, b, tx, d, e, ty = terms
    return np.array([[a, b, a * 0.5 + b * 0.5 + tx - 0.5], [d, e, d * 0.5 + e * 0.5 + ty - 0.5]])


def crop_side(w: float, h: float, factor: float) -> int:
    """OSTrack's crop side: ceil(sqrt(w h) * factor) source pixels (0 for an empty box); PairError when the box is
    not finite or the side would exceed MAX_CROP_SIDE."""
    side = math.sqrt(max(w, 0.0) * max(h, 0.0)) * factor if math.isfinite(w) and math.isfinite(h) else math.inf
    if not side <= MAX_CROP_SIDE:
        raise PairError(f"a {w:g} x {h:g} box asks for a crop of side {side:g} px, over the limit of "
                        f"{MAX_CROP_SIDE:,} px")
    return math.ceil(side)


def jittered_window(box: Sequence[float], factor: float, out_size: int, scale_jitter: float, center_jitter: float,
                    rng: np.random.Generator, convention: str = DEFAULT_CROP_CONVENTION, hflip: bool = False,
                    angle: float = 0.0) -> CropWindow:
    """OSTrack's jitter: w, h each scaled by exp(N(0, 1) * scale_jitter), the centre moved by
    U(-0.5, 0.5) * center_jitter * sqrt(w' h') on each axis, side = ceil(sqrt(w' h') * factor); the window
    mirrored (`hflip`) and turned (`angle`) as given.

    With both jitters 0 (the template) no random number is drawn.
    """
    x, y, w, h = map(float, box.tolist() if isinstance(box, np.ndarray) else box)
    cx, cy = x + 0.5 * w, y + 0.5 * h
    if scale_jitter:
        zw, zh = rng.standard_normal(2).tolist()
        w, h = w * math.exp(zw * scale_jitter), h * math.exp(zh * scale_jitter)
    if center_jitter:
        reach = center_jitter * math.sqrt(max(w * h, 0.0))
        uw, uh = rng.random(2).tolist()
        cx, cy = cx + (uw - 0.5) * reach, cy + (uh - 0.5) * reach
    return CropWindow(cx=cx, cy=cy, side=crop_side(w, h, factor), out_size=out_size, hflip=hflip, angle=angle,
                      convention=convention)


def reduction(windows: list[CropWindow], allowed: tuple[int, ...] = (8, 4, 2)) -> int:
    """The largest JPEG decode reduction (8, 4, 2 or 1) at which every window is still downscaled, never upscaled."""
    shrink = min(w.side / w.out_size for w in windows)
    return next((r for r in allowed if r <= shrink), 1)


def warp(image: np.ndarray, matrix: np.ndarray, out_size: int) -> np.ndarray:
    """The crop: one bilinear `cv2.warpAffine`, zero outside the image."""
    return _warp(image, _terms(matrix), out_size)


def _warp(image: np.ndarray, terms: Affine, out_size: int) -> np.ndarray:
    """`warp` of the affine `terms` (continuous u = A X + t, `_pixel_centre_form` for OpenCV)."""
    return cv2.warpAffine(image, _pixel_centre_form(terms), (out_size, out_size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def ostrack_cut(image: np.ndarray, x1: int, y1: int, side: int, out_size: int, pad_budget: int = PAD_BUDGET,
                origin: tuple[int, int] = (0, 0), frame_size: tuple[int, int] | None = None) -> np.ndarray:
    """OSTrack's crop pixels: frame[y1:y1+side, x1:x1+side] with zeros outside, `cv2.resize`d to out_size.

    `image` holds the frame's pixels from `origin` (x, y) on, the frame being `frame_size` (width, height; the
    image's own when None): a region that `source_region` names gives the same crop as the whole frame.

    Zero padding starts at the frame's last column and row, not after them (OSTrack's x2_pad = x2 - W + 1), so
    the slice is taken from the frame without them. A window that holds none of those pixels is all zeros.
    OSTrack pads the window out to side x side before resizing; a padded window of more than `pad_budget` bytes
    (a box far larger than the frame: 19 GB for a 40,000 px box) is resized from the frame pixels its output
    samples instead (`_resize_taps`), which gives the same pixels in memory of the output's size.
    """
    frame_w, frame_h = (image.shape[1], image.shape[0]) if frame_size is None else frame_size
    height, width = frame_h - 1, frame_w - 1
    left, top = max(0, -x1), max(0, -y1)
    right, bottom = max(0, x1 + side - width), max(0, y1 + side - height)
    if left + right >= side or top + bottom >= side:
        return np.zeros((out_size, out_size, *image.shape[2:]), dtype=image.dtype)
    padded = bool(left or top or right or bottom)
    if padded and side > out_size and image.dtype == np.uint8 and side * side * image[0, 0].size > pad_budget:
        return _resize_taps(image, x1, y1, side, out_size, origin, (frame_w, frame_h))
    ox, oy = origin
    inner = image[y1 + top - oy : y1 + side - bottom - oy, x1 + left - ox : x1 + side - right - ox]
    if padded:
        inner = cv2.copyMakeBorder(inner, top, bottom, left, right, cv2.BORDER_CONSTANT, value=0)
    return cv2.resize(inner, (out_size, out_size), interpolation=cv2.INTER_LINEAR)


def _linear_taps(source: int, out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per output pixel of a `source` -> `out` linear downscale, as `cv2.resize` (INTER_LINEAR, 8-bit) computes
    them: the first source pixel sampled, and the fixed-point weights (sum 2048) of it and the next one.

    OpenCV's resize.cpp: f = (float)((d + 0.5) * scale - 0.5), s = floor(f), weights round((1 - (f - s)) * 2048)
    and 2048 minus that (INTER_RESIZE_COEF_BITS = 11). A downscale never samples outside the source, so there is
    no border case.
    """
    scale = 1.0 / (out / source)
    f = ((np.arange(out, dtype=np.float64) + 0.5) * scale - 0.5).astype(np.float32)
    first = np.floor(f)
    weight = np.rint((np.float32(1.0) - (f - first)) * np.float32(2048.0)).astype(np.int32)
    return first.astype(np.int64), weight, 2048 - weight


def _resize_taps(image: np.ndarray, x1: int, y1: int, side: int, out_size: int, origin: tuple[int, int],
                 frame_size: tuple[int, int]) -> np.ndarray:
    """`ostrack_cut`'s pixels for a window larger than `out_size`, without the side x side padded copy: each
    output pixel mixes the 2 x 2 window pixels `cv2.resize` samples (taken from the frame, or zero where the window
    is padding) in OpenCV's own 8-bit fixed-point arithmetic: rows weighted in 11 bits, the row sums shifted by 4,
    each column weight's product taken in its upper 16 bits, then (sum + 2) >> 2. Checked against cv2.resize by
    tests/test_crop_convention.py. `image` holds the frame's pixels from `origin` on (`ostrack_cut`)."""
    rows, row_w0, row_w1 = _linear_taps(side, out_size)
    cols, col_w0, col_w1 = _linear_taps(side, out_size)
    frame = image.reshape(*image.shape[:2], -1)
    height, width = frame_size[1] - 1, frame_size[0] - 1  # the last row and column are padding (ostrack_cut)
    ox, oy = origin

    def horizontal(row_offsets: np.ndarray) -> np.ndarray:
        """The weighted sums along x, per output column, of window rows `row_offsets`: (out, out, channels)."""
        ys = y1 + row_offsets
        total = np.zeros((out_size, out_size, frame.shape[2]), dtype=np.int32)
        for col_offsets, weight in ((cols, col_w0), (cols + 1, col_w1)):
            xs = x1 + col_offsets
            # Taps outside the frame are weighted 0 (`inside`); any pixel of the image stands in for them.
            pixels = frame[np.ix_(np.clip(ys - oy, 0, frame.shape[0] - 1),
                                  np.clip(xs - ox, 0, frame.shape[1] - 1))].astype(np.int32)
            inside = ((ys >= 0) & (ys < height))[:, None] & ((xs >= 0) & (xs < width))[None, :]
            total += pixels * (inside * weight[None, :])[:, :, None]
        return total

    upper = ((horizontal(rows) >> 4) * row_w0[:, None, None]) >> 16
    lower = ((horizontal(rows + 1) >> 4) * row_w1[:, None, None]) >> 16
    crop = np.clip((upper + lower + 2) >> 2, 0, 255).astype(np.uint8)
    return crop.reshape(out_size, out_size, *image.shape[2:])


def source_region(windows: Sequence[CropWindow], reduce: int = 1) -> tuple[int, int, int, int]:
    """The source pixels (x0, y0, x1, y1 at full resolution, ends exclusive, not clipped to the frame) that `cut`
    reads for every one of `windows` from a frame decoded at 1/`reduce`: what a region decode must give.

    "ostrack" at full resolution: the rounded window itself (flip and rotation turn the finished crop). Otherwise
    the warp's: the source bounding box of the crop's corners (jitter, flip and rotation are in the matrix), grown
    to the bilinear taps of its pixels (pixel i holds [i, i + 1]; a sample at X reads pixels floor(X - 0.5) and
    the next) and one decoded pixel more each side against OpenCV's fixed-point coordinates.
    """
    boxes = []
    for window in windows:
        if window.convention == "ostrack" and reduce == 1:
            x1, y1 = (int(v) for v in window.origin())
            boxes.append((x1, y1, x1 + int(window.side), y1 + int(window.side)))
            continue
        a, b, tx, d, e, ty = window.terms(reduce)
        det = a * e - b * d  # in scalars, as `_affine`: numpy's inverse of a 2x2 took ~0.13 ms a call
        # the crop's corners (u, v) in decoded (1/reduce) continuous coordinates, by way of u - tx and v - ty
        us, vs = (0.0 - tx, window.out_size - tx), (0.0 - ty, window.out_size - ty)
        xs = [(e * u - b * v) / det for u in us for v in vs]
        ys = [(a * v - d * u) / det for u in us for v in vs]
        if not all(math.isfinite(c) for c in xs + ys):  # a window of NaN: the warp samples nothing of the frame
            continue
        # the last tap (+1), one pixel more (+1), exclusive (+1)
        low = (math.floor(min(xs) - 0.5) - 1, math.floor(min(ys) - 0.5) - 1)
        high = (math.floor(max(xs) - 0.5) + 3, math.floor(max(ys) - 0.5) + 3)
        boxes.append((low[0] * reduce, low[1] * reduce, high[0] * reduce, high[1] * reduce))
    if not boxes:
        return 0, 0, 0, 0
    x0, y0, x1, y1 = zip(*boxes, strict=True)
    return min(x0), min(y0), max(x1), max(y1)


def cut(image: np.ndarray, window: CropWindow, reduce: int = 1, origin: tuple[int, int] = (0, 0),
        frame_size: tuple[int, int] | None = None) -> np.ndarray:
    """The crop of `window` from `image` (decoded 1/`reduce`): "exact" one warp; "ostrack" `ostrack_cut` at full
    resolution (a warp of the same window from a reduced decode), then `turn`.

    `image` may be a region of the decoded frame (`source_region`, `jpeg_region.decode_region`): its top-left
    pixel at `origin` (x, y) of a frame of `frame_size` (width, height; `image`'s own when None), decoded pixels.
    The crop is the whole frame's as long as the region holds `source_region([window], reduce)`.
    """
    if window.convention != "ostrack" or reduce != 1:
        terms = window.terms(reduce)
        if origin != (0, 0):  # u = A (X' + origin) + t for region coordinates X'
            terms = _shifted(terms, origin)
        if not image.size:  # the window misses the frame: every sample is padding
            crop = np.zeros((window.out_size, window.out_size, *image.shape[2:]), dtype=image.dtype)
        else:
            crop = _warp(image, terms, window.out_size)
        if window.convention != "ostrack":
            return crop
    else:
        x1, y1 = window.origin()
        crop = ostrack_cut(image, int(x1), int(y1), int(window.side), window.out_size, origin=origin,
                           frame_size=frame_size)
    turn = window.turn_terms()
    if turn is None:
        return crop
    if window.angle == 0.0:
        return cv2.flip(crop, 1)  # a mirror alone: exact, no resampling
    return _warp(crop, turn, window.out_size)


def _shifted(terms: Affine, origin: tuple[int, int]) -> Affine:
    """`terms` with its offset moved by A origin: the same map read from a region whose top-left is `origin`."""
    a, b, tx, d, e, ty = terms
    ox, oy = origin
    if _diagonal(terms):
        return a, b, tx + (a * ox + b * oy), d, e, ty + (d * ox + e * oy)
    matrix = _array(terms)
    matrix[:, 2] += matrix[:, :2] @ np.asarray(origin, dtype=np.float64)
    return _terms(matrix)


def cut_mask(window: CropWindow, image_hw: tuple[int, int], reduce: int = 1) -> np.ndarray:
    """`padding_mask` of the crop `cut` makes: True where a crop pixel's centre falls outside what it was cut from
    ("ostrack" at full resolution: the frame without its last column and row), turned with the crop."""
    height, width = image_hw
    if window.convention == "ostrack" and reduce == 1:
        height, width = height - 1, width - 1
    turn = window.turn_terms()
    mirrored = turn is not None and window.angle == 0.0  # a mirror alone: the columns reversed
    mask = _padding_mask(window.terms(reduce), (height, width), window.out_size, mirrored)
    if turn is None or mirrored:
        return mask
    # Pixel-centre form of `turn` (as in `warp`); outside the unturned crop is padding too.
    turned = cv2.warpAffine(mask.astype(np.uint8), _pixel_centre_form(turn), (window.out_size, window.out_size),
                            flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=1)
    return turned.astype(bool)


def transform_box(box: np.ndarray, matrix: np.ndarray, rotated_box: str = "ellipse") -> np.ndarray:
    """x, y, w, h of `box` (source pixels, full resolution) in crop pixels under `matrix` (reduce = 1).

    "ellipse": bounding box of the mapped inscribed ellipse; "corners": of the four mapped corners. Both are
    exact for flips and scaling; they differ only under rotation.
    """
    return _transform_box(box, _terms(matrix), rotated_box)


def _transform_box(box: Sequence[float], terms: Affine, rotated_box: str) -> np.ndarray:
    """`transform_box` under the affine `terms`: in Python floats where it is `_diagonal`, else in numpy."""
    x, y, w, h = map(float, box.tolist() if isinstance(box, np.ndarray) else box)
    if _diagonal(terms):  # squares as products (numpy's `linear**2` is `np.square`), not `**` (libm's pow)
        a, b, tx, d, e, ty = terms
        cx, cy = x + 0.5 * w, y + 0.5 * h
        centre = (a * cx + b * cy + tx, d * cx + e * cy + ty)
        half_w, half_h = 0.5 * w, 0.5 * h
        if rotated_box == "ellipse":
            ww, hh = half_w * half_w, half_h * half_h
            extent = (math.sqrt(a * a * ww + b * b * hh), math.sqrt(d * d * ww + e * e * hh))
        else:
            extent = (abs(a) * half_w + abs(b) * half_h, abs(d) * half_w + abs(e) * half_h)
        return np.array([centre[0] - extent[0], centre[1] - extent[1], 2 * extent[0], 2 * extent[1]],
                        dtype=np.float32)
    matrix = _array(terms)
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
    return _padding_mask(_terms(matrix), image_hw, out_size)


@cache
def _centres(out_size: int) -> np.ndarray:
    """The crop's pixel centres along an axis, 0.5 .. out_size - 0.5 (read-only, one per crop size)."""
    centres = np.arange(out_size, dtype=np.float64) + 0.5
    centres.flags.writeable = False
    return centres


def _padding_mask(terms: Affine, image_hw: tuple[int, int], out_size: int, mirrored: bool = False) -> np.ndarray:
    """`padding_mask` of the affine `terms`, its columns reversed if `mirrored`."""
    a, b, tx, d, e, ty = terms
    centres = _centres(out_size)
    height, width = image_hw
    if b == 0 and d == 0:  # no rotation: outside columns | outside rows, no 2x2 inverse
        # Each centre's source coordinate below, (c - t) / a rounded twice, is monotone in c: when the first and
        # last centres' fall inside the image, every one does (most crops), and there is no padding.
        first, last = 0.5, out_size - 0.5
        if 0 <= (first - tx) / a < width and 0 <= (last - tx) / a < width \
                and 0 <= (first - ty) / e < height and 0 <= (last - ty) / e < height:
            return np.zeros((out_size, out_size), dtype=bool)
        xs = (centres - tx) / a
        ys = (centres - ty) / e
        columns = (xs < 0) | (xs >= width)
        return np.logical_or.outer((ys < 0) | (ys >= height), columns[::-1] if mirrored else columns)
    matrix = _array(terms)
    linear, offset = matrix[:, :2], matrix[:, 2]
    inverse = np.linalg.inv(linear)
    source_offset = -inverse @ offset
    mask = np.zeros((out_size, out_size), dtype=bool)
    for axis, limit in ((0, width), (1, height)):
        coord = inverse[axis, 0] * centres[None, :] + inverse[axis, 1] * centres[:, None] + source_offset[axis]
        mask |= (coord < 0) | (coord >= limit)
    return np.ascontiguousarray(mask[:, ::-1]) if mirrored else mask


__all__ = ["CropWindow", "crop_side", "cut", "cut_mask", "jittered_window", "ostrack_cut", "padding_mask", "reduction",
           "source_region", "transform_box", "warp"]
