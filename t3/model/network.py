"""T3: per-sensor encoders + one shared trunk + per-task decoders, assembled from a size and decoder specs."""
import torch
from torch import nn

from tacsim.errors import UserError
from tacsim.t3.model.heads import POOLS, check_decoder_spec, make_decoder
from tacsim.t3.model.layers import DEFAULT_IMG_SIZE, SIZES, Encoder, Trunk, patch_grid
from tacsim.t3.model.mae import DEFAULT_MASK_RATIO, locate_loss, locate_target, mae_loss, print_keep_first


class T3(nn.Module):
    """Encoders (one per encoder name), the trunk and the decoders; one forward = one sensor-task pair."""

    def __init__(self, size: str, encoder_map: dict, decoder_specs: dict, img_size: int = DEFAULT_IMG_SIZE):
        super().__init__()
        if size not in SIZES:
            raise UserError(f"size {size!r} is unknown; allowed: {', '.join(SIZES)}")
        width, heads = SIZES[size]
        patch_grid(img_size)
        self.size, self.img_size, self.embed_dim, self.num_heads = size, img_size, width, heads
        self.encoder_map = dict(encoder_map)  # sensor name -> encoder name
        self.decoder_specs = {name: check_decoder_spec(name, spec) for name, spec in decoder_specs.items()}
        names = list(dict.fromkeys(self.encoder_map.values()))
        self.encoders = nn.ModuleDict({name: Encoder(width, heads, img_size) for name in names})
        self.trunk = Trunk(width, heads)
        self.decoders = nn.ModuleDict({name: make_decoder(spec, width, img_size)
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
            out = {"loss": mae_loss(x, pred, mask, spec["norm_pix"], spec.get("loss", "paper")), "pred": pred,
                   "mask": mask}
            if spec.get("locate"):
                # the locating pretext sees every patch, as a fine-tuned head does
                out["locate_loss"] = locate_loss(head.locator(self.tokens(x, encoder)[:, 1:]), locate_target(x))
                out["loss"] = out["loss"] + spec["locate"] * out["locate_loss"]
            return out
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
