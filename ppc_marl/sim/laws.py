"""The plug-in point of controllers: three calls that the compiled loop makes.

They are resolved at compile time by the type of the controller's parameter record.

A controller module registers its ``Params`` class here (:data:`LAWS`, done by the
registry in :mod:`ppc_marl.controllers`); a kernel that calls :func:`law_act` with a
``Params`` instance is compiled with that controller's ``act`` in place of the call
(``numba.extending.overload``), once per controller, and cached like any kernel. So
the loop, the observation policies and the reference path are written once for every
controller, and numba compiles only the controllers a process uses. (A kernel passed as
a value would make its caller uncacheable.)

The three calls, on one agent's :class:`~ppc_marl.core.records.LocalView` (``ns`` used
slots, time ``t`` [s], agent index ``i``, its memory row ``mem``):

* ``law_init(ns, view, t, params, i, mem)``: memory at the episode's first state;
* ``law_act(ns, view, t, params, i, mem, u, held)``: ``u`` (6,) [N, N m]; ``held``
  (3,) += the normalized errors held at a bound (distance, orientation, own envelope);
* ``law_margin(ns, view, t, params, i, mem) -> float``: the normalized margin of the
  controller's own envelope (``inf`` when it has none).
"""

from __future__ import annotations

from numba.extending import overload

__all__ = ["LAWS", "register", "law_init", "law_act", "law_margin"]

#: ``Params`` class -> controller module (providing ``init``, ``act``, ``margin``).
LAWS: dict[type, object] = {}


def register(params_class: type, module) -> None:
    """Make ``module``'s law the one compiled for parameters of ``params_class``."""
    LAWS[params_class] = module


def _module(params_type):
    cls = getattr(params_type, "instance_class", None)
    if cls not in LAWS:
        raise TypeError(f"no registered controller has parameters of type {params_type}")
    return LAWS[cls]


def law_init(ns, view, t, params, i, mem):  # pragma: no cover - resolved by the overload
    """The controller's ``init`` for ``params``' type (compiled callers only)."""
    raise NotImplementedError


def law_act(ns, view, t, params, i, mem, u, held):  # pragma: no cover
    """The controller's ``act`` for ``params``' type (compiled callers only)."""
    raise NotImplementedError


def law_margin(ns, view, t, params, i, mem):  # pragma: no cover
    """The controller's ``margin`` for ``params``' type (compiled callers only)."""
    raise NotImplementedError


@overload(law_init, inline="always")
def _init(ns, view, t, params, i, mem):
    fn = _module(params).init

    def impl(ns, view, t, params, i, mem):
        fn(ns, view, t, params, i, mem)

    return impl


@overload(law_act, inline="always")
def _act(ns, view, t, params, i, mem, u, held):
    fn = _module(params).act

    def impl(ns, view, t, params, i, mem, u, held):
        fn(ns, view, t, params, i, mem, u, held)

    return impl


@overload(law_margin, inline="always")
def _margin(ns, view, t, params, i, mem):
    fn = _module(params).margin

    def impl(ns, view, t, params, i, mem):
        return fn(ns, view, t, params, i, mem)

    return impl
