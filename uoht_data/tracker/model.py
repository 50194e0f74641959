"""OSTrack (Ye et al., ECCV 2022): a one-stream ViT with candidate elimination and a centre head.

Re-implemented from the paper. Parameter names follow OSTrack's released checkpoints (`backbone.*`, `box_head.*`)
so that `OSTrack_ep0300.pth.tar` and MAE ViT weights load as plain state dicts (see `checkpoint.py`).
"""

import dataclasses
import math
from dataclasses import dataclass
from types import MappingProxyType

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass(frozen=True)
class TrackerConfig:
    """Architecture of one tracker; the defaults are OSTrack's `vitb_256_mae_ce_32x4_ep300` (ViT-B/16)."""

    embed_dim: int = 768  # ViT-B/16 (OSTrack MODEL.BACKBONE.TYPE vit_base_patch16_224_ce)
    depth: int = 12  # ViT-B/16
    num_heads: int = 12  # ViT-B/16
    mlp_ratio: float = 4.0  # ViT-B/16
    qkv_bias: bool = True  # ViT-B/16
    drop_path_rate: float = 0.1  # OSTrack TRAIN.DROP_PATH_RATE
    patch_size: int = 16  # OSTrack MODEL.BACKBONE.STRIDE
    template_size: int = 128  # OSTrack DATA.TEMPLATE.SIZE
    search_size: int = 256  # OSTrack DATA.SEARCH.SIZE
    pretrain_grid: int = 14  # MAE ViT-B/16 at 224 px: a 14x14 patch grid, pos_embed 1x197x768 (with cls)
    ce_loc: tuple[int, ...] = (3, 6, 9)  # OSTrack MODEL.BACKBONE.CE_LOC (0-based block indices)
    ce_keep_ratio: tuple[float, ...] = (0.7, 0.7, 0.7)  # OSTrack MODEL.BACKBONE.CE_KEEP_RATIO
    head_channel: int = 256  # OSTrack MODEL.HEAD.NUM_CHANNELS (CenterPredictor `channel`)

    def __post_init__(self) -> None:
        # Lists (from TOML or JSON) become tuples so that the config stays hashable and compares equal.
        object.__setattr__(self, "ce_loc", tuple(int(i) for i in self.ce_loc))
        object.__setattr__(self, "ce_keep_ratio", tuple(float(r) for r in self.ce_keep_ratio))
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")
        for name in ("template_size", "search_size"):
            if getattr(self, name) % self.patch_size:
                raise ValueError(f"{name} {getattr(self, name)} is not a multiple of patch_size {self.patch_size}")
        if len(self.ce_loc) != len(self.ce_keep_ratio):
            raise ValueError(f"ce_loc {self.ce_loc} and ce_keep_ratio {self.ce_keep_ratio} differ in length")
        if any(not 0 <= i < self.depth for i in self.ce_loc) or len(set(self.ce_loc)) != len(self.ce_loc):
            raise ValueError(f"ce_loc {self.ce_loc} must be distinct block indices in [0, {self.depth})")
        if any(not 0.0 < r <= 1.0 for r in self.ce_keep_ratio):
            raise ValueError(f"ce_keep_ratio {self.ce_keep_ratio} must lie in (0, 1]")
        if self.head_channel % 8:
            raise ValueError(f"head_channel {self.head_channel} must be a multiple of 8 (the head halves it 3 times)")

    @property
    def feat_sz(self) -> int:
        """Side of the search token grid and of the score map (16 for 256 px at stride 16)."""
        return self.search_size // self.patch_size

    @property
    def template_feat_sz(self) -> int:
        """Side of the template token grid (8 for 128 px at stride 16)."""
        return self.template_size // self.patch_size


# The sizes `create_tracker` knows. `tiny` keeps OSTrack's crops, stride, head layout and CE pattern (one CE block
# at each quarter of the depth, as 3/6/9 of 12) but is 64 wide, 4 deep, 2 heads, head channel 64 (0.45 M parameters;
# ~70 training pairs/s on one CPU core), so that a CPU trains a few epochs of a test manifest in minutes.
TRACKER_SIZES: MappingProxyType[str, TrackerConfig] = MappingProxyType(
    {
        "tiny": TrackerConfig(
            embed_dim=64, depth=4, num_heads=2, drop_path_rate=0.0, ce_loc=(1, 2, 3), head_channel=64
        ),
        "base": TrackerConfig(),
    }
)


def ce_keep_rate(epoch: int, target: float, start_epoch: int = 20, warm_epochs: int = 80) -> float:
    """Search-token keep rate for a 1-based `epoch` as OSTrack schedules it (TRAIN.CE_START_EPOCH 20, CE_WARM_EPOCH 80).

    1 (no elimination) before `start_epoch`, then a half-cosine from 1 down to `target` over `warm_epochs`, then
    `target`. Pass the result as `ce_keep_rate` to `OSTrack.forward`.
    """
    if epoch < start_epoch:
        return 1.0
    if epoch >= start_epoch + warm_epochs:
        return target
    progress = (epoch - start_epoch) / warm_epochs
    return target + (1.0 - target) * 0.5 * (1.0 + math.cos(math.pi * progress))


def centre_template_mask(batch: int, template_feat_sz: int, device: torch.device | None = None) -> Tensor:
    """OSTrack's CE_TEMPLATE_RANGE 'CTR_POINT' mask: the one template token at the crop centre, (B, Lz) bool.

    The template crop is centred on the target, so this token is the target; CE ranks search tokens by the
    attention this token pays them. For an 8x8 grid it is cell (3, 3), as in OSTrack.
    """
    mask = torch.zeros(batch, template_feat_sz, template_feat_sz, dtype=torch.bool, device=device)
    centre = template_feat_sz // 2 - 1 if template_feat_sz % 2 == 0 else template_feat_sz // 2
    mask[:, centre, centre] = True
    return mask.flatten(1)


def interpolate_pos_embed(patch_pos_embed: Tensor, grid: int) -> Tensor:
    """Resize a square (1, N, C) patch position embedding to a `grid` x `grid` one, bicubic as OSTrack does."""
    _, n, c = patch_pos_embed.shape
    side = math.isqrt(n)
    if side * side != n:
        raise ValueError(f"position embedding of {n} tokens is not a square grid")
    as_map = patch_pos_embed.transpose(1, 2).reshape(1, c, side, side)
    resized = F.interpolate(as_map, size=(grid, grid), mode="bicubic", align_corners=False)
    return resized.flatten(2).transpose(1, 2)


class PatchEmbed(nn.Module):
    """Non-overlapping patches -> tokens with one strided convolution (ViT)."""

    def __init__(self, patch_size: int, embed_dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, image: Tensor) -> Tensor:
        return self.proj(image).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention; returns the attention map only when asked (CE blocks need it)."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, return_attention: bool) -> tuple[Tensor, Tensor | None]:
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        if return_attention:
            attn = (q * self.scale) @ k.transpose(-2, -1)
            attn = attn.softmax(dim=-1)
            out = attn @ v
        else:
            attn = None
            out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c)), attn


class Mlp(nn.Module):
    """Transformer feed-forward: Linear-GELU-Linear."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class DropPath(nn.Module):
    """Stochastic depth: drop a residual branch per sample with probability `p` while training."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep


def eliminate_candidates(
    attn: Tensor, tokens: Tensor, lens_t: int, keep_ratio: float, global_index: Tensor, template_mask: Tensor | None
) -> tuple[Tensor, Tensor, Tensor | None]:
    """Keep the ceil(keep_ratio * Ls) search tokens the template attends to most (OSTrack's early elimination).

    `attn` is (B, heads, L, L) over [template | search]; the score of a search token is the attention from the
    template tokens selected by `template_mask` (all when None), averaged over them and the heads. Returns the
    kept tokens (template first), the kept tokens' original search indices and the removed ones (None if none).
    """
    lens_s = attn.shape[-1] - lens_t
    lens_keep = math.ceil(keep_ratio * lens_s)
    if lens_keep >= lens_s:
        return tokens, global_index, None
    from_template = attn[:, :, :lens_t, lens_t:]
    if template_mask is None:
        score = from_template.mean(dim=(1, 2))
    else:
        weights = template_mask.to(attn.dtype)[:, None, :, None]
        count = template_mask.sum(dim=1, keepdim=True).clamp_min(1).to(attn.dtype)
        score = (from_template * weights).sum(dim=2).mean(dim=1) / count
    order = score.argsort(dim=1, descending=True)
    keep, removed = order[:, :lens_keep], order[:, lens_keep:]
    search = tokens[:, lens_t:].gather(1, keep[..., None].expand(-1, -1, tokens.shape[-1]))
    return torch.cat([tokens[:, :lens_t], search], dim=1), global_index.gather(1, keep), global_index.gather(1, removed)


class Block(nn.Module):
    """Pre-norm ViT block; with `keep_ratio` < 1 it is a CE block that drops search tokens after attention."""

    def __init__(self, cfg: TrackerConfig, drop_path: float, keep_ratio: float) -> None:
        super().__init__()
        self.keep_ratio = keep_ratio
        self.norm1 = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        self.attn = Attention(cfg.embed_dim, cfg.num_heads, cfg.qkv_bias)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        self.mlp = Mlp(cfg.embed_dim, int(cfg.embed_dim * cfg.mlp_ratio))

    def forward(
        self, x: Tensor, lens_t: int, global_index: Tensor, template_mask: Tensor | None, keep_rate: float | None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        # A forward-time keep rate overrides the block's own ratio (OSTrack's schedule); 1 disables CE.
        ratio = self.keep_ratio if keep_rate is None else keep_rate
        is_ce = self.keep_ratio < 1.0 and ratio < 1.0
        x_attn, attn = self.attn(self.norm1(x), return_attention=is_ce)
        x = x + self.drop_path(x_attn)
        removed = None
        if is_ce:
            x, global_index, removed = eliminate_candidates(attn, x, lens_t, ratio, global_index, template_mask)
        x = x + self.drop_path(self.mlp(self.norm2(x)))
        return x, global_index, removed


class VisionTransformerCE(nn.Module):
    """One-stream ViT over [template tokens | search tokens] with candidate elimination.

    `cls_token` and the 14x14 `pos_embed` of the pretrained ViT are kept (as buffers: they are not used in the
    forward pass, so they must not be parameters that DDP expects gradients for) because OSTrack's checkpoints
    carry them; `pos_embed_z` / `pos_embed_x` are the template / search embeddings interpolated from it.
    """

    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg.patch_size, d)
        self.register_buffer("cls_token", torch.zeros(1, 1, d))
        self.register_buffer("pos_embed", torch.zeros(1, 1 + cfg.pretrain_grid**2, d))
        self.pos_embed_z = nn.Parameter(torch.zeros(1, cfg.template_feat_sz**2, d))
        self.pos_embed_x = nn.Parameter(torch.zeros(1, cfg.feat_sz**2, d))
        drop_rates = torch.linspace(0, cfg.drop_path_rate, cfg.depth).tolist()
        ratios = dict(zip(cfg.ce_loc, cfg.ce_keep_ratio, strict=True))
        self.blocks = nn.ModuleList(Block(cfg, drop_rates[i], ratios.get(i, 1.0)) for i in range(cfg.depth))
        self.norm = nn.LayerNorm(d, eps=1e-6)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """ViT initialisation (truncated normal 0.02 for linears and embeddings), then derive z/x embeddings."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.trunc_normal_(self.cls_token, std=0.02)
        self.derive_search_template_pos_embed()

    @torch.no_grad()
    def derive_search_template_pos_embed(self) -> None:
        """Set pos_embed_z / pos_embed_x from the pretrained grid `pos_embed` (OSTrack's `finetune_track`)."""
        patch_pos = self.pos_embed[:, 1:]
        self.pos_embed_z.copy_(interpolate_pos_embed(patch_pos, self.cfg.template_feat_sz))
        self.pos_embed_x.copy_(interpolate_pos_embed(patch_pos, self.cfg.feat_sz))

    def forward(
        self, template: Tensor, search: Tensor, template_mask: Tensor | None, keep_rate: float | None
    ) -> tuple[Tensor, list[Tensor]]:
        """Return (B, Lz + Lx, C) normalised tokens with eliminated search tokens re-inserted as zeros at their
        original positions, and the removed search indices of each CE block that removed some."""
        z = self.patch_embed(template) + self.pos_embed_z
        x = self.patch_embed(search) + self.pos_embed_x
        b, lens_t, lens_s = x.shape[0], z.shape[1], x.shape[1]
        tokens = torch.cat([z, x], dim=1)
        global_index = torch.arange(lens_s, device=x.device).expand(b, -1)
        removed: list[Tensor] = []
        for block in self.blocks:
            tokens, global_index, removed_here = block(tokens, lens_t, global_index, template_mask, keep_rate)
            if removed_here is not None:
                removed.append(removed_here)
        tokens = self.norm(tokens)
        if removed:
            tokens = torch.cat([tokens[:, :lens_t], recover_tokens(tokens[:, lens_t:], global_index, lens_s)], dim=1)
        return tokens, removed


def recover_tokens(kept: Tensor, kept_index: Tensor, length: int) -> Tensor:
    """Scatter kept search tokens (B, K, C) back to their original indices of a zero (B, length, C) sequence."""
    out = kept.new_zeros(kept.shape[0], length, kept.shape[-1])
    return out.scatter(1, kept_index[..., None].expand(-1, -1, kept.shape[-1]), kept)


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    """3x3 conv (with bias), BatchNorm, ReLU: one stage of OSTrack's head tower (keys `.0.*` conv, `.1.*` BN)."""
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CenterPredictor(nn.Module):
    """OSTrack's centre head: three conv towers (channel, /2, /4, /8, then a 1x1 conv) for score, offset, size."""

    def __init__(self, inplanes: int, channel: int, feat_sz: int) -> None:
        super().__init__()
        self.feat_sz = feat_sz
        widths = [inplanes, channel, channel // 2, channel // 4, channel // 8]
        for branch, out in (("ctr", 1), ("offset", 2), ("size", 2)):
            for i in range(4):
                self.add_module(f"conv{i + 1}_{branch}", _conv_bn_relu(widths[i], widths[i + 1]))
            self.add_module(f"conv5_{branch}", nn.Conv2d(widths[4], out, kernel_size=1))
        # Xavier-uniform conv kernels, as OSTrack initialises its head.
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def _tower(self, x: Tensor, branch: str) -> Tensor:
        for i in range(1, 6):
            x = getattr(self, f"conv{i}_{branch}")(x)
        return x

    def forward(self, feat: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(B, C, S, S) search features -> (box (B, 4) cx,cy,w,h in [0,1], score (B,1,S,S), size, offset)."""
        # Sigmoid clamped away from 0 and 1 so that the focal loss's logs stay finite (as OSTrack/CenterNet), in
        # float32 because under bf16 autocast 1 - 1e-4 would round to 1.
        score = self._tower(feat, "ctr").float().sigmoid().clamp(1e-4, 1.0 - 1e-4)
        size = self._tower(feat, "size").float().sigmoid().clamp(1e-4, 1.0 - 1e-4)
        offset = self._tower(feat, "offset").float()
        return cal_bbox(score, size, offset), score, size, offset


def cal_bbox(score_map: Tensor, size_map: Tensor, offset_map: Tensor) -> Tensor:
    """Decode (B, 4) boxes (cx, cy, w, h normalised to the search crop) at each score map's argmax cell.

    Centre = (cell index + offset at that cell) / S with offset channel 0 = x, 1 = y; size channels are (w, h)
    already normalised to the crop. The boxes are float32 whatever the maps' dtype.
    """
    b, _, s, _ = score_map.shape
    idx = score_map.flatten(1).argmax(dim=1)
    idx_y = torch.div(idx, s, rounding_mode="floor").float()
    idx_x = (idx % s).float()
    gather = idx[:, None, None].expand(b, 2, 1)
    # float32 even under bf16 autocast: bf16 would round a centre near 0.5 to ~0.5 px of the 256 px crop.
    size = size_map.flatten(2).gather(2, gather).squeeze(-1).float()
    offset = offset_map.flatten(2).gather(2, gather).squeeze(-1).float()
    cx = (idx_x + offset[:, 0]) / s
    cy = (idx_y + offset[:, 1]) / s
    return torch.stack([cx, cy, size[:, 0], size[:, 1]], dim=1)


class OSTrack(nn.Module):
    """The tracker: `backbone` (ViT with CE) and `box_head` (centre head), named as in OSTrack's checkpoints."""

    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = VisionTransformerCE(cfg)
        self.box_head = CenterPredictor(cfg.embed_dim, cfg.head_channel, cfg.feat_sz)

    def forward(
        self,
        template: Tensor,
        search: Tensor,
        ce_keep_rate: float | None = None,
        template_mask: Tensor | None = None,
    ) -> dict[str, Tensor | list[Tensor]]:
        """Track `template` (B,3,128,128) in `search` (B,3,256,256), both ImageNet-normalised RGB.

        `ce_keep_rate` overrides the CE blocks' keep ratio (None: the configured one; 1: no elimination);
        `template_mask` (B, Lz) bool picks the template tokens whose attention ranks search tokens (None: all).
        Returns `pred_boxes` (B,1,4 cx,cy,w,h normalised), `score_map` (B,1,S,S), `size_map` (B,2,S,S: w,h),
        `offset_map` (B,2,S,S: x,y) and `removed_indexes_s` (the search tokens each CE block dropped).
        """
        tokens, removed = self.backbone(template, search, template_mask, ce_keep_rate)
        s = self.cfg.feat_sz
        feat = tokens[:, -s * s :].transpose(1, 2).reshape(tokens.shape[0], -1, s, s)
        box, score, size, offset = self.box_head(feat)
        return {
            "pred_boxes": box[:, None],
            "score_map": score,
            "size_map": size,
            "offset_map": offset,
            "removed_indexes_s": removed,
        }


def create_tracker(size: str, **overrides: object) -> OSTrack:
    """Build a randomly initialised tracker of a named size (`tiny` | `base`), with config fields overridden."""
    if size not in TRACKER_SIZES:
        raise ValueError(f"unknown tracker size {size!r}; known: {', '.join(TRACKER_SIZES)}")
    return OSTrack(dataclasses.replace(TRACKER_SIZES[size], **overrides))
