"""Controllers: the registry (this table is the one list of them), their laws and kernels.

================  ===============================================================
name              law
================  ===============================================================
``ppc``           the paper's prescribed performance protocol (:mod:`.ppc`)
``ppc_sd``        PPC designed for zero-order hold: gains bounded by one control period
                  (:mod:`.ppc_sd`)
``gradient``      distance gradient + damping + orientation consensus (:mod:`.gradient`)
``zero``          no force and no torque (:mod:`.zero`)
================  ===============================================================

Everything that offers a choice of controller derives it from :data:`CONTROLLERS`:
``simulate``'s validation, the command line, the policies on observations
(:func:`ppc_marl.policies.policy_for`) and the solve_ivp reference. A new controller is
a module with the interface of :mod:`.base` and one line below (CONTRIBUTING.md).

The judge's default policies (``ppc-marl evaluate`` without ``--policies``) are the
controllers marked ``default_baseline=True``, in the table's order
(:func:`default_policies`): registering a controller does not add it to them.
"""

from __future__ import annotations

from ..sim.laws import register
from . import gradient, ppc, ppc_sd, zero
from .base import Controller

__all__ = ["CONTROLLERS", "Controller", "controller", "default_policies", "names"]

CONTROLLERS: dict[str, Controller] = {
    c.name: c
    for c in (
        Controller(
            "ppc",
            "the paper's prescribed performance protocol",
            ppc,
            own_envelope=True,
            default_baseline=True,
        ),
        Controller(
            "ppc_sd",
            "PPC designed for zero-order hold: gains bounded by one control period, "
            "certified velocity level",
            ppc_sd,
            own_envelope=True,
            default_baseline=True,
        ),
        Controller(
            "gradient",
            "distance gradient with damping, orientation consensus",
            gradient,
            default_baseline=True,
        ),
        Controller(
            "zero", "no force and no torque (falls under gravity)", zero, default_baseline=True
        ),
    )
}
for _c in CONTROLLERS.values():
    register(_c.module.Params, _c.module)


def names() -> tuple[str, ...]:
    """The registered controllers' names.

    Returns
    -------
    tuple of str
        The keys of :data:`CONTROLLERS`, in the table's order.
    """
    return tuple(CONTROLLERS)


def default_policies() -> tuple[str, ...]:
    """The controllers the judge runs when no policies are named.

    Those marked ``default_baseline=True``, in the table's order (the reference, ``ppc``,
    first).

    Returns
    -------
    tuple of str
        Controller names.
    """
    return tuple(c.name for c in CONTROLLERS.values() if c.default_baseline)


def controller(name: str) -> Controller:
    """The registered controller ``name``; a ValueError lists the valid names.

    Parameters
    ----------
    name : str
        A key of :data:`CONTROLLERS` (see :func:`names`).

    Returns
    -------
    Controller
        Its registry entry.

    Raises
    ------
    ValueError
        If ``name`` is not registered (the message lists the valid names).

    Examples
    --------
    >>> from ppc_marl.controllers import controller
    >>> controller("ppc").own_envelope
    True
    """
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"controller must be one of {names()}, got {name!r}") from None
