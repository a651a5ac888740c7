"""`t3 attention --checkpoint C --sensor S IMAGES... --out DIR`: attention-rollout maps as PNGs.

Each image is preprocessed as `t3 encode` does (the paper's evaluation crop, the checkpoint's mean/std for the
sensor, its --background subtracted) and written as DIR/<image stem>_attention.png: image | rollout through the sensor's encoder | rollout
through encoder + trunk, each map normalised to 0..1 and laid over the image (jet: red = most attended);
small inputs are enlarged (nearest) to at least 192 px tall."""
import cv2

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
    from tacsim.io import output_path, write_image
    from tacsim.t3.cli.encode import collect_images, load_for_images, load_input
    from tacsim.t3.train.attention import attention_panels

    paths = collect_images(args.images)
    out = output_path(args.out, kind="dir")
    model, encoder, (mean, std, source), background, transform = load_for_images(args)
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
        write_image(file, panel)
    print(f"wrote {len(paths)} attention panel(s) to {out} (image | encoder rollout | encoder+trunk rollout; "
          f"encoder {encoder!r}, normalisation: {source})")
    return 0
