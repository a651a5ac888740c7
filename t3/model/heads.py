"""Task decoders (classification / regression MLPs, the pose head, dense per-patch values) and decoder specs."""
import math

import torch
from torch import nn
from torchvision.models.resnet import BasicBlock

from tacsim.errors import UserError
from tacsim.t3.model.layers import PATCH
from tacsim.t3.model.mae import MAE_LOSSES, MAE_MASKINGS, MAEDecoder


MLP_HIDDEN = (256, 128, 64)  # classification / regression heads
POSE_HIDDEN = (256, 64)  # pose head after the two towers
DROPOUT = 0.1
DECODER_TYPES = ("mae", "cls", "reg", "pose", "dense")
POOLS = ("cls", "mean", "both")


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


_SPEC_KEYS = {"mae": {"type", "norm_pix", "loss", "masking", "locate"}, "dense": {"type", "out"},
              "cls": {"type", "out"}, "reg": {"type", "out"}, "pose": {"type", "out"}}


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
        locate = spec.get("locate", 0)
        if isinstance(locate, bool) or not isinstance(locate, (int, float)) or not 0 <= locate < float("inf"):
            raise UserError(f"{where}: locate (the weight of the print-locating pretext) must be a number >= 0, "
                            f"got {locate!r}")
        if locate:
            extra["locate"] = float(locate)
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


def make_decoder(spec: dict, width: int, img_size: int) -> nn.Module:
    kind = spec["type"]
    if kind == "mae":
        return MAEDecoder(width, img_size, spec["norm_pix"], locate=bool(spec.get("locate")))
    if kind == "pose":
        return PoseDecoder(width, spec["out"])
    if kind == "dense":
        return DenseDecoder(width, spec["out"])
    return MLPDecoder(width, spec["out"], pool="cls" if kind == "cls" else "mean")
