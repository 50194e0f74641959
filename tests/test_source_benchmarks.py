"""Open-air benchmarks read by the source readers: LaSOT test (absent frames), GOT-10k val/test, TrackingNet test."""

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import BenchmarkError
from uoht_data.evaluation.score import score_results
from uoht_data.evaluation.source_benchmarks import open_benchmark
from uoht_data.layouts import write_got10k_list, write_got10k_sequence, write_lasot_sequence

BOXES = np.array([[10, 10, 20, 20]] * 4, float)
# Frame 2 is flagged fully occluded but keeps its box (most absent LaSOT frames do); frame 3 is out of view.
OCCLUSION, OUT_OF_VIEW = [0, 0, 1, 0], [0, 0, 0, 1]
# The result: frames 0, 1 perfect (frame 0 is replaced by the ground truth anyway); frames 2 and 3 miss.
RESULT = "10,10,20,20\n10,10,20,20\n80,80,5,5\n80,80,5,5\n"


def _lasot(tmp_path: Path) -> Path:
    root = tmp_path / "LaSOT"
    write_lasot_sequence(root, "airplane-1", BOXES, OCCLUSION, OUT_OF_VIEW)
    write_lasot_sequence(root, "airplane-9", BOXES)
    write_lasot_sequence(root, "airplane-2", BOXES)  # a training sequence: not in the benchmark
    return root


def test_lasot_reads_the_280_test_names_and_scores_what_is_there(tmp_path: Path) -> None:
    root = _lasot(tmp_path)
    bench = open_benchmark("lasot", root)
    assert len(bench.names()) == 280 and "airplane-2" not in bench.sequences
    assert bench.names()[:3] == ["airplane-1", "airplane-9", "airplane-13"]  # class, then number order
    assert bench.info("airplane-1").length == 4 and bench.info("airplane-13").length == 0
    results = tmp_path / "res"
    results.mkdir()
    (results / "airplane-1.txt").write_text(RESULT)
    (results / "airplane-9.txt").write_text("10,10,20,20\n" * 4)
    with pytest.raises(BenchmarkError, match="sequence airplane-13 is missing from the root"):
        score_results(bench, root, [results])
    report = score_results(bench, root, [results], skip_missing=True)
    assert len(report.skipped) == 278
    per = report.scores[0].per_sequence()
    # OSTrack's default: absent frames with a box count like any other frame. Frames 0 and 1 are perfect (IoU 1
    # passes 20 of the 21 thresholds: 1 > 1 fails), frames 2 and 3 pass none.
    assert per["airplane-1"]["auc"] == pytest.approx(100 * (2 * 20) / (4 * 21))
    excluded = score_results(bench, root, [results], skip_missing=True, exclude_invalid=True).scores[0]
    assert excluded.per_sequence()["airplane-1"]["auc"] == pytest.approx(100 * 20 / 21)  # frames 2, 3 dropped
    assert excluded.per_sequence()["airplane-9"]["auc"] == pytest.approx(100 * 20 / 21)


def test_lasot_rejected_sequence_names_its_file(tmp_path: Path) -> None:
    root = _lasot(tmp_path)
    (root / "airplane" / "airplane-9" / "out_of_view.txt").write_text("0,0\n")
    with pytest.raises(BenchmarkError, match="LaSOT test sequence airplane-9"):
        open_benchmark("lasot", root)


def test_got10k_val_and_test_and_trackingnet_test(tmp_path: Path) -> None:
    root = tmp_path / "GOT-10k"
    write_got10k_list(root, "val", ["GOT-10k_Val_000001"])
    write_got10k_sequence(root, "val", "GOT-10k_Val_000001", BOXES, meta={"object_class": "fish"},
                          images=[np.zeros((8, 8, 3), np.uint8)] * 4)
    val = open_benchmark("got10k-val", root)
    sequence = val.load_sequence(root, "GOT-10k_Val_000001")
    assert len(sequence.frames) == 4 and sequence.frames[0].name == "00000001.jpg"
    np.testing.assert_allclose(sequence.ground_truth, BOXES)

    write_got10k_list(root, "test", ["GOT-10k_Test_000001"])
    write_got10k_sequence(root, "test", "GOT-10k_Test_000001", BOXES[:1], images=[np.zeros((8, 8, 3), np.uint8)] * 3)
    test = open_benchmark("got10k-test", root)
    assert test.info("GOT-10k_Test_000001").length == 3
    sequence = test.load_sequence(root, "GOT-10k_Test_000001")
    np.testing.assert_allclose(sequence.ground_truth[0], BOXES[0])
    assert np.isnan(sequence.ground_truth[1:]).all()  # only the first box is public
    with pytest.raises(BenchmarkError, match="no public ground truth"):
        score_results(test, root, [root])

    tn = tmp_path / "TrackingNet"
    (tn / "TEST" / "anno").mkdir(parents=True)
    (tn / "TEST" / "anno" / "abc_0.txt").write_text("1,2,3,4\n")
    (tn / "TEST" / "frames" / "abc_0").mkdir(parents=True)
    for i in range(12):
        (tn / "TEST" / "frames" / "abc_0" / f"{i}.jpg").write_bytes(b"")
    sequence = open_benchmark("trackingnet-test", tn).load_sequence(tn, "abc_0")
    assert [p.name for p in sequence.frames][9:] == ["9.jpg", "10.jpg", "11.jpg"]


def test_cli_score_lasot(tmp_path: Path) -> None:
    root = _lasot(tmp_path)
    results = tmp_path / "res"
    results.mkdir()
    (results / "airplane-1.txt").write_text(RESULT)
    (results / "airplane-9.txt").write_text("10,10,20,20\n" * 4)
    done = CliRunner().invoke(app, ["score", "--benchmark", "lasot", "--root", str(root), "--results", str(results),
                                    "--skip-missing"], env={"COLUMNS": "200"})
    assert done.exit_code == 0, done.output
    assert f"{100 * (40 / 84 + 80 / 84) / 2:.2f}" in done.stdout
    bad = CliRunner().invoke(app, ["score", "--benchmark", "lasot", "--root", str(tmp_path / "none"), "--results",
                                   str(results)])
    assert bad.exit_code == 2 and "root is not a folder" in bad.stderr
