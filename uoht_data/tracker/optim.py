"""OSTrack's optimisation recipe: AdamW with a 10x smaller backbone learning rate, a step decay, gradient clipping."""

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser and schedule; defaults from OSTrack's experiments/ostrack/vitb_256_mae_ce_32x4_ep300.yaml."""

    lr: float = 4e-4  # OSTrack TRAIN.LR
    backbone_lr_multiplier: float = 0.1  # OSTrack TRAIN.BACKBONE_MULTIPLIER
    weight_decay: float = 1e-4  # OSTrack TRAIN.WEIGHT_DECAY (applied to every parameter, as OSTrack does)
    epochs: int = 300  # OSTrack TRAIN.EPOCH
    lr_drop_fraction: float = 0.8  # OSTrack TRAIN.SCHEDULER step, LR_DROP_EPOCH 240 = 80 % of 300
    lr_gamma: float = 0.1  # torch StepLR default gamma, which OSTrack keeps
    grad_clip_norm: float = 0.1  # OSTrack TRAIN.GRAD_CLIP_NORM

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if not 0.0 < self.lr_drop_fraction <= 1.0:
            raise ValueError(f"lr_drop_fraction must lie in (0, 1], got {self.lr_drop_fraction}")

    @property
    def lr_drop_epoch(self) -> int:
        """Epochs after which the learning rate is multiplied by `lr_gamma` (240 for 300 epochs)."""
        return max(1, round(self.epochs * self.lr_drop_fraction))


def uostrack_finetune(**overrides: object) -> OptimConfig:
    """UOSTrack's fine-tune recipe (the paper: lr 4e-5 for 350 epochs; the decay kept at 80 %, i.e. epoch 280)."""
    return dataclasses.replace(OptimConfig(lr=4e-5, epochs=350), **overrides)


def param_groups(model: nn.Module, cfg: OptimConfig) -> list[dict[str, object]]:
    """Two AdamW groups as in OSTrack: everything outside `backbone.` at `lr`, the backbone at lr x multiplier."""
    head, backbone = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (backbone if name.startswith("backbone.") else head).append(p)
    return [
        {"params": head, "lr": cfg.lr, "name": "head"},
        {"params": backbone, "lr": cfg.lr * cfg.backbone_lr_multiplier, "name": "backbone"},
    ]


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW over `param_groups` with OSTrack's weight decay. Pass the bare model (not a DDP wrapper)."""
    return torch.optim.AdamW(param_groups(model, cfg), lr=cfg.lr, weight_decay=cfg.weight_decay)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig) -> torch.optim.lr_scheduler.StepLR:
    """Step decay by `lr_gamma` after `lr_drop_epoch` epochs; the trainer calls `.step()` once per epoch."""
    return torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_drop_epoch, gamma=cfg.lr_gamma)


def clip_gradients(model: nn.Module, cfg: OptimConfig) -> float:
    """Clip the global gradient norm to `grad_clip_norm` (OSTrack: 0.1); returns the norm before clipping."""
    return float(torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip_norm))
