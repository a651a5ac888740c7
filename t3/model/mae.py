"""Phase I (MAE): masking, reconstruction targets (the paper's norm_pix, or the print's offset), the MAE decoder, losses."""
import math

import torch
from torch import nn

from tacsim.t3.model.layers import (DEFAULT_IMG_SIZE, PATCH, TRUNK_LN_EPS, init_vit_linear, patch_grid, patchify,
                                    sincos_pos_embed, unpatchify, vit_blocks)


MAE_WIDTH, MAE_DEPTH, MAE_HEADS = 512, 8, 16
DEFAULT_MASK_RATIO = 0.8  # the best of the paper's mask-ratio sweep
MAE_LOSSES = ("paper", "print")   # mae_loss: the paper's (norm_pix) objective, or one weighted by the print
MAE_MASKINGS = ("random", "print")   # MAE masking: the paper's uniform draw, or half of each print kept first
PRINT_FLAT_WEIGHT = 0.1   # print loss: a flat patch's weight, as a share of its image's mean print energy
CONTACT_ENERGY = 9.0      # contact_patches: a print patch's energy over the image's noise floor (3 sigma)
LOCATE_OUT = 3            # locate: per patch token, its share of the print and that share times its x and y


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


class MAEDecoder(nn.Module):
    """MAE reconstruction decoder: ViT 512 wide, 8 blocks, 16 heads, fixed sin-cos positions, per-patch pixels out;
    with `locate`, also a per-token linear map to `locate_target` (not in the released weights' layout)."""

    def __init__(self, width: int, img_size: int = DEFAULT_IMG_SIZE, norm_pix: bool = True, locate: bool = False):
        super().__init__()
        grid = patch_grid(img_size)
        self.norm_pix = norm_pix
        if locate:
            self.locator = nn.Linear(width, LOCATE_OUT)
        self.decoder_embed = nn.Linear(width, MAE_WIDTH)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, MAE_WIDTH))
        self.decoder_pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, MAE_WIDTH), requires_grad=False)
        self.decoder_blocks = vit_blocks(MAE_WIDTH, MAE_HEADS, MAE_DEPTH, TRUNK_LN_EPS)
        self.decoder_norm = nn.LayerNorm(MAE_WIDTH, eps=TRUNK_LN_EPS)
        self.decoder_pred = nn.Linear(MAE_WIDTH, PATCH * PATCH * 3)
        self.apply(init_vit_linear)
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


def noise_floor(energy: torch.Tensor) -> torch.Tensor:
    """[B, 1]: each image's 25th-percentile patch energy (`print_energy`) -- its camera noise, as a print covers a
    small share of any image."""
    return torch.quantile(energy, 0.25, dim=1, keepdim=True)


def contact_patches(energy: torch.Tensor) -> torch.Tensor:
    """[B, L] bool from the patches' print energy (`print_energy`): over CONTACT_ENERGY times the image's
    25th-percentile patch (its noise floor) -- where the print is."""
    return energy > CONTACT_ENERGY * noise_floor(energy).clamp(min=1e-12)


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


def locate_target(imgs: torch.Tensor) -> torch.Tensor:
    """The `locate` pretext's targets [B, L, 3], from the pixels alone: each patch's share s of its image's print
    energy (`print_energy` of `print_target`, over the noise floor) and s times the patch centre's x and y (on
    [-1, 1]), all times L. Their mean over the patches is (1, the print's energy centroid): a per-token map trained
    to give them, applied to the mean of the tokens (what a fine-tuned `reg` head reads), gives where the print is."""
    energy = print_energy(print_target(imgs)[0])
    b, n = energy.shape
    # the energy over the image's noise floor, so camera noise does not pull the centroid to the image centre; an
    # image without a print gets a uniform share
    excess = (energy - noise_floor(energy)).clamp(min=0)
    total = excess.sum(dim=1, keepdim=True)
    share = torch.where(total > 0, excess / total.clamp(min=1e-12), torch.full_like(excess, 1.0 / n))
    g = math.isqrt(n)
    centre = (torch.arange(g, dtype=share.dtype, device=share.device) + 0.5) * 2 / g - 1
    rows, cols = torch.meshgrid(centre, centre, indexing="ij")   # patches in row-major order (patchify)
    coords = torch.stack([torch.ones_like(centre).repeat(g), cols.reshape(-1), rows.reshape(-1)], -1)
    return n * share[..., None] * coords


def locate_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared error of the per-token `locate` predictions, relative to the targets' own energy (0 = exact, 1 =
    predicting zeros)."""
    return ((pred.float() - target) ** 2).sum() / (target ** 2).sum().clamp(min=1e-12)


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
