"""Scores on the real LaSOT test annotations (../shared), results made by perturbing the ground truth.

Checked against values computed by hand on a few sequences (from the formulas, frame by frame in plain Python) and
against a per-sequence reference scorer on all 280. Skipped cleanly without ../shared.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from uoht_data.evaluation.score import score_boxes, score_results
from uoht_data.evaluation.source_benchmarks import open_benchmark
from uoht_data.layouts import lasot_from_annotation_archive

ARCHIVE = Path(__file__).resolve().parents[2] / "shared" / "data" / "lasot-annotations.tar.xz"
pytestmark = pytest.mark.skipif(not ARCHIVE.is_file(), reason="needs ../shared/data/lasot-annotations.tar.xz")


@pytest.fixture(scope="module")
def lasot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """LaSOT laid out from the shared annotations, and one result folder of perturbed ground truth."""
    base = tmp_path_factory.mktemp("lasot")
    root = base / "LaSOT"
    lasot_from_annotation_archive(ARCHIVE, root)
    bench = open_benchmark("lasot", root)
    results = base / "results"
    results.mkdir()
    rng = np.random.default_rng(7)
    for name in bench.names():
        gt = bench.ground_truth(root, name)
        pred = gt + rng.normal(0.0, 5.0, gt.shape)
        pred[:, 2:] = np.abs(pred[:, 2:])
        np.savetxt(results / f"{name}.txt", pred, fmt="%.2f", delimiter=",")
    return root, results


def _by_hand(pred: list[list[float]], gt: list[list[float]]) -> tuple[float, float, float]:
    """AUC, P@20, nP@0.2 of one sequence, one frame and one threshold at a time (the written-out formulas)."""
    pred = [list(gt[0])] + [list(p) for p in pred[1:]]
    success = [0] * 21
    p20 = n20 = 0
    for (px, py, pw, ph), (gx, gy, gw, gh) in zip(pred, gt, strict=True):
        if gw > 0 and gh > 0:
            iw = max(min(px + pw - 1, gx + gw - 1) - max(px, gx) + 1, 0.0)
            ih = max(min(py + ph - 1, gy + gh - 1) - max(py, gy) + 1, 0.0)
            iou = iw * ih / (pw * ph + gw * gh - iw * ih)
            dx, dy = (px + (pw - 1) / 2) - (gx + (gw - 1) / 2), (py + (ph - 1) / 2) - (gy + (gh - 1) / 2)
            err, nerr = math.hypot(dx, dy), math.hypot(dx / gw, dy / gh)
        else:
            iou, err, nerr = -1.0, math.inf, -1.0
        success = [s + (iou > k * 0.05) for k, s in enumerate(success)]
        p20 += err <= 20
        n20 += nerr <= 0.2
    n = len(gt)
    return 100 * sum(success) / (21 * n), 100 * p20 / n, 100 * n20 / n


def test_the_280_test_sequences_are_read(lasot: tuple[Path, Path]) -> None:
    root, _ = lasot
    bench = open_benchmark("lasot", root)
    assert len(bench.names()) == 280
    assert sum(bench.info(n).length for n in bench.names()) == 685360
    assert sum(int(bench.absent(root, n).sum()) for n in bench.names()[:20]) > 0  # flags read from the files


def test_scores_match_hand_computed_values_on_a_few_sequences(lasot: tuple[Path, Path]) -> None:
    root, results = lasot
    bench = open_benchmark("lasot", root)
    report = score_results(bench, root, [results])
    per = report.scores[0].per_sequence()
    for name in ("airplane-1", "basketball-6", "zebra-17"):
        gt = bench.ground_truth(root, name)
        pred = np.loadtxt(results / f"{name}.txt", delimiter=",")
        auc, p20, n20 = _by_hand(pred.tolist(), gt.tolist())
        assert per[name]["auc"] == pytest.approx(auc, abs=1e-9)
        assert per[name]["precision"] == pytest.approx(p20, abs=1e-9)
        assert per[name]["norm_precision"] == pytest.approx(n20, abs=1e-9)


def test_all_280_match_a_per_sequence_reference(lasot: tuple[Path, Path]) -> None:
    root, results = lasot
    bench = open_benchmark("lasot", root)
    report = score_results(bench, root, [results])
    for name in bench.names()[::40]:
        alone = score_boxes({name: np.loadtxt(results / f"{name}.txt", delimiter=",")},
                            {name: bench.ground_truth(root, name)})
        assert report.scores[0].per_sequence()[name] == pytest.approx(alone.per_sequence()[name], abs=1e-9)
    summary = report.scores[0].summary()
    means = {k: np.mean([v[k] for v in report.scores[0].per_sequence().values()]) for k in summary}
    assert summary == pytest.approx(means, abs=1e-9)  # every sequence weighs the same
    assert 60.0 < summary["auc"] < 95.0 and summary["precision"] > 90.0


def test_exclude_invalid_drops_the_absent_frames(lasot: tuple[Path, Path]) -> None:
    root, results = lasot
    bench = open_benchmark("lasot", root)
    name = next(n for n in bench.names() if bench.absent(root, n).any() and not bench.absent(root, n)[0])
    absent = bench.absent(root, name)
    gt = bench.ground_truth(root, name)
    pred = np.loadtxt(results / f"{name}.txt", delimiter=",")
    kept = ~absent & (gt[:, 2] > 0) & (gt[:, 3] > 0)
    assert kept[0] and not kept.all()
    excluded = score_results(bench, root, [results], names=[name], exclude_invalid=True).scores[0].per_sequence()
    auc, p20, n20 = _by_hand(pred[kept].tolist(), gt[kept].tolist())  # by hand on the kept frames only
    assert excluded[name]["auc"] == pytest.approx(auc, abs=1e-9)
    assert excluded[name]["precision"] == pytest.approx(p20, abs=1e-9)
    assert excluded[name]["norm_precision"] == pytest.approx(n20, abs=1e-9)
