"""Local observations: what agent ``i`` sees of itself and of its initial neighbours.

The layout is flat (a float Box) with named slices, so users and the PPC policy read
fields by name (:class:`ObservationLayout`). Nothing comes from agents outside the
agent's initial neighbour set; the absolute position only behind ``observe_position``.

Own fields (``OWN_FIELDS``):

=============  =====  ===========================================================
name           size   meaning
=============  =====  ===========================================================
``v``          3      own inertial linear velocity [m/s]
``omega``      3      own body angular velocity [rad/s]
``euler``      3      own ZYX Euler angles (phi, theta, psi) [rad] (what PPC needs)
``rot6``       6      first two columns of the rotation matrix R (continuous, for learning)
``time``       1      time since the episode started [s]
``position``   3      own absolute position [m] (only with ``observe_position=True``)
=============  =====  ===========================================================

Then ``n_slots`` neighbour slots (the largest degree of the scenario's tree), in the
agent's incident-edge order, each with ``SLOT_FIELDS``; unused slots are all zero
(``mask = 0``):

=============  =====  ===========================================================
``mask``       1      1 for a neighbour, 0 for padding
``rel_p``      3      ``p_i - p_j`` [m]
``e_q``        3      the edge's orientation error as seen from i, ``D_ik e_q,k`` [rad]
``d_des``      1      desired distance [m]
``e_p``        1      ``|p_i - p_j|^2 - d_des^2`` [m^2]
``xi_p``       1      ``e_p / rho_p`` (envelope: ``(-c_col, c_con)``)
``xi_q``       3      ``e_q / rho_q`` (envelope: ``(-1, 1)``)
``rho_p``      1      normalized distance envelope (1 at t=0) [-]
``rho_q``      1      orientation envelope [rad]
``c_col``      1      ``C_col`` of the edge [m^2]
``c_con``      1      ``C_con`` of the edge [m^2]
=============  =====  ===========================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .controllers.ppc import team_errors
from .envelopes import rho_exp, rho_p_normalized

__all__ = [
    "ObservationLayout",
    "OWN_FIELDS",
    "SLOT_FIELDS",
    "build_observations",
    "observe_copy",
    "observe_team",
]

OWN_FIELDS = (("v", 3), ("omega", 3), ("euler", 3), ("rot6", 6), ("time", 1))
POSITION_FIELD = ("position", 3)
SLOT_FIELDS = (
    ("mask", 1),
    ("rel_p", 3),
    ("e_q", 3),
    ("d_des", 1),
    ("e_p", 1),
    ("xi_p", 1),
    ("xi_q", 3),
    ("rho_p", 1),
    ("rho_q", 1),
    ("c_col", 1),
    ("c_con", 1),
)
SLOT_SIZE = sum(w for _, w in SLOT_FIELDS)
OWN_SIZE = sum(w for _, w in OWN_FIELDS)


def _offsets(fields) -> dict[str, slice]:
    out, o = {}, 0
    for name, w in fields:
        out[name] = slice(o, o + w)
        o += w
    return out


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of one agent's flat observation vector.

    Parameters
    ----------
    n_slots : int
        Neighbour slots (the scenario's largest degree).
    observe_position : bool
        Whether the own absolute position is part of the observation.
    """

    n_slots: int
    observe_position: bool = False

    @property
    def own_size(self) -> int:
        return OWN_SIZE + (3 if self.observe_position else 0)

    @property
    def size(self) -> int:
        return self.own_size + self.n_slots * SLOT_SIZE

    @property
    def own(self) -> dict[str, slice]:
        fields = OWN_FIELDS + ((POSITION_FIELD,) if self.observe_position else ())
        return _offsets(fields)

    def slot(self, k: int, name: str) -> slice:
        """Slice of field ``name`` in neighbour slot ``k``."""
        if not 0 <= k < self.n_slots:
            raise IndexError(f"slot {k} out of range [0, {self.n_slots - 1}]")
        rel = _offsets(SLOT_FIELDS)
        if name not in rel:
            raise KeyError(f"unknown slot field {name!r}; fields: {[f for f, _ in SLOT_FIELDS]}")
        base = self.own_size + k * SLOT_SIZE
        return slice(base + rel[name].start, base + rel[name].stop)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Named views of an observation ``(..., size)``; slot fields get a slot axis.

        Own fields have shape ``(..., width)``; slot fields ``(..., n_slots, width)``.
        """
        obs = np.asarray(obs)
        if obs.shape[-1] != self.size:
            raise ValueError(f"observation has size {obs.shape[-1]}, layout expects {self.size}")
        out = {name: obs[..., sl] for name, sl in self.own.items()}
        slots = obs[..., self.own_size :].reshape(obs.shape[:-1] + (self.n_slots, SLOT_SIZE))
        for name, sl in _offsets(SLOT_FIELDS).items():
            out[name] = slots[..., sl]
        return out

    def names(self) -> list[str]:
        """A name for every entry, e.g. ``v[0]``, ``slot1.xi_q[2]``."""
        out = []
        for name, sl in self.own.items():
            out += [f"{name}[{c}]" for c in range(sl.stop - sl.start)]
        for k in range(self.n_slots):
            for name, w in SLOT_FIELDS:
                out += [f"slot{k}.{name}[{c}]" for c in range(w)]
        return out


@njit(cache=True)
def build_observations(
    x: np.ndarray,
    t: np.ndarray,
    edges: np.ndarray,
    edge_f: np.ndarray,
    ptr: np.ndarray,
    nbr: np.ndarray,
    edg: np.ndarray,
    sgn: np.ndarray,
    n_slots: int,
    observe_position: bool,
    out: np.ndarray,
) -> None:
    """Fill ``out`` (B, N, size) with every agent's local observation at state ``x``.

    x : (B, N, NX); t : (B,) [s]; edge arrays as in ``closed_loop.run_closed_loop``.
    """
    n = x.shape[1]
    m = edges.shape[0]
    euler = np.empty((n, 3))
    e_p = np.empty(m)
    e_q = np.empty((m, 3))
    rho = np.empty((m, 2))
    for b in range(x.shape[0]):
        observe_copy(x[b], t[b], edges, edge_f, ptr, nbr, edg, sgn, n_slots, observe_position,
                     euler, e_p, e_q, rho, out[b])  # fmt: skip


@njit(cache=True)
def observe_copy(xb, tb, edges, edge_f, ptr, nbr, edg, sgn, n_slots, observe_position, euler,
                 e_p, e_q, rho, out_b) -> None:  # fmt: skip
    """:func:`observe_team` of one team from its state alone: its edge errors ``e_p``,
    ``e_q`` and Euler angles ``euler`` are computed (``team_errors``) and kept."""
    team_errors(xb, edges, edge_f, euler, e_p, e_q)
    observe_team(xb, tb, edge_f, ptr, nbr, edg, sgn, n_slots, observe_position, euler, e_p, e_q,
                 rho, out_b)  # fmt: skip


@njit(cache=True)
def observe_team(xb, tb, edge_f, ptr, nbr, edg, sgn, n_slots, observe_position, euler, e_p,
                 e_q, rho, out_b) -> None:  # fmt: skip
    """One team's observations (N, size) into ``out_b`` (any float dtype), from its
    state ``xb`` (N, NX) at time ``tb`` and its edge errors ``e_p``, ``e_q`` and Euler
    angles ``euler`` (from ``team_errors``); ``rho`` (M, 2) is scratch."""
    n = xb.shape[0]
    own = 16 + (3 if observe_position else 0)
    for k in range(edge_f.shape[0]):
        rho[k, 0] = rho_p_normalized(tb, edge_f[k, 3], edge_f[k, 1], edge_f[k, 2], edge_f[k, 4])
        rho[k, 1] = rho_exp(tb, edge_f[k, 5], edge_f[k, 6], edge_f[k, 7])
    for i in range(n):
        o = out_b[i]
        o[:] = 0.0
        for j in range(3):
            o[j] = xb[i, 7 + j]
            o[3 + j] = xb[i, 10 + j]
            o[6 + j] = euler[i, j]
        qw, qx, qy, qz = xb[i, 3], xb[i, 4], xb[i, 5], xb[i, 6]
        # columns 0 and 1 of R(quat)
        o[9] = 1.0 - 2.0 * (qy * qy + qz * qz)
        o[10] = 2.0 * (qx * qy + qw * qz)
        o[11] = 2.0 * (qx * qz - qw * qy)
        o[12] = 2.0 * (qx * qy - qw * qz)
        o[13] = 1.0 - 2.0 * (qx * qx + qz * qz)
        o[14] = 2.0 * (qy * qz + qw * qx)
        o[15] = tb
        if observe_position:
            for j in range(3):
                o[16 + j] = xb[i, j]
        for s in range(min(ptr[i + 1] - ptr[i], n_slots)):
            idx = ptr[i] + s
            j = nbr[idx]
            k = edg[idx]
            rho_p, rho_q = rho[k, 0], rho[k, 1]
            base = own + s * 17
            o[base] = 1.0
            for c in range(3):
                o[base + 1 + c] = xb[i, c] - xb[j, c]
                o[base + 4 + c] = sgn[idx] * e_q[k, c]
                o[base + 10 + c] = sgn[idx] * e_q[k, c] / rho_q
            o[base + 7] = np.sqrt(edge_f[k, 0])
            o[base + 8] = e_p[k]
            o[base + 9] = e_p[k] / rho_p
            o[base + 13] = rho_p
            o[base + 14] = rho_q
            o[base + 15] = edge_f[k, 1]
            o[base + 16] = edge_f[k, 2]
