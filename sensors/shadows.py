"""Light blocked by a dent: the in-gel shadow term of the learned shading model.

The LEDs of a GelSight-type sensor light the membrane from the side, through the gel. A dent blocks part of
that light, so the membrane beyond it, seen from the light, is darker in that light's colour: the dark tail
beside every contact in real frames (taxim's R1.5 shows a red tail on the side away from the red LED), which no
function of the local surface normal can produce. The term is linear in the normal displacement uz looked back
along each of DIRECTIONS in-plane directions d_k with an exponential fall-off of each length L in LENGTHS_MM:

    A_{k,L}(p) = (1/L) * integral_0^{REACH*L} uz(p - t d_k) exp(-t/L) dt

and the image change it adds is sum_{k,L} w_{k,L,c} A_{k,L}(p), the weights w fitted by `tacsim calibrate`
together with the shading (sensors/calibrate.py). Because it reads only uz, it carries over to any probe shape.
The features are convolutions, done once per press as FFTs on the mechanics grid (zero-padded by the reach).
"""
import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.fft import next_fast_len

DIRECTIONS = 8                 # in-plane directions, every 45 degrees
LENGTHS_MM = (0.4, 1.2)        # fall-off lengths of the blocked light
REACH = 4.0                    # kernels end at REACH fall-off lengths (exp(-4) = 2% left)
N_FEATURES = DIRECTIONS * len(LENGTHS_MM)
TERMS = [DIRECTIONS, *LENGTHS_MM]  # what a calibration file records of this layout


def _line_kernel(dx, angle, length, radius):
    """[2R+1, 2R+1] weights of the exponential line integral along direction `angle` (bilinear splats of
    quarter-cell steps, normalised to integrate to 1 - exp(-REACH))."""
    k = np.zeros((2 * radius + 1, 2 * radius + 1))
    step = 0.25 * dx
    t = np.arange(0.5 * step, REACH * length, step)
    w = np.exp(-t / length) * step / length
    # offset o = t * d (x along columns, y along rows); the convolution reads uz(p - o)
    ox, oy = t * math.cos(angle) / dx + radius, t * math.sin(angle) / dx + radius
    j0, i0 = np.floor(ox).astype(int), np.floor(oy).astype(int)
    fx, fy = ox - j0, oy - i0
    for di, dj, ww in ((0, 0, (1 - fy) * (1 - fx)), (0, 1, (1 - fy) * fx), (1, 0, fy * (1 - fx)), (1, 1, fy * fx)):
        np.add.at(k, (i0 + di, j0 + dj), w * ww)
    return k


class ShadowFeatures:
    """The N_FEATURES shadow features of a displacement field on one sensor's mechanics grid."""

    def __init__(self, grid_shape, dx, device):
        ny, nx = grid_shape
        self.shape = (ny, nx)
        self.radius = int(math.ceil(REACH * max(LENGTHS_MM) / dx)) + 1
        # the circular convolution equals the linear one on the n cells kept (read from index radius on) once the
        # period is n + radius: what wraps round then lands in the padding. The next 5-smooth size is a faster FFT
        # (mini, one thread, the three colour planes of a press: 405 x 486 from n + 2 radius 5.1 ms, 324 x 405 3.5 ms)
        self.fft_shape = tuple(next_fast_len(n + self.radius, real=True) for n in (ny, nx))
        kernels = np.stack([_line_kernel(dx, 2 * math.pi * k / DIRECTIONS, length, self.radius)
                            for length in LENGTHS_MM for k in range(DIRECTIONS)])
        self.spectra = torch.fft.rfft2(torch.as_tensor(kernels, dtype=torch.float32, device=device),
                                       s=self.fft_shape)

    def _convolve(self, uz, spectra):
        r = self.radius
        out = torch.fft.irfft2(torch.fft.rfft2(uz.float(), s=self.fft_shape) * spectra, s=self.fft_shape)
        # the kernel is centred at (r, r): the linear convolution of the field starts at index r
        return out[..., r:r + self.shape[0], r:r + self.shape[1]]

    def features(self, uz):
        """[N_FEATURES, ny, nx] features A_{k,L} of the normal displacement uz [ny, nx] (mm)."""
        return self._convolve(uz, self.spectra)

    def combined(self, weights):
        """Spectra of the three colour kernels sum_{k,L} w[k,L,c] K_{k,L} ([N_FEATURES, 3] weights, grey levels
        per mm): the render path needs three convolutions per press, not N_FEATURES."""
        w = torch.as_tensor(weights, dtype=torch.float32, device=self.spectra.device)
        return torch.einsum("nc,nyx->cyx", w.to(self.spectra.dtype), self.spectra)

    def colour(self, uz, combined):
        """[3, ny, nx] image change (grey levels) of the displacement uz under the combined colour kernels."""
        return self._convolve(uz, combined)


def to_pixels(field, view):
    """Sample grid fields [C, ny, nx] at every pixel's grid point (bilinear): [H, W, C], 0 where no gel is seen.
    `view` is the packed view map [H, W, 8] (grid_i, grid_j, ..., valid) as a tensor."""
    C, ny, nx = field.shape
    gy = 2 * view[..., 0] / max(ny - 1, 1) - 1
    gx = 2 * view[..., 1] / max(nx - 1, 1) - 1
    grid = torch.stack([gx, gy], dim=-1)[None]
    out = F.grid_sample(field[None].float(), grid.float(), mode="bilinear", align_corners=True)[0]
    return out.permute(1, 2, 0) * view[..., 7:8]
