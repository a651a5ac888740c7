"""`t3 attention --checkpoint C --sensor S IMAGES... --out DIR`: attention-rollout maps as PNGs.

Each image is preprocessed as `t3 encode` does (the paper's evaluation crop, the checkpoint's mean/std for the
sensor, its --background subtracted) and written as DIR/<image stem>_attention.png: image | rollout through the sensor's encoder | rollout
through encoder + trunk, each map normalised to 0..1 and laid over the image (jet: red = most attended);
small inputs are enlarged (nearest) to at least 192 px tall."""
from pathlib import Path

import cv2
import numpy as np

from tacsim.errors import UserError
from tacsim.t3.cli.encode import add_background_argument
from tacsim.t3.model import SIZES

MIN_HEIGHT = 192   # px of a written panel


def add_arguments(p, name):
    p.add_argument("--checkpoint", required=True, help="checkpoint directory (ours, or the original t3 layout)")
    p.add_argument("--sensor", required=True, help="sensor (or encoder) name whose encoder sees the images")
    p.add_argument("images", nargs="+", help="image files and/or folders (their image files, sorted by name)")
    p.add_argument("--out", required=True, help="output folder for the PNGs")
    p.add_argument("--dataset", help="which of the checkpoint's per-dataset mean/std to use (default: the "
                                     "entries for --sensor)")
    add_background_argument(p)
    p.add_argument("--size", choices=list(SIZES), help="original layout only: the size of the weights")


def run(args):
    from tacsim.t3.train.attention import attention_panels
    from tacsim.t3.checkpoint import load_any
    from tacsim.t3.cli.encode import background_for, collect_images, image_norm_for, load_input, preprocess

    paths = collect_images(args.images)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    model, meta, report = load_any(args.checkpoint, size=args.size)
    for note in report.get("notes", []):
        print(f"note: {note}")
    encoder = model.encoder_name(args.sensor)
    mean, std, source, mode = image_norm_for(meta, args.sensor, args.dataset)
    background = background_for(mode, args.background)
    transform = preprocess(model.img_size, mean, std)
    model.eval()
    out.mkdir(parents=True, exist_ok=True)
    stems = {}
    for path in paths:
        x = transform(load_input(path, background))[None]
        panel = attention_panels(model, x, encoder, mean, std)[0]
        stem = path.stem if path.stem not in stems else f"{path.stem}_{stems[path.stem]}"
        stems[path.stem] = stems.get(path.stem, 0) + 1
        file = out / f"{stem}_attention.png"
        k = -(-MIN_HEIGHT // panel.shape[0])     # small inputs (64 px) shown enlarged, whole pixels per pixel
        if k > 1:
            panel = cv2.resize(panel, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(file), cv2.cvtColor(np.ascontiguousarray(panel), cv2.COLOR_RGB2BGR))
    print(f"wrote {len(paths)} attention panel(s) to {out} (image | encoder rollout | encoder+trunk rollout; "
          f"encoder {encoder!r}, normalisation: {source})")
    return 0
