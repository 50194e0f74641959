"""The bundled OSTrack tracker.

model.py: the network (`create_tracker`, `TrackerConfig`); loss.py: the training objective and its heat-map
target; optim.py: AdamW, the step schedule and gradient clipping; checkpoint.py: OSTrack / MAE / uoht weights;
inference.py: the test-time tracking step (`Tracker`); train_config.py / train.py: `uoht train`'s config and
loop (`TrainConfig`, `train`).
"""
