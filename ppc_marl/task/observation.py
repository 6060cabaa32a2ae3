"""Local observations: what agent ``i`` sees of itself and of its initial neighbours.

The layout is flat (a float Box) with named slices, so users and the policies read
fields by name (:class:`ObservationLayout`). Nothing comes from agents outside the
agent's initial neighbour set; the absolute position only behind ``observe_position``.
The tables below are the one definition: every offset (the builder's, the parser's,
``ObservationLayout``'s) is derived from them.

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

Then ``n_slots`` neighbour slots (the env's ``n_slots``: 4 by default, at least the
largest degree of the scenario's tree), in the agent's incident-edge order, each with
``SLOT_FIELDS``; unused slots are all zero (``mask = 0``):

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

import math
from dataclasses import dataclass

import numpy as np

from ..core.arrays import fill1
from ..core.formation import edge_errors, gather_view
from ..core.jit import kernel
from ..core.records import (
    L_C_COL,
    L_C_CON,
    L_D2,
    L_E_P,
    L_E_Q,
    L_EULER,
    L_REL_P,
    L_RHO_P,
    L_RHO_Q,
    L_VEL,
    X_QUAT,
)

__all__ = [
    "ObservationLayout",
    "OWN_FIELDS",
    "POSITION_FIELD",
    "SLOT_FIELDS",
    "OWN_SIZE",
    "SLOT_SIZE",
    "observe",
    "observe_state",
    "view_from_observation",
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


def _starts(fields) -> dict[str, int]:
    out, o = {}, 0
    for name, width in fields:
        out[name] = o
        o += width
    return out


OWN_SIZE = sum(w for _, w in OWN_FIELDS)
SLOT_SIZE = sum(w for _, w in SLOT_FIELDS)
_OWN = _starts(OWN_FIELDS + (POSITION_FIELD,))
_SLOT = _starts(SLOT_FIELDS)
# compile-time offsets, derived from the tables (a renamed field fails here, at import)
O_V, O_OMEGA, O_EULER, O_ROT6, O_TIME, O_POSITION = (
    _OWN[k] for k in ("v", "omega", "euler", "rot6", "time", "position")
)
S_MASK, S_REL_P, S_E_Q, S_D_DES, S_E_P, S_XI_P, S_XI_Q, S_RHO_P, S_RHO_Q, S_C_COL, S_C_CON = (
    _SLOT[k]
    for k in (
        "mask",
        "rel_p",
        "e_q",
        "d_des",
        "e_p",
        "xi_p",
        "xi_q",
        "rho_p",
        "rho_q",
        "c_col",
        "c_con",
    )
)


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of one agent's flat observation vector.

    Parameters
    ----------
    n_slots : int
        Neighbour slots (at least the scenario's largest degree).
    observe_position : bool
        Whether the own absolute position is part of the observation.
    """

    n_slots: int
    observe_position: bool = False

    @property
    def own_size(self) -> int:
        """Length of the own fields: ``OWN_SIZE``, plus 3 with ``observe_position``."""
        return OWN_SIZE + (POSITION_FIELD[1] if self.observe_position else 0)

    @property
    def size(self) -> int:
        """Length of the observation vector, ``own_size + n_slots * SLOT_SIZE``."""
        return self.own_size + self.n_slots * SLOT_SIZE

    @property
    def own(self) -> dict[str, slice]:
        """Slices of the own fields by name (``position`` only with ``observe_position``)."""
        fields = OWN_FIELDS + ((POSITION_FIELD,) if self.observe_position else ())
        return {name: slice(_OWN[name], _OWN[name] + w) for name, w in fields}

    def slot(self, k: int, name: str) -> slice:
        """Slice of field ``name`` in neighbour slot ``k``.

        Parameters
        ----------
        k : int
            Slot index, ``0 <= k < n_slots``.
        name : str
            A field of ``SLOT_FIELDS`` (``mask``, ``rel_p``, ``e_q``, ...).

        Returns
        -------
        slice
            Its entries in the flat observation vector.

        Raises
        ------
        IndexError
            If ``k`` is out of range.
        KeyError
            If ``name`` is not a slot field.
        """
        if not 0 <= k < self.n_slots:
            raise IndexError(f"slot {k} out of range [0, {self.n_slots - 1}]")
        widths = dict(SLOT_FIELDS)
        if name not in widths:
            raise KeyError(f"unknown slot field {name!r}; fields: {[f for f, _ in SLOT_FIELDS]}")
        base = self.own_size + k * SLOT_SIZE + _SLOT[name]
        return slice(base, base + widths[name])

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Named views of an observation ``(..., size)``; slot fields get a slot axis.

        Own fields have shape ``(..., width)``; slot fields ``(..., n_slots, width)``.

        Parameters
        ----------
        obs : (..., size) array_like
            One or more observations of this layout.

        Returns
        -------
        dict of str to array
            Views (not copies) of ``obs`` by field name: the own fields, then the slot
            fields.

        Raises
        ------
        ValueError
            If the last axis of ``obs`` is not :attr:`size` long.
        """
        obs = np.asarray(obs)
        if obs.shape[-1] != self.size:
            raise ValueError(f"observation has size {obs.shape[-1]}, layout expects {self.size}")
        out = {name: obs[..., sl] for name, sl in self.own.items()}
        slots = obs[..., self.own_size :].reshape(obs.shape[:-1] + (self.n_slots, SLOT_SIZE))
        for name, w in SLOT_FIELDS:
            out[name] = slots[..., _SLOT[name] : _SLOT[name] + w]
        return out

    def names(self) -> list[str]:
        """A name for every entry, e.g. ``v[0]``, ``slot1.xi_q[2]``.

        Returns
        -------
        list of str
            :attr:`size` names, in the vector's order.
        """
        out = []
        for name, sl in self.own.items():
            out += [f"{name}[{c}]" for c in range(sl.stop - sl.start)]
        for k in range(self.n_slots):
            for name, w in SLOT_FIELDS:
                out += [f"slot{k}.{name}[{c}]" for c in range(w)]
        return out


@kernel(internal=True)
def observe(x, t, n_slots, with_position, setup, w, out) -> None:
    """Every agent's observation (N, size) into ``out`` at state ``x`` and time ``t``.

    ``out`` is float32 or float64, ``x`` is (N, NX) and ``t`` in [s]. The edge errors,
    envelopes and Euler angles of ``x`` at ``t`` must be in the work arrays (``w.err``,
    ``w.euler``: the monitor's ``track`` or :func:`observe_state` leaves them there).
    """
    own = OWN_SIZE + (3 if with_position else 0)
    view = w.local
    sl, me = view.slots, view.own
    for i in range(x.shape[0]):
        o = out[i]
        fill1(o, 0.0)
        ns = gather_view(x, i, setup.topo, setup.design, w.err, w.euler, view)
        for c in range(3):
            o[O_V + c] = me[L_VEL + c]
            o[O_OMEGA + c] = me[L_VEL + 3 + c]
            o[O_EULER + c] = me[L_EULER + c]
        qw, qx, qy, qz = x[i, X_QUAT], x[i, X_QUAT + 1], x[i, X_QUAT + 2], x[i, X_QUAT + 3]
        # columns 0 and 1 of R(quat)
        o[O_ROT6 + 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
        o[O_ROT6 + 1] = 2.0 * (qx * qy + qw * qz)
        o[O_ROT6 + 2] = 2.0 * (qx * qz - qw * qy)
        o[O_ROT6 + 3] = 2.0 * (qx * qy - qw * qz)
        o[O_ROT6 + 4] = 1.0 - 2.0 * (qx * qx + qz * qz)
        o[O_ROT6 + 5] = 2.0 * (qy * qz + qw * qx)
        o[O_TIME] = t
        if with_position:
            for c in range(3):
                o[O_POSITION + c] = x[i, c]
        for s in range(min(ns, n_slots)):
            base = own + s * SLOT_SIZE
            o[base + S_MASK] = 1.0
            for c in range(3):
                o[base + S_REL_P + c] = sl[s, L_REL_P + c]
                o[base + S_E_Q + c] = sl[s, L_E_Q + c]
                o[base + S_XI_Q + c] = sl[s, L_E_Q + c] / sl[s, L_RHO_Q]
            o[base + S_D_DES] = math.sqrt(sl[s, L_D2])
            o[base + S_E_P] = sl[s, L_E_P]
            o[base + S_XI_P] = sl[s, L_E_P] / sl[s, L_RHO_P]
            o[base + S_RHO_P] = sl[s, L_RHO_P]
            o[base + S_RHO_Q] = sl[s, L_RHO_Q]
            o[base + S_C_COL] = sl[s, L_C_COL]
            o[base + S_C_CON] = sl[s, L_C_CON]


@kernel(internal=True)
def observe_state(x, t, n_slots, with_position, setup, w, out) -> None:
    """:func:`observe` from the state alone (computes its errors and envelopes first)."""
    edge_errors(x, t, setup.topo, setup.design, w.euler, w.err)
    observe(x, t, n_slots, with_position, setup, w, out)


@kernel(internal=True)
def view_from_observation(o, own_size, n_slots, view) -> int:
    """Agent's :class:`~ppc_marl.core.records.LocalView` from its observation ``o`` alone.

    ``o`` has shape (size,); returns the number of used slots (``mask = 1``), packed in
    order.
    """
    ns = 0
    sl, me = view.slots, view.own
    for s in range(n_slots):
        base = own_size + s * SLOT_SIZE
        if o[base + S_MASK] > 0.5:
            for c in range(3):
                sl[ns, L_REL_P + c] = o[base + S_REL_P + c]
                sl[ns, L_E_Q + c] = o[base + S_E_Q + c]
            sl[ns, L_D2] = o[base + S_D_DES] * o[base + S_D_DES]
            sl[ns, L_E_P] = o[base + S_E_P]
            sl[ns, L_RHO_P] = o[base + S_RHO_P]
            sl[ns, L_RHO_Q] = o[base + S_RHO_Q]
            sl[ns, L_C_COL] = o[base + S_C_COL]
            sl[ns, L_C_CON] = o[base + S_C_CON]
            ns += 1
    for c in range(3):
        me[L_VEL + c] = o[O_V + c]
        me[L_VEL + 3 + c] = o[O_OMEGA + c]
        me[L_EULER + c] = o[O_EULER + c]
    return ns


@kernel(inline=True)
def observation_time(o) -> float:
    """The ``time`` field of an observation [s]."""
    return o[O_TIME]
