"""Optics: the fittable illumination parameters (`Optics`), the Taichi kernels that shade the deformed membrane,
paint the markers and add noise, and the JPEG round trip.

Image model, per pixel p seeing membrane point P (normal n pointing into the gel, towards the camera):
    I(p) = vignette(p) * 255 * (ambient * albedo
                                + sum_k rgb_k * att_k * vis_k * (albedo * E(n.L_k)^e + specular * w(n.L_k) D(max(0, n.H_k))))
with L_k the direction to LED k, E the irradiance of a light of angular radius a (`light_spread_deg`: the LEDs
light the membrane through the gel, whose scattering spreads each into an extended source): E(t) = t where the
whole source is above the surface's horizon (t >= sin a), 0 where none is (t <= -sin a), and (t + sin a)^2 /
(4 sin a) between (the standard sphere-light approximation, continuous in value and slope: no hard terminator
line across a dent); e the coating's response exponent (`response_exponent`, Minnaert's k: 1 = Lambertian, below 1
a response that saturates towards the light, above 1 a steeper one; fitted to real presses, docs/benchmarks.md); w the
smoothstep of the same band, so the highlight fades out with its light;
att_k = 1 / (1 + falloff_k * distance^2) for point lights (1 for distant ones),
H_k the Blinn half vector between L_k and the direction to the camera, D(x) = x / (s - s x + x) Schlick's
rational approximation of x^s (s = shininess), vis_k the shadow term (1 without shadows; its penumbra grows
with the distance to the occluder as the source's angular size makes it).
A real no-contact frame F replaces the rendered background: out = F + I(deformed) - I(undeformed).
Markers are painted over that: each pixel's material point (the seen point with the surface displacement taken
back out: the inverse of m -> m + u(m) for a smoothed, one-to-one u, see `markers.py`) is tested against the
jittered dot grid; every dot has its own radius and opacity (hashed from its grid node) and a soft edge. Camera noise is added
last: per pixel and channel the sum of the four bytes of an integer hash of (row, col, seed), rescaled to unit
variance (close to Gaussian, bounded at 3.5 sigma); `seed` is one integer drawn from the caller's numpy Generator,
so the same rng state gives the same bytes on CPU and GPU.
"""
import dataclasses
from dataclasses import dataclass

import numpy as np
import taichi as ti

import tacsim.taichi_frontend  # noqa: F401  (before the kernels below: faster kernel building)
from tacsim.io import decode_jpeg, encode_jpeg
from tacsim.sensors.shading import LearnedShading, load_learned

# Channels of the packed surface field [ny, nx, 7] and of the per-pixel view map [H, W, 8].
N_SURF = 7      # normal x, y, z (out of the gel), uz, ux, uy, deformed height
N_VIEW = 8      # grid_i, grid_j, x, y, z, footprint_mm, vignette, coverage
VIEW_VIGNETTE = 6
# Slots of the scalar parameter vector the render kernel reads.
P_ALBEDO, P_AMBIENT, P_SPEC, P_SHIN, P_CAMD, P_HOUSING, P_MARKER = 0, 3, 6, 7, 8, 9, 12
P_PITCH, P_RADIUS, P_JITTER, P_SEED, P_HAS_MARKERS, P_SHADOWS, P_DX, P_NOISE, P_HMIN, P_BOX = range(15, 25)
# P_BOX..P_BOX+3: grid rows/cols (i0, i1, j0, j1) within shadow reach of any deformation
P_MK_SOFT, P_MK_SIZE, P_MK_GREY = 29, 30, 31  # marker edge softness, size and grey-level variation
P_LEARNED = 32          # 1 = learned shading (see LearnedShading)
P_SPREAD = 33           # sin of the lights' angular radius (light_spread_deg)
P_RESPONSE = 34         # the coating's response exponent (response_exponent)
# (P_HAS_MARKERS, P_SHADOWS and P_LEARNED describe the optics to readers of the vector; the render kernels take
# them as compile-time switches, Sensor._flags)
N_PARAMS = 35
SHADOW_STEPS = 24       # shadow rays march this many steps of SHADOW_STEP_CELLS grid cells towards each light
SHADOW_STEP_CELLS = 2.0
SHADOW_PENUMBRA_MM = 0.03


def strip_points(start, end, count):
    """The `count` point lights of an LED strip, evenly from `start` to `end` (both included): [count, 3] mm."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    return a + (b - a) * np.linspace(0, 1, count)[:, None]


@dataclass
class Optics:
    """Every optics parameter of one sensor. `to_vector`/`from_vector` flatten the continuous ones (for fitting to
    real frames); `led_is_direction`, `shadows` and the marker layout are structure and stay fixed."""

    led_xyz: np.ndarray          # [n, 3] point-light position (mm) or unit direction towards a distant light
    led_is_direction: np.ndarray  # [n] bool
    led_rgb: np.ndarray          # [n, 3] colour x intensity
    led_falloff: np.ndarray      # [n] 1 / half_distance^2 (1/mm^2; 0 = no falloff)
    albedo: np.ndarray           # [3]
    ambient: np.ndarray          # [3]
    specular: float
    shininess: float
    vignetting: float
    noise_std: float             # grey levels
    housing_rgb: np.ndarray      # [3]
    marker_rgb: np.ndarray       # [3]
    shadows: bool = False
    marker_pitch_mm: float = 0.0  # 0 = no markers
    marker_radius_mm: float = 0.0
    marker_jitter: float = 0.0
    marker_seed: int = 0
    marker_softness: float = 0.0   # width of the ink's soft edge as a fraction of the dot radius
    marker_size_jitter: float = 0.0  # each dot's radius varies by up to this fraction
    marker_grey_jitter: float = 0.0  # each dot's ink is up to this fraction lighter (less opaque)
    learned: "LearnedShading | None" = None  # a calibrated shading model replaces the LEDs (sensors/calibrate.py)
    light_spread_deg: float = 0.0  # angular radius of each light as the membrane sees it (0 = point sources)
    response_exponent: float = 1.0  # the coating's response E^k to each light's irradiance (1 = Lambertian)

    VECTOR_FIELDS = ("led_xyz", "led_rgb", "led_falloff", "albedo", "ambient", "specular", "shininess",
                     "vignetting", "noise_std", "marker_rgb", "light_spread_deg", "response_exponent")

    @classmethod
    def from_spec(cls, spec):
        opt, mk = spec["optics"], spec["markers"]
        xyz, is_dir, rgb, fall = [], [], [], []
        for led in opt["leds"]:
            colour = np.array(led["colour"]) * led["intensity"]
            if led["direction"] is not None:
                d = np.array(led["direction"], dtype=np.float64)
                points, direction = [d / np.linalg.norm(d)], True
            elif led["count"] is not None:
                points, direction = strip_points(led["position_mm"], led["strip_end_mm"], led["count"]), False
                colour = colour / led["count"]  # a strip's intensity is its total
            else:
                points, direction = [np.array(led["position_mm"], dtype=np.float64)], False
            half = led["half_distance_mm"]
            for p in points:
                xyz.append(p)
                is_dir.append(direction)
                rgb.append(colour)
                fall.append(0.0 if half is None else 1.0 / half ** 2)
        return cls(
            led_xyz=np.array(xyz, dtype=np.float64), led_is_direction=np.array(is_dir, dtype=bool),
            led_rgb=np.array(rgb, dtype=np.float64), led_falloff=np.array(fall, dtype=np.float64),
            albedo=np.array(opt["albedo"], dtype=np.float64), ambient=np.array(opt["ambient"], dtype=np.float64),
            specular=float(opt["specular"]), shininess=float(opt["shininess"]), vignetting=float(opt["vignetting"]),
            noise_std=float(opt["noise_std"]), housing_rgb=np.array(opt["housing_colour"], dtype=np.float64),
            marker_rgb=np.array(mk["colour"] if mk else [0.0, 0.0, 0.0], dtype=np.float64),
            shadows=bool(opt["shadows"]), light_spread_deg=float(opt["light_spread_deg"]),
            response_exponent=float(opt["response_exponent"]),
            learned=None if opt.get("calibration") is None else load_learned(opt["calibration"]),
            **({} if mk is None else dict(marker_pitch_mm=float(mk["pitch_mm"]), marker_radius_mm=float(mk["radius_mm"]),
                                          marker_jitter=float(mk["jitter"]), marker_seed=int(mk["seed"]),
                                          marker_softness=float(mk.get("softness", 0.0)),
                                          marker_size_jitter=float(mk.get("size_jitter", 0.0)),
                                          marker_grey_jitter=float(mk.get("grey_jitter", 0.0)))),
        )

    def vector_names(self):
        names = []
        for f in self.VECTOR_FIELDS:
            v = np.asarray(getattr(self, f))
            if v.ndim == 0:
                names.append(f)
            else:
                names += [f"{f}[{'.'.join(map(str, idx))}]" for idx in np.ndindex(v.shape)]
        return names

    def to_vector(self):
        return np.concatenate([np.asarray(getattr(self, f), dtype=np.float64).ravel() for f in self.VECTOR_FIELDS])

    def from_vector(self, vec):
        """A copy with the continuous parameters taken from `vec` (the layout of `to_vector`)."""
        vec = np.asarray(vec, dtype=np.float64)
        changes, k = {}, 0
        for f in self.VECTOR_FIELDS:
            old = np.asarray(getattr(self, f))
            n = old.size
            part = vec[k:k + n]
            changes[f] = float(part[0]) if old.ndim == 0 else part.reshape(old.shape).copy()
            k += n
        if k != vec.size:
            raise ValueError(f"optics vector has {vec.size} values, expected {k}")
        return dataclasses.replace(self, **changes)

    def without_markers(self):
        return dataclasses.replace(self, marker_pitch_mm=0.0, marker_radius_mm=0.0)

    def led_table(self):
        """[n, 8] float32 for the kernel: x, y, z, is_direction, r, g, b, falloff."""
        return np.concatenate([self.led_xyz, self.led_is_direction[:, None], self.led_rgb, self.led_falloff[:, None]],
                              axis=1).astype(np.float32)

    def param_vector(self, camera_distance_mm, dx_mm):
        p = np.zeros(N_PARAMS, dtype=np.float32)
        p[P_ALBEDO:P_ALBEDO + 3] = self.albedo
        p[P_AMBIENT:P_AMBIENT + 3] = self.ambient
        p[P_SPEC], p[P_SHIN], p[P_CAMD] = self.specular, self.shininess, camera_distance_mm
        p[P_HOUSING:P_HOUSING + 3] = self.housing_rgb
        p[P_MARKER:P_MARKER + 3] = self.marker_rgb
        p[P_PITCH], p[P_RADIUS], p[P_JITTER] = self.marker_pitch_mm, self.marker_radius_mm, self.marker_jitter
        p[P_SEED] = self.marker_seed % 65536
        p[P_HAS_MARKERS] = 1.0 if self.marker_pitch_mm > 0 else 0.0
        p[P_SHADOWS] = 1.0 if self.shadows else 0.0
        p[P_DX] = dx_mm
        p[P_NOISE] = self.noise_std
        p[P_MK_SOFT], p[P_MK_SIZE], p[P_MK_GREY] = self.marker_softness, self.marker_size_jitter, self.marker_grey_jitter
        p[P_LEARNED] = 0.0 if self.learned is None else 1.0
        p[P_SPREAD] = np.sin(np.radians(self.light_spread_deg))
        p[P_RESPONSE] = self.response_exponent
        return p

# ----------------------------------------------------------------------------------------------------------------
# Taichi kernels (outer loop over rows runs in parallel, inner loop serial: the fastest form on the CPU here).

@ti.kernel
def pack_surface(surface_z: ti.types.ndarray(dtype=ti.f32, ndim=2), uz: ti.types.ndarray(dtype=ti.f32, ndim=2),
                 ux: ti.types.ndarray(dtype=ti.f32, ndim=2), uy: ti.types.ndarray(dtype=ti.f32, ndim=2),
                 dx: ti.f32, out: ti.types.ndarray(dtype=ti.f32, ndim=3)):
    """Deformed surface h = surface_z - uz, its outward normal (central differences), and the displacements."""
    ny, nx = surface_z.shape[0], surface_z.shape[1]
    for i in range(ny):
        i0, i1 = ti.max(i - 1, 0), ti.min(i + 1, ny - 1)
        for j in range(nx):
            j0, j1 = ti.max(j - 1, 0), ti.min(j + 1, nx - 1)
            gx = ((surface_z[i, j1] - uz[i, j1]) - (surface_z[i, j0] - uz[i, j0])) / (dx * (j1 - j0))
            gy = ((surface_z[i1, j] - uz[i1, j]) - (surface_z[i0, j] - uz[i0, j])) / (dx * (i1 - i0))
            inv = 1.0 / ti.sqrt(gx * gx + gy * gy + 1.0)
            out[i, j, 0] = -gx * inv
            out[i, j, 1] = -gy * inv
            out[i, j, 2] = inv
            out[i, j, 3] = uz[i, j]
            out[i, j, 4] = ux[i, j]
            out[i, j, 5] = uy[i, j]
            out[i, j, 6] = surface_z[i, j] - uz[i, j]


@ti.func
def _cell(surf: ti.template(), gi: ti.f32, gj: ti.f32):
    """Bilinear cell of fractional grid index (gi, gj), clamped to the grid: corner (i0, j0) and weights (a, b)."""
    ny, nx = surf.shape[0], surf.shape[1]
    fi = ti.min(ti.max(gi, 0.0), ny - 1.0)
    fj = ti.min(ti.max(gj, 0.0), nx - 1.0)
    i0 = ti.min(ti.cast(ti.floor(fi), ti.i32), ny - 2)
    j0 = ti.min(ti.cast(ti.floor(fj), ti.i32), nx - 2)
    return i0, j0, fi - i0, fj - j0


@ti.func
def _lerp(surf: ti.template(), i0: ti.i32, j0: ti.i32, a: ti.f32, b: ti.f32, c: ti.template()):
    return ((1 - a) * ((1 - b) * surf[i0, j0, c] + b * surf[i0, j0 + 1, c])
            + a * ((1 - b) * surf[i0 + 1, j0, c] + b * surf[i0 + 1, j0 + 1, c]))


@ti.func
def _sample(surf: ti.template(), gi: ti.f32, gj: ti.f32):
    """Bilinear sample of all channels of the packed surface at fractional grid index (gi, gj)."""
    i0, j0, a, b = _cell(surf, gi, gj)
    v = ti.Vector([0.0] * N_SURF)
    for c in ti.static(range(N_SURF)):
        v[c] = _lerp(surf, i0, j0, a, b, c)
    return v


@ti.func
def _height(surf: ti.template(), gi: ti.f32, gj: ti.f32):
    """Bilinear sample of the deformed surface height."""
    i0, j0, a, b = _cell(surf, gi, gj)
    return _lerp(surf, i0, j0, a, b, 6)


@ti.func
def _visibility(surf: ti.template(), prm: ti.template(), gi: ti.f32, gj: ti.f32, P, L, dx: ti.f32, hmin: ti.f32):
    """1 if the ray from membrane point P towards the light (direction L, going down into the gel) stays inside
    the gel, falling to 0 where the deformed membrane dips below the ray (soft over SHADOW_PENUMBRA_MM plus the
    distance travelled times the tangent of the light's angular radius: an extended source's penumbra widens
    away from the occluder). Only the deformation can shade, so pixels farther than a full march from any of it
    skip the march."""
    vis = 1.0
    sa = prm[P_SPREAD]
    ta = sa / ti.sqrt(ti.max(1.0 - sa * sa, 1e-6))
    lxy = ti.sqrt(L[0] * L[0] + L[1] * L[1])
    near = prm[P_BOX] <= gi and gi <= prm[P_BOX + 1] and prm[P_BOX + 2] <= gj and gj <= prm[P_BOX + 3]
    if lxy > 1e-3 and near:
        step = SHADOW_STEP_CELLS * dx / lxy
        for k in range(1, SHADOW_STEPS + 1):
            t = step * k
            qz = P[2] + t * L[2]
            if qz < hmin or vis < 0.01:  # below the deepest dent: nothing left to hit
                break
            h = _height(surf, gi + t * L[1] / dx, gj + t * L[0] / dx)
            vis = ti.min(vis, ti.max(0.0, 1.0 - (qz - h) / (SHADOW_PENUMBRA_MM + t * ta)))
    return vis


@ti.func
def _mix(h):
    """lowbias32 integer hash (u32 -> u32): deterministic pseudo-random bits, the same on CPU and GPU."""
    h ^= h >> 16
    h *= ti.u32(0x7feb352d)
    h ^= h >> 15
    h *= ti.u32(0x846ca68b)
    h ^= h >> 16
    return h


@ti.func
def _hash01(a: ti.i32, b: ti.i32, seed: ti.i32, salt: ti.i32):
    """Pseudo-random number in (0, 1) from integer inputs."""
    h = _mix(ti.cast(a, ti.u32) ^ _mix(ti.cast(b, ti.u32) ^ _mix(ti.cast(seed, ti.u32) ^ _mix(ti.cast(salt, ti.u32)))))
    return (ti.cast(h >> 8, ti.f32) + 0.5) / 16777216.0


@ti.func
def _gauss3(r: ti.i32, c: ti.i32, cols: ti.template()):
    """Three standard normal numbers for pixel (r, c): each the sum of the four bytes of one hash (Irwin-Hall,
    rescaled to unit variance; within 3.5 sigma, which camera noise never needs to exceed). The hash of channel k
    is _mix(r ^ _mix(c ^ _mix(seed ^ (k + 1)))); its column part comes from `noise_columns`."""
    z = ti.Vector([0.0, 0.0, 0.0])
    for k in ti.static(range(3)):
        h = _mix(ti.cast(r, ti.u32) ^ ti.cast(cols[k, c], ti.u32))
        total = ti.cast(h & ti.u32(255), ti.f32) + ti.cast((h >> 8) & ti.u32(255), ti.f32) \
            + ti.cast((h >> 16) & ti.u32(255), ti.f32) + ti.cast(h >> 24, ti.f32)
        z[k] = (total + 2.0 - 512.0) * (1.7320508 / 256.0)
    return z


def _mix_np(h):
    """_mix on numpy uint32 arrays (the same bits)."""
    h = np.asarray(h, np.uint32)
    h = h ^ (h >> np.uint32(16))
    h = h * np.uint32(0x7feb352d)
    h = h ^ (h >> np.uint32(15))
    h = h * np.uint32(0x846ca68b)
    return h ^ (h >> np.uint32(16))


def noise_columns(seed, width):
    """[3, width] int32 (the bits of u32) _mix(c ^ _mix(seed ^ (k + 1))) for channel k and column c: the part of
    every pixel's noise hash that depends on the column only, hashed once per image instead of per pixel (seed < 0,
    no noise: zeros)."""
    if seed < 0:
        return np.zeros((3, width), np.int32)
    with np.errstate(over="ignore"):
        salt = _mix_np(np.uint32(seed) ^ np.arange(1, 4, dtype=np.uint32))
        return _mix_np(np.arange(width, dtype=np.uint32)[None, :] ^ salt[:, None]).view(np.int32)


@ti.func
def _marker_ink(mx: ti.f32, my: ti.f32, prm: ti.template(), footprint: ti.f32):
    """Ink opacity (0..1) at material point (mx, my): the nearest dot of the jittered grid (nodes at k * pitch),
    each dot with its own radius and opacity drawn from its node, an edge `softness * radius` wide (at least
    one pixel footprint, the antialiasing) with a smoothstep profile."""
    pitch, jitter, seed = prm[P_PITCH], prm[P_JITTER], ti.cast(prm[P_SEED], ti.i32)
    ci = ti.cast(ti.floor(mx / pitch + 0.5), ti.i32)
    cj = ti.cast(ti.floor(my / pitch + 0.5), ti.i32)
    # a node farther than this from (mx, my) along x or y, jitter included, is beyond its dot's largest radius plus
    # edge: its ink is exactly 0, so it is skipped (most pixels visit one or two of the 9 nodes)
    rmax = prm[P_RADIUS] * (1.0 + ti.abs(prm[P_MK_SIZE]))
    reach = rmax + ti.max(prm[P_MK_SOFT] * rmax, footprint) + jitter * pitch
    ink = 0.0
    for a in range(-1, 2):  # runtime loops: unrolled, the 9 nodes' hashing made the kernel slow to compile
        if ti.abs(mx - (ci + a) * pitch) < reach:
            for b in range(-1, 2):
                if ti.abs(my - (cj + b) * pitch) < reach:
                    ix, iy = ci + a, cj + b
                    ox = (2.0 * _hash01(ix, iy, seed, 1) - 1.0) * jitter * pitch
                    oy = (2.0 * _hash01(ix, iy, seed, 2) - 1.0) * jitter * pitch
                    radius = prm[P_RADIUS] * (1.0 + prm[P_MK_SIZE] * (2.0 * _hash01(ix, iy, seed, 3) - 1.0))
                    opacity = 1.0 - prm[P_MK_GREY] * _hash01(ix, iy, seed, 4)
                    d = ti.sqrt((mx - (ix * pitch + ox)) ** 2 + (my - (iy * pitch + oy)) ** 2)
                    width = ti.max(prm[P_MK_SOFT] * radius, footprint)
                    t = ti.min(ti.max(0.5 + (radius - d) / width, 0.0), 1.0)
                    ink = ti.max(ink, opacity * t * t * (3.0 - 2.0 * t))
    return ink


@ti.func
def _material_point(surf: ti.template(), view: ti.template(), prm: ti.template(), r: ti.i32, c: ti.i32, px: ti.f32,
                    py: ti.f32, mx: ti.f32, my: ti.f32):
    """The material point m with m + u(m) = p, u the bilinear marker field (surface channels 4, 5): one Newton
    step from the guess (mx, my) with u's Jacobian in the guess's cell. The guess p - u(p0) is within |du/dm| |u|
    of m (|du/dm| < 0.5, sensors/markers.py) and Newton squares that error; the fixed-point iteration m = p - u(m)
    it replaced halved it per step and read three cells where this reads one (tests/test_markers.py)."""
    dx = prm[P_DX]
    i0, j0, a, b = _cell(surf, view[r, c, 0] + (my - view[r, c, 3]) / dx, view[r, c, 1] + (mx - view[r, c, 2]) / dx)
    u = ti.Vector([0.0, 0.0])
    jac = ti.Matrix([[1.0, 0.0], [0.0, 1.0]])   # d(m + u(m))/dm
    for k in ti.static(range(2)):
        c00, c01 = surf[i0, j0, 4 + k], surf[i0, j0 + 1, 4 + k]
        c10, c11 = surf[i0 + 1, j0, 4 + k], surf[i0 + 1, j0 + 1, 4 + k]
        u[k] = (1 - a) * ((1 - b) * c00 + b * c01) + a * ((1 - b) * c10 + b * c11)
        jac[k, 0] += ((1 - a) * (c01 - c00) + a * (c11 - c10)) / dx   # along x: the grid's columns
        jac[k, 1] += ((1 - b) * (c10 - c00) + b * (c11 - c01)) / dx   # along y: its rows
    fx, fy = mx + u[0] - px, my + u[1] - py
    det = jac[0, 0] * jac[1, 1] - jac[0, 1] * jac[1, 0]
    return mx - (jac[1, 1] * fx - jac[0, 1] * fy) / det, my - (jac[0, 0] * fy - jac[1, 0] * fx) / det


@ti.func
def _shade(surf: ti.template(), view: ti.template(), leds: ti.template(), shade: ti.template(), prm: ti.template(),
           r: ti.i32, c: ti.i32, learned: ti.template(), shadows: ti.template()):
    """Linear colour (0..255) of pixel (r, c) without markers and noise, and the sampled surface there. learned,
    shadows: compile-time flags (a kernel per combination: each sensor compiles and runs only its own branch);
    shade: with learned, the learned model's colour of every pixel ([3, H, W], LearnedShading.shade)."""
    col = ti.Vector([prm[P_HOUSING], prm[P_HOUSING + 1], prm[P_HOUSING + 2]])
    s = ti.Vector([0.0] * N_SURF)
    if ti.static(learned):
        if view[r, c, 7] > 0.0:
            s = _sample(surf, view[r, c, 0], view[r, c, 1])
            # grey levels already (vignetting included: the model is per pixel); undo the scaling applied below
            col = ti.Vector([shade[0, r, c], shade[1, r, c], shade[2, r, c]]) / (255.0 * view[r, c, 6])
    elif view[r, c, 7] > 0.0:
        s = _sample(surf, view[r, c, 0], view[r, c, 1])
        n = -ti.Vector([s[0], s[1], s[2]]).normalized()  # membrane normal seen from inside the gel
        P = ti.Vector([view[r, c, 2], view[r, c, 3], view[r, c, 4] - s[3]])
        V = (ti.Vector([0.0, 0.0, -prm[P_CAMD]]) - P).normalized()
        albedo = ti.Vector([prm[P_ALBEDO], prm[P_ALBEDO + 1], prm[P_ALBEDO + 2]])
        col = ti.Vector([prm[P_AMBIENT], prm[P_AMBIENT + 1], prm[P_AMBIENT + 2]]) * albedo
        for k in range(leds.shape[0]):
            q = ti.Vector([leds[k, 0], leds[k, 1], leds[k, 2]])
            L = q
            att = 1.0
            if leds[k, 3] < 0.5:
                d = q - P
                d2 = d.dot(d)
                L = d * ti.rsqrt(d2)
                att = 1.0 / (1.0 + leds[k, 7] * d2)
            t = n.dot(L)
            sa = prm[P_SPREAD]
            lam = t
            if t < sa:   # part of the extended source below the horizon (sa = 0: a point light's max(0, t))
                lam = 0.0
                if t > -sa:
                    lam = (t + sa) * (t + sa) / (4.0 * sa)
            if lam > 0 and prm[P_RESPONSE] != 1.0:
                lam = ti.pow(lam, prm[P_RESPONSE])
            if lam > 0:
                Hv = L + V
                Hv = Hv * ti.rsqrt(Hv.dot(Hv))
                spec = 0.0
                if prm[P_SPEC] > 0:
                    # Schlick's rational stand-in for x^shininess (pow costs several times the whole shading).
                    x = ti.max(n.dot(Hv), 0.0)
                    spec = prm[P_SPEC] * x / (prm[P_SHIN] - prm[P_SHIN] * x + x)
                    if t < sa:   # the highlight fades with its light over the same band
                        h = (t + sa) / (2.0 * sa)
                        spec *= h * h * (3.0 - 2.0 * h)
                vis = 1.0
                if ti.static(shadows):
                    vis = _visibility(surf, prm, view[r, c, 0], view[r, c, 1], P, L, prm[P_DX], prm[P_HMIN])
                rgb = ti.Vector([leds[k, 4], leds[k, 5], leds[k, 6]])
                col += rgb * (att * vis) * (albedo * lam + spec)
    if view[r, c, 7] < 1.0:   # on the gel's outline the housing shows through the uncovered part (off it: all)
        col = col * view[r, c, 7] + ti.Vector([prm[P_HOUSING], prm[P_HOUSING + 1], prm[P_HOUSING + 2]]) * (
            1.0 - view[r, c, 7])
    return col * (255.0 * view[r, c, 6]), s


@ti.kernel
def render_linear(surf: ti.types.ndarray(dtype=ti.f32, ndim=3), view: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 leds: ti.types.ndarray(dtype=ti.f32, ndim=2), shade: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 prm: ti.types.ndarray(dtype=ti.f32, ndim=1), out: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 learned: ti.template(), shadows: ti.template()):
    """Shading only, as floats (the reference render of the undeformed gel that a real frame replaces)."""
    H, W = view.shape[0], view.shape[1]
    for r in range(H):
        for c in range(W):
            col, s = _shade(surf, view, leds, shade, prm, r, c, learned, shadows)
            for k in ti.static(range(3)):
                out[r, c, k] = col[k]


@ti.kernel
def render_image(surf: ti.types.ndarray(dtype=ti.f32, ndim=3), view: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 leds: ti.types.ndarray(dtype=ti.f32, ndim=2), shade: ti.types.ndarray(dtype=ti.f32, ndim=3),
                 prm: ti.types.ndarray(dtype=ti.f32, ndim=1), offset: ti.types.ndarray(dtype=ti.f32, ndim=3), noise_seed: ti.i32,
                 noise_cols: ti.types.ndarray(dtype=ti.i32, ndim=2),
                 out: ti.types.ndarray(dtype=ti.u8, ndim=3),
                 learned: ti.template(), shadows: ti.template(), markers: ti.template()):
    """The final image: shading + background offset, markers, noise (std prm[P_NOISE], drawn from noise_seed;
    noise_seed < 0: none; noise_cols: `noise_columns(noise_seed, W)`), rounded to uint8 RGB."""
    H, W = view.shape[0], view.shape[1]
    for r in range(H):
        for c in range(W):
            col, s = _shade(surf, view, leds, shade, prm, r, c, learned, shadows)
            col += ti.Vector([offset[r, c, 0], offset[r, c, 1], offset[r, c, 2]])
            if ti.static(markers):
                if view[r, c, 7] > 0.0:
                    # The deformed membrane lies uz closer to the camera: slide along the pixel's ray to it (p), then
                    # invert the forward map m -> m + u(m) to get the material point the pixel sees (channels 4, 5
                    # hold the marker field: smooth enough to be one-to-one).
                    depth = view[r, c, 4] + prm[P_CAMD]
                    scale = (depth - s[3]) / depth
                    px, py = view[r, c, 2] * scale, view[r, c, 3] * scale
                    mx, my = _material_point(surf, view, prm, r, c, px, py, px - s[4], py - s[5])
                    cover = _marker_ink(mx, my, prm, view[r, c, 5]) * view[r, c, 7]
                    ink = ti.Vector([prm[P_MARKER], prm[P_MARKER + 1], prm[P_MARKER + 2]]) * (255.0 * view[r, c, 6])
                    col = col * (1.0 - cover) + ink * cover
            if noise_seed >= 0:
                col += _gauss3(r, c, noise_cols) * prm[P_NOISE]
            for k in ti.static(range(3)):
                out[r, c, k] = ti.cast(ti.min(ti.max(ti.round(col[k]), 0.0), 255.0), ti.u8)


@ti.kernel
def sample_normals(surf: ti.types.ndarray(dtype=ti.f32, ndim=3), view: ti.types.ndarray(dtype=ti.f32, ndim=3),
                   out: ti.types.ndarray(dtype=ti.f32, ndim=3)):
    """Per pixel, the unit outward normal of the membrane it sees (what the learned shading reads; 0 off the gel)."""
    H, W = view.shape[0], view.shape[1]
    for r in range(H):
        for c in range(W):
            for k in ti.static(range(3)):
                out[r, c, k] = 0.0
            if view[r, c, 7] > 0.0:
                s = _sample(surf, view[r, c, 0], view[r, c, 1])
                for k in ti.static(range(3)):
                    out[r, c, k] = s[k]


def jpeg_roundtrip(image_rgb, quality):
    """Encode to JPEG at `quality` (1..100) and decode again: the artefacts the data writer will bake in."""
    return decode_jpeg(encode_jpeg(image_rgb, quality))
