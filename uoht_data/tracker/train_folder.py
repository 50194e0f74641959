"""A run folder on disk: opening it for a new or resumed run, and placing its checkpoints (`last.pt`, epochs)."""

import dataclasses
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from uoht_data.errors import TrainError
from uoht_data.tracker.checkpoint import read_checkpoint
from uoht_data.tracker.train_config import RESUME_FIXED, TrainConfig


def link_or_copy(src: Path, dst: Path) -> None:
    """Make `dst` the same file as `src` atomically: a hard link where the file system allows it, else a copy."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def check_resume(saved: Mapping[str, object], config: TrainConfig, path: Path) -> None:
    current = dataclasses.asdict(config)
    changed = [f"{key} ({saved.get(key)!r} -> {current[key]!r})" for key in RESUME_FIXED
               if saved.get(key) != current[key]]
    if changed:
        raise TrainError(f"cannot resume with a different {', '.join(changed)}; these fix the model and the "
                         "sample stream (epochs, lr and num_workers may change)", path)


def open_run(out: Path, resume: bool) -> dict[str, Any] | None:
    """The checkpoint to resume from (None for a new run), refusing to overwrite a run that is not resumed."""
    last = out / "last.pt"
    if out.exists() and not out.is_dir():
        raise TrainError("run folder is a file", out)
    if resume:
        if not last.is_file():
            raise TrainError("nothing to resume: no last.pt in the run folder", out)
        return read_checkpoint(last)
    if last.exists() or (out / "metrics.jsonl").exists():
        raise TrainError("run folder already holds a run; pass --resume to continue it or choose another --out", out)
    return None


__all__ = ["check_resume", "link_or_copy", "open_run"]
