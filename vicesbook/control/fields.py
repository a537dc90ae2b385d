"""A named slice of an action vector and its physical meaning (range, unit, linear or log scale)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Field:
    """One named slice of the action vector and its physical meaning.

    ``scale="linear"``: value = low + (a + 1) / 2 (high - low).
    ``scale="log"``: value = exp(log low + (a + 1) / 2 (log high - log low)), so equal action
    steps are equal stiffness *ratios* (a = 0 gives the geometric mean sqrt(low high)).
    """

    name: str
    low: np.ndarray
    high: np.ndarray
    unit: str
    scale: str = "linear"
    doc: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", np.atleast_1d(np.asarray(self.low, dtype=float)))
        object.__setattr__(self, "high", np.atleast_1d(np.asarray(self.high, dtype=float)))
        if self.low.shape != self.high.shape:
            raise ValueError(f"field {self.name!r}: low and high differ in shape")
        if self.scale not in ("linear", "log"):
            raise ValueError(f"field {self.name!r}: unknown scale {self.scale!r}; choose linear, log")
        if self.scale == "log" and np.any(self.low <= 0):
            raise ValueError(f"field {self.name!r}: a log scale needs low > 0")
        # to_physical's constants (the same floats it computed at every call before)
        base, top = ((np.log(self.low), np.log(self.high)) if self.scale == "log"
                     else (self.low, self.high))
        object.__setattr__(self, "_base", base)
        object.__setattr__(self, "_span", top - base)

    @property
    def size(self) -> int:
        return self.low.size

    def to_physical(self, a: np.ndarray) -> np.ndarray:
        """Map normalised actions in [-1, 1] to physical values."""
        u = 0.5 * (np.asarray(a, dtype=float) + 1.0)
        if self.scale == "log":
            return np.exp(self._base + u * self._span)
        return self._base + u * self._span

    def to_action(self, value: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_physical` (values outside the range map outside [-1, 1])."""
        value = np.broadcast_to(np.asarray(value, dtype=float), self.low.shape)
        if self.scale == "log":
            u = (np.log(value) - np.log(self.low)) / (np.log(self.high) - np.log(self.low))
        else:
            u = (value - self.low) / (self.high - self.low)
        return 2.0 * u - 1.0
