"""The bundled OSTrack tracker.

model.py: the network (`create_tracker`, `TrackerConfig`); loss.py: the training objective and its heat-map
target; optim.py: AdamW, the step schedule and gradient clipping; checkpoint.py: OSTrack / MAE / uoht weights;
inference.py: the test-time tracking step (`Tracker`); train_config.py / train.py: `uoht train`'s config and
loop (`TrainConfig`, `train`); stream.py: frame-by-frame tracking of a live stream (`StreamTracker`);
export.py: the test-time forward as a checked ONNX file (`export_onnx`); frames.py: video / folder / camera
frames and the rendered output video.
"""

from importlib import import_module

# public name -> defining module, resolved on first use (PEP 562) so that importing the package stays light
_EXPORTS: dict[str, str] = {
    "StreamTracker": "uoht_data.tracker.stream",
    "TrackResult": "uoht_data.tracker.stream",
    "export_onnx": "uoht_data.tracker.export",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
