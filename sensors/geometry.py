"""Gel geometry and the camera: the mechanics grid over the gel surface, a pinhole camera with radial distortion,
and the per-pixel lookup maps (which point of the undeformed gel each pixel sees).

Sensor frame (ARCHITECTURE.md): origin at the apex of the undeformed outer gel surface, x right in the image,
y down in the image, z out of the gel towards the probe. The camera sits below the gel at (0, 0, -distance) and
looks along +z, so its own axes are the sensor's x, y, z and the image is the gel seen from inside.
"""
from dataclasses import dataclass

import numpy as np

from tacsim.sensors.spec import cap_depth, in_footprint

OUTLINE_SUBSAMPLES = 4  # rays per pixel side on the gel's outline (16 per pixel: coverage in steps of 1/16)


@dataclass
class SurfaceGrid:
    """The regular (ny, nx) mechanics grid over the gel footprint (cell centres, spacing dx_mm, arrays [ny, nx])."""

    ny: int
    nx: int
    dx_mm: float
    x: "torch.Tensor"            # [nx] cell-centre x (mm)
    y: "torch.Tensor"            # [ny] cell-centre y (mm)
    surface_z: "torch.Tensor"    # [ny, nx] undeformed surface height (mm, <= 0, 0 at the apex)
    gel_mask: "torch.Tensor"     # [ny, nx] bool, True inside the gel footprint
    active_xy_mm: tuple          # (xmin, xmax, ymin, ymax) where the gantry may press

    def index_of(self, x_mm, y_mm):
        """Fractional (row, col) grid index of sensor-frame points (numpy)."""
        return (np.asarray(y_mm) / self.dx_mm + (self.ny - 1) / 2, np.asarray(x_mm) / self.dx_mm + (self.nx - 1) / 2)


def surface_height(gel, x, y):
    """Undeformed surface z(x, y) (numpy), continued flat at the footprint's lowest level outside the gel."""
    return np.maximum(cap_depth(gel, x, y), lowest_surface(gel))


def lowest_surface(gel):
    """Lowest z of the undeformed surface inside the footprint (0 for flat gels)."""
    hx, hy = gel["width_mm"] / 2, gel["height_mm"] / 2
    if gel["outline"] == "rect":
        return float(cap_depth(gel, hx, hy))
    # ellipse: the lowest point lies on the outline
    t = np.linspace(0, 2 * np.pi, 721)
    return float(cap_depth(gel, hx * np.cos(t), hy * np.sin(t)).min())


def grid_shape(spec):
    """(ny, nx) of the mechanics grid: the gel footprint in cells of dx_mm."""
    gel, dx = spec["gel"], spec["mechanics"]["dx_mm"]
    return max(8, int(round(gel["height_mm"] / dx))), max(8, int(round(gel["width_mm"] / dx)))


def make_grid(spec, device):
    """The SurfaceGrid of a validated spec, tensors on `device`."""
    import torch

    gel, mech = spec["gel"], spec["mechanics"]
    dx = mech["dx_mm"]
    ny, nx = grid_shape(spec)
    x = (np.arange(nx) - (nx - 1) / 2) * dx
    y = (np.arange(ny) - (ny - 1) / 2) * dx
    xx, yy = np.meshgrid(x, y)
    z = surface_height(gel, xx, yy)
    # Half a cell of tolerance so the outermost cells of a rectangular gel count as inside.
    mask = in_footprint(gel, xx * (1 - 0.5 * dx / max(gel["width_mm"], 1e-9)),
                        yy * (1 - 0.5 * dx / max(gel["height_mm"], 1e-9)))
    aw, ah = mech["active_area_mm"]
    return SurfaceGrid(
        ny=ny, nx=nx, dx_mm=dx,
        x=torch.tensor(x, dtype=torch.float32, device=device),
        y=torch.tensor(y, dtype=torch.float32, device=device),
        surface_z=torch.tensor(z, dtype=torch.float32, device=device).contiguous(),
        gel_mask=torch.tensor(mask, dtype=torch.bool, device=device),
        active_xy_mm=(-aw / 2, aw / 2, -ah / 2, ah / 2),
    )


class Camera:
    """Pinhole camera at (0, 0, -distance_mm) looking along +z, principal point at the image centre, radial
    distortion x_d = x_u (1 + k1 r^2 + k2 r^4) on normalised coordinates. Pixel (row r, col c) has its centre at
    u = c, v = r."""

    def __init__(self, cam):
        self.H, self.W = cam["resolution"]
        self.distance_mm = cam["distance_mm"]
        self.k1, self.k2 = cam["k1"], cam["k2"]
        half_w = (cam["view_width_mm"] / 2 / self.distance_mm if cam["view_width_mm"] is not None
                  else np.tan(np.radians(cam["fov_deg"]) / 2))
        self.f_px = (self.W / 2) / half_w
        self.cx, self.cy = (self.W - 1) / 2, (self.H - 1) / 2

    @property
    def centre(self):
        return np.array([0.0, 0.0, -self.distance_mm])

    def project(self, points):
        """Sensor-frame points [..., 3] (mm) -> pixel coordinates (u, v) (distorted)."""
        p = np.asarray(points, dtype=np.float64)
        depth = p[..., 2] + self.distance_mm
        xu, yu = p[..., 0] / depth, p[..., 1] / depth
        r2 = xu * xu + yu * yu
        s = 1 + self.k1 * r2 + self.k2 * r2 * r2
        return self.cx + self.f_px * xu * s, self.cy + self.f_px * yu * s

    def undistort(self, u, v):
        """Pixel coordinates -> undistorted normalised ray (xu, yu) and a validity mask (the distortion must be
        invertible there: barrel distortion folds over beyond its maximum radius)."""
        xd = (np.asarray(u, dtype=np.float64) - self.cx) / self.f_px
        yd = (np.asarray(v, dtype=np.float64) - self.cy) / self.f_px
        rd = np.hypot(xd, yd)
        ru = rd.copy()
        for _ in range(30):  # Newton on g(ru) = ru (1 + k1 ru^2 + k2 ru^4) - rd
            g = ru * (1 + self.k1 * ru ** 2 + self.k2 * ru ** 4) - rd
            dg = 1 + 3 * self.k1 * ru ** 2 + 5 * self.k2 * ru ** 4
            ru = np.maximum(ru - g / np.where(np.abs(dg) < 1e-6, 1e-6, dg), 0.0)
        dg = 1 + 3 * self.k1 * ru ** 2 + 5 * self.k2 * ru ** 4
        err = np.abs(ru * (1 + self.k1 * ru ** 2 + self.k2 * ru ** 4) - rd)
        valid = (dg > 0) & (err < 1e-6)
        scale = np.where(rd > 1e-12, ru / np.maximum(rd, 1e-12), 1.0)
        return xd * scale, yd * scale, valid

    def cast(self, gel, u, v):
        """Where the rays of pixels (u, v) meet the undeformed gel surface: points [..., 3] and a mask of rays that
        land on the gel. The ray z rises linearly while the dome surface along it is concave, so the crossing is
        unique and bisection finds it."""
        xu, yu, valid = self.undistort(u, v)
        D = self.distance_mm
        lo = np.full(xu.shape, D + lowest_surface(gel) - 1.0)
        hi = np.full(xu.shape, D)
        for _ in range(48):
            t = 0.5 * (lo + hi)
            above = (t - D) >= surface_height(gel, t * xu, t * yu)
            hi = np.where(above, t, hi)
            lo = np.where(above, lo, t)
        t = 0.5 * (lo + hi)
        x, y = t * xu, t * yu
        points = np.stack([x, y, surface_height(gel, x, y)], axis=-1)
        return points, valid & in_footprint(gel, x, y)


@dataclass
class ViewMaps:
    """Per-pixel lookup maps of the camera over the undeformed gel (numpy, [H, W])."""

    grid_i: np.ndarray      # fractional grid row of the point each pixel sees (-1 where it sees no gel)
    grid_j: np.ndarray      # fractional grid column
    points: np.ndarray      # [H, W, 3] that point in the sensor frame (mm)
    footprint_mm: np.ndarray  # size of one pixel on the gel (mm), for antialiasing the markers
    radius2: np.ndarray     # squared distance from the image centre, 1 at the corners (vignetting = 1 - v * radius2)
    coverage: np.ndarray    # the fraction of the pixel that sees the gel: 1 inside, between 0 and 1 on its outline

    @property
    def valid(self):
        """bool: the pixel sees the gel (some of it)."""
        return self.coverage > 0

    def packed(self, vignetting):
        """[H, W, 8] float32: grid_i, grid_j, x, y, z, footprint, vignette, coverage (the layout the kernel reads)."""
        return np.stack([self.grid_i, self.grid_j, self.points[..., 0], self.points[..., 1], self.points[..., 2],
                         self.footprint_mm, 1.0 - vignetting * self.radius2, self.coverage],
                        axis=-1).astype(np.float32)


def _hits(camera, gel, grid, u, v):
    """Points the rays of pixels (u, v) meet on the gel, and which of them land on the gel and on the grid."""
    points, valid = camera.cast(gel, u, v)
    gi, gj = grid.index_of(points[..., 0], points[..., 1])
    return points, valid & (gi >= -0.5) & (gi <= grid.ny - 0.5) & (gj >= -0.5) & (gj <= grid.nx - 0.5)


def _outline(valid):
    """Pixels with both gel and no gel among themselves and their 8 neighbours."""
    pad = np.pad(valid, 1, mode="edge")
    H, W = valid.shape
    views = [pad[1 + di:1 + di + H, 1 + dj:1 + dj + W] for di in (-1, 0, 1) for dj in (-1, 0, 1)]
    return np.logical_or.reduce(views) & ~np.logical_and.reduce(views)


def view_maps(spec, camera, grid):
    """Trace every pixel once onto the undeformed gel (the lookup maps the renderer samples the grid with). On the
    gel's outline (domes, fingers) each pixel's coverage comes from OUTLINE_SUBSAMPLES^2 rays across it, so the
    edge is antialiased rather than a 1-px staircase; a pixel whose centre misses the gel is shaded where its
    other rays land."""
    gel = spec["gel"]
    v, u = np.mgrid[0:camera.H, 0:camera.W].astype(np.float64)
    points, valid = _hits(camera, gel, grid, u, v)
    coverage = valid.astype(np.float64)
    # Pixel footprint on the gel from the spacing of neighbouring rays (finite at the image border too).
    du = np.linalg.norm(np.gradient(points, axis=1), axis=-1)
    dv = np.linalg.norm(np.gradient(points, axis=0), axis=-1)
    footprint = np.clip(np.sqrt(du * dv), 1e-4, 10 * grid.dx_mm)
    edge = _outline(valid)
    if edge.any():
        offsets = (np.arange(OUTLINE_SUBSAMPLES) + 0.5) / OUTLINE_SUBSAMPLES - 0.5
        ou, ov = (a.ravel() for a in np.meshgrid(offsets, offsets))
        su, sv = u[edge][:, None] + ou, v[edge][:, None] + ov
        _, hit = _hits(camera, gel, grid, su, sv)
        coverage[edge] = hit.mean(axis=1)
        # a pixel partly on the gel whose centre is not: its point is where its rays' mean lands
        off = (coverage[edge] > 0) & ~valid[edge]
        n_hit = hit[off].sum(axis=1)
        mu, mv = (su[off] * hit[off]).sum(axis=1) / n_hit, (sv[off] * hit[off]).sum(axis=1) / n_hit
        moved, ok = _hits(camera, gel, grid, mu, mv)
        rows, cols = np.nonzero(edge)
        rows, cols = rows[off], cols[off]
        points[rows, cols] = moved
        coverage[rows[~ok], cols[~ok]] = 0.0   # a concave outline: the mean ray misses too
        valid = coverage > 0
    gi, gj = grid.index_of(points[..., 0], points[..., 1])
    gi = np.where(valid, np.clip(gi, 0, grid.ny - 1), -1.0)
    gj = np.where(valid, np.clip(gj, 0, grid.nx - 1), -1.0)
    radius2 = ((u - camera.cx) ** 2 + (v - camera.cy) ** 2) / ((camera.cx + 0.5) ** 2 + (camera.cy + 0.5) ** 2)
    return ViewMaps(gi, gj, points, footprint, radius2, coverage)
