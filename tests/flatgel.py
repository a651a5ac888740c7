"""A bare flat gel (grid + material) for mechanics tests that must not depend on a sensor spec's optics."""
from dataclasses import dataclass

import torch


@dataclass
class Grid:
    ny: int
    nx: int
    dx_mm: float

    def __post_init__(self):
        self.x = (torch.arange(self.nx, dtype=torch.float32) - (self.nx - 1) / 2) * self.dx_mm
        self.y = (torch.arange(self.ny, dtype=torch.float32) - (self.ny - 1) / 2) * self.dx_mm
        self.surface_z = torch.zeros((self.ny, self.nx))
        self.gel_mask = torch.ones((self.ny, self.nx), dtype=torch.bool)


@dataclass
class Gel:
    E_MPa: float
    nu: float
    thickness_mm: float


@dataclass
class FlatGel:
    grid: Grid
    gel: Gel


def flat_gel(ny=120, nx=120, dx=0.1, E=0.3, nu=0.45, h=1e9):
    return FlatGel(Grid(ny, nx, dx), Gel(E, nu, h))
