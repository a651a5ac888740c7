"""Surface influence kernels of an elastic layer bonded to a rigid base (and of the half-space, h -> inf).

Fourier-space response of a layer 0 < z < h (z into the gel) to a surface pressure mode p = cos(kx), with the
free surface frictionless and the base bonded (u = 0 at z = h). The displacement is a sum of four Papkovich-
Neuber basis fields (grad of the harmonic e^{-+kz}cos kx, and 4(1-nu)psi z_hat - grad(z psi) with psi = e^{-+kz}cos kx);
the four boundary conditions fix their amplitudes. `transfer(s, nu)` solves that 4x4 system numerically for
s = k*h and returns the dimensionless surface responses
    normal:     u_z = psi_n(s) * p / (mu k)        (half-space: psi_n = 1 - nu)
    tangential: u_x = psi_t(s) * p / (mu k)        (half-space: psi_t = -(1 - 2 nu) / 2, i.e. towards the load)
The normal part agrees with the closed form of the bonded layer (Johnson, Contact Mechanics, ch. 5; Sneddon):
    u_z / u_z^halfspace = C(s) = (kap sinh 2s - 2s) / (kap cosh 2s + 2 s^2 + (1 + kap^2) / 2),  kap = 3 - 4 nu,
which tends to 1 as s -> inf and, as s -> 0, to the constrained compression u = p h (1+nu)(1-2nu) / (E (1-nu)).

Real-space kernels (displacement at a cell centre per unit pressure on a square cell) are the exact half-space
cell integrals (Love's rectangle solution for the normal part; the integral of x/r^2 for the in-plane part) plus a
smooth layer correction from the Hankel transform of (psi(s) - psi_halfspace). The correction decays
exponentially in s, so a plain quadrature is accurate; the total layer kernel decays within a few h.

Tangential tractions (`transfer_shear`, `shear_influence`): the same 4x4 system with a shear traction on the free
surface gives the longitudinal response psi_L (half-space 1 - nu), the transverse (antiplane) one is tanh(kh)
(half-space 1); in real space Cerruti's (1 - nu)/r + nu x^2/r^3 integrated over the cells plus J0/J2 Hankel
corrections. The normal displacement per tangential traction is minus the in-plane one per pressure (Betti).
Both are checked against a finite-element reference (tests/test_fem_reference.py).
"""
import functools
import math

import numpy as np
import torch

THICK_LAYER_MM = 1e6  # thicker than this is treated as a half-space


def layer_factor(s, nu):
    """Closed-form C(kh) of the bonded layer (normal response relative to the half-space)."""
    s = np.asarray(s, dtype=np.float64)
    kap = 3.0 - 4.0 * nu
    e2 = np.exp(-2.0 * s)
    e4 = e2 * e2
    # sinh/cosh divided through by e^{2s}/2 to stay finite for large s
    num = kap * (1.0 - e4) - 4.0 * s * e2
    den = kap * (1.0 + e4) + (4.0 * s * s + 1.0 + kap * kap) * e2
    return num / den


def _layer_system(si, nu):
    """4x4 boundary-condition matrix of the layer for s = k h = si (k = 1, mu = 1), and the surface rows (f0, g0)
    that give u_x = f sin kx, u_z = g cos kx at z = 0. Rows: sigma_xz / sin kx, sigma_zz / cos kx at z = 0;
    u_x, u_z at the bonded base z = h."""
    kap = 3.0 - 4.0 * nu
    lam_over_mu = 2.0 * nu / (1.0 - 2.0 * nu)
    # Growing solutions are scaled by e^{-si} so that nothing overflows.
    z = si
    eg = math.exp(-si)  # scale of e^{+z} terms, evaluated at z=0 -> e^{-si}, at z=si -> 1
    ed = math.exp(-si)  # decaying e^{-z} at the base
    # basis: (f, g, f', g') at z = 0 and (f, g) at z = h, for ux = f sin kx, uz = g cos kx
    # b1 = grad e^{-z}cos x; b2 = grad e^{z}cos x (scaled); b3, b4 = Papkovich-Neuber with psi = e^{-z}, e^{z} (scaled)
    f0 = [-1.0, -eg, 0.0, 0.0]
    g0 = [-1.0, eg, kap, kap * eg]
    df0 = [1.0, -eg, 1.0, eg]
    dg0 = [1.0, eg, 1.0 - kap, (kap - 1.0) * eg]
    fh = [-ed, -1.0, z * ed, z]
    gh = [-ed, 1.0, (kap + z) * ed, (kap - z)]
    A = np.array([
        [df0[j] - g0[j] for j in range(4)],                                       # sigma_xz / mu
        [lam_over_mu * f0[j] + (lam_over_mu + 2.0) * dg0[j] for j in range(4)],  # sigma_zz / mu
        fh,                                                                       # bonded base
        gh,
    ])
    return A, np.array(f0), np.array(g0)


def transfer(s, nu):
    """Numerical surface responses (psi_n, psi_t) of the bonded layer for s = k h (array), see module doc."""
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))
    psi_n = np.empty_like(s)
    psi_t = np.empty_like(s)
    for i, si in enumerate(s):
        A, f0, g0 = _layer_system(si, nu)
        c = np.linalg.solve(A, np.array([0.0, -1.0, 0.0, 0.0]))  # sigma_zz = -p, shear-free
        psi_t[i] = float(np.dot(f0, c))
        psi_n[i] = float(np.dot(g0, c))
    return psi_n, psi_t


def transfer_shear(s, nu):
    """Surface responses of the bonded layer to a tangential traction mode q sin kx along +x (s = k h):
        in-plane (longitudinal):  u_x = psi_L(s) q / (mu k) sin kx      (half-space: 1 - nu)
        normal (coupling):        u_z = psi_zt(s) q / (mu k) cos kx     (reciprocal to psi_t: psi_zt = psi_t)
        transverse (antiplane):   u_y = psi_S(s) q / (mu k) for a traction along y varying with x: tanh(s)
    (antiplane shear: u = A sinh k(h - z) solves Laplace with u(h) = 0 and mu u'(0) = -q).
    Returns (psi_L, psi_zt, psi_S)."""
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))
    psi_l = np.empty_like(s)
    psi_zt = np.empty_like(s)
    for i, si in enumerate(s):
        A, f0, g0 = _layer_system(si, nu)
        # traction t_x = -sigma_xz (outward normal -z) = q sin kx
        c = np.linalg.solve(A, np.array([-1.0, 0.0, 0.0, 0.0]))
        psi_l[i] = float(np.dot(f0, c))
        psi_zt[i] = float(np.dot(g0, c))
    return psi_l, psi_zt, np.tanh(s)


@functools.lru_cache(maxsize=16)
def _hankel_tables(nu):
    """Tables of the layer corrections in units of 1/(mu h): (rho, corr_n(rho), corr_t(rho)).

    corr_n(rho) = int_0^inf (psi_n(s) - psi_n_hs) J0(s rho) ds   -> normal displacement per point force P:
        u_z += P / (2 pi mu h) * corr_n(r/h)
    corr_t(rho) = int_0^inf (psi_t(s) - psi_t_hs) J1(s rho) ds   -> radial displacement (outward positive):
        u_r += P / (2 pi mu h) * corr_t(r/h)
    """
    s = np.linspace(0.0, 25.0, 6251)
    s_tab = np.linspace(0.0, 25.0, 1001)
    pn, pt = transfer(s_tab, nu)
    pn = np.interp(s, s_tab, pn) - (1.0 - nu)
    pt = np.interp(s, s_tab, pt) + (1.0 - 2.0 * nu) / 2.0
    rho = np.linspace(0.0, 24.0, 1201)
    st = torch.from_numpy(s)
    rt = torch.from_numpy(rho)
    arg = rt[:, None] * st[None, :]
    w = torch.full_like(st, s[1] - s[0])
    w[0] *= 0.5
    w[-1] *= 0.5
    corr_n = (torch.special.bessel_j0(arg) * (torch.from_numpy(pn) * w)[None, :]).sum(1).numpy()
    corr_t = (torch.special.bessel_j1(arg) * (torch.from_numpy(pt) * w)[None, :]).sum(1).numpy()
    return rho, corr_n, corr_t


@functools.lru_cache(maxsize=16)
def _shear_tables(nu):
    """Layer corrections of the tangential kernel in units of 1/(mu h): (rho, corr_a(rho), corr_b(rho)).

    The surface response to a tangential point force Q_j is u_i = Q_j / (2 pi mu) [A delta_ij - B (2 r_i r_j / r^2 -
    delta_ij)] with, from the 2-D inverse Fourier transform of (psi_L k_i k_j + psi_S (delta_ij k^2 - k_i k_j)) / (mu k^3)
    (the cos 2 phi part transforms with -J2):
        A = (1/h) int_0^inf (psi_L + psi_S) / 2 J0(s rho) ds,   B = (1/h) int_0^inf (psi_L - psi_S) / 2 J2(s rho) ds.
    The half-space parts (1 - nu/2, -nu/2) give Cerruti's (1 - nu) / r + nu x^2 / r^3 and are integrated exactly
    over the cells; the tables hold the rest, which decays exponentially in s.
    """
    s = np.linspace(0.0, 25.0, 6251)
    s_tab = np.linspace(0.0, 25.0, 1001)
    pl, _, ps = transfer_shear(s_tab, nu)
    pa = np.interp(s, s_tab, 0.5 * (pl + ps)) - (1.0 - 0.5 * nu)
    pb = np.interp(s, s_tab, 0.5 * (pl - ps)) + 0.5 * nu
    rho = np.linspace(0.0, 24.0, 1201)
    st = torch.from_numpy(s)
    arg = torch.from_numpy(rho)[:, None] * st[None, :]
    w = torch.full_like(st, s[1] - s[0])
    w[0] *= 0.5
    w[-1] *= 0.5
    j0 = torch.special.bessel_j0(arg)
    j2 = 2.0 * torch.special.bessel_j1(arg) / torch.where(arg > 0, arg, torch.ones_like(arg)) - j0
    j2 = torch.where(arg > 0, j2, torch.zeros_like(j2))
    corr_a = (j0 * (torch.from_numpy(pa) * w)[None, :]).sum(1).numpy()
    corr_b = (j2 * (torch.from_numpy(pb) * w)[None, :]).sum(1).numpy()
    return rho, corr_a, corr_b


def _x2r3_cell(X, Y, a):
    """Integral of x'^2/r'^3 over the square cell of half-width a centred at offset (X, Y): y asinh(x/|y|) is an
    antiderivative up to a y ln|y| term that cancels between the corners."""
    def F(x, y):
        ay = np.abs(y)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(ay > 0, y * np.arcsinh(x / np.where(ay > 0, ay, 1.0)), 0.0)
    return F(X + a, Y + a) - F(X + a, Y - a) - F(X - a, Y + a) + F(X - a, Y - a)


def _xyr3_cell(X, Y, a):
    """Integral of x'y'/r'^3 over the square cell (antiderivative -r)."""
    def F(x, y):
        return -np.sqrt(x * x + y * y)
    return F(X + a, Y + a) - F(X + a, Y - a) - F(X - a, Y + a) + F(X - a, Y - a)


@functools.lru_cache(maxsize=64)
def shear_influence(ny, nx, dx, E, nu, h):
    """Tangential influence arrays on the offsets of `influence`: in-plane displacement (mm) at a cell centre per
    unit tangential traction (MPa) on a cell, (Kxx, Kxy, Kyy). The normal displacement per tangential traction is
    -Kx, -Ky of `influence` (Betti reciprocity; psi_zt = psi_t checks it in Fourier space)."""
    mu = E / (2.0 * (1.0 + nu))
    iy = np.arange(-(ny - 1), ny, dtype=np.float64) * dx
    jx = np.arange(-(nx - 1), nx, dtype=np.float64) * dx
    Y, X = np.meshgrid(iy, jx, indexing="ij")
    a = 0.5 * dx
    love = _love_cell(X, Y, a)
    c = 1.0 / (2.0 * math.pi * mu)
    Kxx = c * ((1.0 - nu) * love + nu * _x2r3_cell(X, Y, a))
    Kyy = c * ((1.0 - nu) * love + nu * _x2r3_cell(Y, X, a))
    Kxy = c * nu * _xyr3_cell(X, Y, a)
    if h < THICK_LAYER_MM:
        rho_tab, ca, cb = _shear_tables(round(nu, 6))
        r = np.sqrt(X * X + Y * Y)
        rho = r / h
        far = rho > rho_tab[-1]
        A = np.interp(rho, rho_tab, ca)
        B = np.interp(rho, rho_tab, cb)
        A[far] = -(1.0 - 0.5 * nu) / rho[far]  # beyond the table the layer kernel has decayed: cancel the tails
        B[far] = 0.5 * nu / rho[far]
        scale = dx * dx / (2.0 * math.pi * mu * h)
        with np.errstate(invalid="ignore", divide="ignore"):
            rr = np.where(r > 0, r * r, 1.0)
            cxx = np.where(r > 0, (X * X - Y * Y) / rr, 0.0)  # 2 x^2/r^2 - 1 = cos 2 phi
            sxy = np.where(r > 0, 2.0 * X * Y / rr, 0.0)      # sin 2 phi
        Kxx = Kxx + scale * (A - B * cxx)
        Kyy = Kyy + scale * (A + B * cxx)
        Kxy = Kxy - scale * B * sxy
    return Kxx, Kxy, Kyy


def _love_cell(X, Y, a):
    """Half-space normal displacement * pi * E* at offsets (X, Y) from the centre of a uniformly loaded
    square cell of half-width a (Love 1929: integral of 1/r over the cell)."""
    def G(x, y):
        r = np.sqrt(x * x + y * y)
        return x * np.log(y + r) + y * np.log(x + r)
    X = np.abs(X)
    Y = np.abs(Y)
    return G(X + a, Y + a) - G(X + a, Y - a) - G(X - a, Y + a) + G(X - a, Y - a)


def _xr2_cell(X, Y, a):
    """Integral of x'/r'^2 over the square cell of half-width a centred at offset (X, Y) (x' = X - xi)."""
    def H(x, y):
        return x * np.arctan(y / x) + 0.5 * y * np.log(x * x + y * y)
    return H(X + a, Y + a) - H(X + a, Y - a) - H(X - a, Y + a) + H(X - a, Y - a)


@functools.lru_cache(maxsize=64)
def influence(ny, nx, dx, E, nu, h):
    """Real-space influence arrays on offsets i in [-(ny-1), ny-1], j in [-(nx-1), nx-1] (shape (2ny-1, 2nx-1)):
    displacement (mm) at a cell centre per unit pressure (MPa) on a cell: (Kn, Kx, Ky) float64 numpy."""
    mu = E / (2.0 * (1.0 + nu))
    estar = E / (1.0 - nu * nu)
    iy = np.arange(-(ny - 1), ny, dtype=np.float64) * dx
    jx = np.arange(-(nx - 1), nx, dtype=np.float64) * dx
    Y, X = np.meshgrid(iy, jx, indexing="ij")
    a = 0.5 * dx
    Kn = _love_cell(X, Y, a) / (math.pi * estar)
    # in-plane half-space part: u = -(1-2nu)(1+nu)/(2 pi E) * x/r^2 per unit force (towards the load)
    ct = -(1.0 - 2.0 * nu) * (1.0 + nu) / (2.0 * math.pi * E)
    Kx = ct * _xr2_cell(X, Y, a)
    Ky = ct * _xr2_cell(Y, X, a)
    if h < THICK_LAYER_MM:
        rho_tab, cn, ctab = _hankel_tables(round(nu, 6))
        r = np.sqrt(X * X + Y * Y)
        rho = r / h
        far = rho > rho_tab[-1]
        corr_n = np.interp(rho, rho_tab, cn)
        corr_n[far] = -(1.0 - nu) / rho[far]  # beyond the table the layer kernel has decayed: cancel the 1/r tail
        corr_t = np.interp(rho, rho_tab, ctab)
        corr_t[far] = (1.0 - 2.0 * nu) / 2.0 / rho[far]  # cancels the half-space in-plane 1/r tail
        area = dx * dx
        Kn = Kn + area * corr_n / (2.0 * math.pi * mu * h)
        with np.errstate(invalid="ignore", divide="ignore"):
            ur = area * corr_t / (2.0 * math.pi * mu * h)
            cosx = np.where(r > 0, X / np.where(r > 0, r, 1.0), 0.0)
            cosy = np.where(r > 0, Y / np.where(r > 0, r, 1.0), 0.0)
        Kx = Kx + ur * cosx
        Ky = Ky + ur * cosy
    return Kn, Kx, Ky


def fft_size(n):
    """Smallest 2^a 3^b 5^c >= n (fast sizes for the FFT)."""
    best = 1 << (int(n - 1).bit_length())
    f5 = 1
    while f5 < 2 * n:
        f3 = f5
        while f3 < 2 * n:
            f2 = f3
            while f2 < n:
                f2 *= 2
            best = min(best, f2)
            f3 *= 3
        f5 *= 5
    return best


@functools.lru_cache(maxsize=64)
def spectra(src_shape, dst_shape, dx, E, nu, h, device_str, which=("n",)):
    """rfft2 spectra of the influence arrays for a linear convolution from a source window of shape src_shape to a
    destination window of shape dst_shape whose top-left is offset by ((dst-src)//2) (centred on the source).
    Returns (fft_shape, {name: complex tensor}) on the device; float32 precision."""
    sy, sx = src_shape
    dy, dx_ = dst_shape
    oy, ox = (dy - sy) // 2, (dx_ - sx) // 2
    ny = max(sy, dy)
    nx = max(sx, dx_)
    # offsets needed: dst_i - src_i in [-(sy-1) - oy, dy-1-oy]
    Kn, Kx, Ky = influence(ny + oy + 1, nx + ox + 1, dx, E, nu, h)
    kernels = {"n": Kn, "x": Kx, "y": Ky, "zx": -Kx, "zy": -Ky}
    if any(name in ("xx", "xy", "yy") for name in which):
        kernels.update(zip(("xx", "xy", "yy"), shear_influence(ny + oy + 1, nx + ox + 1, dx, E, nu, h)))
    cy, cx = (Kn.shape[0] - 1) // 2, (Kn.shape[1] - 1) // 2
    fy, fx = fft_size(sy + dy - 1), fft_size(sx + dx_ - 1)
    out = {}
    for name in which:
        K = kernels[name]
        buf = np.zeros((fy, fx), dtype=np.float64)
        # circular buffer b[q mod F] = K[q - o] for q = i - m: then (p (*) b)[i] = sum_m p[m] K[(i - o) - m],
        # the displacement at destination cell i (source coordinate i - o); F >= src + dst - 1 avoids wrap-around
        iy = np.arange(-(sy - 1), dy)
        jx = np.arange(-(sx - 1), dx_)
        sub = K[np.ix_(cy + iy - oy, cx + jx - ox)]
        buf[np.ix_(iy % fy, jx % fx)] = sub
        out[name] = torch.fft.rfft2(torch.from_numpy(buf).float().to(device_str))
    return (fy, fx), out
