"""MBPP: SORT's Kalman filter, candidate extraction from centre-head maps, NMS and the per-frame gate rule."""

import numpy as np
import pytest

from uoht_data.evaluation.benchmarks import load_benchmark
from uoht_data.evaluation.score import score_results
from uoht_data.evaluation.synthetic import lookalike_candidates, replay_candidates, write_lookalike_benchmark
from uoht_data.mbpp import BoxKalmanFilter, MotionPostProcessor, clip_box, extract_candidates, iou, nms


def test_filter_matches_sorts_numbers() -> None:
    kf = BoxKalmanFilter([100, 100, 50, 60])
    np.testing.assert_allclose(kf.predict(), [100, 100, 50, 60])
    kf.update([104, 102, 50, 60])
    np.testing.assert_allclose(np.round(kf.predict(), 4), [107.9948, 103.9974, 50, 60])


def test_predict_zeroes_area_velocity_before_the_area_turns_negative() -> None:
    kf = BoxKalmanFilter([0, 0, 10, 10])
    kf.velocity[2] = -150.0  # area 100 would become -50
    kf.predict()
    assert kf.state()[6] == 0.0
    assert kf.state()[2] == pytest.approx(100.0)


def _reference_filter(boxes: np.ndarray) -> list[np.ndarray]:
    """The textbook 7-state matrix Kalman filter with SORT's matrices: states after each predict + update."""
    f = np.eye(7)
    f[0, 4] = f[1, 5] = f[2, 6] = 1.0
    h = np.eye(4, 7)
    r = np.diag([1.0, 1.0, 10.0, 10.0])
    q = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4])
    p = np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])

    def measure(box: np.ndarray) -> np.ndarray:
        return np.array([box[0] + box[2] / 2, box[1] + box[3] / 2, box[2] * box[3], box[2] / box[3]])

    x = np.concatenate([measure(boxes[0]), np.zeros(3)])
    states = []
    for box in boxes[1:]:
        x, p = f @ x, f @ p @ f.T + q
        k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        x, p = x + k @ (measure(box) - h @ x), (np.eye(7) - k @ h) @ p
        states.append(x)
    return states


def test_filter_equals_the_full_seven_state_filter() -> None:
    rng = np.random.default_rng(3)
    steps = np.cumsum(rng.normal(0, 3, (30, 2)), axis=0)
    boxes = np.concatenate([100 + steps, 40 + rng.uniform(-5, 5, (30, 2))], axis=1)
    kf = BoxKalmanFilter(boxes[0])
    for box, expected in zip(boxes[1:], _reference_filter(boxes), strict=True):
        kf.predict()
        kf.update(box)
        np.testing.assert_allclose(kf.state(), expected, rtol=1e-9, atol=1e-9)


def test_iou_and_clip() -> None:
    assert iou([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)
    assert iou([0, 0, 10, 10], [20, 20, 5, 5]) == 0.0
    np.testing.assert_allclose(iou(np.array([[0, 0, 10, 10], [0, 0, 5, 10]]), [0, 0, 10, 10]), [1.0, 0.5])
    np.testing.assert_allclose(clip_box([-20, 5, 50, 30], (100, 40)), [0, 5, 30, 30])


def test_nms_drops_a_duplicate_and_keeps_score_order() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 0, 10, 10], [50, 50, 10, 10], [0, 0, 10, 10.5]])
    kept = nms(boxes, np.array([0.5, 0.9, 0.7, 0.8]))
    # box 0 overlaps box 1 at 90/110 = 0.82 > 0.8; box 3 overlaps box 1 at 90/115 = 0.78, so it stays.
    assert kept.tolist() == [1, 3, 2]


def _prev_and_factor() -> tuple[list[float], float]:
    # Crop of 256 px at resize factor 2 covers 128 image px, centred on (120, 60): top-left corner (56, -4).
    return [100.0, 50.0, 40.0, 20.0], 2.0


def test_extract_candidates_decodes_and_maps_back() -> None:
    score = np.full((16, 16), 0.1)
    size = np.zeros((2, 16, 16))
    offset = np.zeros((2, 16, 16))
    score[8, 4], offset[:, 8, 4], size[:, 8, 4] = 0.9, (0.5, 0.25), (0.25, 0.125)
    score[2, 10], offset[:, 2, 10], size[:, 2, 10] = 0.7, (0.0, 0.0), (0.5, 0.5)
    prev, factor = _prev_and_factor()
    boxes, scores = extract_candidates(score[None], size, offset, 2, prev_box=prev, resize_factor=factor)
    # cell (row 8, col 4): centre (4.5/16, 8.25/16) * 128 = (36, 66), size (32, 16) -> (56+36-16, -4+66-8).
    # cell (row 2, col 10): centre (80, 16), size (64, 64) -> (56+80-32, -4+16-32).
    np.testing.assert_allclose(boxes, [[76, 54, 32, 16], [104, -20, 64, 64]])
    np.testing.assert_allclose(scores, [0.9, 0.7])
    clipped, _ = extract_candidates(score, size, offset, 2, prev_box=prev, resize_factor=factor, image_size=(150, 90))
    np.testing.assert_allclose(clipped[1], [104, 0, 46, 44])


def test_extract_candidates_takes_cells_strictly_above_the_next_score() -> None:
    score = np.zeros((16, 16))
    score[0, 0], score[0, 1], score[5, 5] = 0.9, 0.8, 0.8
    maps = np.full((2, 16, 16), 0.1)
    prev, factor = _prev_and_factor()
    two, _ = extract_candidates(score, maps, maps, 2, prev_box=prev, resize_factor=factor, nms_iou=None)
    three, three_scores = extract_candidates(score, maps, maps, 3, prev_box=prev, resize_factor=factor, nms_iou=None)
    assert len(two) == 1  # the 3rd largest (0.8) ties the 2nd: only the cell strictly above it is taken
    np.testing.assert_allclose(three_scores, [0.9, 0.8, 0.8])
    np.testing.assert_allclose(three[0, :2], [56 + 0.1 / 16 * 128 - 0.1 * 64, -4 + 0.1 / 16 * 128 - 0.1 * 64])


def test_extract_candidates_nms_removes_neighbouring_cells() -> None:
    score = np.zeros((16, 16))
    score[8, 8], score[8, 9] = 0.9, 0.8
    size = np.full((2, 16, 16), 0.9)  # boxes of 115 px, shifted 8 px: IoU 0.87
    prev, factor = _prev_and_factor()
    boxes, _ = extract_candidates(score, size, np.zeros((2, 16, 16)), 2, prev_box=prev, resize_factor=factor)
    raw, _ = extract_candidates(score, size, np.zeros((2, 16, 16)), 2, prev_box=prev, resize_factor=factor,
                                nms_iou=None)
    assert len(raw) == 2 and len(boxes) == 1


def test_step_keeps_top1_when_the_gate_passes() -> None:
    post = MotionPostProcessor()
    post.initialize([100, 100, 50, 60])
    top1 = np.array([102.0, 100, 50, 60])  # IoU with the prediction (the first box) 48/52 > 0.6
    candidates = np.array([[100.0, 100, 50, 60], top1])
    out = post.step(top1, candidates, np.array([0.99, 0.5]))
    np.testing.assert_allclose(out, top1)


def test_step_picks_iou_times_score_when_the_gate_fails() -> None:
    post = MotionPostProcessor()
    post.initialize([100, 100, 50, 60])
    top1 = np.array([300.0, 300, 50, 60])
    # Products with the prediction [100, 100, 50, 60]: 0.9 * 0, 0.5 * 1, 0.7 * 44/56 = 0.55 (highest).
    candidates = np.array([top1, [100.0, 100, 50, 60], [106.0, 100, 50, 60]])
    out = post.step(top1, candidates, np.array([0.9, 0.5, 0.7]))
    np.testing.assert_allclose(out, [106, 100, 50, 60])
    # The filter was updated with the output: the next prediction moves right of the first box.
    assert post._filter is not None and post._filter.predict()[0] > 100.0


def test_step_runs_nms_before_choosing() -> None:
    post = MotionPostProcessor()
    post.initialize([100, 100, 50, 60])
    top1 = np.array([300.0, 300, 50, 60])
    # Without NMS [100,...] would win (0.6 * 1 > 0.62 * 47/53); NMS removes it under the higher-scoring [103,...].
    candidates = np.array([top1, [100.0, 100, 50, 60], [103.0, 100, 50, 60]])
    out = post.step(top1, candidates, np.array([0.9, 0.6, 0.62]))
    np.testing.assert_allclose(out, [103, 100, 50, 60])


def test_step_needs_initialize() -> None:
    with pytest.raises(RuntimeError):
        MotionPostProcessor().step(np.zeros(4), np.zeros((0, 4)), np.zeros(0))


@pytest.mark.slow
def test_mbpp_beats_max_response_on_the_lookalike_benchmark(tmp_path) -> None:
    root = tmp_path / "lookalike"
    names = write_lookalike_benchmark(root, num_sequences=6, seed=0)
    bench = load_benchmark(root / "benchmark.json")
    for rule in ("max", "mbpp"):
        out = tmp_path / rule
        out.mkdir()
        for name in names:
            boxes, scores = lookalike_candidates(root, name, n=30, seed=0)
            track = replay_candidates(bench.ground_truth(root, name)[0], boxes, scores, mbpp=rule == "mbpp")
            np.savetxt(out / f"{name}.txt", track, fmt="%.3f", delimiter=",")
    report = score_results(bench, root, [tmp_path / "max", tmp_path / "mbpp"])
    auc = {(label, subset): scores.subset(members).summary()["auc"]
           for label, scores in zip(report.labels, report.scores, strict=True)
           for subset, members in bench.subsets.items()}
    print({f"{label}/{subset}": round(value, 2) for (label, subset), value in auc.items()})
    assert auc["mbpp", "similar"] > auc["max", "similar"] + 5.0
    assert auc["mbpp", "other"] == pytest.approx(auc["max", "other"], abs=1.0)
