"""The normalised spaces of the Gymnasium environments (``normalize=True``).

Learning libraries want bounded float32 observations of order one and symmetric actions in
[-1, 1] (stable-baselines3's and Gymnasium's checkers warn otherwise). :class:`Scale` maps a
vector of physical values with bounds [lo, hi] onto [-1, 1] and back: observations are
mapped and clipped to the box (a value past a bound, e.g. a pressure above supply in a
compressed chamber or a speed after a strike, reads as the bound), actions are clipped to
[-1, 1] and mapped onto the physical range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces


class Scale:
    """The affine map of [lo, hi] (per component, physical units) onto [-1, 1].

    Parameters
    ----------
    lo, hi : the bounds, finite, hi > lo per component.
    names : one name per component (with its unit), for messages and documentation.
    """

    def __init__(self, lo: Sequence[float], hi: Sequence[float], names: Sequence[str]) -> None:
        self.lo, self.hi = np.asarray(lo, np.float64).ravel(), np.asarray(hi, np.float64).ravel()
        self.names = tuple(names)
        if not (len(self.lo) == len(self.hi) == len(self.names)):
            raise ValueError(f"Scale: {len(self.lo)} lower bounds, {len(self.hi)} upper bounds, "
                             f"{len(self.names)} names")
        for k, (a, b) in enumerate(zip(self.lo, self.hi)):
            if not (np.isfinite(a) and np.isfinite(b) and b > a):
                raise ValueError(f"bounds of {self.names[k]} = [{a}, {b}]: must be finite with upper > lower")
        self._centre = 0.5 * (self.lo + self.hi)
        self._half = 0.5 * (self.hi - self.lo)

    def box(self) -> spaces.Box:
        """Box(-1, 1) of float32, one component per name."""
        n = len(self.names)
        return spaces.Box(-np.ones(n, np.float32), np.ones(n, np.float32), (n,), np.float32)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Physical values -> float32 in [-1, 1] (clipped)."""
        return np.clip((np.asarray(x, np.float64) - self._centre) / self._half, -1.0, 1.0).astype(np.float32)

    def from_unit(self, a: np.ndarray) -> np.ndarray:
        """[-1, 1] (clipped) -> physical values, float64."""
        return self._centre + self._half * np.clip(np.asarray(a, np.float64), -1.0, 1.0)


def concat(scales: Sequence[Scale]) -> Scale:
    """One scale of several, their components in order."""
    return Scale(np.concatenate([s.lo for s in scales]), np.concatenate([s.hi for s in scales]),
                 [n for s in scales for n in s.names])
