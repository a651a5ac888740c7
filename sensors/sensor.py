"""The Sensor object: a validated spec turned into the mechanics grid, the camera lookup maps and the optics, with
`render(press_result)` giving the tactile image."""
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tacsim.errors import UserError
from tacsim.sensors import geometry, optics as optics_mod, shadows
from tacsim.sensors.markers import marker_field
from tacsim.sensors.optics import Optics


@dataclass(frozen=True)
class GelParams:
    E_MPa: float
    nu: float
    thickness_mm: float
    width_mm: float
    height_mm: float


def taxim_calib_dir(name):
    """Folder of taxim's bundled calibration data (found without importing taxim, whose renderers pull in extra
    packages)."""
    spec = importlib.util.find_spec("taxim")
    if spec is None or not spec.submodule_search_locations:
        raise UserError(f"background 'taxim:{name}' needs the taxim package (pip install taxim)")
    folder = Path(list(spec.submodule_search_locations)[0]) / "calib" / name
    if not (folder / "dataPack.npz").is_file():
        raise UserError(f"background 'taxim:{name}': {folder / 'dataPack.npz'} not found")
    return folder


def load_frame(background, size_hw):
    """A real no-contact frame as float32 RGB [H, W, 3] at the camera resolution (area-resampled if needed)."""
    import cv2

    if background.startswith("taxim:"):
        data = np.load(taxim_calib_dir(background.split(":", 1)[1]) / "dataPack.npz", allow_pickle=False)
        frame = data["f0"][..., ::-1]  # taxim stores BGR
    elif background.lower().endswith(".npy"):
        frame = np.load(background, allow_pickle=False)
    else:
        frame = cv2.imread(background, cv2.IMREAD_COLOR)
        if frame is None:
            raise UserError(f"{background}: cannot decode the background image")
        frame = frame[..., ::-1]
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise UserError(f"{background}: a background frame must be an RGB image [H, W, 3], got shape {frame.shape}")
    H, W = size_hw
    if frame.shape[:2] != (H, W):
        frame = cv2.resize(np.ascontiguousarray(frame), (W, H), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame, dtype=np.float32)


LARGE_IMAGE_PIXELS = 1 << 21   # above ~2 Mpx, say that building and rendering take a while


@dataclass
class _LearnedTensors:
    """A learned shading model as the render needs it, kept while its coefficients and normal limit stay."""
    key: tuple                        # (the coefficients' float32 bytes, normal limit)
    coef: torch.Tensor                # [N_FEATURES, 3]
    positions: torch.Tensor           # LearnedShading.position_terms of the image
    undeformed_shade: torch.Tensor | None = None   # the undeformed membrane's shade, once computed


class Sensor:
    """One simulated sensor. Build with `tacsim.sensors.load_sensor(name_or_path)`."""

    def __init__(self, spec, path=None):
        from tacsim import runtime

        runtime.ti_init()
        self.device = runtime.device()
        self.spec = spec
        self.path = None if path is None else Path(path)
        self.name = spec["name"]
        self.encoder = spec["encoder"]
        self.description = spec["description"]
        self.geometry = spec["gel"]["shape"]
        self.markers = spec["markers"] is not None
        g = spec["gel"]
        self.gel = GelParams(g["E_MPa"], g["nu"], g["thickness_mm"], g["width_mm"], g["height_mm"])
        self.force_range_N = tuple(spec["mechanics"]["force_range_N"])
        self.jpeg_quality = spec["optics"]["jpeg_quality"]
        self.camera = geometry.Camera(spec["camera"])
        self.image_size = (self.camera.H, self.camera.W)
        if self.camera.H * self.camera.W > LARGE_IMAGE_PIXELS:
            from tacsim.progress import note

            note(f"{self.name}: a {self.camera.H}x{self.camera.W} camera image: its view map and each render take "
                 f"tens of seconds on a CPU (about 25 s for 2048x2048 on 2 cores)")
        self.grid = geometry.make_grid(spec, self.device)
        self.view = geometry.view_maps(spec, self.camera, self.grid)
        self._zeros = torch.zeros((self.grid.ny, self.grid.nx), dtype=torch.float32, device=self.device)
        self._surf = torch.empty((self.grid.ny, self.grid.nx, optics_mod.N_SURF), dtype=torch.float32,
                                 device=self.device)
        self._surf_rest = None   # the undeformed membrane packed, once rendered
        self._view = self._view_vignetting = None   # the packed view map and the vignetting it holds
        self._frame = None
        self._shadow_feats = None  # shadows.ShadowFeatures of this grid, built when first needed
        # kept across set_optics while the learned model stays (the randomiser sets new optics for every draw):
        self._learned_state = None     # _LearnedTensors of the learned model
        self._shadow_kernels = None    # (its shadow weights' bytes, their combined spectra)
        self._no_shade = torch.zeros((3, 1, 1), dtype=torch.float32, device=self.device)
        if spec["optics"]["background"] != "render":
            self._frame = torch.from_numpy(load_frame(spec["optics"]["background"], self.image_size)).to(self.device)
        self.set_optics(Optics.from_spec(spec))

    def __repr__(self):
        return f"Sensor({self.name!r}, {self.geometry}, {self.image_size[0]}x{self.image_size[1]})"

    # -- optics -------------------------------------------------------------------------------------------------
    def set_optics(self, optics):
        """Use these optics parameters from now on (an `Optics`; rebuilds the background reference)."""
        self.optics = optics
        if self._view is None:
            self._view = torch.from_numpy(self.view.packed(optics.vignetting)).to(self.device).contiguous()
        elif optics.vignetting != self._view_vignetting:   # only the vignette channel depends on the optics
            vignette = (1.0 - optics.vignetting * self.view.radius2).astype(np.float32)
            self._view[..., optics_mod.VIEW_VIGNETTE] = torch.from_numpy(vignette).to(self.device)
        self._view_vignetting = optics.vignetting
        self._leds = torch.from_numpy(optics.led_table()).to(self.device).contiguous()
        self._set_learned(optics.learned)
        self._prm = torch.from_numpy(optics.param_vector(self.camera.distance_mm, self.grid.dx_mm)).to(self.device)
        if optics.learned is None or not np.any(optics.learned.shadow):
            self._shadow_kernels = None   # the learned model's in-gel shadow term (sensors/shadows.py), if it has one
        else:
            key = optics.learned.shadow.tobytes()
            if self._shadow_kernels is None or self._shadow_kernels[0] != key:
                self._shadow_kernels = (key, self._shadow_features().combined(optics.learned.shadow))
        H, W = self.image_size
        if self._frame is None:
            self._offset = torch.zeros((H, W, 3), dtype=torch.float32, device=self.device)
        else:
            # A real frame replaces the rendered background: out = frame + render(deformed) - render(undeformed).
            self._offset = self._frame - self._linear(None)

    def _set_learned(self, learned):
        """The learned model's coefficients and per-pixel position terms as tensors."""
        if learned is None:
            self._learned_state = None
            return
        coef = np.asarray(learned.coef, np.float32)
        key = (coef.tobytes(), learned.normal_limit)
        if self._learned_state is None or self._learned_state.key != key:
            self._learned_state = _LearnedTensors(key, torch.from_numpy(coef).to(self.device),
                                                  learned.position_terms(*self.image_size, self.device))

    def _shade_table(self, undeformed=False):
        """The render kernels' per-pixel learned colour on the surface packed last ([3, H, W]; a dummy without a
        learned model). undeformed: that surface is the undeformed membrane (its shade is computed once)."""
        if self._learned_state is None:
            return self._no_shade
        state = self._learned_state
        if undeformed and state.undeformed_shade is not None:
            return state.undeformed_shade
        normals = torch.empty((*self.image_size, 3), dtype=torch.float32, device=self.device)
        optics_mod.sample_normals(self._surf, self._view, normals)
        shade = self.optics.learned.shade(normals, state.positions, state.coef).contiguous()
        if undeformed:
            state.undeformed_shade = shade
        return shade

    def _flags(self):
        """The render kernels' compile-time switches: (learned shading, cast shadows)."""
        return self.optics.learned is not None, bool(self.optics.shadows)

    def _render_packed(self, offset, noise_seed, out, undeformed=False):
        """The image kernel on the surface packed last (uint8 [H, W, 3] into `out`; noise_seed < 0: no noise;
        undeformed: that surface is the undeformed membrane)."""
        optics_mod.render_image(self._surf, self._view, self._leds, self._shade_table(undeformed), self._prm, offset,
                                noise_seed, self._noise_columns(noise_seed), out,
                                *self._flags(), self.optics.marker_pitch_mm > 0)

    def _noise_columns(self, noise_seed):
        # on the sensor's device (a numpy argument would be copied to a GPU and back at every launch)
        return torch.from_numpy(optics_mod.noise_columns(noise_seed, self.image_size[1])).to(self.device)

    def set_background_frame(self, frame, optics=None):
        """Use this real no-contact frame (float RGB [H, W, 3], 0..255) as the background from now on (None: the
        rendered background), with new optics if given (one rebuild of the background reference for both); the
        randomiser's draws go through here."""
        self._frame = None if frame is None else torch.as_tensor(
            np.ascontiguousarray(frame, dtype=np.float32)).to(self.device)
        self.set_optics(self.optics if optics is None else optics)

    def _fields(self, res):
        if res is None:
            return self._zeros, self._zeros, self._zeros
        out = []
        for name in ("uz", "ux", "uy"):
            t = getattr(res, name)
            if tuple(t.shape) != (self.grid.ny, self.grid.nx):
                raise ValueError(f"PressResult.{name} has shape {tuple(t.shape)}, the grid of sensor {self.name!r} "
                                 f"is {(self.grid.ny, self.grid.nx)}")
            out.append(t.to(device=self.device, dtype=torch.float32).contiguous())
        return out

    def _pack(self, res):
        uz, ux, uy = self._fields(res)
        if res is None and self._surf_rest is not None:
            self._surf.copy_(self._surf_rest)   # the undeformed membrane (every randomised draw renders it)
        else:
            if self.optics.marker_pitch_mm > 0 and res is not None:
                # markers ride on a one-to-one smoothing of the in-plane field (see sensors/markers.py)
                ux, uy = marker_field(ux, uy, self.grid.dx_mm, 0.5 * self.optics.marker_radius_mm)
            optics_mod.pack_surface(self.grid.surface_z, uz, ux, uy, self.grid.dx_mm, self._surf)
            if res is None:
                self._surf_rest = self._surf.clone()
        if self.optics.shadows:
            self._prm[optics_mod.P_HMIN] = float(self._surf[..., 6].min())
            # grid box within one shadow march of any deformation (pixels outside it cannot be shaded)
            dented = uz > 1e-5
            rows, cols = torch.nonzero(dented.any(dim=1)), torch.nonzero(dented.any(dim=0))
            reach = int(optics_mod.SHADOW_STEPS * optics_mod.SHADOW_STEP_CELLS) + 1
            box = ([rows.min() - reach, rows.max() + reach, cols.min() - reach, cols.max() + reach]
                   if len(rows) else [1, 0, 1, 0])
            self._prm[optics_mod.P_BOX:optics_mod.P_BOX + 4] = torch.tensor([float(b) for b in box])

    def _shadow_features(self):
        if self._shadow_feats is None:
            self._shadow_feats = shadows.ShadowFeatures((self.grid.ny, self.grid.nx), self.grid.dx_mm, self.device)
        return self._shadow_feats

    def _offset_for(self, res):
        """The per-pixel additive term of a press: the background offset, plus the learned shadow term."""
        if self._shadow_kernels is None or res is None:
            return self._offset
        lim = self.optics.learned.uz_limit_mm
        uz = self._fields(res)[0].clamp(-lim, lim)   # the deepest the fit saw (LearnedShading.uz_limit_mm)
        return self._offset + shadows.to_pixels(self._shadow_features().colour(uz, self._shadow_kernels[1]), self._view)

    def shadow_features(self, res):
        """Per pixel, the shadow features A_{k,L} of a press (sensors/shadows.py): float32 [H, W, N] numpy, what the
        learned model's shadow weights multiply."""
        feats = self._shadow_features().features(self._fields(res)[0])
        return shadows.to_pixels(feats, self._view).cpu().numpy()

    def _linear(self, res):
        self._pack(res)
        out = torch.empty((*self.image_size, 3), dtype=torch.float32, device=self.device)
        optics_mod.render_linear(self._surf, self._view, self._leds, self._shade_table(res is None), self._prm, out,
                                 *self._flags())
        return out

    # -- rendering ----------------------------------------------------------------------------------------------
    def render(self, res, rng=None, noise=True, jpeg_quality=None):
        """The tactile image of a press (a PressResult, or None for no contact): uint8 [H, W, 3] RGB.
        noise: add camera noise drawn from `rng` (a numpy Generator or a seed); jpeg_quality: if given, pass the
        image through a JPEG round trip at that quality."""
        self._pack(res)
        seed = -1
        if noise and self.optics.noise_std > 0:
            if rng is None:
                raise ValueError("render(noise=True) needs rng (a numpy Generator or a seed) for the camera noise")
            # One draw from rng seeds the counter-based noise generator inside the kernel (fast, same on GPU).
            seed = int(np.random.default_rng(rng).integers(0, 2**31 - 1))
        out = torch.empty((*self.image_size, 3), dtype=torch.uint8, device=self.device)
        self._render_packed(self._offset_for(res), seed, out, undeformed=res is None)
        image = out.cpu().numpy()
        if jpeg_quality is not None:
            image = optics_mod.jpeg_roundtrip(image, jpeg_quality)
        return image

    def render_float(self, res):
        """Shading plus background (0..255 float32 [H, W, 3] numpy), without markers, noise or rounding: a smooth
        function of the optics parameters, for fitting them to real frames."""
        return (self._linear(res) + self._offset_for(res)).cpu().numpy()

    def pixel_normals(self, res):
        """Unit outward normal of the (deformed) membrane seen by each pixel, float32 [H, W, 3] numpy (zero where
        a pixel sees no gel): what the learned shading model reads."""
        self._pack(res)
        out = torch.empty((*self.image_size, 3), dtype=torch.float32, device=self.device)
        optics_mod.sample_normals(self._surf, self._view, out)
        return out.cpu().numpy()

    def background(self):
        """The no-contact image without noise."""
        return self.render(None, noise=False)

    # -- camera helpers -----------------------------------------------------------------------------------------
    def pixel_to_sensor(self, u, v):
        """Pixel coordinates (u = column, v = row) -> the undeformed gel point they see (x, y, z in mm) and whether
        the pixel sees the gel."""
        points, valid = self.camera.cast(self.spec["gel"], np.asarray(u, float), np.asarray(v, float))
        return points, valid

    def grid_to_pixels(self, field):
        """A field on the mechanics grid ([ny, nx] numpy) as the camera sees it: float32 [H, W] numpy, bilinear at
        each pixel's gel point, 0 where a pixel sees no gel (the image-space view of `--fields-view image`)."""
        t = torch.as_tensor(np.asarray(field, np.float32), device=self.device)[None]
        return shadows.to_pixels(t, self._view)[..., 0].cpu().numpy().astype(np.float32)

    def sensor_to_pixel(self, points):
        """Sensor-frame points [..., 3] -> pixel coordinates (u, v)."""
        return self.camera.project(points)

    def with_overrides(self, overrides):
        """A new Sensor from this one's spec with dotted-path overrides (validated)."""
        from tacsim.sensors.spec import validate

        return Sensor(validate(self.spec, str(self.path or self.name), overrides), self.path)
