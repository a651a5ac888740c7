"""Attention maps: attention rollout (Abnar & Zuidema 2020, as in the T3 paper's figures) through a sensor's
encoder, and on through the shared trunk, laid over the image.

Rollout: per block, the attention matrix averaged over heads, plus the identity for the residual path
(0.5 A + 0.5 I, rows renormalised), multiplied through the blocks; the cls token's row over the patches is the
map, normalised to 0..1 per image.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from tacsim.t3.data.augment import denormalise


def block_attention(block, x: torch.Tensor, per_head: bool = False) -> torch.Tensor:
    """Attention probabilities of one timm ViT block on its input tokens x [B, N, D]: head-averaged [B, N, N]
    (per_head: [B, heads, N, N]), recomputed from the block's own qkv projection (the fused kernel keeps none)."""
    attn = block.attn
    b, n, _ = x.shape
    qkv = attn.qkv(block.norm1(x)).reshape(b, n, 3, attn.num_heads, attn.head_dim).permute(2, 0, 3, 1, 4)
    q, k = attn.q_norm(qkv[0]), attn.k_norm(qkv[1])
    probs = ((q * attn.scale) @ k.transpose(-2, -1)).softmax(dim=-1)
    return probs if per_head else probs.mean(dim=1)


def _rollout_step(rollout: torch.Tensor | None, a: torch.Tensor) -> torch.Tensor:
    a = 0.5 * a + 0.5 * torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    a = a / a.sum(dim=-1, keepdim=True)
    return a if rollout is None else a @ rollout


def _cls_map(rollout: torch.Tensor) -> torch.Tensor:
    """cls row over the patches -> [B, g, g] normalised to 0..1 per image."""
    m = rollout[:, 0, 1:]
    g = int(round(m.shape[1] ** 0.5))
    m = m - m.amin(dim=1, keepdim=True)
    m = m / m.amax(dim=1, keepdim=True).clamp_min(1e-12)
    return m.reshape(-1, g, g)


@torch.no_grad()
def attention_rollout(model, x: torch.Tensor, encoder: str) -> dict:
    """x: model input [B, 3, S, S] (normalised) -> {"encoder": [B, g, g], "trunk": [B, g, g]} rollout maps
    through the encoder's blocks and through encoder + trunk blocks."""
    enc = model.encoders[model.encoder_name(encoder)]
    tokens = enc.patch_embed(x.float()) + enc.pos_embed[:, 1:]
    cls = (enc.cls_token + enc.pos_embed[:, :1]).expand(tokens.shape[0], -1, -1)
    tokens = torch.cat([cls, tokens], dim=1)
    rollout = None
    for block in enc.blocks:
        rollout = _rollout_step(rollout, block_attention(block, tokens).double())
        tokens = block(tokens)
    maps = {"encoder": _cls_map(rollout)}
    for block in model.trunk.blocks:
        rollout = _rollout_step(rollout, block_attention(block, tokens).double())
        tokens = block(tokens)
    maps["trunk"] = _cls_map(rollout)
    return {k: v.float().cpu() for k, v in maps.items()}


def overlay(image_u8: np.ndarray, amap: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """uint8 RGB [S, S, 3] with a 0..1 map [g, g] upsampled (bilinear) and laid over it as a jet heat map."""
    s = image_u8.shape[0]
    heat = cv2.resize(np.asarray(amap, np.float32), (image_u8.shape[1], s), interpolation=cv2.INTER_LINEAR)
    heat = cv2.applyColorMap(np.clip(heat * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
    return np.clip((1 - alpha) * image_u8.astype(np.float32) + alpha * heat, 0, 255).astype(np.uint8)


def attention_panels(model, x: torch.Tensor, encoder: str, mean, std) -> np.ndarray:
    """[B, S, 3S, 3] uint8 RGB: image | encoder rollout overlay | encoder+trunk rollout overlay, per image."""
    maps = attention_rollout(model, x, encoder)
    images = (denormalise(x.float(), mean, std).permute(0, 2, 3, 1).cpu().numpy() * 255).round().astype(np.uint8)
    return np.stack([np.concatenate([img, overlay(img, maps["encoder"][i].numpy()),
                                     overlay(img, maps["trunk"][i].numpy())], axis=1)
                     for i, img in enumerate(images)])
