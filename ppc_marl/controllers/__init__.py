"""Controllers: the paper's PPC protocol and the classic gradient baseline (numba kernels)."""

from .gradient import GRADIENT_DEFAULTS
from .ppc import pack_agents, pack_edges

__all__ = ["GRADIENT_DEFAULTS", "pack_agents", "pack_edges"]
