"""NumPy's ``default_rng`` streams inside compiled code, one plain array per stream.

A stream is NumPy's PCG64 bit generator (XSL-RR 128/64) held as a ``(STATE_SIZE,)``
uint64 array ``[state_hi, state_lo, inc_hi, inc_lo, has_uint32, uinteger]``; a batch of
streams is a ``(B, STATE_SIZE)`` array, so a compiled loop over copies draws from each
copy's own stream with no Python call per copy. The draws reproduce NumPy's
``Generator`` bit for bit (``uniform``, ``standard_normal`` by NumPy's ziggurat, the
Lemire bounded integers of ``integers``; tested against NumPy), and
:func:`state_from` / :func:`store_state` move a stream between a ``Generator`` and an
array, so compiled and NumPy draws can interleave on one stream.

The ziggurat tables are NumPy's, as numba ships them for its own ``Generator`` support.
"""

from __future__ import annotations

import math

import numpy as np
from numba.np.random._constants import (
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

from .jit import kernel

__all__ = [
    "STATE_SIZE",
    "state_from",
    "store_state",
    "seeded_states",
    "next_uint64",
    "next_uint32",
    "next_double",
    "uniform",
    "standard_normal",
    "bounded_uint32",
]

STATE_SIZE = 6
_MASK64 = (1 << 64) - 1
_MULT_HI = np.uint64(2549297995355413924)
_MULT_LO = np.uint64(4865540595714422341)
_LO32 = np.uint64(0xFFFFFFFF)
_U32 = np.uint64(32)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)


def state_from(gen: np.random.Generator) -> np.ndarray:
    """The stream of a PCG64-backed ``Generator`` as a ``(STATE_SIZE,)`` uint64 array."""
    st = gen.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        raise TypeError(
            f"compiled draws need a PCG64 Generator (np.random.default_rng), got "
            f"{st.get('bit_generator')!r}"
        )
    s, inc = st["state"]["state"], st["state"]["inc"]
    return np.array(
        [s >> 64, s & _MASK64, inc >> 64, inc & _MASK64, st["has_uint32"], st["uinteger"]],
        dtype=np.uint64,
    )


def store_state(gen: np.random.Generator, arr: np.ndarray) -> None:
    """Put stream ``arr`` (from :func:`state_from`, advanced since) back into ``gen``."""
    a = [int(v) for v in arr]
    gen.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (a[0] << 64) | a[1], "inc": (a[2] << 64) | a[3]},
        "has_uint32": a[4],
        "uinteger": a[5],
    }


def seeded_states(seeds) -> np.ndarray:
    """``(B, STATE_SIZE)`` streams, row ``b`` that of ``np.random.default_rng(seeds[b])``."""
    return np.stack([state_from(np.random.default_rng(s)) for s in seeds])


@kernel(inline=True)
def _mul64(a, b):
    """Full 64 x 64 -> 128-bit product ``(hi, lo)``."""
    a_lo, a_hi = a & _LO32, a >> _U32
    b_lo, b_hi = b & _LO32, b >> _U32
    p0 = a_lo * b_lo
    p1 = a_lo * b_hi
    p2 = a_hi * b_lo
    p3 = a_hi * b_hi
    carry = ((p0 >> _U32) + (p1 & _LO32) + (p2 & _LO32)) >> _U32
    lo = p0 + (p1 << _U32) + (p2 << _U32)
    hi = p3 + (p1 >> _U32) + (p2 >> _U32) + carry
    return hi, lo


@kernel
def next_uint64(st) -> np.uint64:
    """Advance the LCG (``state = state * mult + inc`` mod 2^128) and return XSL-RR output."""
    hi, lo = _mul64(st[1], _MULT_LO)
    hi = hi + st[1] * _MULT_HI + st[0] * _MULT_LO
    new_lo = lo + st[3]
    if new_lo < lo:
        hi += _ONE
    hi = hi + st[2]
    st[0] = hi
    st[1] = new_lo
    x = hi ^ new_lo
    rot = hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@kernel
def next_uint32(st) -> np.uint64:
    """NumPy's buffered 32-bit draw: the two halves of one 64-bit draw, low half first."""
    if st[4] != _ZERO:
        st[4] = _ZERO
        return st[5]
    nxt = next_uint64(st)
    st[4] = _ONE
    st[5] = nxt >> _U32
    return nxt & _LO32


@kernel
def next_double(st) -> float:
    """Uniform on [0, 1) with 53 random bits."""
    return float(next_uint64(st) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel
def uniform(st, low: float, high: float) -> float:
    """``Generator.uniform(low, high)``."""
    return low + (high - low) * next_double(st)


@kernel
def standard_normal(st) -> float:
    """``Generator.standard_normal()`` (NumPy's 256-layer ziggurat)."""
    while True:
        r = next_uint64(st)
        idx = int(r & np.uint64(0xFF))
        r = r >> np.uint64(8)
        sign = r & _ONE
        rabs = (r >> _ONE) & np.uint64(0x000FFFFFFFFFFFFF)
        x = float(rabs) * wi_double[idx]
        if sign == _ONE:
            x = -x
        if rabs < ki_double[idx]:
            return x
        if idx == 0:
            while True:
                xx = -ziggurat_nor_inv_r * math.log1p(-next_double(st))
                yy = -math.log1p(-next_double(st))
                if yy + yy > xx * xx:
                    if ((rabs >> np.uint64(8)) & _ONE) == _ONE:
                        return -(ziggurat_nor_r + xx)
                    return ziggurat_nor_r + xx
        else:
            f = (fi_double[idx - 1] - fi_double[idx]) * next_double(st) + fi_double[idx]
            if f < math.exp(-0.5 * x * x):
                return x


@kernel
def bounded_uint32(st, rng: int) -> int:
    """Uniform integer in ``[0, rng]`` for ``0 < rng < 2^32 - 1``.

    One element of ``Generator.integers(0, rng + 1)`` (Lemire's method on buffered 32-bit
    draws).
    """
    excl = np.uint64(rng + 1)
    m = next_uint32(st) * excl
    left = m & _LO32
    if left < excl:
        threshold = (np.uint64(0xFFFFFFFF) - np.uint64(rng)) % excl
        while left < threshold:
            m = next_uint32(st) * excl
            left = m & _LO32
    return int(m >> _U32)
