"""The struct-of-arrays state of a fiber system."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FiberSystem:
    """All chains of balls of one system, as contiguous arrays.

    Attributes
    ----------
    x : ndarray (N, 3) float64
        Unwrapped ball centres; each chain is continuous in space.
    r : ndarray (N,) float64
        Ball radii.
    mu : ndarray (N, 3) float64
        Local directions from the random walk (rotated to the main orientation).
    offsets : ndarray (F+1,) int64
        Fiber ``f`` owns balls ``offsets[f]:offsets[f+1]``.
    box : ndarray (3,) float64
        Window sides; the window is ``[0, box)`` and periodic.
    mu0 : ndarray (F, 3) float64
        Main orientation drawn for each fiber.
    d_orig : ndarray (N,) float64
        Original length of edge ``(i, i+1)``; 0 on the last ball of a fiber.
    a_orig : ndarray (N,) float64
        Original angle of joint ``(i-1, i, i+1)`` in [0, pi]; pi on fiber ends.
    """

    x: np.ndarray
    r: np.ndarray
    mu: np.ndarray
    offsets: np.ndarray
    box: np.ndarray
    mu0: np.ndarray
    d_orig: np.ndarray
    a_orig: np.ndarray
    fiber_id: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.x = np.ascontiguousarray(self.x, dtype=np.float64).reshape(-1, 3)
        self.r = np.ascontiguousarray(self.r, dtype=np.float64)
        self.mu = np.ascontiguousarray(self.mu, dtype=np.float64).reshape(-1, 3)
        self.offsets = np.ascontiguousarray(self.offsets, dtype=np.int64)
        self.box = np.ascontiguousarray(self.box, dtype=np.float64)
        self.mu0 = np.ascontiguousarray(self.mu0, dtype=np.float64).reshape(-1, 3)
        self.d_orig = np.ascontiguousarray(self.d_orig, dtype=np.float64)
        self.a_orig = np.ascontiguousarray(self.a_orig, dtype=np.float64)
        counts = np.diff(self.offsets)
        self.fiber_id = np.repeat(np.arange(len(counts), dtype=np.int64), counts)

    @property
    def n_balls(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_fibers(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def fiber(self, f: int) -> slice:
        """Slice of the balls of fiber ``f``."""
        return slice(int(self.offsets[f]), int(self.offsets[f + 1]))

    def copy(self) -> FiberSystem:
        return FiberSystem(self.x.copy(), self.r.copy(), self.mu.copy(), self.offsets.copy(),
                           self.box.copy(), self.mu0.copy(), self.d_orig.copy(), self.a_orig.copy())

    def wrapped(self) -> np.ndarray:
        """Centres wrapped into the window ``[0, box)``."""
        return np.mod(self.x, self.box)
