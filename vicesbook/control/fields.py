"""A named slice of an action vector and its physical meaning (range, unit, linear or log scale),
and an action vector laid out as fields (:class:`FieldLayout`, the base of every action space)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vicesbook.control import kernels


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


class FieldLayout:
    """An action vector laid out as ``fields`` (a tuple of :class:`Field`, set by the subclass):
    its size, the slice of each field, the check of an action, and the map between normalised
    actions and physical values."""

    fields: tuple[Field, ...]
    name: str

    def _layout(self) -> tuple:
        """``(dim, layout, slices, base, span, linear)`` of ``self.fields``, computed once per
        fields tuple (the action path reads them at every control step): the size, each
        field's slice, the linear fields' ``Field`` constants laid out as the action (log
        fields: 0, 0) and which fields are linear, for :meth:`decode`."""
        cached = self.__dict__.get("_layout_cache")
        if cached is None or cached[0] is not self.fields:
            out, start = {}, 0
            for f in self.fields:
                out[f.name] = slice(start, start + f.size)
                start += f.size
            linear = tuple(f.scale == "linear" for f in self.fields)
            base, span = np.zeros(start), np.zeros(start)
            for f, sl, lin in zip(self.fields, out.values(), linear):
                if lin:
                    base[sl], span[sl] = f._base, f._span
            cached = (self.fields, start, out, tuple(out.values()), base, span, linear)
            self._layout_cache = cached
        return cached[1:]

    @property
    def dim(self) -> int:
        return self._layout()[0]

    @property
    def layout(self) -> dict[str, slice]:
        """Field name -> slice of the action vector."""
        return dict(self._layout()[1])

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"action space {self.name!r} has no field {name!r}; "
                       f"its fields: {', '.join(f.name for f in self.fields)}")

    def validate(self, action) -> np.ndarray:
        """Check shape and finiteness; clip to [-1, 1] (documented behaviour)."""
        a = np.asarray(action, dtype=float)
        dim, _, slices, *_ = self._layout()
        if a.shape != (dim,):
            raise ValueError(f"action space {self.name!r} expects an action of shape "
                             f"({dim},) = {self.describe_layout()}; got shape {a.shape}")
        out = np.empty(dim)
        if not kernels.clip_unit(a, out):  # np.clip(a, -1, 1), compiled, and a finiteness check
            bad = [f.name for f, s in zip(self.fields, slices) if not np.isfinite(a[s]).all()]
            raise ValueError(f"action for {self.name!r} contains NaN or inf in field(s) "
                             f"{', '.join(bad)}")
        return out

    def describe_layout(self) -> str:
        return " + ".join(f"{f.name}[{f.size}]" for f in self.fields)

    def decode(self, action) -> dict[str, np.ndarray]:
        """Validated action -> {field name: physical value}."""
        a = self.validate(action)
        _, _, slices, base, span, linear = self._layout()
        # the linear fields' Field.to_physical at once, element by element the same arithmetic
        physical = base + (0.5 * (a + 1.0)) * span
        return {f.name: physical[s] if lin else f.to_physical(a[s])
                for f, s, lin in zip(self.fields, slices, linear)}

    def encode(self, **values) -> np.ndarray:
        """Physical values per field -> normalised action (omitted fields: their zero action)."""
        unknown = set(values) - {f.name for f in self.fields}
        if unknown:
            raise ValueError(f"unknown field(s) {', '.join(sorted(unknown))} for {self.name!r}; "
                             f"its fields: {', '.join(f.name for f in self.fields)}")
        parts = [f.to_action(values[f.name]) if f.name in values else np.zeros(f.size)
                 for f in self.fields]
        return np.concatenate(parts)

    def zero_action(self) -> np.ndarray:
        return np.zeros(self.dim)
