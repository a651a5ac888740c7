"""The T3 network: per-sensor ViT encoders, one shared ViT trunk, per-task decoders.

Module and parameter names follow the weights released with the T3 paper (see shared/FOTA_FORMAT.md), so a
component's state dict is exactly the matching `.pth` file of the original `t3_{size}/` folders.
"""
import functools
import math

import numpy as np
import torch
import torch.nn.functional as F
from timm.layers import Attention as TimmAttention
from timm.layers import PatchEmbed
from timm.models.vision_transformer import Block
from torch import nn
from torchvision.models.resnet import BasicBlock

from tacsim.errors import UserError

# size name -> (embedding width D, attention heads H); paper, Table "Network Sizes".
SIZES = {"tiny": (192, 3), "small": (384, 6), "medium": (768, 12), "large": (1024, 8)}
PATCH = 16
ENCODER_DEPTH = 3
TRUNK_DEPTH = 9
MLP_RATIO = 4.0
DEFAULT_IMG_SIZE = 224
MAE_WIDTH, MAE_DEPTH, MAE_HEADS = 512, 8, 16
MLP_HIDDEN = (256, 128, 64)  # classification / regression heads
POSE_HIDDEN = (256, 64)  # pose head after the two towers
DROPOUT = 0.1
DEFAULT_MASK_RATIO = 0.8  # the best of the paper's mask-ratio sweep
MAE_LOSSES = ("paper", "print")   # mae_loss: the paper's (norm_pix) objective, or one weighted by the print
MAE_MASKINGS = ("random", "print")   # MAE masking: the paper's uniform draw, or half of each print kept first
PRINT_FLAT_WEIGHT = 0.1   # print loss: a flat patch's weight, as a share of its image's mean print energy
CONTACT_ENERGY = 9.0      # contact_patches: a print patch's energy over the image's noise floor (3 sigma)

# The original encoders used LayerNorm eps 1e-6 (ViTEncoder), the trunk and MAE decoder torch's default 1e-5.
ENCODER_LN_EPS = 1e-6
TRUNK_LN_EPS = 1e-5

DECODER_TYPES = ("mae", "cls", "reg", "pose", "dense")
POOLS = ("cls", "mean", "both")
MASK_RATIO_RANGE = (0.0, 1.0)   # allowed: lo <= mask_ratio < hi (the config checks the same rule)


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


def _norm_pix_target(imgs: torch.Tensor, patch: int = PATCH):
    """Per-patch normalised pixel targets (MAE norm_pix_loss) plus the per-patch mean and std used."""
    target = patchify(imgs.float(), patch)
    mean = target.mean(dim=-1, keepdim=True)
    std = (target.var(dim=-1, keepdim=True) + 1e-6).sqrt()
    return (target - mean) / std, mean, std


def print_target(imgs: torch.Tensor, patch: int = PATCH):
    """Print targets (MAE loss `print`): each patch minus its image's per-channel median, the image's flat level
    (with data.background the no-contact look; a print covers a small share of any image). [B, L, P*P*3] and
    the median [B, 3]."""
    b, c = imgs.shape[:2]
    x = imgs.float()
    med = x.reshape(b, c, -1).median(dim=-1).values
    return patchify(x - med[:, :, None, None], patch), med


def print_energy(target: torch.Tensor) -> torch.Tensor:
    """Per-patch mean square of a print target [B, L, N] -> [B, L]: the error of predicting the flat level."""
    return (target.float() ** 2).mean(dim=-1)


def mae_reconstruction(imgs: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor, norm_pix: bool = True,
                       patch: int = PATCH, loss: str = "paper") -> torch.Tensor:
    """Images [B,3,S,S] with the masked patches replaced by the MAE prediction (visible ones kept).

    With norm_pix the predictions live in per-patch normalised space; they are mapped back with the true patches'
    mean/std, as the MAE paper does for its figures; with loss `print` they are offsets from the image's median.
    Same normalisation as the input `imgs`."""
    target = patchify(imgs.float(), patch)
    pred = pred.float()
    if loss == "print":
        med = print_target(imgs, patch)[1]
        pred = pred + med.repeat(1, patch * patch)[:, None, :]   # patch pixels are (row, col, channel)
    elif norm_pix:
        _, mean, std = _norm_pix_target(imgs, patch)
        pred = pred * std + mean
    m = mask.unsqueeze(-1).to(pred.dtype)
    return unpatchify(target * (1 - m) + pred * m, patch)


def _init_vit_linear(module: nn.Module):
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


def _blocks(width: int, heads: int, depth: int, eps: float) -> nn.ModuleList:
    norm = functools.partial(nn.LayerNorm, eps=eps)
    return nn.ModuleList(Block(width, heads, MLP_RATIO, qkv_bias=True, norm_layer=norm, attn_layer=Attention)
                         for _ in range(depth))


def _grid(img_size: int) -> int:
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
        grid = _grid(img_size)
        self.img_size = img_size
        self.patch_embed = PatchEmbed(img_size, PATCH, 3, width)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        self.pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, width))
        self.blocks = _blocks(width, heads, depth, ENCODER_LN_EPS)
        self.apply(_init_vit_linear)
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
        self.blocks = _blocks(width, heads, depth, TRUNK_LN_EPS)
        self.norm = nn.LayerNorm(width, eps=TRUNK_LN_EPS)
        self.apply(_init_vit_linear)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            tokens = block(tokens)
        return self.norm(tokens)


# ----------------------------------------------------------------------------------------------------------
# decoders
# ----------------------------------------------------------------------------------------------------------
def _mlp(in_dim: int, hidden, out_dim: int) -> nn.Sequential:
    """Linear, SiLU, then (Linear, Dropout, SiLU) per further hidden layer, then the output Linear.

    Index layout (the released weights' keys): hidden [256,128,64] -> Linear at 0, 2, 5, 8; [256,64] -> 0, 2, 5."""
    layers = [nn.Linear(in_dim, hidden[0]), nn.SiLU()]
    for prev, width in zip(hidden[:-1], hidden[1:]):
        layers += [nn.Linear(prev, width), nn.Dropout(DROPOUT), nn.SiLU()]
    layers.append(nn.Linear(hidden[-1], out_dim))
    return nn.Sequential(*layers)


class MLPDecoder(nn.Module):
    """MLP [256,128,64] head on the trunk output: the cls token ("cls") or the mean of the patch tokens ("mean")."""

    def __init__(self, width: int, out: int, pool: str):
        super().__init__()
        self.pool = pool
        self.model = _mlp(width, MLP_HIDDEN, out)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        feature = tokens[:, 0] if self.pool == "cls" else tokens[:, 1:].mean(dim=1)
        return self.model(feature)


class PoseDecoder(nn.Module):
    """Two-image head: each tower's patch tokens as a [D, g, g] map -> 2 shared ResNet BasicBlocks -> avg pool ->
    branch_fc (D -> D/2); the two towers concatenated -> MLP [256, 64] -> out (3: xyz, 9: xyz + 2 rotation columns)."""

    def __init__(self, width: int, out: int):
        super().__init__()
        downsample = nn.Sequential(nn.Conv2d(width, width, kernel_size=1, stride=2, bias=False), nn.BatchNorm2d(width))
        self.conv_layers = nn.Sequential(BasicBlock(width, width, stride=2, downsample=downsample),
                                         BasicBlock(width, width))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.branch_fc = nn.Sequential(nn.Flatten(), nn.Linear(width, width // 2), nn.SiLU(), nn.Dropout(DROPOUT))
        self.output_fc = _mlp(2 * (width // 2), POSE_HIDDEN, out)

    def branch(self, tokens: torch.Tensor) -> torch.Tensor:
        patches = tokens[:, 1:]  # drop the cls token
        b, n, d = patches.shape
        g = math.isqrt(n)
        fmap = patches.transpose(1, 2).reshape(b, d, g, g)
        if fmap.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            # the convolutions in fp32 on a CPU: oneDNN's bf16 convolution backward on these 14x14 / 7x7 maps took
            # 2.5 s per step at 2 threads with OMP_WAIT_POLICY=PASSIVE (0.13 s with ACTIVE), fp32 0.23 s either way
            with torch.autocast("cpu", enabled=False):
                return self.branch_fc(self.avgpool(self.conv_layers(fmap.float())))
        return self.branch_fc(self.avgpool(self.conv_layers(fmap)))

    def forward(self, tokens1: torch.Tensor, tokens2: torch.Tensor) -> torch.Tensor:
        # one tower at a time through the conv branch, so BatchNorm sees each tower's batch on its own
        return self.output_fc(torch.cat([self.branch(tokens1), self.branch(tokens2)], dim=1))


class DenseDecoder(nn.Module):
    """A light per-patch head for dense simulation targets (a field such as the indentation uz, in image space):
    one Linear per patch token to its patch's P x P x out values. pred [B, L, P*P*out] (patchify's layout)."""

    def __init__(self, width: int, out: int):
        super().__init__()
        self.pred = nn.Linear(width, PATCH * PATCH * out)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.pred(tokens[:, 1:])


class MAEDecoder(nn.Module):
    """MAE reconstruction decoder: ViT 512 wide, 8 blocks, 16 heads, fixed sin-cos positions, per-patch pixels out."""

    def __init__(self, width: int, img_size: int = DEFAULT_IMG_SIZE, norm_pix: bool = True):
        super().__init__()
        grid = _grid(img_size)
        self.norm_pix = norm_pix
        self.decoder_embed = nn.Linear(width, MAE_WIDTH)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, MAE_WIDTH))
        self.decoder_pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, MAE_WIDTH), requires_grad=False)
        self.decoder_blocks = _blocks(MAE_WIDTH, MAE_HEADS, MAE_DEPTH, TRUNK_LN_EPS)
        self.decoder_norm = nn.LayerNorm(MAE_WIDTH, eps=TRUNK_LN_EPS)
        self.decoder_pred = nn.Linear(MAE_WIDTH, PATCH * PATCH * 3)
        self.apply(_init_vit_linear)
        with torch.no_grad():
            self.decoder_pos_embed.copy_(sincos_pos_embed(MAE_WIDTH, grid)[None])
            nn.init.normal_(self.mask_token, std=0.02)

    def forward(self, tokens: torch.Tensor, ids_restore: torch.Tensor) -> torch.Tensor:
        """tokens [B, 1+keep, D] (cls + kept patches) -> per-patch pixel predictions [B, L, 16*16*3]."""
        x = self.decoder_embed(tokens)
        b, n_all = ids_restore.shape
        fill = self.mask_token.expand(b, n_all - (x.shape[1] - 1), -1).to(x.dtype)
        patches = torch.cat([x[:, 1:], fill], dim=1)
        patches = torch.gather(patches, 1, ids_restore[..., None].expand(-1, -1, x.shape[-1]))  # back to image order
        x = torch.cat([x[:, :1], patches], dim=1) + self.decoder_pos_embed
        for block in self.decoder_blocks:
            x = block(x)
        return self.decoder_pred(self.decoder_norm(x))[:, 1:]


def contact_patches(energy: torch.Tensor) -> torch.Tensor:
    """[B, L] bool from the patches' print energy (`print_energy`): over CONTACT_ENERGY times the image's
    25th-percentile patch (its noise floor) -- where the print is."""
    floor = torch.quantile(energy, 0.25, dim=1, keepdim=True)
    return energy > CONTACT_ENERGY * floor.clamp(min=1e-12)


def print_keep_first(imgs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """MAE masking `print`: a random half of each image's contact patches, marked to be kept. With 80 % of a
    64 px image's 16 patches hidden, a print of 2-4 patches is usually hidden whole and unpredictable from the
    rest: the model then learns to predict the flat level. Seeing part of every print, it learns to complete it."""
    contact = contact_patches(print_energy(print_target(imgs)[0]))
    coin = torch.rand(contact.shape, generator=generator,
                      device=generator.device if generator is not None else imgs.device).to(imgs.device)
    return contact & (coin < 0.5)


def mae_loss(imgs: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor, norm_pix: bool = True,
             loss: str = "paper") -> torch.Tensor:
    """The MAE objective over the masked patches.

    paper: mean squared error, targets normalised per patch when norm_pix (MAE norm_pix_loss). On a difference
    image a flat patch's normalised target is unit-variance camera noise, so most of that loss is noise.
    print: targets are offsets from the image's flat level (`print_target`, never normalised per patch); each
    masked patch weighs its own print energy e plus PRINT_FLAT_WEIGHT times the image's mean energy (flat
    patches still learn to stay flat), and the sum is divided by the same weights times e: 1.0 = predicting the
    flat level everywhere, 0 = perfect. A patch's weight grows with its print, so the prints dominate."""
    if loss == "print":
        target, _ = print_target(imgs)
        energy = print_energy(target)
        w = (energy + PRINT_FLAT_WEIGHT * energy.mean(dim=1, keepdim=True)) * mask
        err = ((pred.float() - target) ** 2).mean(dim=-1)
        return (w * err).sum() / (w * energy).sum().clamp(min=1e-12)
    target = _norm_pix_target(imgs)[0] if norm_pix else patchify(imgs.float())
    per_patch = ((pred.float() - target) ** 2).mean(dim=-1)
    return (per_patch * mask).sum() / mask.sum().clamp(min=1)


def mae_patch_errors(imgs: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor, norm_pix: bool = True,
                     loss: str = "paper") -> dict:
    """Where a reconstruction is good: {contact, flat} x {objective, pixels} sums over the masked patches, so
    batches add up ({name: (error, reference)}; the ratio is the metric).

    A contact patch's print energy (`print_energy` of the image's print targets) is over CONTACT_ENERGY times
    the image's 25th-percentile patch (its noise floor); the others are flat. objective: the decoder's own
    target space (per patch: squared error against the energy of predicting its trivial value -- 1 per patch
    for norm_pix, e for print). pixels: the reconstruction (`mae_reconstruction`; norm_pix is given each
    patch's true mean and std, as MAE's figures are) against the print energy: 1.0 = no better than flat."""
    printed = print_target(imgs)[0]
    energy = print_energy(printed)
    contact = contact_patches(energy).float() * mask
    flat = mask * (contact == 0)
    if loss == "print":
        target, ref = printed, energy
    elif norm_pix:
        target, ref = _norm_pix_target(imgs)[0], torch.ones_like(energy)
    else:
        target = patchify(imgs.float())
        ref = print_energy(target)
    err = ((pred.float() - target) ** 2).mean(dim=-1)
    recon = patchify(mae_reconstruction(imgs, pred, mask, norm_pix, loss=loss))
    pix = ((recon - patchify(imgs.float())) ** 2).mean(dim=-1)
    out = {}
    for name, m in (("contact", contact), ("flat", flat)):
        out[f"objective_{name}"] = (float((err * m).sum()), float((ref * m).sum()))
        out[f"pixels_{name}"] = (float((pix * m).sum()), float((energy * m).sum()))
    return out


# ----------------------------------------------------------------------------------------------------------
# decoder specs
# ----------------------------------------------------------------------------------------------------------
_SPEC_KEYS = {"mae": {"type", "norm_pix", "loss", "masking"}, "dense": {"type", "out"}, "cls": {"type", "out"},
              "reg": {"type", "out"}, "pose": {"type", "out"}}


def check_decoder_spec(name: str, spec) -> dict:
    """Validate one decoder spec; returns a normalised copy. Raises UserError naming the decoder and key."""
    where = f"decoder {name!r}"
    if not isinstance(spec, dict) or "type" not in spec:
        raise UserError(f"{where}: spec must be a mapping with a 'type' key ({', '.join(DECODER_TYPES)}), got {spec!r}")
    kind = spec["type"]
    if kind not in DECODER_TYPES:
        raise UserError(f"{where}: type {kind!r} is unknown; allowed: {', '.join(DECODER_TYPES)}")
    extra = set(spec) - _SPEC_KEYS[kind]
    if extra:
        raise UserError(f"{where}: unknown key(s) {sorted(extra)} for type {kind!r}; allowed: {sorted(_SPEC_KEYS[kind])}")
    if kind == "mae":
        loss = spec.get("loss", "paper")
        if loss not in MAE_LOSSES:
            raise UserError(f"{where}: loss {loss!r} is unknown; allowed: {', '.join(MAE_LOSSES)}")
        norm_pix = spec.get("norm_pix", loss == "paper")
        if not isinstance(norm_pix, bool):
            raise UserError(f"{where}: norm_pix must be true or false, got {norm_pix!r}")
        masking = spec.get("masking", "random")
        if masking not in MAE_MASKINGS:
            raise UserError(f"{where}: masking {masking!r} is unknown; allowed: {', '.join(MAE_MASKINGS)}")
        extra = {"masking": masking} if masking != "random" else {}   # the released weights' spec stays as it was
        if loss == "print":
            if norm_pix:
                raise UserError(f"{where}: loss print never normalises per patch; drop norm_pix (or loss: paper)")
            return {"type": "mae", "norm_pix": False, "loss": "print", **extra}
        return {"type": "mae", "norm_pix": norm_pix, **extra}
    out = spec.get("out")
    if isinstance(out, bool) or not isinstance(out, int) or out < 1:
        raise UserError(f"{where}: 'out' (number of outputs) must be a positive integer, got {out!r}")
    if kind == "pose" and out not in (3, 9):
        raise UserError(f"{where}: pose decoders have out 3 (xyz) or 9 (xyz + two rotation columns), got {out}")
    return {"type": kind, "out": out}


def _make_decoder(spec: dict, width: int, img_size: int) -> nn.Module:
    kind = spec["type"]
    if kind == "mae":
        return MAEDecoder(width, img_size, spec["norm_pix"])
    if kind == "pose":
        return PoseDecoder(width, spec["out"])
    if kind == "dense":
        return DenseDecoder(width, spec["out"])
    return MLPDecoder(width, spec["out"], pool="cls" if kind == "cls" else "mean")


# ----------------------------------------------------------------------------------------------------------
# the container
# ----------------------------------------------------------------------------------------------------------
class T3(nn.Module):
    """Encoders (one per encoder name), the trunk and the decoders; one forward = one sensor-task pair."""

    def __init__(self, size: str, encoder_map: dict, decoder_specs: dict, img_size: int = DEFAULT_IMG_SIZE):
        super().__init__()
        if size not in SIZES:
            raise UserError(f"size {size!r} is unknown; allowed: {', '.join(SIZES)}")
        width, heads = SIZES[size]
        _grid(img_size)
        self.size, self.img_size, self.embed_dim, self.num_heads = size, img_size, width, heads
        self.encoder_map = dict(encoder_map)  # sensor name -> encoder name
        self.decoder_specs = {name: check_decoder_spec(name, spec) for name, spec in decoder_specs.items()}
        names = list(dict.fromkeys(self.encoder_map.values()))
        self.encoders = nn.ModuleDict({name: Encoder(width, heads, img_size) for name in names})
        self.trunk = Trunk(width, heads)
        self.decoders = nn.ModuleDict({name: _make_decoder(spec, width, img_size)
                                       for name, spec in self.decoder_specs.items()})

    # -- names --------------------------------------------------------------------------------------------
    def encoder_name(self, sensor: str) -> str:
        """The encoder used for a sensor (a sensor name from the map, or an encoder name itself)."""
        if sensor in self.encoder_map:
            return self.encoder_map[sensor]
        if sensor in self.encoders:
            return sensor
        allowed = sorted(set(self.encoder_map) | set(self.encoders))
        raise UserError(f"sensor/encoder {sensor!r} is not in this model; allowed: {', '.join(allowed)}")

    def _decoder(self, name: str):
        if name not in self.decoders:
            raise UserError(f"decoder {name!r} is not in this model; allowed: {', '.join(self.decoders) or '(none)'}")
        return self.decoders[name], self.decoder_specs[name]

    # -- passes -------------------------------------------------------------------------------------------
    def tokens(self, x: torch.Tensor, encoder: str) -> torch.Tensor:
        """Encoder + trunk: [B,3,S,S] -> normalised tokens [B, 1+L, D] (cls first)."""
        return self.trunk(self.encoders[self.encoder_name(encoder)](x))

    def embed(self, x: torch.Tensor, encoder: str, pool: str = "cls") -> torch.Tensor:
        """Embeddings for downstream use: cls token [B,D], mean of patch tokens [B,D], or both concatenated [B,2D]."""
        if pool not in POOLS:
            raise UserError(f"pool {pool!r} is unknown; allowed: {', '.join(POOLS)}")
        t = self.tokens(x, encoder)
        parts = {"cls": [t[:, 0]], "mean": [t[:, 1:].mean(dim=1)], "both": [t[:, 0], t[:, 1:].mean(dim=1)]}[pool]
        return torch.cat(parts, dim=1)

    def forward(self, x, encoder: str, decoder: str, mask_ratio: float = DEFAULT_MASK_RATIO,
                generator: torch.Generator | None = None, pairs: torch.Tensor | None = None) -> dict:
        """One sensor-task pair. x: [B,3,S,S]; for pose decoders (x1, x2), or images [N,3,S,S] with pairs [2, B]
        (pair b = images pairs[0, b] and pairs[1, b]: each image encoded once however many pairs it is in).

        cls/reg/pose -> {"pred"}; mae -> {"loss", "pred" [B,L,768] (per-patch normalised pixels when norm_pix),
        "mask" [B,L] (1 = hidden)}. generator: optional torch.Generator for the MAE masking draw."""
        head, spec = self._decoder(decoder)
        kind = spec["type"]
        if kind == "pose":
            # both towers share encoder and trunk; one batched pass equals two separate ones (no batch-wise ops)
            if pairs is not None:
                if isinstance(x, (tuple, list)) or pairs.ndim != 2 or pairs.shape[0] != 2:
                    raise UserError(f"decoder {decoder!r}: with pairs [2, B], x is one batch of images")
                t = self.tokens(x, encoder)
                return {"pred": head(t[pairs[0]], t[pairs[1]])}
            if not isinstance(x, (tuple, list)) or len(x) != 2:
                raise UserError(f"decoder {decoder!r} is a pose decoder: it takes a pair of image batches (x1, x2) "
                                f"or images with pairs")
            x1, x2 = x
            t = self.tokens(torch.cat([x1, x2], dim=0), encoder)
            return {"pred": head(t[: len(x1)], t[len(x1):])}
        if pairs is not None:
            raise UserError(f"decoder {decoder!r} ({kind}) takes no pairs")
        if isinstance(x, (tuple, list)):
            raise UserError(f"decoder {decoder!r} ({kind}) takes one image batch, got a pair")
        if kind == "mae":
            enc = self.encoders[self.encoder_name(encoder)]
            keep_first = (print_keep_first(x, generator) if spec.get("masking", "random") == "print" and mask_ratio
                          else None)
            kept, mask, ids_restore = enc(x, mask_ratio=mask_ratio, generator=generator, keep_first=keep_first)
            pred = head(self.trunk(kept), ids_restore)
            return {"loss": mae_loss(x, pred, mask, spec["norm_pix"], spec.get("loss", "paper")), "pred": pred,
                    "mask": mask}
        return {"pred": head(self.tokens(x, encoder))}


def _encoder_map(encoders) -> dict:
    if isinstance(encoders, dict):
        bad = [k for k, v in encoders.items() if not isinstance(k, str) or not isinstance(v, str) or not v]
        if bad:
            raise UserError(f"encoders: map sensor names to encoder names (strings); bad entries: {bad}")
        return dict(encoders)
    if isinstance(encoders, (list, tuple)) and all(isinstance(e, str) and e for e in encoders):
        return {name: name for name in encoders}
    raise UserError(f"encoders must be a list of encoder names or a sensor -> encoder map, got {encoders!r}")


def build_t3(size: str, encoders, decoders: dict, img_size: int = DEFAULT_IMG_SIZE) -> T3:
    """Build a T3 model.

    encoders: list of encoder names, or {sensor: encoder name} (zero-shot: {"svelte": "wedge"} runs svelte data
    through wedge's encoder). decoders: {name: spec}, spec = {"type": "mae"} | {"type": "cls"|"reg", "out": N} |
    {"type": "pose", "out": 3|9}."""
    if not isinstance(decoders, dict):
        raise UserError(f"decoders must be a mapping of decoder name -> spec, got {decoders!r}")
    return T3(size, _encoder_map(encoders), decoders, img_size)


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def param_counts(model: T3) -> dict:
    """Parameter counts per component: {"encoders": {name: n}, "trunk": n, "decoders": {name: n}, "total": n}.

    Frozen parameters (the MAE decoder's fixed sin-cos positions) count; BatchNorm running statistics do not."""
    return {"encoders": {k: _count(m) for k, m in model.encoders.items()}, "trunk": _count(model.trunk),
            "decoders": {k: _count(m) for k, m in model.decoders.items()}, "total": _count(model)}
