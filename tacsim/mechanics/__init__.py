"""Elastomer contact mechanics: bonded-layer kernels, the contact solve, press(), analytic probe shapes."""
