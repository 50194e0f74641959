"""Weights in and out of the tracker: OSTrack's released checkpoints, MAE ViT pretraining, uoht's own checkpoints.

Every file is read with `torch.load(..., weights_only=True)`, so a file can hold only tensors and plain Python
data; nothing in it is executed. Our parameter names are OSTrack's, so loading is a direct state-dict load,
checked first so that a wrong file fails with the names that do not fit rather than a half-loaded model.
"""

import dataclasses
import os
import pickle
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from uoht_data.errors import CheckpointError
from uoht_data.tracker.model import OSTrack, TrackerConfig

# Tag of uoht's own checkpoint files; bump when their layout changes.
CHECKPOINT_FORMAT = "uoht-ostrack-1"
# Template / search position embeddings that MAE files do not have: derived from its 14x14 `pos_embed`.
_DERIVED_POS_EMBED = ("backbone.pos_embed_z", "backbone.pos_embed_x")
# How many names an error message lists before "... and N more".
_MAX_LISTED = 20


@dataclass(frozen=True)
class LoadReport:
    """What a load did: tensors copied, model tensors the file lacked, file tensors the model does not have."""

    path: Path
    loaded: tuple[str, ...]
    missing: tuple[str, ...] = ()
    unexpected: tuple[str, ...] = ()
    derived: tuple[str, ...] = ()

    def summary(self) -> str:
        """One line for logs: counts, then the names of anything missing, ignored or derived."""
        parts = [f"{self.path}: loaded {len(self.loaded)} tensors"]
        for label, names in (("missing", self.missing), ("ignored", self.unexpected), ("derived", self.derived)):
            if names:
                parts.append(f"{label} {len(names)}: {_listing(names)}")
        return "; ".join(parts)


def _listing(names: Collection[str]) -> str:
    names = sorted(names)
    more = len(names) - _MAX_LISTED
    return ", ".join(names[:_MAX_LISTED]) + (f" ... and {more} more" if more > 0 else "")


def read_weights_file(path: str | Path) -> dict[str, object]:
    """`torch.load(path, weights_only=True)` on CPU, with unreadable or unsafe files as `CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError("weights file not found", path)
    try:
        content = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # weights_only refuses arbitrary Python objects (e.g. a training run's pickled settings or meters).
        raise CheckpointError(
            "file holds Python objects other than tensors and plain data, so it is not loaded "
            f"(weights_only=True): {str(exc).splitlines()[0]}; re-save just its state dict, e.g. "
            "torch.save({'net': torch.load(f, weights_only=False)['net']}, out) with code you trust",
            path,
        ) from exc
    except (RuntimeError, EOFError, OSError, ValueError, KeyError) as exc:  # KeyError: garbage read as a pickle
        raise CheckpointError(f"cannot read weights: {exc}", path) from exc
    if not isinstance(content, dict):
        raise CheckpointError(f"expected a dict at the top of the file, found {type(content).__name__}", path)
    return content


def _state_dict_under(content: Mapping[str, object], key: str, path: Path) -> dict[str, Tensor]:
    """The tensor dict stored under `key`, or a `CheckpointError` naming the top-level keys that are there."""
    if key not in content:
        raise CheckpointError(f"no {key!r} entry; top-level keys: {_listing([str(k) for k in content])}", path)
    state = content[key]
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(f"entry {key!r} is not a dict of tensors", path)
    return dict(state)


def load_net_state(
    model: torch.nn.Module,
    state: Mapping[str, Tensor],
    path: str | Path,
    allow_missing: Collection[str] = (),
) -> LoadReport:
    """Check `state` against `model` and copy it in; nothing is copied unless every check passes.

    Wrong shapes, and model tensors absent from `state` (other than `allow_missing`), raise `CheckpointError`
    listing the names. Tensors the model does not have are skipped and reported as `unexpected`.
    """
    path = Path(path)
    own = model.state_dict()
    wrong = [
        f"{name} (file {tuple(t.shape)}, model {tuple(own[name].shape)})"
        for name, t in state.items()
        if name in own and t.shape != own[name].shape
    ]
    if wrong:
        raise CheckpointError(f"{len(wrong)} tensors have the wrong shape: {_listing(wrong)}", path)
    missing = sorted(set(own) - set(state) - set(allow_missing))
    if missing:
        raise CheckpointError(f"{len(missing)} model tensors are missing from the file: {_listing(missing)}", path)
    fitting = {name: t for name, t in state.items() if name in own}
    model.load_state_dict(fitting, strict=False)
    return LoadReport(
        path=path,
        loaded=tuple(sorted(fitting)),
        missing=tuple(sorted(set(own) - set(fitting))),
        unexpected=tuple(sorted(set(state) - set(own))),
    )


def load_ostrack_checkpoint(model: OSTrack, path: str | Path) -> LoadReport:
    """Load OSTrack's released checkpoint (e.g. `OSTrack_ep0300.pth.tar`: weights under `net`) into `model`.

    Also loads uoht's own checkpoints, which keep the weights under the same key. Every model tensor must be in
    the file with the right shape; extra file tensors are ignored and listed in the report.
    """
    path = Path(path)
    return load_net_state(model, _state_dict_under(read_weights_file(path), "net", path), path)


def load_pretrained_backbone(model: OSTrack, path: str | Path) -> LoadReport:
    """Load ViT weights pretrained on 224 px images (MAE: plain ViT names under `model`) into the backbone.

    `patch_embed.*`, `cls_token`, `pos_embed` (1 x 197 x C), `blocks.N.*` and `norm.*` go to `backbone.*`;
    template and search position embeddings are then interpolated from `pos_embed` (bicubic, as OSTrack's
    `finetune_track`). The head keeps its initialisation; decoder, mask token and classifier tensors of the
    file are ignored and reported. A file without `model` is read as a bare state dict.
    """
    path = Path(path)
    content = read_weights_file(path)
    state = _state_dict_under(content if "model" in content else {"model": content}, "model", path)
    backbone_names = {name for name in model.state_dict() if name.startswith("backbone.")}
    renamed = {f"backbone.{name}": t for name, t in state.items() if f"backbone.{name}" in backbone_names}
    allow_missing = [name for name in model.state_dict() if name not in backbone_names] + list(_DERIVED_POS_EMBED)
    report = load_net_state(model, renamed, path, allow_missing=allow_missing)
    model.backbone.derive_search_template_pos_embed()
    return dataclasses.replace(
        report,
        unexpected=tuple(sorted(name for name in state if f"backbone.{name}" not in backbone_names)),
        derived=_DERIVED_POS_EMBED,
    )


def save_checkpoint(
    path: str | Path,
    model: OSTrack,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
    extra: Mapping[str, object] | None = None,
) -> Path:
    """Write a uoht checkpoint atomically (temporary file in the same folder, then rename).

    Holds the tracker config, the weights under `net` (OSTrack's key, so `load_ostrack_checkpoint` reads it),
    optimiser and scheduler state, and `extra`: plain data or tensors only (epoch, sampler and RNG state ...),
    since it is read back with weights_only=True. Pass the bare model, not a DDP wrapper.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    content = {
        "format": CHECKPOINT_FORMAT,
        "config": dataclasses.asdict(model.cfg),
        "net": model.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "extra": dict(extra or {}),
    }
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(content, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_checkpoint(path: str | Path) -> dict[str, object]:
    """Read a uoht checkpoint (see `save_checkpoint`), checking its format tag."""
    path = Path(path)
    content = read_weights_file(path)
    if content.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"not a uoht checkpoint (format {content.get('format')!r}, expected {CHECKPOINT_FORMAT!r}); "
            "OSTrack's own files load with load_ostrack_checkpoint",
            path,
        )
    return content


def config_from_checkpoint(content: Mapping[str, object], path: str | Path) -> TrackerConfig:
    """The `TrackerConfig` a uoht checkpoint was saved with."""
    raw = content.get("config")
    if not isinstance(raw, Mapping):
        raise CheckpointError("checkpoint has no tracker config", path)
    fields = {f.name for f in dataclasses.fields(TrackerConfig)}
    unknown = sorted(set(raw) - fields)
    if unknown:
        raise CheckpointError(f"checkpoint config has unknown fields: {', '.join(unknown)}", path)
    try:
        return TrackerConfig(**raw)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint config is invalid: {exc}", path) from exc


def tracker_from_checkpoint(path: str | Path) -> OSTrack:
    """Build the tracker a uoht checkpoint describes and load its weights (for evaluation)."""
    content = read_checkpoint(path)
    model = OSTrack(config_from_checkpoint(content, path))
    load_net_state(model, _state_dict_under(content, "net", Path(path)), path)
    return model
