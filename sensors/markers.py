"""The in-plane displacement the markers are carried by.

The renderer finds, for every pixel, the material point it sees by inverting the forward map m -> m + u(m)
(a Newton step in the kernel, optics._material_point). That inverse exists and is found only where the map is a
contraction, |du/dm| < 1: a stick-shear field has a steep (even discontinuous) step at the contact edge,
and inverting it there tears a marker in two or paints it twice. The membrane between the dots is an elastic
skin that spreads such a step over a fraction of a millimetre anyway, so the markers are moved by a Gaussian
smoothing of (ux, uy) just wide enough that the largest displacement gradient stays below MAX_GRADIENT; the
shading still uses the unsmoothed normal displacement.
"""
import math

import torch
import torch.nn.functional as F

MAX_GRADIENT = 0.5      # largest |du/dm| (Frobenius norm of the 2x2 Jacobian) the marker map may have
MAX_SIGMA_MM = 3.0      # never blur wider than this (a field that still folds is then clipped, see below)


def _blur(field, sigma_cells):
    """Separable Gaussian blur of [ny, nx] with replicated edges."""
    radius = max(1, int(math.ceil(3.0 * sigma_cells)))
    t = torch.arange(-radius, radius + 1, dtype=field.dtype, device=field.device)
    k = torch.exp(-0.5 * (t / sigma_cells) ** 2)
    k = k / k.sum()
    x = field[None, None]
    x = F.conv2d(F.pad(x, (radius, radius, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    x = F.conv2d(F.pad(x, (0, 0, radius, radius), mode="replicate"), k.view(1, 1, -1, 1))
    return x[0, 0]


def max_gradient(ux, uy, dx_mm):
    """Largest Frobenius norm of the in-plane displacement Jacobian (central differences)."""
    gxx, gxy = torch.gradient(ux, spacing=dx_mm)[::-1]
    gyx, gyy = torch.gradient(uy, spacing=dx_mm)[::-1]
    return float(torch.sqrt(gxx ** 2 + gxy ** 2 + gyx ** 2 + gyy ** 2).max())


def marker_field(ux, uy, dx_mm, min_sigma_mm):
    """(ux, uy) smoothed with the narrowest Gaussian (at least `min_sigma_mm`, growing by 1.5x) whose largest
    gradient is below MAX_GRADIENT; the input unchanged if it already is (a uniform shift, a gentle field)."""
    if max_gradient(ux, uy, dx_mm) < MAX_GRADIENT:
        return ux, uy
    sigma = max(min_sigma_mm, dx_mm)
    while True:
        sx, sy = _blur(ux, sigma / dx_mm), _blur(uy, sigma / dx_mm)
        g = max_gradient(sx, sy, dx_mm)
        if g < MAX_GRADIENT or sigma >= MAX_SIGMA_MM:
            break
        sigma *= 1.5
    if g >= MAX_GRADIENT:  # scale the deviation from the mean so the map stays one-to-one
        k = MAX_GRADIENT / g
        sx = sx.mean() + (sx - sx.mean()) * k
        sy = sy.mean() + (sy - sy.mean()) * k
    return sx.contiguous(), sy.contiguous()
