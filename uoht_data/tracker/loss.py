"""OSTrack's training objective (its centre heat-map target is `uoht_data.pairs.target.centre_heatmap`).

total = focal(score map, Gaussian target) + 2 * GIoU + 5 * L1, the boxes decoded at the predicted peak
(OSTrack TRAIN.GIOU_WEIGHT 2.0, TRAIN.L1_WEIGHT 5.0, focal weight 1).
"""

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (OSTrack's experiments/ostrack/vitb_256_mae_ce_32x4_ep300.yaml)."""

    focal: float = 1.0  # OSTrack actor: loss_weight['focal'] = 1.0
    giou: float = 2.0  # OSTrack TRAIN.GIOU_WEIGHT
    l1: float = 5.0  # OSTrack TRAIN.L1_WEIGHT


def focal_loss(pred: Tensor, target: Tensor, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss on a heat map, summed and divided by the number of positives.

    `pred` in (0, 1) and `target` share a shape; cells where target == 1 are positives, the others negatives
    down-weighted by (1 - target)^beta. With no positive the (negated) negative term alone is returned.
    """
    pred = pred.clamp(1e-6, 1.0 - 1e-6)  # finite logs; float32 resolves 1 - 1e-6
    pos = target.eq(1).to(pred.dtype)
    neg = 1.0 - pos
    pos_loss = (torch.log(pred) * (1.0 - pred) ** alpha * pos).sum()
    neg_loss = (torch.log(1.0 - pred) * pred**alpha * (1.0 - target) ** beta * neg).sum()
    num_pos = pos.sum()
    return -(pos_loss + neg_loss) / num_pos.clamp_min(1.0)


def box_cxcywh_to_xyxy(box: Tensor) -> Tensor:
    """(..., 4) centre-size boxes -> corner boxes."""
    cx, cy, w, h = box.unbind(-1)
    return torch.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], dim=-1)


def box_xywh_to_xyxy(box: Tensor) -> Tensor:
    """(..., 4) top-left-size boxes -> corner boxes."""
    x, y, w, h = box.unbind(-1)
    return torch.stack([x, y, x + w, y + h], dim=-1)


def giou_loss(pred_xyxy: Tensor, target_xyxy: Tensor) -> tuple[Tensor, Tensor]:
    """Mean (1 - generalised IoU) over (N, 4) corner boxes, and the mean IoU (Rezatofighi et al., CVPR 2019)."""
    area_p = (pred_xyxy[:, 2] - pred_xyxy[:, 0]) * (pred_xyxy[:, 3] - pred_xyxy[:, 1])
    area_t = (target_xyxy[:, 2] - target_xyxy[:, 0]) * (target_xyxy[:, 3] - target_xyxy[:, 1])
    lt = torch.maximum(pred_xyxy[:, :2], target_xyxy[:, :2])
    rb = torch.minimum(pred_xyxy[:, 2:], target_xyxy[:, 2:])
    inter = (rb - lt).clamp_min(0).prod(dim=1)
    union = area_p + area_t - inter
    iou = inter / union.clamp_min(1e-12)
    hull = torch.maximum(pred_xyxy[:, 2:], target_xyxy[:, 2:]) - torch.minimum(pred_xyxy[:, :2], target_xyxy[:, :2])
    hull_area = hull.clamp_min(0).prod(dim=1)
    giou = iou - (hull_area - union) / hull_area.clamp_min(1e-12)
    return (1.0 - giou).mean(), iou.mean()


def tracking_loss(
    outputs: Mapping[str, Tensor | list[Tensor]],
    gt_box_xywh: Tensor,
    gt_heatmap: Tensor,
    weights: LossWeights = LossWeights(),
) -> dict[str, Tensor]:
    """OSTrack's loss for one batch.

    `outputs` is `OSTrack.forward`'s dict; `gt_box_xywh` (B, 4) is the target in the search crop as x, y, w, h
    normalised to the crop; `gt_heatmap` (B, S, S) or (B, 1, S, S) is `centre_heatmap` of it. Returns `loss`
    (= focal + 2 giou + 5 l1 by default) and its parts `loss_focal`, `loss_giou`, `loss_l1`, plus `iou`
    (detached, for logging). Computed in float32 whatever the outputs' dtype (bf16 autocast).
    """
    pred = box_cxcywh_to_xyxy(outputs["pred_boxes"].reshape(-1, 4).float())
    target = box_xywh_to_xyxy(gt_box_xywh.reshape(-1, 4).float()).clamp(0.0, 1.0)
    loss_giou, iou = giou_loss(pred, target)
    loss_l1 = (pred - target).abs().mean()
    score = outputs["score_map"].float()
    loss_focal = focal_loss(score, gt_heatmap.reshape(score.shape).to(score))
    loss = weights.focal * loss_focal + weights.giou * loss_giou + weights.l1 * loss_l1
    return {"loss": loss, "loss_focal": loss_focal, "loss_giou": loss_giou, "loss_l1": loss_l1, "iou": iou.detach()}
