"""A run's metrics: RUN/metrics.jsonl (one JSON line per optimiser step, rank 0 only) and its loss plot."""

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uoht_data.tracker.loss import LossWeights

LOSS_KEYS = ("loss", "loss_focal", "loss_giou", "loss_l1", "iou")


class MetricsLog:
    """RUN/metrics.jsonl, appended one JSON line per step (rank 0 only)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = path.open("a", encoding="utf-8")

    def write(self, record: Mapping[str, object]) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def truncate_metrics(path: Path, last_step: int) -> None:
    """Drop lines logged after the checkpoint being resumed (a hard kill can leave some), atomically."""
    if not path.is_file():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    kept = [line for line in lines if line.strip() and json.loads(line)["step"] <= last_step]
    if len(kept) != len(lines):
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("".join(kept), encoding="utf-8")
        os.replace(tmp, path)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The records of a run's metrics.jsonl, in order."""
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]


def plot_losses(metrics: str | Path, png: str | Path) -> Path:
    """Write the loss curves of a run (total and weighted parts per step, epoch means, learning rate) as a PNG."""
    from matplotlib.figure import Figure  # no pyplot: no global figure state, no GUI backend

    records = read_metrics(metrics)
    weights = LossWeights()
    step = np.array([r["step"] for r in records])
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax, ax_lr = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for key, weight, label in (("loss", 1.0, "total"), ("loss_focal", weights.focal, "focal"),
                               ("loss_giou", weights.giou, f"{weights.giou:g} x GIoU"),
                               ("loss_l1", weights.l1, f"{weights.l1:g} x L1")):
        ax.plot(step, weight * np.array([r[key] for r in records]), linewidth=0.8, label=label)
    epochs = np.array([r["epoch"] for r in records])
    ends = [int(step[epochs == e].max()) for e in np.unique(epochs)]
    means = [float(np.mean([r["loss"] for r in records if r["epoch"] == e])) for e in np.unique(epochs)]
    ax.plot(ends, means, "ko-", markersize=3, linewidth=1, label="total, epoch mean")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    ax_lr.plot(step, [r["lr"] for r in records], color="tab:gray", drawstyle="steps-post")
    ax_lr.set_ylabel("lr (head)")
    ax_lr.set_xlabel("step")
    ax_lr.grid(alpha=0.3)
    png = Path(png)
    fig.savefig(png, dpi=100)
    return png


__all__ = ["LOSS_KEYS", "MetricsLog", "plot_losses", "read_metrics", "truncate_metrics"]
