"""Large-strain correction of the linear layer model: its force at a given depth times a stiffening factor.

The layer kernels are linear elasticity. Against the finite-strain reference (a nearly incompressible neo-Hookean
layer, tacsim.mechanics.fem_hyperelastic) a wide sphere pressed to a nominal strain depth/h of 0.7 needs up to
~16 % (nu 0.49) to ~45 % (nu 0.45) more force than the linear model says, a small sphere on a thick gel up to ~13 %
less, while the deformed surface at that depth stays within ~1-3 % of the depth of the linear one and the contact
radius within ~5 % (bench/bench_large_strain.py). So a press keeps the linear solution's displacement field at
its depth and scales the pressure (and the tangential traction) by a factor s of that depth (0.87-1.46 over the
fit):

    ln s = sum_ij c_ij(nu) strain^i psi^j,   i = 1..4, j = 0..3,   psi = ln(a^2 / (depth h)),

strain = depth / h and psi the contact's shape measure (a^2 / depth is the sphere radius for a Hertz contact;
the engine knows the depth and the contact area a^2 pi of any probe). c_ij are fitted per nu by
bench/fit_large_strain.py (spheres of R/h 0.5-10, strains 0.05-0.75) and interpolated linearly in nu; outside
the fitted nu range the nearest is used, psi is held to the fitted range and the strain to 0.75 (the deepest fit).
"""
import math

NUS = (0.45, 0.48, 0.49, 0.5)
# psi = ln(a^2 / (depth h)) over the fitted contacts (spheres of R/h 0.5 to 10: -1.13 to 3.22)
PSI_RANGE = (-1.2, 3.3)
STRAIN_FIT_MAX = 0.75  # the deepest fitted presses
POWERS = [(i, j) for i in (1, 2, 3, 4) for j in (0, 1, 2, 3)]  # (strain, psi) powers of the terms

# bench/fit_large_strain.py (2026-12-21): ln s coefficients in the order of POWERS; fit error <= 0.76 % on its
# 75 presses per nu (spheres of R/h 0.5-10, strains 0.05-0.75)
COEFFICIENTS = {
    0.45: (-0.0425281, 0.0964547, 0.00755708, -0.0065607, 1.03293, -0.120694, -0.242079, 0.0871237,
          -2.23091, 0.446099, 0.60896, -0.212886, 1.81733, -0.133205, -0.502335, 0.148348),
    0.48: (-0.221113, 0.171477, -0.0140927, -0.00685651, 1.3483, -0.535327, -0.215289, 0.124878,
          -2.95592, 1.2719, 0.637297, -0.313999, 2.33354, -0.775165, -0.547348, 0.244742),
    0.49: (-0.281897, 0.186555, -0.0326437, -0.00128084, 1.39529, -0.591706, -0.114843, 0.0821205,
          -3.05008, 1.29312, 0.388489, -0.198717, 2.39503, -0.783728, -0.35662, 0.156392),
    0.5: (-0.353267, 0.205763, -0.0373865, -0.00048881, 1.4889, -0.699563, -0.107426, 0.0689638,
          -3.2649, 1.43616, 0.351767, -0.162124, 2.54835, -0.869085, -0.318054, 0.121188),
}


def contact_measure(area_mm2, depth_mm, thickness_mm):
    """psi = ln(a^2 / (depth h)) of a contact of area a^2 pi at `depth_mm`."""
    return math.log(max(area_mm2 / math.pi, 1e-12) / (max(depth_mm, 1e-12) * thickness_mm))


def features(strain, psi):
    """The fit's terms strain^i psi^j (POWERS) for arrays or floats, stacked on the last axis."""
    import numpy as np

    strain, psi = np.asarray(strain, float), np.clip(np.asarray(psi, float), *PSI_RANGE)
    return np.stack([strain ** i * psi ** j for i, j in POWERS], axis=-1)


def _coefficients(nu):
    nu = min(max(nu, NUS[0]), NUS[-1])
    for lo, hi in zip(NUS, NUS[1:]):
        if nu <= hi:
            w = (nu - lo) / (hi - lo)
            return [(1 - w) * a + w * b for a, b in zip(COEFFICIENTS[lo], COEFFICIENTS[hi])]
    return list(COEFFICIENTS[NUS[-1]])


def stiffening(depth_mm, area_mm2, thickness_mm, nu):
    """The factor s on the linear model's pressure of a press at `depth_mm` with contact area `area_mm2` on a
    layer of `thickness_mm` (1 for no contact, no depth or a half-space)."""
    if not (depth_mm > 0 and area_mm2 > 0 and math.isfinite(thickness_mm)):
        return 1.0
    strain = min(depth_mm / thickness_mm, STRAIN_FIT_MAX)  # beyond the fit: its last factor, not a polynomial's
    psi = min(max(contact_measure(area_mm2, depth_mm, thickness_mm), PSI_RANGE[0]), PSI_RANGE[1])
    c = _coefficients(nu)
    terms = [strain ** i * psi ** j for i, j in POWERS]
    return math.exp(sum(ci * t for ci, t in zip(c, terms)))
