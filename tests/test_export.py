"""ONNX export: onnxruntime's maps equal torch's (tiny, CE on and off), the check that refuses a bad export, the
metadata that lets a file track on its own, the ONNX StreamTracker, and the message when [deploy] is missing."""

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import CheckFailed, DeployError
from uoht_data.evaluation.benchmarks import read_boxes
from uoht_data.evaluation.synthetic import write_lookalike_benchmark
from uoht_data.tracker import StreamTracker
from uoht_data.tracker.checkpoint import save_checkpoint, tracker_from_checkpoint
from uoht_data.tracker.model import create_tracker

ort = pytest.importorskip("onnxruntime")

from uoht_data.tracker.export import (  # noqa: E402
    PARITY_TOLERANCE,
    OnnxForward,
    TrackingForward,
    check_inputs,
    export_onnx,
    max_abs_difference,
    onnx_session,
    serialise_onnx,
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(1)
    return save_checkpoint(tmp_path_factory.mktemp("export") / "tiny.pt", create_tracker("tiny"))


@pytest.mark.parametrize("keep_rate", [None, 1.0], ids=["ce-checkpoint", "ce-off"])
def test_onnxruntime_maps_equal_torch_on_fresh_inputs(checkpoint: Path, tmp_path: Path, keep_rate: float | None
                                                      ) -> None:
    model = tracker_from_checkpoint(checkpoint)
    report = export_onnx(model, tmp_path / "m.onnx", keep_rate=keep_rate)
    assert report.path.stat().st_size == report.bytes and max(report.max_abs_difference.values()) <= 1e-4
    # Inputs the export check did not see: the graph is not specialised to them.
    forward = OnnxForward.from_file(report.path)
    assert forward.cfg == model.cfg and forward.keep_rate == keep_rate
    differences = max_abs_difference(forward.session, TrackingForward(model, keep_rate), *check_inputs(model.cfg, 7))
    assert set(differences) == {"score_map", "size_map", "offset_map"}
    assert max(differences.values()) <= PARITY_TOLERANCE


def test_ce_graph_really_eliminates_and_differs_from_ce_off(checkpoint: Path) -> None:
    """The two exports are different graphs: keep rate 0.7 drops tokens (its maps differ from CE off)."""
    model = tracker_from_checkpoint(checkpoint)
    inputs = check_inputs(model.cfg, 3)
    with torch.inference_mode():
        with_ce = TrackingForward(model, None)(*inputs)[0]
        without = TrackingForward(model, 1.0)(*inputs)[0]
    assert float((with_ce - without).abs().max()) > 1e-3


def test_a_failing_parity_check_writes_nothing(checkpoint: Path, tmp_path: Path) -> None:
    target = tmp_path / "m.onnx"
    with pytest.raises(CheckFailed, match="differs from torch's") as caught:
        export_onnx(tracker_from_checkpoint(checkpoint), target, tolerance=1e-12)
    assert not target.exists() and list(tmp_path.iterdir()) == []
    assert "m.onnx" in str(caught.value)


def test_a_foreign_onnx_file_is_one_line(tmp_path: Path) -> None:
    bogus = tmp_path / "x.onnx"
    bogus.write_bytes(b"not a model")
    with pytest.raises(DeployError, match="onnxruntime cannot load"):
        OnnxForward.from_file(bogus)
    with pytest.raises(DeployError, match="not found"):
        OnnxForward.from_file(tmp_path / "none.onnx")


def test_onnx_stream_tracks_like_torch(checkpoint: Path, tmp_path: Path) -> None:
    names = write_lookalike_benchmark(tmp_path / "b", num_sequences=1, seed=5, num_frames=10)
    folder = tmp_path / "b" / names[0] / "imgs"
    frames = [cv2.imread(str(p)) for p in sorted(folder.iterdir(), key=lambda p: int(p.stem))]
    box = read_boxes(tmp_path / "b" / names[0] / "groundtruth_rect.txt")[0]
    onnx_file = export_onnx(tracker_from_checkpoint(checkpoint), tmp_path / "m.onnx").path
    runs = []
    for backend, path in (("torch", None), ("onnx", onnx_file), ("onnx", None)):
        stream = StreamTracker.from_checkpoint(checkpoint, backend=backend, onnx=path)
        stream.initialize(frames[0], box)
        runs.append(np.array([stream.track(f).box for f in frames[1:]]))
    # Map differences of ~1e-6 move a box by far less than a pixel (1e-2 px bound over 9 frames).
    np.testing.assert_allclose(runs[1], runs[0], atol=1e-2)
    np.testing.assert_array_equal(runs[1], runs[2])


def test_an_onnx_file_from_another_tracker_is_refused(checkpoint: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    other = create_tracker("tiny", head_channel=32)
    onnx_file = export_onnx(other, tmp_path / "other.onnx").path
    with pytest.raises(DeployError, match="another tracker"):
        StreamTracker.from_checkpoint(checkpoint, backend="onnx", onnx=onnx_file)


def test_uoht_export_writes_a_checked_file_with_the_checkpoints_convention(tmp_path: Path) -> None:
    torch.manual_seed(1)
    checkpoint = save_checkpoint(tmp_path / "o.pt", create_tracker("tiny"), crop_convention="ostrack")
    target = tmp_path / "deep" / "m.onnx"
    result = CliRunner().invoke(app, ["export", str(checkpoint), "--onnx", str(target), "--keep-rate", "1.0"],
                                env={"COLUMNS": "40"})
    assert result.exit_code == 0, result.output
    assert "max abs: score_map" in result.stdout and f"wrote {target}" in result.stdout.replace("\n", "")
    forward = OnnxForward(onnx_session(target))
    assert (forward.keep_rate, forward.crop_convention) == (1.0, "ostrack")
    # The file alone tracks as the checkpoint does: same convention, CE off in both.
    frame = np.full((96, 128, 3), 80, np.uint8)
    cv2.rectangle(frame, (50, 40), (70, 52), (40, 140, 235), -1)
    stream = StreamTracker.from_onnx(target, mbpp=False)
    stream.initialize(frame, (50.3, 40.2, 20.5, 12.4))
    model = tracker_from_checkpoint(checkpoint)
    reference = StreamTracker.from_forward(OnnxForward(onnx_session(serialise_onnx(model, keep_rate=1.0,
                                                                                  crop_convention="ostrack"))), False)
    reference.initialize(frame, (50.3, 40.2, 20.5, 12.4))
    assert stream.track(frame).box == reference.track(frame).box


@pytest.mark.parametrize("args", [["export", "{ckpt}", "--onnx", "{tmp}/m.onnx"],
                                  ["track", "{tmp}", "--checkpoint", "{ckpt}", "--init", "1,1,5,5", "--backend",
                                   "onnx"]], ids=["export", "track"])
def test_without_the_deploy_extra_the_commands_say_how_to_install_it(checkpoint: Path, tmp_path: Path,
                                                                      args: list[str]) -> None:
    # An interpreter where onnxruntime cannot be imported (None in sys.modules makes `import` raise ImportError).
    code = "import sys; sys.modules['onnxruntime'] = None; from uoht_cli.app import main; " \
           "sys.argv = ['uoht'] + sys.argv[1:]; main()"
    argv = [a.format(ckpt=checkpoint, tmp=tmp_path) for a in args]
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "COLUMNS": "40"})
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'uoht[deploy]'" in lines[0] and "onnxruntime" in lines[0]
