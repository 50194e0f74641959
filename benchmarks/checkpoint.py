"""Checkpoint sizes per model and the cost of uoht's integrity checks, against baselines measured in the same run.

Run: `python benchmarks/checkpoint.py [--sizes tiny base]`. Figures, per tracker size:
- bytes of `last.pt` (weights + AdamW moments + scheduler: what `--resume` needs) and of an epoch checkpoint
  (weights only), and what 300 epochs cost with an epoch checkpoint every epoch against `save_every = 10,
  keep_last = 5` (the defaults);
- `save_checkpoint` (payload SHA-256, fsync, atomic rename) against a plain `torch.save` of the same content;
- `read_checkpoint` (torch.load + checksum check) against a plain `torch.load(weights_only=True)`.
The AdamW moments are filled by one step on zero gradients (no forward pass: base on a CPU would take minutes).
"""

import argparse
import os
import tempfile
from pathlib import Path

import torch
from _shared import best_of

from uoht_data.tracker.checkpoint import read_checkpoint, save_checkpoint
from uoht_data.tracker.model import create_tracker
from uoht_data.tracker.optim import OptimConfig, build_optimizer, build_scheduler

EPOCHS = 300  # OSTrack TRAIN.EPOCH
SAVE_EVERY, KEEP_LAST = 10, 5  # TrainConfig's defaults




def measure(size: str, folder: Path, repeats: int) -> None:
    torch.manual_seed(0)
    model = create_tracker(size)
    optimizer = build_optimizer(model, OptimConfig())
    scheduler = build_scheduler(optimizer, OptimConfig())
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    optimizer.step()
    params = sum(p.numel() for p in model.parameters())
    last = save_checkpoint(folder / "last.pt", model, optimizer, scheduler)
    epoch = save_checkpoint(folder / "epoch.pt", model)
    full, weights = last.stat().st_size, epoch.stat().st_size
    kept = min(EPOCHS // SAVE_EVERY, KEEP_LAST)
    print(f"{size}: {params / 1e6:.2f}M parameters; last.pt {full / 1e6:.1f} MB, epoch checkpoint "
          f"{weights / 1e6:.1f} MB")
    print(f"  {EPOCHS} epochs: full checkpoint every epoch {EPOCHS * full / 1e9:.1f} GB; defaults (every "
          f"{SAVE_EVERY}, keep {KEEP_LAST}) {(full + kept * weights) / 1e9:.2f} GB")
    content = torch.load(last, map_location="cpu", weights_only=True)
    plain = folder / "plain.pt"
    t_save = best_of(lambda: save_checkpoint(last, model, optimizer, scheduler), repeats)
    t_plain_save = best_of(lambda: torch.save(content, plain), repeats)
    t_read = best_of(lambda: read_checkpoint(last), repeats)
    t_plain_read = best_of(lambda: torch.load(last, map_location="cpu", weights_only=True), repeats)
    print(f"  save_checkpoint {t_save:.3f} s vs torch.save {t_plain_save:.3f} s ({t_save / t_plain_save:.2f}x); "
          f"read_checkpoint {t_read:.3f} s vs torch.load {t_plain_read:.3f} s ({t_read / t_plain_read:.2f}x)")
    for path in (last, epoch, plain):
        os.remove(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "base"])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            measure(size, Path(tmp), args.repeats)


if __name__ == "__main__":
    main()
