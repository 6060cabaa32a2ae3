"""Arguments shared by every env: validated once, with errors that name the argument."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from ..scenario import FIELD_SECTION, Scenario, load_scenario
from ..task.reward import RewardWeights
from ..task.termination import DEFAULT_TERMINATE_ON, TERMINATION_REASONS

__all__ = [
    "EnvOptions",
    "parse_env_args",
    "positive_int",
    "validate_seed",
    "RENDER_MODES",
    "DEFAULT_N_SLOTS",
]

RENDER_MODES = ("human", "rgb_array")
#: Neighbour slots of an observation by default: the largest degree of any shipped
#: scenario (``star_n5``'s hub), so one shared policy runs on every shipped team.
DEFAULT_N_SLOTS = 4


@dataclass(frozen=True)
class EnvOptions:
    """The validated options of an env (see ``FormationParallelEnv`` for their meaning).

    Parameters
    ----------
    render_mode : {"human", "rgb_array"} or None
        How the env renders (None: it does not).
    max_cycles : int
        Control periods per episode before truncation.
    observe_position : bool
        The own absolute position is part of the observation.
    weights : RewardWeights
        The reward terms' weights.
    team_reward : bool
        Every agent gets the team mean of each term.
    terminate_on : tuple of str
        Reasons among ``TERMINATION_REASONS`` that end an episode.
    obs_dtype : numpy.dtype
        float32 or float64.
    render_size : (int, int)
        Width and height of a frame [px].
    n_slots : int
        Neighbour slots per observation.
    """

    render_mode: str | None
    max_cycles: int
    observe_position: bool
    weights: RewardWeights
    team_reward: bool
    terminate_on: tuple[str, ...]
    obs_dtype: np.dtype
    render_size: tuple[int, int]
    n_slots: int


_DEFAULTS = {
    "render_mode": None,
    "max_cycles": None,
    "observe_position": False,
    "reward_weights": None,
    "team_reward": False,
    "terminate_on": DEFAULT_TERMINATE_ON,
    "obs_dtype": np.float32,
    "render_size": (480, 480),
    "n_slots": None,
}


def _flag(name, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def positive_int(name: str, value) -> int:
    """``value`` as a Python int >= 1 (numpy integers accepted; bools refused).

    Parameters
    ----------
    name : str
        The argument's name, for the messages.
    value : int
        The value to check.

    Returns
    -------
    int
        ``int(value)``.

    Raises
    ------
    TypeError
        If ``value`` is not an integer (a bool is not).
    ValueError
        If ``value < 1``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= 1, got {value!r}")
    if int(value) < 1:
        raise ValueError(f"{name} must be >= 1, got {int(value)}")
    return int(value)


def parse_env_args(scenario, kwargs: dict) -> tuple[Scenario, EnvOptions]:
    """Split ``kwargs`` into env options and scenario overrides; validate both.

    Unknown names raise ``TypeError`` listing the valid ones; nothing is half-applied.

    Parameters
    ----------
    scenario : str, Path or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    kwargs : dict
        Env options (``render_mode``, ``max_cycles``, ``observe_position``,
        ``reward_weights``, ``team_reward``, ``terminate_on``, ``obs_dtype``,
        ``render_size``, ``n_slots``) and flat scenario fields.

    Returns
    -------
    scenario : Scenario
        The scenario with the overrides applied.
    options : EnvOptions
        The validated options (defaults filled in: ``max_cycles`` is the scenario's
        ``n_steps``, ``n_slots`` the larger of ``DEFAULT_N_SLOTS`` and its largest
        degree).

    Raises
    ------
    TypeError
        If a name is neither an option nor a scenario field, a flag is not a bool, or
        ``reward_weights`` is not a dict (or an unknown term).
    ValueError
        If an option's value is invalid (render mode, dtype, ``render_size`` outside
        [16, 4096], an unknown termination reason, ``n_slots`` below the scenario's
        largest degree, a negative weight) or the scenario is invalid.
    """
    opts = dict(_DEFAULTS)
    overrides = {}
    for key, val in kwargs.items():
        if key in opts:
            opts[key] = val
        elif key in FIELD_SECTION:
            overrides[key] = val
        else:
            raise TypeError(
                f"unknown argument {key!r}; valid: {', '.join(sorted(opts))} or a scenario "
                f"field ({', '.join(sorted(FIELD_SECTION))})"
            )
    if isinstance(scenario, Scenario):
        scn = scenario.replace(**overrides) if overrides else scenario
    else:
        scn = load_scenario(scenario, **overrides)
    mode = opts["render_mode"]
    if mode not in (None, *RENDER_MODES):
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {mode!r}")
    try:
        dtype = np.dtype(opts["obs_dtype"])
    except TypeError:
        dtype = None
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"obs_dtype must be float32 or float64, got {opts['obs_dtype']!r}")
    max_cycles = opts["max_cycles"]
    max_cycles = scn.n_steps if max_cycles is None else positive_int("max_cycles", max_cycles)
    size = opts["render_size"]
    try:
        w, h = size
    except (TypeError, ValueError):
        raise ValueError(f"render_size must be (width, height) in pixels, got {size!r}") from None
    for name, v in (("width", w), ("height", h)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 16 <= v <= 4096:
            raise ValueError(f"render_size {name} must be an integer in [16, 4096], got {v!r}")
    term = opts["terminate_on"]
    if isinstance(term, str):
        term = (term,)
    term = tuple(term)
    bad = sorted(set(term) - set(TERMINATION_REASONS))
    if bad:
        raise ValueError(f"terminate_on: unknown reason(s) {bad}; valid: {TERMINATION_REASONS}")
    degree = scn.graph.max_degree
    n_slots = opts["n_slots"]
    if n_slots is None:
        n_slots = max(DEFAULT_N_SLOTS, degree)
    else:
        n_slots = positive_int("n_slots", n_slots)
        if n_slots < degree:
            raise ValueError(
                f"n_slots must be >= the scenario's largest degree {degree} (an agent with "
                f"{degree} neighbours needs {degree} slots), got {n_slots}"
            )
    weights = opts["reward_weights"]
    if not isinstance(weights, RewardWeights):
        if weights is not None and not isinstance(weights, dict):
            raise TypeError(f"reward_weights must be a dict of term -> weight, got {weights!r}")
        weights = RewardWeights.from_dict(weights)
    return scn, EnvOptions(
        mode,
        max_cycles,
        _flag("observe_position", opts["observe_position"]),
        weights,
        _flag("team_reward", opts["team_reward"]),
        term,
        dtype,
        (int(w), int(h)),
        n_slots,
    )


def validate_seed(seed) -> int:
    """A seed as a Python int >= 0 (numpy integers accepted); anything else raises.

    Parameters
    ----------
    seed : int
        The seed to check.

    Returns
    -------
    int
        ``int(seed)``.

    Raises
    ------
    TypeError
        If ``seed`` is not an integer (a bool is not).
    ValueError
        If ``seed < 0``.
    """
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be a non-negative integer or None, got {seed!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {int(seed)}")
    return int(seed)
