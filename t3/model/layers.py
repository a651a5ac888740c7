"""Building blocks of the T3 network: position embeddings, patches, attention, the per-sensor encoder, the trunk.

Module and parameter names follow the weights released with the T3 paper (see shared/FOTA_FORMAT.md), so a
component's state dict is exactly the matching `.pth` file of the original `t3_{size}/` folders."""
import functools
import math

import numpy as np
import torch
import torch.nn.functional as F
from timm.layers import Attention as TimmAttention
from timm.layers import PatchEmbed
from timm.models.vision_transformer import Block
from torch import nn

from tacsim.errors import UserError


# size name -> (embedding width D, attention heads H); paper, Table "Network Sizes".
SIZES = {"tiny": (192, 3), "small": (384, 6), "medium": (768, 12), "large": (1024, 8)}
PATCH = 16
ENCODER_DEPTH = 3
TRUNK_DEPTH = 9
MLP_RATIO = 4.0
DEFAULT_IMG_SIZE = 224
MASK_RATIO_RANGE = (0.0, 1.0)   # allowed: lo <= mask_ratio < hi (the config checks the same rule)

# The original encoders used LayerNorm eps 1e-6 (ViTEncoder), the trunk and MAE decoder torch's default 1e-5.
ENCODER_LN_EPS = 1e-6
TRUNK_LN_EPS = 1e-5


# ----------------------------------------------------------------------------------------------------------
# position embeddings and patches
# ----------------------------------------------------------------------------------------------------------
def sincos_pos_embed(dim: int, grid: int) -> torch.Tensor:
    """2-D sine-cosine position embedding [1 + grid*grid, dim]; row 0 (the cls token) is zero (as in MAE)."""
    if dim % 4:
        raise ValueError(f"sin-cos position embedding needs a width divisible by 4, got {dim}")
    quarter = dim // 4
    freq = 1.0 / 10000 ** (np.arange(quarter, dtype=np.float64) / quarter)
    rows, cols = np.meshgrid(np.arange(grid, dtype=np.float64), np.arange(grid, dtype=np.float64), indexing="ij")
    parts = []
    for coord in (cols.reshape(-1), rows.reshape(-1)):  # first half encodes the column (x), second the row (y)
        angle = np.outer(coord, freq)
        parts += [np.sin(angle), np.cos(angle)]
    table = np.concatenate([np.zeros((1, dim))] + [np.concatenate(parts, axis=1)], axis=0)
    return torch.from_numpy(table).float()


def resize_pos_embed(pos_embed: torch.Tensor, grid: int) -> torch.Tensor:
    """Bicubic-resize a [1, 1 + g*g, D] position embedding to [1, 1 + grid*grid, D]; the cls row is kept."""
    old = pos_embed.shape[1] - 1
    old_grid = math.isqrt(old)
    if old_grid * old_grid != old:
        raise UserError(f"pos_embed has {old} patch positions, which is not a square grid")
    if old_grid == grid:
        return pos_embed
    cls_row, patches = pos_embed[:, :1], pos_embed[:, 1:]
    dim = patches.shape[-1]
    patches = patches.reshape(1, old_grid, old_grid, dim).permute(0, 3, 1, 2).float()
    patches = F.interpolate(patches, size=(grid, grid), mode="bicubic", align_corners=False)
    patches = patches.permute(0, 2, 3, 1).reshape(1, grid * grid, dim).to(pos_embed.dtype)
    return torch.cat([cls_row, patches], dim=1)


def patchify(imgs: torch.Tensor, patch: int = PATCH) -> torch.Tensor:
    """[B, 3, S, S] -> [B, L, patch*patch*3], patches in row-major order, pixels (row, col, channel) inside."""
    b, c, h, w = imgs.shape
    g = h // patch
    x = imgs.reshape(b, c, g, patch, g, patch)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, g * g, patch * patch * c)


def unpatchify(x: torch.Tensor, patch: int = PATCH) -> torch.Tensor:
    """Inverse of `patchify`: [B, L, patch*patch*3] -> [B, 3, S, S]."""
    b, n, _ = x.shape
    g = math.isqrt(n)
    x = x.reshape(b, g, g, patch, patch, 3)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(b, 3, g * patch, g * patch)


def init_vit_linear(module: nn.Module):
    """ViT/MAE initialisation: xavier-uniform Linear weights, zero biases, unit LayerNorms."""
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


class Attention(TimmAttention):
    """timm's ViT attention (same parameters, same function). Under bf16 autocast on a CPU it runs as explicit
    matmuls + softmax: at these sizes (197 tokens, head width 32-64) torch's CPU flash kernel took ~2x as long
    forward + backward (bench/bench_t3_train.py). Elsewhere (fp32, GPU) the fused kernel, unchanged."""

    matmul_on_cpu_bf16 = True   # False: the fused kernel everywhere (for comparisons)

    def forward(self, x: torch.Tensor, attn_mask=None, is_causal: bool = False) -> torch.Tensor:
        if (not self.matmul_on_cpu_bf16 or attn_mask is not None or is_causal or x.device.type != "cpu"
                or not _cpu_bf16_autocast()):
            return super().forward(x, attn_mask=attn_mask, is_causal=is_causal)
        b, n, _ = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        attn = (self.q_norm(q) * self.scale) @ self.k_norm(k).transpose(-2, -1)
        x = self.attn_drop(attn.softmax(dim=-1)) @ v
        return self.proj_drop(self.proj(self.norm(x.transpose(1, 2).reshape(b, n, self.attn_dim))))


def _cpu_bf16_autocast() -> bool:
    return torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16


def vit_blocks(width: int, heads: int, depth: int, eps: float) -> nn.ModuleList:
    norm = functools.partial(nn.LayerNorm, eps=eps)
    return nn.ModuleList(Block(width, heads, MLP_RATIO, qkv_bias=True, norm_layer=norm, attn_layer=Attention)
                         for _ in range(depth))


def patch_grid(img_size: int) -> int:
    if not isinstance(img_size, int) or img_size < PATCH or img_size % PATCH:
        raise UserError(f"img_size={img_size!r}: must be a positive multiple of the patch size {PATCH} (e.g. 224, 96, 64)")
    return img_size // PATCH


# ----------------------------------------------------------------------------------------------------------
# encoder and trunk
# ----------------------------------------------------------------------------------------------------------
class Encoder(nn.Module):
    """Per-sensor ViT stem: 16x16 patch embedding, cls token, learned position embedding, 3 blocks (no final norm)."""

    def __init__(self, width: int, heads: int, img_size: int = DEFAULT_IMG_SIZE, depth: int = ENCODER_DEPTH):
        super().__init__()
        grid = patch_grid(img_size)
        self.img_size = img_size
        self.patch_embed = PatchEmbed(img_size, PATCH, 3, width)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        self.pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, width))
        self.blocks = vit_blocks(width, heads, depth, ENCODER_LN_EPS)
        self.apply(init_vit_linear)
        with torch.no_grad():
            self.pos_embed.copy_(sincos_pos_embed(width, grid)[None])  # learned, started from sin-cos
            w = self.patch_embed.proj.weight
            nn.init.xavier_uniform_(w.view(w.shape[0], -1))
            nn.init.normal_(self.cls_token, std=0.02)

    def forward(self, x: torch.Tensor, mask_ratio: float | None = None, generator: torch.Generator | None = None,
                keep_first: torch.Tensor | None = None):
        """[B,3,S,S] -> tokens [B, 1+L, D]; with mask_ratio, only the kept patches: (tokens, mask [B,L], ids_restore).
        keep_first [B, L] bool: patches kept before the random draw fills the rest (`random_masking`)."""
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] != self.img_size or x.shape[3] != self.img_size:
            raise UserError(f"encoder input has shape {tuple(x.shape)}; this model takes [B, 3, {self.img_size}, "
                            f"{self.img_size}] images")
        tokens = self.patch_embed(x) + self.pos_embed[:, 1:]
        mask = ids_restore = None
        if mask_ratio is not None:
            tokens, mask, ids_restore = random_masking(tokens, mask_ratio, generator, keep_first)
        cls = (self.cls_token + self.pos_embed[:, :1]).expand(tokens.shape[0], -1, -1)
        tokens = torch.cat([cls, tokens], dim=1)
        for block in self.blocks:
            tokens = block(tokens)
        return tokens if mask_ratio is None else (tokens, mask, ids_restore)


def random_masking(tokens: torch.Tensor, mask_ratio: float, generator: torch.Generator | None = None,
                   keep_first: torch.Tensor | None = None):
    """Keep a random (1 - mask_ratio) share of each sample's patch tokens. mask: 1 = hidden, 0 = kept.
    keep_first [B, L] bool: these patches go first (in random order among themselves), the draw fills the rest."""
    if not MASK_RATIO_RANGE[0] <= float(mask_ratio) < MASK_RATIO_RANGE[1]:
        raise UserError(f"mask_ratio={mask_ratio!r}: allowed values are 0 <= mask_ratio < 1 (paper default 0.8)")
    b, n, d = tokens.shape
    keep = max(1, int(n * (1 - mask_ratio)))
    noise = torch.rand(b, n, generator=generator, device=generator.device if generator is not None else tokens.device)
    noise = noise.to(tokens.device)
    if keep_first is not None:
        noise = noise - keep_first.to(noise.dtype)     # noise is in [0, 1): every marked patch sorts first
    order = torch.argsort(noise, dim=1)  # ascending noise: the first `keep` are kept
    ids_restore = torch.argsort(order, dim=1)
    kept = torch.gather(tokens, 1, order[:, :keep, None].expand(-1, -1, d))
    mask = torch.ones(b, n, device=tokens.device)
    mask[:, :keep] = 0
    mask = torch.gather(mask, 1, ids_restore)
    return kept, mask, ids_restore


class Trunk(nn.Module):
    """The shared part: 9 ViT blocks and a final LayerNorm."""

    def __init__(self, width: int, heads: int, depth: int = TRUNK_DEPTH):
        super().__init__()
        self.blocks = vit_blocks(width, heads, depth, TRUNK_LN_EPS)
        self.norm = nn.LayerNorm(width, eps=TRUNK_LN_EPS)
        self.apply(init_vit_linear)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            tokens = block(tokens)
        return self.norm(tokens)
