"""OSTrack's loss: focal on the score map, GIoU and L1 on the decoded box, the Gaussian target, and that it trains."""

import math

import numpy as np
import pytest
import torch

from uoht_data.pairs.target import centre_heatmap, gaussian_radius
from uoht_data.tracker.loss import focal_loss, giou_loss, tracking_loss
from uoht_data.tracker.model import ce_keep_rate, centre_template_mask, create_tracker
from uoht_data.tracker.optim import (
    OptimConfig,
    build_optimizer,
    build_scheduler,
    clip_gradients,
    param_groups,
    uostrack_finetune,
)


@pytest.fixture(autouse=True)
def _one_thread():
    """Small CPU kernels run faster, and far steadier on a shared machine, on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_focal_loss_matches_hand_computation():
    pred = torch.tensor([[0.9, 0.2], [0.1, 0.4]])
    target = torch.tensor([[1.0, 0.5], [0.0, 0.0]])
    pos = math.log(0.9) * 0.1**2
    neg = math.log(0.8) * 0.2**2 * 0.5**4 + math.log(0.9) * 0.1**2 + math.log(0.6) * 0.4**2
    assert float(focal_loss(pred, target)) == pytest.approx(-(pos + neg) / 1, rel=1e-6)
    two_pos = torch.tensor([[1.0, 0.5], [0.0, 1.0]])
    pos2 = pos + math.log(0.4) * 0.6**2
    neg2 = math.log(0.8) * 0.2**2 * 0.5**4 + math.log(0.9) * 0.1**2
    assert float(focal_loss(pred, two_pos)) == pytest.approx(-(pos2 + neg2) / 2, rel=1e-6)
    no_pos = torch.tensor([[0.0, 0.5], [0.0, 0.0]])
    neg3 = math.log(0.1) * 0.9**2 + math.log(0.8) * 0.2**2 * 0.5**4 + math.log(0.9) * 0.1**2 + math.log(0.6) * 0.4**2
    assert float(focal_loss(pred, no_pos)) == pytest.approx(-neg3, rel=1e-6)


def test_giou_of_identical_and_disjoint_boxes():
    boxes = torch.tensor([[0.1, 0.2, 0.5, 0.6], [0.0, 0.0, 1.0, 1.0]])
    loss, iou = giou_loss(boxes, boxes.clone())
    assert float(loss) == pytest.approx(0.0, abs=1e-7) and float(iou) == pytest.approx(1.0)
    # Disjoint unit squares one apart: IoU 0, hull 3, union 2 -> GIoU -1/3, loss 4/3.
    loss, iou = giou_loss(torch.tensor([[0.0, 0.0, 1.0, 1.0]]), torch.tensor([[2.0, 0.0, 3.0, 1.0]]))
    assert float(loss) == pytest.approx(4 / 3) and float(iou) == 0.0
    # Half overlap: inter 0.5, union 1.5, hull 1.5 -> GIoU = IoU = 1/3.
    loss, iou = giou_loss(torch.tensor([[0.0, 0.0, 1.0, 1.0]]), torch.tensor([[0.5, 0.0, 1.5, 1.0]]))
    assert float(loss) == pytest.approx(2 / 3) and float(iou) == pytest.approx(1 / 3)


def test_gaussian_radius_and_centre_heatmap():
    # A 4 x 4 cell box: CenterNet's third case gives r = (-11.2 + sqrt(11.2^2 + 4 * 2.8 * 4.8)) / 2 ~= 1.09.
    assert gaussian_radius(4.0, 4.0) == pytest.approx((-11.2 + math.sqrt(11.2**2 + 4 * 2.8 * 4.8)) / 2)
    heat = centre_heatmap(np.array([0.375, 0.375, 0.25, 0.25]))
    assert heat.shape == (16, 16) and heat.dtype == np.float32
    assert heat[8, 8] == 1.0 and (heat == 1.0).sum() == 1
    sigma = 3 / 6  # radius 1 -> diameter 3
    assert heat[8, 9] == pytest.approx(math.exp(-1 / (2 * sigma**2)))
    assert heat[9, 9] == pytest.approx(math.exp(-2 / (2 * sigma**2)))
    assert heat[8, 10] == 0.0 and heat.sum() == pytest.approx(1 + 4 * math.exp(-2) + 4 * math.exp(-4), rel=1e-6)
    # x, y is the top-left corner: centre (0.3 + 0.05, 0.6 + 0.1) * 16 = (5.6, 11.2) rounds to column 6, row 11.
    batch = centre_heatmap(torch.tensor([[0.3, 0.6, 0.1, 0.2], [0.85, 0.1, 0.3, 0.3]]))
    assert isinstance(batch, torch.Tensor) and batch.shape == (2, 16, 16)
    assert batch[0, 11, 6] == 1.0 and (batch[0] == 1.0).sum() == 1
    # Centre at column 16 (outside the grid): no positive, only the Gaussian's tail on column 15.
    assert (batch[1] == 1.0).sum() == 0 and batch[1, 4, 15] > 0 and batch[1, :, :15].sum() == 0


def _synthetic_batch(batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Template: a bright square at the centre; search: the same square at a known box, on noise."""
    g = torch.Generator().manual_seed(0)
    z = torch.randn(batch, 3, 128, 128, generator=g) * 0.2
    x = torch.randn(batch, 3, 256, 256, generator=g) * 0.2
    z[:, :, 48:80, 48:80] = 2.0
    boxes = torch.zeros(batch, 4)
    for b in range(batch):
        x0, y0 = 32 + 40 * b, 160 - 30 * b
        x[b, :, y0 : y0 + 64, x0 : x0 + 64] = 2.0
        boxes[b] = torch.tensor([x0, y0, 64, 64]) / 256
    return z, x, boxes, centre_heatmap(boxes)


def test_total_is_focal_plus_2_giou_plus_5_l1():
    torch.manual_seed(0)
    model = create_tracker("tiny").eval()
    z, x, boxes, heat = _synthetic_batch(2)
    with torch.no_grad():
        out = model(z, x)
    parts = tracking_loss(out, boxes, heat)
    total = parts["loss_focal"] + 2 * parts["loss_giou"] + 5 * parts["loss_l1"]
    assert float(parts["loss"]) == pytest.approx(float(total), rel=1e-6)
    pred = out["pred_boxes"][:, 0]
    pred_xyxy = torch.cat([pred[:, :2] - pred[:, 2:] / 2, pred[:, :2] + pred[:, 2:] / 2], dim=1)
    gt_xyxy = torch.cat([boxes[:, :2], boxes[:, :2] + boxes[:, 2:]], dim=1)
    assert float(parts["loss_l1"]) == pytest.approx(float((pred_xyxy - gt_xyxy).abs().mean()), rel=1e-6)
    assert float(parts["loss_focal"]) == pytest.approx(float(focal_loss(out["score_map"], heat[:, None])), rel=1e-6)


@pytest.mark.slow
def test_a_few_steps_on_a_fixed_batch_reduce_the_loss():
    torch.manual_seed(0)
    model = create_tracker("tiny").train()
    cfg = OptimConfig()  # OSTrack's lr 4e-4, backbone x0.1, clip 0.1
    optimizer = build_optimizer(model, cfg)
    z, x, boxes, heat = _synthetic_batch(4)
    mask = centre_template_mask(4, 8)
    losses = []
    for _ in range(25):
        parts = tracking_loss(model(z, x, ce_keep_rate=ce_keep_rate(1, 0.7), template_mask=mask), boxes, heat)
        optimizer.zero_grad()
        parts["loss"].backward()
        clip_gradients(model, cfg)
        optimizer.step()
        losses.append(float(parts["loss"].detach()))
    assert all(math.isfinite(v) for v in losses)
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3])


def test_optimiser_groups_schedule_and_presets():
    model = create_tracker("tiny")
    cfg = OptimConfig()
    groups = param_groups(model, cfg)
    n_backbone = sum(1 for n, _ in model.named_parameters() if n.startswith("backbone."))
    assert [g["name"] for g in groups] == ["head", "backbone"]
    assert len(groups[1]["params"]) == n_backbone and len(groups[0]["params"]) > 0
    optimizer = build_optimizer(model, cfg)
    assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([4e-4, 4e-5])
    assert all(g["weight_decay"] == 1e-4 for g in optimizer.param_groups)
    assert cfg.lr_drop_epoch == 240 and cfg.grad_clip_norm == 0.1
    scheduler = build_scheduler(optimizer, cfg)
    lrs = []
    for _ in range(300):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs[239] == pytest.approx(4e-4) and lrs[240] == pytest.approx(4e-5) and lrs[299] == pytest.approx(4e-5)
    fine = uostrack_finetune()
    assert (fine.lr, fine.epochs, fine.lr_drop_epoch) == (4e-5, 350, 280)
    for p in model.parameters():
        p.grad = torch.ones_like(p)
    norm = clip_gradients(model, cfg)
    assert norm == pytest.approx(math.sqrt(sum(p.numel() for p in model.parameters())), rel=1e-4)
    clipped = math.sqrt(sum(float((p.grad**2).sum()) for p in model.parameters()))
    assert clipped == pytest.approx(0.1, rel=1e-3)
