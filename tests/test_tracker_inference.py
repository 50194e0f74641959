"""OSTrack's test-time step: the crop, mapping a box back, clipping, the window, and one tracked frame."""

import math

import cv2
import numpy as np
import pytest
import torch

from uoht_data.tracker.inference import (
    Tracker,
    TrackingParams,
    clip_box,
    hann_window,
    image_to_tensor,
    map_box_back,
    sample_target,
)
from uoht_data.tracker.model import create_tracker


def _frame_with_box(box: tuple[int, int, int, int], shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    image = np.zeros((*shape, 3), dtype=np.uint8)
    x, y, w, h = box
    image[y : y + h, x : x + w] = 255
    return image


def test_crop_equals_slice_and_resize_when_aligned():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)
    # Box 20 x 20 centred at (50, 50), factor 2: crop side 40 starting at (30, 30), scaled x2 to 80.
    crop, factor = sample_target(image, (40, 40, 20, 20), 2.0, 80)
    assert factor == 2.0 and crop.shape == (80, 80, 3)
    reference = cv2.resize(image[30:70, 30:70], (80, 80), interpolation=cv2.INTER_LINEAR)
    # Equal up to fixed-point rounding, except on the outer ring where resize replicates the slice's edge and
    # the warp interpolates with the real pixels just outside it.
    assert np.abs(crop.astype(int) - reference.astype(int))[1:-1, 1:-1].max() <= 1


def test_crop_puts_the_box_at_the_centre_and_pads_with_zeros():
    image = _frame_with_box((100, 50, 40, 20))
    crop, factor = sample_target(image, (100, 50, 40, 20), 2.0, 128)
    side = math.ceil(math.sqrt(40 * 20) * 2.0)
    assert factor == pytest.approx(128 / side)
    cols = np.flatnonzero(crop[64, :, 0] > 127)
    rows = np.flatnonzero(crop[:, 64, 0] > 127)
    assert cols[0] == pytest.approx(64 - 20 * factor, abs=1) and cols[-1] == pytest.approx(64 + 20 * factor - 1, abs=1)
    assert rows[0] == pytest.approx(64 - 10 * factor, abs=1) and rows[-1] == pytest.approx(64 + 10 * factor - 1, abs=1)
    # A box at the image corner: the crop extends past the image, which reads as zeros.
    bright = np.full((240, 320, 3), 200, dtype=np.uint8)
    corner, _ = sample_target(bright, (0, 0, 20, 20), 4.0, 80)
    assert np.all(corner[:25, :25] == 0) and np.all(corner[45:, 45:] == 200)


def test_map_box_back_inverts_the_crop():
    prev = (120.0, 80.0, 40.0, 30.0)
    target = (131.0, 77.0, 52.0, 36.0)
    image = _frame_with_box(tuple(int(v) for v in target))
    crop, factor = sample_target(image, prev, 4.0, 256)
    cols = np.flatnonzero(crop.max(axis=(0, 2)) > 127)
    rows = np.flatnonzero(crop.max(axis=(1, 2)) > 127)
    x0, x1, y0, y1 = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
    found = [(x0 + x1) / 2 / 256, (y0 + y1) / 2 / 256, (x1 - x0) / 256, (y1 - y0) / 256]
    back = map_box_back(found, prev, factor, 256)
    assert back == pytest.approx(list(target), abs=1.0)
    # Exactly: a box's crop coordinates u = factor * (X - crop origin) map back to X.
    side = 256 / factor
    origin = (prev[0] + prev[2] / 2 - side / 2, prev[1] + prev[3] / 2 - side / 2)
    cx = (target[0] + target[2] / 2 - origin[0]) * factor / 256
    cy = (target[1] + target[3] / 2 - origin[1]) * factor / 256
    exact = map_box_back([cx, cy, target[2] * factor / 256, target[3] * factor / 256], prev, factor, 256)
    assert exact == pytest.approx(list(target), abs=1e-9)


def test_clip_box_keeps_a_margin_inside_the_image():
    assert clip_box([500, 10, 20, 20], 200, 300) == [290, 10, 10, 20]
    assert clip_box([-50, -50, 30, 30], 200, 300) == [0, 0, 10, 10]
    assert clip_box([280, 190, 50, 50], 200, 300) == [280, 190, 20, 10]
    assert clip_box([10, 20, 30, 40], 200, 300) == [10, 20, 30, 40]
    assert clip_box([-5, 0, 3, 3], 200, 300, margin=0) == [0, 0, 0, 3]


def test_hann_window_is_ostrack_centred_cosine():
    w = hann_window(16)
    assert w.shape == (16, 16)
    one_d = 0.5 * (1 - np.cos(2 * np.pi * np.arange(1, 17) / 17))
    np.testing.assert_allclose(w, np.outer(one_d, one_d), rtol=1e-6)
    assert w.min() > 0 and np.allclose(w, w.T) and np.allclose(w, w[::-1, ::-1])
    assert w.argmax() == 7 * 16 + 7 and w[7, 8] == w[8, 7] == w[8, 8] == w[7, 7]


def test_image_to_tensor_normalises_rgb():
    crop = np.zeros((4, 4, 3), dtype=np.uint8)
    crop[..., 0] = 255
    t = image_to_tensor(crop)
    assert t.shape == (1, 3, 4, 4)
    assert float(t[0, 0, 0, 0]) == pytest.approx((1 - 0.485) / 0.229)
    assert float(t[0, 2, 0, 0]) == pytest.approx((0 - 0.406) / 0.225)


def test_tracker_step_decodes_the_windowed_peak_and_maps_it_back():
    torch.manual_seed(0)
    model = create_tracker("tiny")
    # Make the head constant: uniform score (the window then picks cell (7, 7)), size 0.25, offset 0.5.
    with torch.no_grad():
        for branch, bias in (("ctr", 0.0), ("size", math.log(0.25 / 0.75)), ("offset", 0.5)):
            conv = getattr(model.box_head, f"conv5_{branch}")
            conv.weight.zero_()
            conv.bias.fill_(bias)
    tracker = Tracker(model, TrackingParams())
    first = _frame_with_box((100, 80, 40, 40))
    tracker.initialize(first, (100, 80, 40, 40))
    box, raw = tracker.track(first)
    # Crop side ceil(40 * 4) = 160 around centre (120, 100); cell 7 + 0.5 -> 7.5 / 16 * 160 = 75 px from its origin.
    assert box == pytest.approx([95.0, 75.0, 40.0, 40.0], abs=1e-4)
    assert raw["resize_factor"] == pytest.approx(256 / 160)
    assert raw["prev_box"] == [100.0, 80.0, 40.0, 40.0]
    assert raw["score_map"].shape == (1, 1, 16, 16)
    window = torch.from_numpy(hann_window(16))
    torch.testing.assert_close(raw["response"][0, 0], raw["score_map"][0, 0] * window)
    box2, _ = tracker.track(first)
    assert box2 == pytest.approx([90.0, 70.0, 40.0, 40.0], abs=1e-4)  # each step: half a cell (5 px) up-left


def test_tracker_requires_initialize():
    with pytest.raises(RuntimeError, match="before initialize"):
        Tracker(create_tracker("tiny")).track(np.zeros((64, 64, 3), dtype=np.uint8))
