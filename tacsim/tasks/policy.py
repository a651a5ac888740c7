"""Behaviour cloning for the insertion task: the T3 paper's three policies (section 5.3).

Every policy sees the robot state (an MLP) and the side camera (a ResNet18: torchvision's architecture,
randomly initialised -- no package ships its ImageNet weights offline), and outputs the hand's move. The arms
differ in touch: `none` (no tactile input), `scratch` (a T3-tiny encoder + trunk from a random init) and `t3`
(the encoder + trunk of a tacsim-pretrained T3 checkpoint, fine-tuned at a tenth of the policy's lr: at the
full lr AdamW moves every weight by ~lr per step and undoes the pre-training, docs/t3.md). Both fingertip
frames go through the same encoder (the sensor's) and their cls tokens are concatenated.

Trained on the expert's demonstrations (`tacsim.tasks.demos`) by regressing the expert's action (MSE, each axis
divided by the step limit). A trained policy is a folder: `policy.pt` (weights) and `policy.json` (its arm,
input sizes, normalisation and training record); `load_policy` rebuilds it and `act` runs it on an observation.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tacsim.errors import UserError
from tacsim.tasks.insertion import MAX_STEP_MM, STATE_KEYS

ARMS = ("none", "scratch", "t3")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
STATE_SCALE = (5.0, 5.0, 10.0, 20.0)   # mm: the state's typical ranges, so the MLP sees numbers of order 1
ENCODER_LR_SCALE = 0.1                 # the pre-trained encoder's lr, as a share of the policy's
TACTILE_POOL = "cls"                   # what a tactile frame gives the policy: T3's cls token or its mean patch token


def _mlp(*widths):
    layers = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


class InsertionPolicy(nn.Module):
    def __init__(self, arm: str, t3=None, sensor: str = "wedge", pool: str = TACTILE_POOL):
        from torchvision.models import resnet18

        super().__init__()
        if arm not in ARMS:
            raise UserError(f"policy arm {arm!r}: allowed: {', '.join(ARMS)}")
        self.arm, self.sensor, self.pool = arm, sensor, pool
        self.state_mlp = _mlp(len(STATE_KEYS), 64, 64)
        self.vision = resnet18(weights=None)
        self.vision.fc = nn.Linear(512, 128)
        width = 64 + 128
        self.t3 = None
        if arm != "none":
            if t3 is None:
                raise UserError(f"policy arm {arm!r} needs a T3 model for its tactile encoder")
            self.t3 = t3
            self.tactile = nn.Linear(2 * t3.embed_dim, 128)
            width += 128
        self.head = _mlp(width, 256, 3)

    def forward(self, state, camera, left=None, right=None):
        """state [B, 4] (scaled), camera [B, 3, C, C] and tactile [B, 3, S, S] (normalised) -> moves [B, 3] in mm."""
        feats = [self.state_mlp(state), self.vision(camera)]
        if self.t3 is not None:
            touch = [self.t3.embed(x, self.sensor, self.pool) for x in (left, right)]
            feats.append(self.tactile(torch.cat(touch, dim=1)))
        return MAX_STEP_MM * torch.tanh(self.head(torch.cat(feats, dim=1)))


def build_t3(arm: str, checkpoint: str | None, sensor: str, img_size: int):
    """The tactile encoder + trunk of an arm: None, a random T3-tiny, or a checkpoint's (-> (model, its meta))."""
    from tacsim.t3.checkpoint import load_any
    from tacsim.t3.model import build_t3 as build

    if arm == "none":
        return None, {}
    if arm == "scratch":
        return build("tiny", [sensor], {}, img_size=img_size), {}
    if checkpoint is None:
        raise UserError("policy arm 't3' needs --checkpoint (a tacsim-pretrained T3, e.g. make pretrain's "
                        "runs/tacsim_phase2/final)")
    model, meta, _ = load_any(checkpoint)
    model.encoder_name(sensor)      # one clear error when the checkpoint has no encoder for this sensor
    model.train()
    return model, meta


class Inputs:
    """Observations -> the policy's input tensors (the same path for demonstrations and for rollouts)."""

    def __init__(self, img_size: int, camera_px: int, tactile_norm, background=None):
        self.img_size, self.camera_px = int(img_size), int(camera_px)
        self.mean, self.std = (torch.tensor(v, dtype=torch.float32).view(3, 1, 1) for v in tactile_norm)
        self.background = None if background is None else np.asarray(background, np.float32)

    def tactile(self, frame: np.ndarray) -> torch.Tensor:
        import torch.nn.functional as F

        from tacsim.t3.data.images import subtract_background

        img = frame if self.background is None else subtract_background(frame, self.background)
        x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float()[None] / 255.0
        x = F.interpolate(x, size=(self.img_size, self.img_size), mode="bilinear", antialias=True,
                          align_corners=False)[0]
        return (x - self.mean) / self.std

    def camera(self, frame: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1).float() / 255.0
        return (x - torch.tensor(IMAGENET_MEAN).view(3, 1, 1)) / torch.tensor(IMAGENET_STD).view(3, 1, 1)

    @staticmethod
    def state(values) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, np.float32) / np.asarray(STATE_SCALE, np.float32))

    def batch(self, obs_list, touch: bool = True) -> tuple:
        """(state, camera[, left, right]) tensors of a list of observations."""
        out = (torch.stack([self.state(o["state"]) for o in obs_list]),
               torch.stack([self.camera(o["camera"]) for o in obs_list]))
        if touch:
            out += tuple(torch.stack([self.tactile(o["tactile"][side]) for o in obs_list])
                         for side in ("left", "right"))
        return out


def tactile_norm(arm: str, meta: dict, sensor: str, demo_meta: dict):
    """(mean, std) and the background mode of the tactile input: the checkpoint's for `t3` (as it was
    pre-trained), the demonstrations' own statistics otherwise."""
    if arm == "t3":
        from tacsim.t3.cli.encode import image_norm_for

        mean, std, _, mode = image_norm_for(meta, sensor)
        return (mean, std), mode
    norm = demo_meta.get("img_norm") or {"mean": IMAGENET_MEAN, "std": IMAGENET_STD}
    return (tuple(norm["mean"]), tuple(norm["std"])), "none"


def load_demos(root, part: str, split: str = "train") -> list:
    """The demonstrations of one part: [{key, labels, left, right, camera}] (decoded frames), in key order."""
    from tacsim.dataset.shards import iter_samples, list_shards
    from tacsim.io import decode_jpeg
    from tacsim.tasks.demos import MODALITIES, dataset_names

    names = dataset_names(part)
    by_key = {}
    for m in MODALITIES:
        folder = Path(root) / names[m] / split
        if not folder.is_dir():
            raise UserError(f"{folder}: no demonstrations (record them with tacsim.tasks.demos.record)")
        for shard in list_shards(folder):
            for key, members in iter_samples(shard):
                entry = by_key.setdefault(key, {"key": key})
                entry[m] = decode_jpeg(members["jpg"])
                entry["labels"] = json.loads(members["json"])
    return [by_key[k] for k in sorted(by_key) if all(m in by_key[k] for m in MODALITIES)]


def train_policy(arm: str, demo_root, part: str, out, steps: int = 300, batch_size: int = 32, lr: float = 3e-4,
                 seed: int = 0, checkpoint: str | None = None, sensor: str = "wedge", img_size: int = 64,
                 encoder_lr_scale: float = ENCODER_LR_SCALE, pool: str = TACTILE_POOL) -> Path:
    """Behaviour cloning of one arm on one part's demonstrations -> the policy folder `out`. encoder_lr_scale:
    the pre-trained (t3) encoder's lr as a share of `lr`; pool: the tactile embedding (`T3.embed`'s cls or mean)."""
    from tacsim.io import write_dir_atomically
    from tacsim.progress import tqdm
    from tacsim.t3.checkpoint import weights_digest
    from tacsim.tasks.demos import ACTION_KEYS, dataset_names

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    demos = load_demos(demo_root, part)
    if not demos:
        raise UserError(f"{demo_root}: no training demonstrations of part {part!r}")
    demo_meta = json.loads((Path(demo_root) / dataset_names(part)["left"] / "metadata.json").read_text())
    t3, meta = build_t3(arm, checkpoint, sensor, img_size)
    if t3 is not None:
        img_size = t3.img_size
    norm, mode = tactile_norm(arm, meta, sensor, demo_meta)
    background = None
    if mode != "none":   # a checkpoint pre-trained on difference images: subtract the sensor's no-contact frame
        from PIL import Image

        background = np.asarray(Image.open(Path(demo_root) / dataset_names(part)["left"] / "background.png"))
    inputs = Inputs(img_size, demos[0]["camera"].shape[0], norm, background)
    policy = InsertionPolicy(arm, t3, sensor, pool)
    # the dataset once as tensors (a few thousand steps at most)
    states = torch.stack([inputs.state([d["labels"][k] for k in STATE_KEYS]) for d in demos])
    cameras = torch.stack([inputs.camera(d["camera"]) for d in demos])
    actions = torch.tensor([[d["labels"][k] for k in ACTION_KEYS] for d in demos], dtype=torch.float32)
    if t3 is not None:
        lefts = torch.stack([inputs.tactile(d["left"]) for d in demos])
        rights = torch.stack([inputs.tactile(d["right"]) for d in demos])
    groups = [{"params": [p for n, p in policy.named_parameters() if not n.startswith("t3.")], "lr": lr}]
    if t3 is not None:
        groups.append({"params": list(policy.t3.parameters()),
                       "lr": lr * (encoder_lr_scale if arm == "t3" else 1.0)})
    opt = torch.optim.AdamW(groups, weight_decay=0.05)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: min(1.0, (k + 1) / max(1, steps // 10))
                                              * 0.5 * (1 + np.cos(np.pi * k / steps)))
    policy.train()
    losses = []
    bar = tqdm(range(steps), desc=f"bc {part}/{arm}", unit="step")
    for _ in bar:
        idx = torch.as_tensor(rng.integers(0, len(demos), min(batch_size, len(demos))))
        extra = (lefts[idx], rights[idx]) if t3 is not None else ()
        pred = policy(states[idx], cameras[idx], *extra)
        loss = (((pred - actions[idx]) / MAX_STEP_MM) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    bar.close()
    record = {"arm": arm, "part": part, "sensor": sensor, "img_size": img_size, "camera_px": inputs.camera_px,
              "tactile_norm": [list(norm[0]), list(norm[1])], "background": mode, "checkpoint": checkpoint,
              "checkpoint_sha256": None if checkpoint is None else weights_digest(checkpoint),
              "steps": steps, "batch_size": batch_size, "lr": lr, "seed": seed, "demos": len(demos),
              "encoder_lr_scale": encoder_lr_scale if arm == "t3" else None, "tactile_pool": pool,
              "loss_first_last": [float(np.mean(losses[:10])), float(np.mean(losses[-10:]))],
              "t3_architecture": None}
    if t3 is not None:
        from tacsim.t3.checkpoint import architecture

        record["t3_architecture"] = architecture(t3)

    def write(tmp: Path):
        torch.save(policy.state_dict(), tmp / "policy.pt")
        (tmp / "policy.json").write_text(json.dumps(record, indent=1))
        if background is not None:
            np.save(tmp / "background.npy", background)

    write_dir_atomically(Path(out), "policy.json", write, what="policy")
    return Path(out)


def load_policy(path):
    """A policy folder -> (InsertionPolicy in eval mode, Inputs, record)."""
    from tacsim.t3.checkpoint import build_from_architecture

    path = Path(path)
    try:
        record = json.loads((path / "policy.json").read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: not a policy folder (policy.json: {e})") from None
    t3 = build_from_architecture(record["t3_architecture"]) if record["t3_architecture"] else None
    policy = InsertionPolicy(record["arm"], t3, record["sensor"], record.get("tactile_pool", "cls"))
    policy.load_state_dict(torch.load(path / "policy.pt", map_location="cpu", weights_only=True))
    policy.eval()
    bg = np.load(path / "background.npy") if (path / "background.npy").exists() else None
    inputs = Inputs(record["img_size"], record["camera_px"], record["tactile_norm"], bg)
    return policy, inputs, record


@torch.no_grad()
def act(policy: InsertionPolicy, inputs: Inputs, obs: dict) -> np.ndarray:
    """The policy's move (mm) for one observation."""
    return policy(*inputs.batch([obs], touch=policy.t3 is not None))[0].numpy().astype(float)
