"""Domain randomisation for `tacsim generate --randomize`: per press sequence, a draw of the optics, the gel, the
camera, the background, the camera noise model and the marker appearance from the ranges in the spec's
`randomize:` section.

Everything is drawn from a generator seeded with (seed, sequence, SALT), so a sequence's look is a pure function
of the dataset seed and its id (any worker, any resume, the same bytes). The draw is a JSON-able dict stored in
each sample's labels. How each part acts:
  optics   LED intensities / colours / positions, albedo, specular, ambient, vignetting: a modified `Optics`;
  gel      stiffness: linear elasticity makes the field of force F on a gel of modulus s*E the field of force
           F/s on the nominal gel, so the press runs at F/s and the labels carry F (exact, no new kernel);
           thickness: one of three sensors (1-a, 1, 1+a) x thickness, built once per process;
  camera   pose jitter as a small image shift and rotation, focus as a Gaussian blur;
  background  a real frame from the pool (the spec's own, or `background_pool`), shifted and with a gain per
           channel; rendered backgrounds get the gain only; an uneven coating (a smooth low-frequency gain field)
           and dust specks (small dark soft spots) over every background;
  noise    shot noise (variance proportional to the signal), read noise, row and column offsets, drawn per
           frame from the frame's noise generator;
  markers  radius scale, opacity jitter, a slightly different ink colour.
"""
import dataclasses
from pathlib import Path

import numpy as np

from tacsim.errors import UserError

SALT = 0x5EED7A


def _u(rng, a, centre=1.0):
    return float(centre + rng.uniform(-a, a))


class Randomizer:
    """Draws and applies the per-sequence randomisation of one sensor."""

    def __init__(self, sensor, seed):
        self.base = sensor
        self.seed = int(seed)
        self.ranges = sensor.spec["randomize"]
        self._variants = {1.0: sensor.with_overrides({})}  # its own copies: `sensor` keeps its nominal look
        self.optics = sensor.optics  # the nominal optics (the sensors' own are replaced per sequence)
        self._frames = self._pool()

    def _pool(self):
        """The real no-contact frames to draw from (float [H, W, 3]); empty for a rendered background."""
        from tacsim.sensors.sensor import load_frame

        frames = []
        if self.base._frame is not None:
            frames.append(self.base._frame.cpu().numpy())
        base_dir = self.base.path.parent if self.base.path is not None else Path.cwd()
        for k, item in enumerate(self.ranges["background_pool"]):
            path = Path(item) if Path(item).is_absolute() else base_dir / item
            if not path.is_file():
                raise UserError(f"{self.base.path or self.base.name}: field 'randomize.background_pool[{k}]': "
                                f"{item!r}: no such image file")
            frames.append(load_frame(str(path), self.base.image_size))
        return frames

    # -- the draw ---------------------------------------------------------------------------------------------
    def draw(self, sequence):
        """The randomisation of one sequence: a JSON-able dict (what the sample labels store)."""
        r, o = self.ranges, self.optics
        rng = np.random.default_rng([self.seed, int(sequence), SALT])
        n = len(o.led_xyz)
        d = {
            "led_intensity": [_u(rng, r["led_intensity"]) for _ in range(n)],
            "led_colour": [[_u(rng, r["led_colour"]) for _ in range(3)] for _ in range(n)],
            "led_shift_mm": [[float(rng.uniform(-1, 1) * r["led_position_mm"]) for _ in range(2)] for _ in range(n)],
            "albedo": [_u(rng, r["albedo"]) for _ in range(3)],
            "specular": _u(rng, r["specular"]),
            "ambient": [float(rng.uniform(0, r["ambient"])) for _ in range(3)],
            "vignetting": float(rng.uniform(0, r["vignetting"])),
            "stiffness": _u(rng, r["stiffness"]),
            "thickness": float([1 - r["thickness"], 1.0, 1 + r["thickness"]][rng.integers(3)]),
            "camera_shift_px": [float(rng.uniform(-1, 1) * r["camera_shift_px"]) for _ in range(2)],
            "camera_rotate_deg": float(rng.uniform(-1, 1) * r["camera_rotate_deg"]),
            "blur_px": float(rng.uniform(0, r["blur_px"])),
            "background": int(rng.integers(len(self._frames))) if self._frames else -1,
            "background_gain": [_u(rng, r["background_gain"]) for _ in range(3)],
            "background_shift_px": [float(rng.uniform(-1, 1) * r["background_shift_px"]) for _ in range(2)],
            "coating": float(rng.uniform(0, r["coating"])),
            "coating_seed": int(rng.integers(2 ** 31 - 1)),
            "dust": int(rng.integers(r["dust"] + 1)),
            "shot_noise": float(rng.uniform(0, r["shot_noise"])),
            "read_noise": float(rng.uniform(0, r["read_noise"])),
            "row_noise": float(rng.uniform(0, r["row_noise"])),
            "column_noise": float(rng.uniform(0, r["column_noise"])),
            "marker_radius": _u(rng, r["marker_radius"]),
            "marker_grey": float(rng.uniform(0, r["marker_grey"])),
            "marker_colour": [float(rng.uniform(0, r["marker_grey"] / 3)) for _ in range(3)],
        }
        return d

    # -- applying it --------------------------------------------------------------------------------------------
    def gel_for(self, d):
        """The sensor of this draw's gel (its thickness variant, shared by the draws of that thickness): what a press
        needs; its optics are whatever the last `sensor_for` set."""
        t = d["thickness"]
        if t not in self._variants:
            self._variants[t] = self.base.with_overrides({"gel.thickness_mm": self.base.gel.thickness_mm * t})
        return self._variants[t]

    def sensor_for(self, d):
        """The sensor to press and render this sequence with (thickness variant, optics and background set)."""
        s = self.gel_for(d)
        o = self.optics
        xyz = o.led_xyz.copy()
        for k in range(len(xyz)):
            if not o.led_is_direction[k]:
                xyz[k, :2] += d["led_shift_mm"][k]
        rgb = o.led_rgb * np.array(d["led_intensity"])[:, None] * np.array(d["led_colour"])
        mk = {}
        if o.marker_pitch_mm > 0:
            radius = min(o.marker_radius_mm * d["marker_radius"], 0.45 * o.marker_pitch_mm / (1 + o.marker_size_jitter))
            mk = dict(marker_radius_mm=radius, marker_grey_jitter=min(1.0, o.marker_grey_jitter + d["marker_grey"]),
                      marker_rgb=np.clip(o.marker_rgb + np.array(d["marker_colour"]), 0, 1))
        optics = dataclasses.replace(
            o, led_xyz=xyz, led_rgb=rgb, albedo=np.clip(o.albedo * np.array(d["albedo"]), 0, 1),
            specular=o.specular * d["specular"], ambient=np.clip(o.ambient + np.array(d["ambient"]), 0, 1),
            vignetting=min(0.95, o.vignetting + d["vignetting"]), **mk)
        s.set_background_frame(self._background(d), optics)
        return s

    def _background(self, d):
        if d["background"] < 0:
            return None
        import cv2

        frame = self._frames[d["background"]]
        H, W = frame.shape[:2]
        m = np.float32([[1, 0, d["background_shift_px"][0]], [0, 1, d["background_shift_px"][1]]])
        frame = cv2.warpAffine(frame, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return frame * np.float32(d["background_gain"])

    def force(self, force, d):
        """The force to press the nominal-stiffness gel with so that it deforms like `force` on the drawn gel."""
        return force / d["stiffness"]

    def finish(self, image, d, rng):
        """Camera pose, focus, coating, dust, gain (rendered backgrounds) and the noise model on a rendered
        uint8 image; `rng` is the frame's noise generator. Returns uint8 RGB."""
        import cv2

        H, W = image.shape[:2]
        img = image.astype(np.float32)
        if d["background"] < 0:
            img *= np.float32(d["background_gain"])
        # uneven coating: a smooth gain field (a few random cosines), and dust specks (soft dark spots)
        crng = np.random.default_rng(d["coating_seed"])
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        field = np.zeros((H, W), np.float32)
        for _ in range(4):
            fx, fy, ph = crng.uniform(0.5, 2.5) / W, crng.uniform(0.5, 2.5) / H, crng.uniform(0, 2 * np.pi)
            field += np.cos(2 * np.pi * (fx * u + fy * v) + ph).astype(np.float32)
        img *= (1 + d["coating"] * field / 4)[..., None]
        for _ in range(d["dust"]):
            cu, cv_, rad = crng.uniform(0, W), crng.uniform(0, H), crng.uniform(0.5, 2.5) * max(H, W) / 320
            depth = crng.uniform(0.2, 0.6)
            img *= (1 - depth * np.exp(-((u - cu) ** 2 + (v - cv_) ** 2) / (2 * rad ** 2)))[..., None]
        # camera pose (small shift + rotation about the image centre) and focus
        m = cv2.getRotationMatrix2D(((W - 1) / 2, (H - 1) / 2), d["camera_rotate_deg"], 1.0)
        m[:, 2] += d["camera_shift_px"]
        img = cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if d["blur_px"] > 0.05:
            img = cv2.GaussianBlur(img, (0, 0), d["blur_px"])
        # camera noise: shot (signal-dependent) + read, and row / column patterns
        rng = np.random.default_rng(rng)
        std = np.sqrt(d["read_noise"] ** 2 + d["shot_noise"] * np.clip(img, 0, None))
        img = img + std * standard_normal(rng, img.shape)
        img += (d["row_noise"] * rng.standard_normal((H, 1, 1))).astype(np.float32)
        img += (d["column_noise"] * rng.standard_normal((1, W, 1))).astype(np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


def standard_normal(rng, shape):
    """float32 standard normal samples from rng's uniforms by the Box-Muller transform: a frame's worth in 0.65 ms
    where Generator.standard_normal takes 2.5 ms (~11 ns a sample on the 2-core VM), the same distribution."""
    n = int(np.prod(shape))
    u = rng.random((2, (n + 1) // 2), dtype=np.float32)
    radius = np.sqrt(np.float32(-2.0) * np.log1p(-u[0]))   # 1 - u in (0, 1]: finite
    angle = np.float32(2.0 * np.pi) * u[1]
    return np.concatenate([radius * np.cos(angle), radius * np.sin(angle)])[:n].reshape(shape)
