"""The bundled OSTrack: shapes, candidate elimination, box decoding, and weights in OSTrack's / MAE's naming."""

import math

import pytest
import torch

from uoht_data.errors import CheckpointError
from uoht_data.tracker.checkpoint import (
    load_ostrack_checkpoint,
    load_pretrained_backbone,
    read_checkpoint,
    save_checkpoint,
    tracker_from_checkpoint,
)
from uoht_data.tracker.model import (
    TrackerConfig,
    cal_bbox,
    ce_keep_rate,
    centre_template_mask,
    create_tracker,
    eliminate_candidates,
    interpolate_pos_embed,
)
from uoht_data.tracker.optim import OptimConfig, build_optimizer, build_scheduler


@pytest.fixture(autouse=True)
def _one_thread():
    """Small CPU kernels run faster, and far steadier on a shared machine, on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def base_model():
    torch.manual_seed(0)
    return create_tracker("base")


def _pair(batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.randn(batch, 3, 128, 128, generator=g), torch.randn(batch, 3, 256, 256, generator=g)


def test_tiny_output_shapes():
    torch.manual_seed(0)
    model = create_tracker("tiny").eval()
    z, x = _pair(2)
    with torch.no_grad():
        out = model(z, x, template_mask=centre_template_mask(2, 8))
    assert out["pred_boxes"].shape == (2, 1, 4)
    assert out["score_map"].shape == (2, 1, 16, 16)
    assert out["size_map"].shape == (2, 2, 16, 16)
    assert out["offset_map"].shape == (2, 2, 16, 16)
    assert float(out["score_map"].min()) > 0.0 and float(out["score_map"].max()) < 1.0
    expected = cal_bbox(out["score_map"], out["size_map"], out["offset_map"])
    torch.testing.assert_close(out["pred_boxes"][:, 0], expected)


def test_ce_drops_search_tokens_and_recovers_them_as_zeros():
    torch.manual_seed(0)
    model = create_tracker("tiny").eval()
    z, x = _pair(2)
    with torch.no_grad():
        tokens, removed = model.backbone(z, x, centre_template_mask(2, 8), None)
        out = model(z, x)
    # 256 search tokens, keep ceil(0.7 n) at each of the three CE blocks: 180, 126, 89.
    assert [r.shape[1] for r in removed] == [256 - 180, 180 - 126, 126 - 89]
    assert tokens.shape == (2, 64 + 256, 64)
    gone = torch.cat(removed, dim=1)
    for b in range(2):
        assert len(set(gone[b].tolist())) == 256 - 89
        search = tokens[b, 64:]
        assert torch.all(search[gone[b]] == 0)
        kept = torch.ones(256, dtype=torch.bool)
        kept[gone[b]] = False
        assert torch.all(search[kept].abs().sum(dim=1) > 0)
    assert out["score_map"].shape == (2, 1, 16, 16)
    with torch.no_grad():
        _, none_removed = model.backbone(z, x, None, 1.0)
    assert none_removed == []


def test_elimination_ranks_by_attention_from_masked_template_tokens():
    lens_t, lens_s = 2, 4
    attn = torch.zeros(1, 1, lens_t + lens_s, lens_t + lens_s)
    attn[0, 0, 0, lens_t:] = torch.tensor([0.9, 0.1, 0.0, 0.0])  # template token 0 looks at search 0
    attn[0, 0, 1, lens_t:] = torch.tensor([0.0, 0.1, 0.8, 0.1])  # template token 1 looks at search 2
    tokens = torch.arange(lens_t + lens_s, dtype=torch.float32).view(1, -1, 1)
    index = torch.arange(lens_s).view(1, -1)
    mask = torch.tensor([[False, True]])
    kept_tokens, kept, removed = eliminate_candidates(attn, tokens, lens_t, 0.5, index, mask)
    assert kept.tolist() == [[2, 1]]
    assert sorted(removed.tolist()[0]) == [0, 3]
    assert kept_tokens.view(-1).tolist() == [0.0, 1.0, 4.0, 3.0]  # template first, then search 2 and 1
    _, kept_all, _ = eliminate_candidates(attn, tokens, lens_t, 0.5, index, None)
    assert kept_all.tolist() == [[0, 2]]  # mean over both template tokens: 0.45, 0.4, 0.1, 0.05


def test_keep_rate_schedule_follows_ostrack():
    assert ce_keep_rate(1, 0.7) == 1.0
    assert ce_keep_rate(19, 0.7) == 1.0
    assert ce_keep_rate(20, 0.7) == pytest.approx(1.0)
    assert ce_keep_rate(60, 0.7) == pytest.approx(0.85)
    assert ce_keep_rate(40, 0.7) == pytest.approx(0.7 + 0.3 * 0.5 * (1 + math.cos(math.pi / 4)))
    assert ce_keep_rate(100, 0.7) == 0.7
    assert ce_keep_rate(300, 0.7) == 0.7


def test_centre_template_mask_is_ostrack_ctr_point():
    mask = centre_template_mask(3, 8)
    assert mask.shape == (3, 64)
    assert mask.sum(dim=1).tolist() == [1, 1, 1]
    assert mask[0].nonzero().item() == 3 * 8 + 3


def test_cal_bbox_decodes_hand_built_maps():
    score = torch.full((2, 1, 16, 16), 0.1)
    score[0, 0, 5, 9] = 0.9  # row (y) 5, column (x) 9
    score[1, 0, 15, 0] = 0.8
    g = torch.Generator().manual_seed(0)
    size = torch.rand(2, 2, 16, 16, generator=g)
    offset = torch.rand(2, 2, 16, 16, generator=g)
    size[0, :, 5, 9] = torch.tensor([0.3, 0.2])
    offset[0, :, 5, 9] = torch.tensor([0.25, 0.75])
    size[1, :, 15, 0] = torch.tensor([0.5, 0.1])
    offset[1, :, 15, 0] = torch.tensor([0.5, 0.0])
    boxes = cal_bbox(score, size, offset)
    expected = torch.tensor([[(9 + 0.25) / 16, (5 + 0.75) / 16, 0.3, 0.2], [(0 + 0.5) / 16, 15 / 16, 0.5, 0.1]])
    torch.testing.assert_close(boxes, expected)


def test_config_rejects_ce_blocks_outside_the_depth():
    with pytest.raises(ValueError, match="ce_loc"):
        TrackerConfig(depth=4, ce_loc=(3, 6, 9))
    with pytest.raises(ValueError, match="unknown tracker size"):
        create_tracker("huge")


def test_base_is_vit_b16_with_ostrack_names(base_model):
    sd = base_model.state_dict()
    expected = {
        "backbone.patch_embed.proj.weight": (768, 3, 16, 16),
        "backbone.cls_token": (1, 1, 768),
        "backbone.pos_embed": (1, 197, 768),
        "backbone.pos_embed_z": (1, 64, 768),
        "backbone.pos_embed_x": (1, 256, 768),
        "backbone.blocks.0.norm1.weight": (768,),
        "backbone.blocks.0.attn.qkv.weight": (2304, 768),
        "backbone.blocks.0.attn.qkv.bias": (2304,),
        "backbone.blocks.11.attn.proj.weight": (768, 768),
        "backbone.blocks.11.mlp.fc1.weight": (3072, 768),
        "backbone.blocks.11.mlp.fc2.weight": (768, 3072),
        "backbone.norm.bias": (768,),
        "box_head.conv1_ctr.0.weight": (256, 768, 3, 3),
        "box_head.conv1_ctr.1.running_var": (256,),
        "box_head.conv4_offset.0.weight": (32, 64, 3, 3),
        "box_head.conv5_ctr.weight": (1, 32, 1, 1),
        "box_head.conv5_offset.weight": (2, 32, 1, 1),
        "box_head.conv5_size.bias": (2,),
    }
    for name, shape in expected.items():
        assert tuple(sd[name].shape) == shape, name
    assert not any(k.startswith("backbone.blocks.12.") for k in sd)
    # ViT-B/16 body (85.8 M) + template/search embeddings + the three head towers: OSTrack-B256 is ~92 M.
    n_params = sum(p.numel() for p in base_model.parameters())
    assert 91_000_000 < n_params < 93_500_000
    ce = [i for i, blk in enumerate(base_model.backbone.blocks) if blk.keep_ratio < 1]
    assert ce == [3, 6, 9] and base_model.backbone.blocks[3].keep_ratio == 0.7


@pytest.mark.slow
def test_ostrack_checkpoint_round_trips(base_model, tmp_path):
    path = tmp_path / "OSTrack_ep0300.pth.tar"
    state = {k: v.clone() for k, v in base_model.state_dict().items()}
    state["backbone.head.weight"] = torch.zeros(3, 768)  # an extra tensor the model lacks: ignored, reported
    torch.save({"net": state, "epoch": 300, "net_type": "ostrack"}, path)
    torch.manual_seed(123)
    fresh = create_tracker("base")
    assert not torch.equal(fresh.backbone.blocks[5].attn.qkv.weight, state["backbone.blocks.5.attn.qkv.weight"])
    report = load_ostrack_checkpoint(fresh, path)
    assert report.unexpected == ("backbone.head.weight",)
    assert report.missing == ()
    for name, value in fresh.state_dict().items():
        assert torch.equal(value, state[name]), name
    assert "ignored 1: backbone.head.weight" in report.summary()


def test_wrong_shapes_and_missing_tensors_are_listed(tmp_path):
    torch.manual_seed(0)
    tiny = create_tracker("tiny")
    path = tmp_path / "tiny.pth"
    torch.save({"net": tiny.state_dict()}, path)
    wider = create_tracker("tiny", embed_dim=96, num_heads=3)
    with pytest.raises(CheckpointError, match="59 tensors have the wrong shape: .* and 39 more"):
        load_ostrack_checkpoint(wider, path)

    state = tiny.state_dict()
    state["backbone.pos_embed_x"] = torch.zeros(1, 144, 64)  # a 192 px search grid
    state["box_head.conv5_ctr.weight"] = torch.zeros(2, 8, 1, 1)
    torch.save({"net": state}, path)
    target = create_tracker("tiny")
    before = target.backbone.blocks[0].attn.qkv.weight.clone()
    with pytest.raises(CheckpointError, match="2 tensors have the wrong shape") as info:
        load_ostrack_checkpoint(target, path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert "backbone.pos_embed_x (file (1, 144, 64), model (1, 256, 64))" in message
    assert "box_head.conv5_ctr.weight (file (2, 8, 1, 1), model (1, 8, 1, 1))" in message
    assert torch.equal(target.backbone.blocks[0].attn.qkv.weight, before)  # nothing half-loaded

    state = tiny.state_dict()
    del state["box_head.conv5_size.weight"]
    torch.save({"net": state}, path)
    with pytest.raises(CheckpointError, match="missing from the file: box_head.conv5_size.weight"):
        load_ostrack_checkpoint(create_tracker("tiny"), path)

    torch.save({"state_dict": state}, path)
    with pytest.raises(CheckpointError, match="no 'net' entry; top-level keys: state_dict"):
        load_ostrack_checkpoint(create_tracker("tiny"), path)
    with pytest.raises(CheckpointError, match="not found"):
        load_ostrack_checkpoint(create_tracker("tiny"), tmp_path / "absent.pth")


def test_file_with_python_objects_is_refused(tmp_path):
    path = tmp_path / "with_settings.pth.tar"
    torch.save({"net": {}, "settings": TrackerConfig()}, path)
    with pytest.raises(CheckpointError, match="weights_only"):
        load_ostrack_checkpoint(create_tracker("tiny"), path)


def _mae_vit_b_names_and_shapes() -> dict[str, tuple[int, ...]]:
    """The encoder tensors of MAE's ViT-B/16 (`mae_pretrain_vit_base.pth`), written out from the MAE layout."""
    shapes = {
        "cls_token": (1, 1, 768),
        "pos_embed": (1, 197, 768),
        "patch_embed.proj.weight": (768, 3, 16, 16),
        "patch_embed.proj.bias": (768,),
        "norm.weight": (768,),
        "norm.bias": (768,),
    }
    per_block = {
        "norm1.weight": (768,),
        "norm1.bias": (768,),
        "attn.qkv.weight": (2304, 768),
        "attn.qkv.bias": (2304,),
        "attn.proj.weight": (768, 768),
        "attn.proj.bias": (768,),
        "norm2.weight": (768,),
        "norm2.bias": (768,),
        "mlp.fc1.weight": (3072, 768),
        "mlp.fc1.bias": (3072,),
        "mlp.fc2.weight": (768, 3072),
        "mlp.fc2.bias": (768,),
    }
    for i in range(12):
        shapes.update({f"blocks.{i}.{k}": v for k, v in per_block.items()})
    return shapes


@pytest.mark.slow
def test_mae_weights_load_into_backbone_with_interpolated_pos_embed(base_model, tmp_path):
    shapes = _mae_vit_b_names_and_shapes()
    state = {name: torch.full(shape, 0.001 * i) for i, (name, shape) in enumerate(shapes.items())}
    # A pos_embed varying only along x (columns) on the 14x14 grid: interpolation keeps it constant along y.
    ramp = torch.linspace(-1.0, 1.0, 14)
    grid = ramp.view(1, 14).expand(14, 14).reshape(1, 196, 1).expand(1, 196, 768)
    state["pos_embed"] = torch.cat([torch.zeros(1, 1, 768), grid], dim=1).contiguous()
    state["mask_token"] = torch.zeros(1, 1, 768)
    state["decoder_embed.weight"] = torch.zeros(512, 768)
    path = tmp_path / "mae_pretrain_vit_base.pth"
    torch.save({"model": state}, path)

    head_before = base_model.box_head.conv1_ctr[0].weight.clone()
    report = load_pretrained_backbone(base_model, path)
    assert report.unexpected == ("decoder_embed.weight", "mask_token")
    assert report.derived == ("backbone.pos_embed_z", "backbone.pos_embed_x")
    own = base_model.state_dict()
    for name in shapes:
        if name != "pos_embed":
            assert torch.equal(own[f"backbone.{name}"], state[name]), name
    assert torch.equal(base_model.box_head.conv1_ctr[0].weight, head_before)
    pos_x = base_model.backbone.pos_embed_x.detach().view(16, 16, 768)
    assert torch.allclose(pos_x, pos_x[:1].expand(16, 16, 768))  # constant along y
    assert pos_x[0, 0, 0] < pos_x[0, 8, 0] < pos_x[0, 15, 0]  # still increasing along x
    torch.testing.assert_close(
        base_model.backbone.pos_embed_z.detach(), interpolate_pos_embed(state["pos_embed"][:, 1:], 8)
    )
    z, x = _pair(1)
    with torch.no_grad():
        out = base_model.eval()(z, x, template_mask=centre_template_mask(1, 8))
    assert out["score_map"].shape == (1, 1, 16, 16) and torch.isfinite(out["pred_boxes"]).all()


def test_uoht_checkpoint_saves_atomically_and_restores(tmp_path):
    torch.manual_seed(0)
    model = create_tracker("tiny", head_channel=32)
    cfg = OptimConfig(epochs=10)
    optimizer = build_optimizer(model, cfg)
    scheduler = build_scheduler(optimizer, cfg)
    z, x = _pair(2)
    model(z, x)["score_map"].mean().backward()
    optimizer.step()
    scheduler.step()
    path = save_checkpoint(tmp_path / "checkpoints" / "last.pt", model, optimizer, scheduler, {"epoch": 1})
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.pt"]
    content = read_checkpoint(path)
    assert content["extra"] == {"epoch": 1}
    restored = tracker_from_checkpoint(path)
    assert restored.cfg == model.cfg
    for name, value in restored.state_dict().items():
        assert torch.equal(value, model.state_dict()[name]), name
    optimizer2 = build_optimizer(restored, cfg)
    optimizer2.load_state_dict(content["optimizer"])
    assert optimizer2.state_dict()["state"][0]["step"] == 1
    load_ostrack_checkpoint(create_tracker("tiny", head_channel=32), path)  # same `net` key as OSTrack
    torch.save({"net": model.state_dict()}, tmp_path / "plain.pth")
    with pytest.raises(CheckpointError, match="not a uoht checkpoint"):
        read_checkpoint(tmp_path / "plain.pth")
