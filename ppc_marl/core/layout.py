"""Named columns of the kernels' arrays: one table per array, offsets derived from it.

The compiled records (:mod:`ppc_marl.core.records`) hold few, wide arrays rather than
many small ones: numba passes every array of a record as separate machine arguments,
and a kernel's compile time grows with their count. A :class:`Layout` names the
columns of such an array; kernels index it with module-level constants taken from the
layout (``P_MASS = PLANT.start("mass")``), which numba compiles in as constants, and
Python code reads columns by name (:meth:`Layout.get`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Layout"]


class Layout:
    """Named column blocks of the last axis of an array.

    Parameters
    ----------
    *fields : (name, width) pairs, in column order.
    """

    def __init__(self, *fields: tuple[str, int]):
        self.fields = tuple((str(n), int(w)) for n, w in fields)
        self._start: dict[str, int] = {}
        o = 0
        for name, width in self.fields:
            if name in self._start:
                raise ValueError(f"duplicate column {name!r}")
            self._start[name] = o
            o += width
        self.width = o
        self.names = tuple(n for n, _ in self.fields)

    def start(self, *names: str):
        """First column of each named block (one int, or a tuple for several names)."""
        out = tuple(self._start[n] for n in names)
        return out[0] if len(out) == 1 else out

    def slice(self, name: str) -> slice:
        """The columns of block ``name`` as a slice."""
        s = self._start[name]
        return slice(s, s + dict(self.fields)[name])

    def get(self, arr: np.ndarray, name: str) -> np.ndarray:
        """Column block ``name`` of ``arr`` (``(..., width)``); a width-1 block loses its axis."""
        w = dict(self.fields)[name]
        s = self._start[name]
        return arr[..., s] if w == 1 else arr[..., s : s + w]

    def __repr__(self) -> str:
        return f"Layout({', '.join(f'{n}:{w}' for n, w in self.fields)})"
