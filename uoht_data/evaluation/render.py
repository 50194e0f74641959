"""Seeing the tracking: one MP4 per sequence with the ground truth, the tracked box and MBPP's choice.

Colours (BGR): ground truth green, the tracker's own box (OSTrack's windowed maximum, DBPP) yellow; with MBPP its
chosen box is magenta, and frames where it overrode the tracker's box are marked "MBPP override". Without MBPP the
tracked box is the DBPP box. Written with OpenCV's `VideoWriter` (MPEG-4 Part 2, `mp4v`: in every OpenCV wheel)
to a temporary file that is renamed when complete.
"""

from pathlib import Path

import cv2
import numpy as np

from uoht_data.errors import BenchmarkError
from uoht_data.evaluation.benchmarks import BenchmarkSequence
from uoht_data.evaluation.results import commit_file, partial_path
from uoht_data.images import read_image

RENDER_FPS = 30.0  # UOT100 / UTB180 videos are 30 frames per second
GROUND_TRUTH_COLOUR = (0, 200, 0)
TRACKER_COLOUR = (0, 220, 255)
MBPP_COLOUR = (255, 0, 255)
_SAME_BOX = 1e-3  # px: MBPP kept the tracker's box


def _draw_box(image: np.ndarray, box: np.ndarray, colour: tuple[int, int, int], thickness: int) -> None:
    """An x, y, w, h box as a rectangle (a box without size or with NaNs is not drawn)."""
    x, y, w, h = (float(v) for v in box)
    if not (np.isfinite([x, y, w, h]).all() and w > 0 and h > 0):
        return
    cv2.rectangle(image, (round(x), round(y)), (round(x + w - 1), round(y + h - 1)), colour, thickness)


def _legend(image: np.ndarray, index: int, mbpp: bool, override: bool) -> None:
    """Frame number and what each colour is, top-left, on a dark strip so it reads over any frame."""
    entries = [("gt", GROUND_TRUTH_COLOUR), ("tracker", TRACKER_COLOUR)] + ([("MBPP", MBPP_COLOUR)] if mbpp else [])
    cv2.rectangle(image, (0, 0), (image.shape[1], 14), (0, 0, 0), -1)
    x = 2
    for text, colour in [(f"#{index + 1}", (255, 255, 255)), *entries]:
        cv2.putText(image, text, (x, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1, cv2.LINE_AA)
        x += 8 * len(text) + 6
    if override:
        cv2.putText(image, "MBPP override", (x, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, MBPP_COLOUR, 1, cv2.LINE_AA)


def render_sequence(path: Path, sequence: BenchmarkSequence, boxes: np.ndarray, top1: np.ndarray | None,
                    fps: float = RENDER_FPS) -> Path:
    """Write `path` (.mp4): every frame of `sequence` with its ground truth and boxes.

    `boxes`: the reported box per frame; `top1`: the tracker's own box per frame when MBPP chose `boxes` (None
    without MBPP). Frames of another size than the first are resized to it (a video has one frame size).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = partial_path(path)
    first = read_image(sequence.frames[0])
    if first is None:
        raise BenchmarkError(f"sequence {sequence.name}: cannot read frame image", sequence.frames[0])
    height, width = first.shape[:2]
    writer = cv2.VideoWriter(str(temporary), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise BenchmarkError("OpenCV cannot open an MP4 (mp4v) video writer here", path)
    try:
        for index, frame_path in enumerate(sequence.frames):
            image = first if index == 0 else read_image(frame_path)
            if image is None:
                raise BenchmarkError(f"sequence {sequence.name}: cannot read frame image", frame_path)
            if image.shape[:2] != (height, width):
                image = cv2.resize(image, (width, height))
            image = np.ascontiguousarray(image)
            override = False
            if top1 is None:
                _draw_box(image, boxes[index], TRACKER_COLOUR, 2)
            else:
                _draw_box(image, top1[index], TRACKER_COLOUR, 1)
                _draw_box(image, boxes[index], MBPP_COLOUR, 2)
                override = bool(np.abs(top1[index] - boxes[index]).max() > _SAME_BOX)
            _draw_box(image, sequence.ground_truth[index], GROUND_TRUTH_COLOUR, 2)  # on top: where the target is
            _legend(image, index, top1 is not None, override)
            writer.write(image)
    finally:
        writer.release()
    commit_file(temporary, path)
    return path


__all__ = ["GROUND_TRUTH_COLOUR", "MBPP_COLOUR", "RENDER_FPS", "TRACKER_COLOUR", "render_sequence"]
