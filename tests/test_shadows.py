"""The in-gel shadow term (sensors/shadows.py): each feature is the exponential line integral of the displacement
along its direction, and a sensor with shadow weights renders the tail on the side the weights say."""
import math

import numpy as np
import pytest
import torch

from tacsim.sensors import shadows


def test_point_dent_feature_is_an_exponential_ray():
    dx = 0.05
    feats = shadows.ShadowFeatures((81, 121), dx, "cpu")
    uz = torch.zeros((81, 121))
    uz[40, 20] = 1.0  # a one-cell dent of 1 mm
    A = feats.features(uz).numpy()
    assert A.shape == (shadows.N_FEATURES, 81, 121)
    for n, length in enumerate(shadows.LENGTHS_MM):
        # direction 0 (+x): the dent reaches the cells at +x from it, falling off as exp(-t / L) / L
        a = A[n * shadows.DIRECTIONS + 0]
        t = np.arange(1, 15) * dx
        ray = a[40, 20 + np.arange(1, 15)]
        assert ray == pytest.approx(np.exp(-t / length) * dx / length, rel=0.08)
        # nothing behind the dent or beside the ray; the weights sum to the integral of the fall-off
        assert np.abs(a[40, :19]).max() < 1e-6 and np.abs(a[30, :]).max() < 1e-6
        reach = min(shadows.REACH * length, 100 * dx)  # the grid ends 100 cells on
        assert a.sum() == pytest.approx(1 - math.exp(-reach / length), rel=0.03)
        # direction 2 (+90 degrees): +y, i.e. down the rows
        b = A[n * shadows.DIRECTIONS + 2]
        assert b[45, 20] > 0.5 * np.exp(-5 * dx / length) * dx / length and np.abs(b[35, 20]) < 1e-6


def test_features_are_linear_and_local_to_the_grid():
    feats = shadows.ShadowFeatures((40, 60), 0.1, "cpu")
    g = torch.Generator().manual_seed(0)
    u1, u2 = torch.rand((40, 60), generator=g), torch.rand((40, 60), generator=g)
    both = feats.features(2 * u1 + u2)
    assert torch.allclose(both, 2 * feats.features(u1) + feats.features(u2), atol=1e-5)
    # zero padding: a dent at the right edge does not wrap round to the left edge
    edge = torch.zeros((40, 60))
    edge[20, 59] = 1.0
    assert feats.features(edge)[0, :, :50].abs().max() < 1e-6


def test_features_are_the_linear_convolution_in_every_direction():
    # the FFT period is n + radius, not n + 2 radius: what wraps round must land in the padding, for every ray
    from scipy.signal import fftconvolve

    ny, nx, dx = 30, 44, 0.1
    feats = shadows.ShadowFeatures((ny, nx), dx, "cpu")
    assert all(p < n + 2 * feats.radius for p, n in zip(feats.fft_shape, (ny, nx)))
    uz = torch.rand((ny, nx), generator=torch.Generator().manual_seed(1), dtype=torch.float64).float()
    got = feats.features(uz).numpy()
    r = feats.radius
    for n, (length, k) in enumerate((length, k) for length in shadows.LENGTHS_MM for k in range(shadows.DIRECTIONS)):
        kernel = shadows._line_kernel(dx, 2 * math.pi * k / shadows.DIRECTIONS, length, r)
        want = fftconvolve(uz.numpy().astype(np.float64), kernel, mode="full")[r:r + ny, r:r + nx]
        assert np.abs(got[n] - want).max() < 1e-5 * max(1.0, np.abs(want).max()), (length, k)
