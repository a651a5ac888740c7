"""Learned shading: a per-pixel polynomial shading function fitted to real presses (`tacsim calibrate`), and its
calibration file."""
from dataclasses import dataclass

import numpy as np

from tacsim.sensors import shadows


def monomials(degree, skip_constant):
    """Exponent pairs (i, j) with i + j <= degree, constant term first unless skipped."""
    return [(i, t - i) for t in range(1 if skip_constant else 0, degree + 1) for i in range(t, -1, -1)]


DEGREE_NORMAL, DEGREE_POSITION = 6, 2   # fixed, so the render kernel unrolls the polynomial at compile time
NORMAL_TERMS = monomials(DEGREE_NORMAL, True)
POSITION_TERMS = monomials(DEGREE_POSITION, False)
N_NORMAL_TERMS, N_POSITION_TERMS = len(NORMAL_TERMS), len(POSITION_TERMS)
SHADE_BLOCK = 16384   # pixels per block of LearnedShading.shade (4096: 4.0 ms, 16384: 3.0 ms on 240 x 320)


@dataclass
class LearnedShading:
    """A per-pixel shading function learned from real presses: for colour channel c,
        F_c(n, p) = sum_{k, m} coef[k * P + m, c] * a^i_k b^j_k * u^p_m v^q_m
    with (a, b) the x, y components of the unit outward normal of the membrane (bounded, so it extrapolates
    calmly to steeper probes than the calibration ball), (u, v) the pixel position scaled to [-1, 1], the normal
    monomials NORMAL_TERMS (total degree 1..6) and the P position monomials POSITION_TERMS (total degree 0..2).
    The image is frame + F(n_deformed) - F(n_undeformed): continuous in the normal, no change where the
    membrane is not deformed, and the gel's own curvature enters through n_undeformed. Added to it: the light the
    dent blocks, linear in the displacement (`shadow` weights of sensors/shadows.py; zero: no shadow term)."""

    coef: np.ndarray            # [len(NORMAL_TERMS) * len(POSITION_TERMS), 3] grey levels
    shadow: np.ndarray = None   # [shadows.N_FEATURES, 3] grey levels per mm of displacement (None: zeros)
    # The range the fit saw, so that a press deeper than any calibration press saturates at the fit's deepest
    # look instead of following a degree-6 polynomial (and a linear shadow term) out of its data: the steepest
    # membrane as |(a, b)| (steeper normals are shortened to it; 1 = no limit for a unit normal) and the largest
    # displacement (the shadow term reads uz clipped to it; inf = no limit). Files before 0.3.0 have neither.
    normal_limit: float = 1.0
    uz_limit_mm: float = float("inf")

    def __post_init__(self):
        if self.shadow is None:
            self.shadow = np.zeros((shadows.N_FEATURES, 3))

    N_FEATURES = len(NORMAL_TERMS) * len(POSITION_TERMS)

    @staticmethod
    def features(a, b, u, v):
        """[..., N_FEATURES] design matrix (numpy) for normal components (a, b) and scaled positions (u, v)."""
        na = [a ** i * b ** j for i, j in NORMAL_TERMS]
        pu = [u ** i * v ** j for i, j in POSITION_TERMS]
        return np.stack([x * y for x in na for y in pu], axis=-1)

    @staticmethod
    def position_terms(H, W, device="cpu"):
        """[len(POSITION_TERMS), H * W] float32 torch: each pixel's position monomials (u, v in [-1, 1])."""
        import torch

        v, u = torch.meshgrid(torch.linspace(-1.0, 1.0, H, device=device), torch.linspace(-1.0, 1.0, W, device=device),
                              indexing="ij")
        u, v = u.reshape(-1), v.reshape(-1)
        return torch.stack([u ** i * v ** j for i, j in POSITION_TERMS])

    def shade(self, normals, pos, coef):
        """F at every pixel (torch): normals [H, W, 3] unit outward normals (0 off the gel), pos from
        `position_terms`, coef this model's coefficients as a float32 tensor -> [3, H, W] grey levels. One matmul
        over the monomials, in rows of pixels (SIMD): as per-pixel scalar sums it was the render kernel's
        costliest part. In blocks of SHADE_BLOCK pixels, whose monomials stay in the cache (the same values: each
        pixel's sums are its own): 240 x 320 at one thread 5.8-13.9 -> 3.0-3.3 ms (min-median of 30)."""
        import torch

        H, W = normals.shape[:2]
        flat = normals.reshape(-1, 3)
        weights = coef.reshape(N_NORMAL_TERMS, N_POSITION_TERMS * 3).T                  # [P*3, K]
        out = torch.empty((3, flat.shape[0]), dtype=torch.float32, device=flat.device)
        for s0 in range(0, flat.shape[0], SHADE_BLOCK):
            a, b = flat[s0:s0 + SHADE_BLOCK, 0], flat[s0:s0 + SHADE_BLOCK, 1]
            norm = torch.sqrt(a * a + b * b)
            # steeper than the fit saw: its steepest look (normal_limit)
            shorten = torch.where(norm > self.normal_limit, self.normal_limit / norm.clamp(min=1e-30), 1.0)
            a, b = a * shorten, b * shorten
            a_pow, b_pow = [torch.ones_like(a)], [torch.ones_like(b)]
            for _ in range(DEGREE_NORMAL):
                a_pow.append(a_pow[-1] * a)
                b_pow.append(b_pow[-1] * b)
            na = torch.stack([a_pow[i] * b_pow[j] for i, j in NORMAL_TERMS])            # [K, block]
            per_position = (weights @ na).reshape(N_POSITION_TERMS, 3, -1)              # [P, 3, block]
            out[:, s0:s0 + SHADE_BLOCK] = (per_position * pos[:, None, s0:s0 + SHADE_BLOCK]).sum(dim=0)
        return out.reshape(3, H, W)


def load_learned(path):
    """The LearnedShading of a calibration file (`tacsim calibrate`); a bad file is a UserError naming it."""
    from tacsim.errors import UserError

    try:
        with np.load(path, allow_pickle=False) as data:
            coef = np.asarray(data["coef"], dtype=np.float64)
            terms = (data["normal_terms"].tolist(), data["position_terms"].tolist())
            # files written before the shadow term have none: they render as they did
            shadow = np.asarray(data["shadow_coef"], dtype=np.float64) if "shadow_coef" in data else None
            shadow_terms = data["shadow_terms"].tolist() if "shadow_terms" in data else None
            limit = float(data["normal_limit"]) if "normal_limit" in data else 1.0   # older files: none
            uz_limit = float(data["uz_limit_mm"]) if "uz_limit_mm" in data else float("inf")
    except (OSError, ValueError, KeyError) as e:
        raise UserError(f"{path}: not a tacsim calibration file ({e})") from None
    if shadow is not None and (shadow_terms != shadows.TERMS
                               or shadow.shape != (shadows.N_FEATURES, 3) or not np.isfinite(shadow).all()):
        raise UserError(f"{path}: its shadow term ({shadow_terms}, {shadow.shape}) differs from this tacsim's "
                        f"({shadows.DIRECTIONS} directions, lengths {shadows.LENGTHS_MM} mm); rerun tacsim calibrate")
    if terms != ([list(t) for t in NORMAL_TERMS], [list(t) for t in POSITION_TERMS]):
        raise UserError(f"{path}: polynomial terms differ from this tacsim's (normal degree {DEGREE_NORMAL}, "
                        f"position degree {DEGREE_POSITION}); rerun tacsim calibrate")
    if coef.shape != (LearnedShading.N_FEATURES, 3) or not np.isfinite(coef).all():
        raise UserError(f"{path}: 'coef' must be finite [{LearnedShading.N_FEATURES}, 3], got {coef.shape}")
    if not 0 < limit <= 1 or not uz_limit > 0:
        raise UserError(f"{path}: 'normal_limit' {limit} / 'uz_limit_mm' {uz_limit}: allowed (0, 1] / > 0")
    return LearnedShading(coef, shadow, limit, uz_limit)


def load_fit_report(path):
    """The report of the fit a calibration file was written with (`meta`: depth scale, residual, press depths...)."""
    import json

    with np.load(path, allow_pickle=False) as data:
        return json.loads(str(data["meta"]))


def save_learned(path, learned, meta):
    """Write a calibration file: coefficients, the polynomial terms, and `meta` (JSON text) about the fit."""
    import io
    import json

    from tacsim.io import atomic_write

    buf = io.BytesIO()
    np.savez(buf, coef=learned.coef, normal_terms=np.array(NORMAL_TERMS), position_terms=np.array(POSITION_TERMS),
             shadow_coef=learned.shadow, shadow_terms=np.array(shadows.TERMS),
             normal_limit=np.array(learned.normal_limit), uz_limit_mm=np.array(learned.uz_limit_mm),
             meta=np.array(json.dumps(meta)))
    atomic_write(path, buf.getvalue())   # never through a link at `path`
