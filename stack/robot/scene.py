"""Where the arm stands in the world and the paper's workspace box.

World frame: the table top is the plane z = 0, x points away from the arm, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box in the world frame [m]."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def contains(self, point: NDArray[np.float64], margin: float = 0.0) -> bool:
        """Whether ``point`` (3,) lies inside the box grown by ``margin`` [m]."""
        p = np.asarray(point, dtype=float)
        if p.shape == (3,):
            # One point, as plain floats: under half the time of the array comparisons (the env's
            # check every step); NaN compares false either way, so it lies outside.
            return all(
                lo - margin <= v <= hi + margin
                for v, lo, hi in zip(p.tolist(), self.low, self.high, strict=True)
            )
        return bool(np.all(p >= np.subtract(self.low, margin)) and np.all(p <= np.add(self.high, margin)))

    def clip(self, point: NDArray[np.float64]) -> NDArray[np.float64]:
        """The nearest point of the box to ``point`` (3,)."""
        return np.clip(np.asarray(point, dtype=float), self.low, self.high)

    def grid(self, counts: tuple[int, int, int]) -> NDArray[np.float64]:
        """A regular grid over the closed box, ``counts`` points per axis, shape (n, 3)."""
        axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(self.low, self.high, counts, strict=True)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


WORKSPACE = Workspace(low=(0.3, -0.3, 0.0), high=(0.9, 0.3, 0.6))
"""The paper's workspace box, world frame [m]."""

BASE_POSITION: tuple[float, float, float] = (-0.25, 0.0, 0.75)
"""World position of D-H frame 0 (the shoulder height, on top of the pedestal) [m]."""

PEDESTAL_RADIUS = 0.18
"""Radius of the pedestal column under the base [m]."""

FLOOR_Z = -0.75
"""Height of the floor below the table top [m]; the pedestal stands on it."""

TABLE_SIZE: tuple[float, float, float] = (1.0, 1.0, 0.05)
"""Table top box (x, y, thickness) [m]; its upper face is z = 0."""

TABLE_CENTER_XY: tuple[float, float] = (0.6, 0.0)
"""Table top centre in the world [m]."""
