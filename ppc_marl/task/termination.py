"""Why an episode ends: one table of reasons, with numeric codes.

=====  ================  ==============================================================
code   reason            when
=====  ================  ==============================================================
0      ``none``          the episode goes on (or ends by truncation at ``max_cycles``)
1      ``diverged``      the state became non-finite or degenerate (always ends it)
2      ``collision``     an edge reached ``d_col`` during the step
3      ``connectivity``  an edge reached ``d_con`` during the step (a lost link)
4      ``singularity``   an attitude came within ``singularity_margin`` of ``|theta| = pi/2``
5      ``envelope``      a distance or orientation envelope was left during the step
=====  ================  ==============================================================

Codes 2-5 end the episode when they are in ``terminate_on`` (default: collision,
connectivity, singularity); the first in this order is reported.
"""

from __future__ import annotations

import numpy as np

from ..core.jit import kernel
from .reward import F_COLLIDED, F_DISCONNECTED, F_LEFT

__all__ = [
    "REASONS",
    "TERMINATION_REASONS",
    "DEFAULT_TERMINATE_ON",
    "reason_code",
    "reason_name",
    "terminate_mask",
    "end_reason",
]

#: Every reason, its code its index.
REASONS = ("none", "diverged", "collision", "connectivity", "singularity", "envelope")
#: The reasons a user may choose to end episodes on (``terminate_on``).
TERMINATION_REASONS = REASONS[2:]
DEFAULT_TERMINATE_ON = ("collision", "connectivity", "singularity")
R_NONE, R_DIVERGED, R_COLLISION, R_CONNECTIVITY, R_SINGULARITY, R_ENVELOPE = range(len(REASONS))


def reason_name(code: int) -> str | None:
    """The reason of a termination code (an info's ``termination_code``); None for 0.

    Parameters
    ----------
    code : int
        A code of the module's table, 0 to 5.

    Returns
    -------
    str or None
        ``REASONS[code]``, or None for 0 (the episode goes on).

    Examples
    --------
    >>> from ppc_marl.task.termination import reason_name
    >>> reason_name(2), reason_name(0)
    ('collision', None)
    """
    return None if int(code) == 0 else REASONS[int(code)]


def reason_code(name: str) -> int:
    """The code of a reason name.

    Parameters
    ----------
    name : str
        One of ``REASONS``.

    Returns
    -------
    int
        Its index in ``REASONS`` (the table's code).

    Raises
    ------
    ValueError
        If ``name`` is not a reason (raised by ``tuple.index``).
    """
    return REASONS.index(name)


def terminate_mask(terminate_on) -> np.ndarray:
    """``(len(REASONS),)`` bool: which reasons end an episode; unknown names raise.

    Parameters
    ----------
    terminate_on : iterable of str
        Reasons among ``TERMINATION_REASONS`` that end an episode.

    Returns
    -------
    (len(REASONS),) bool array
        True at the chosen reasons' codes, and always at ``diverged``.

    Raises
    ------
    ValueError
        If a name is not in ``TERMINATION_REASONS``.
    """
    chosen = tuple(terminate_on)
    bad = sorted(set(chosen) - set(TERMINATION_REASONS))
    if bad:
        raise ValueError(f"terminate_on: unknown reason(s) {bad}; valid: {TERMINATION_REASONS}")
    mask = np.array([r in chosen for r in REASONS])
    mask[R_DIVERGED] = True
    return mask


@kernel(internal=True)
def _any(flags, col) -> bool:
    for k in range(flags.shape[0]):
        if flags[k, col] > 0:
            return True
    return False


@kernel(internal=True)
def end_reason(diverged, flags, singular, mask) -> int:
    """The code of why the episode ends after a period (0: it goes on).

    Parameters
    ----------
    diverged : bool
        The state became non-finite or degenerate.
    flags : (M, 3) float array
        Per edge, from the scorer: collided, disconnected, left an envelope (> 0: yes).
    singular : bool
        An attitude came within ``singularity_margin`` of ``|theta| = pi/2``.
    mask : (len(REASONS),) bool array
        From :func:`terminate_mask`.

    Returns
    -------
    int
        The first reason of the table, in its order, that holds and is in ``mask``.
    """
    if diverged:
        return R_DIVERGED
    if mask[R_COLLISION] and _any(flags, F_COLLIDED):
        return R_COLLISION
    if mask[R_CONNECTIVITY] and _any(flags, F_DISCONNECTED):
        return R_CONNECTIVITY
    if mask[R_SINGULARITY] and singular:
        return R_SINGULARITY
    if mask[R_ENVELOPE] and _any(flags, F_LEFT):
        return R_ENVELOPE
    return R_NONE
