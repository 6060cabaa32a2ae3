"""Element loops for the kernels' array writes.

numba compiles a slice assignment (``a[:] = v``, ``a[b] = other``) into a broadcasting
routine with shape checks and formatted error messages, which costs seconds of compile
time per kernel that uses it; these loops do the same writes for a fraction of that.
"""

from __future__ import annotations

from .jit import kernel

__all__ = ["fill1", "fill2", "fill3", "copy1", "copy2"]


@kernel(inline=True)
def fill1(a, v) -> None:
    """``a[:] = v`` for a 1-D array."""
    for i in range(a.shape[0]):
        a[i] = v


@kernel(inline=True)
def fill2(a, v) -> None:
    """``a[:, :] = v`` for a 2-D array."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[i, j] = v


@kernel(inline=True)
def fill3(a, v) -> None:
    """``a[:, :, :] = v`` for a 3-D array."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                a[i, j, k] = v


@kernel(inline=True)
def copy1(dst, src) -> None:
    """``dst[:] = src`` for 1-D arrays of the same length."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@kernel(inline=True)
def copy2(dst, src) -> None:
    """``dst[:, :] = src`` for 2-D arrays of the same shape."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]
