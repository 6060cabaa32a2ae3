"""A shield for any policy, run per agent from its local observation.

It keeps every agent's velocity inside the sampled-data law's funnel by clipping the
policy's force to what one held period certifiably allows, and hands an agent over to
that law (``ppc_sd``) when one of its edges nears its envelope's bound.

The contract is safe-control-gym's safety filter (``certify_action(state, action)`` and
whether it changed anything), decentralized: each agent decides from its own local
observation only (its edges' normalized errors, its own velocity against the safe law's
funnel), so perturbing a non-neighbour leaves its shielded action unchanged.

Per agent ``i`` at every control period:

1. **Velocity certificate.** With ``e_v = v - v_des`` against ``ppc_sd``'s reference and
   funnel ``rho_v``, each component of the policy's force is clipped to the interval of
   held inputs under which ``|e_v| < rho_v`` over the whole next period for every mass (or
   inertia) in the stated range and every drift within
   :func:`ppc_marl.controllers.sampled_bound.drift_bounds`
   (:func:`~ppc_marl.controllers.sampled_bound.certified_interval`). Every agent's velocity
   then stays near the safe law's reference, whatever the policy asks: the condition under
   which the safe law can take over (a fast team with one braking agent would tear a link).
2. **Hand-over.** The safe law acts where no force is certified (the velocity error is
   already outside the certified funnel), where the agent's pitch is within
   ``attitude_margin`` of the Euler singularity (the env ends an episode there, and a
   policy can turn the whole team into it without any relative error growing), and where
   ``m_edge < edge_margin``, with
   ``m_edge,i`` the smallest normalized margin of i's edges (``1`` at zero error, ``0`` on
   a bound: ``min(1 + xi_p / C_col, 1 - xi_p / C_con, 1 - |xi_q|)``); it hands back once
   ``m_edge >= release * edge_margin`` (hysteresis: no chattering at the threshold).

While the policy acts, the safe law still sees every observation (its funnel memory is set
at the episode's first one) but its integral action is held (anti-windup). ``active``
marks the agents whose action the shield changed (clipped or handed over).
"""

from __future__ import annotations

import numpy as np

from .controllers import CONTROLLERS
from .controllers import ppc_sd as _ppc_sd_module
from .controllers.sampled_bound import certify_rows, plant_bounds
from .core.records import OWN, SLOT, LocalView
from .policies import ControllerPolicy, policy_for

__all__ = ["Shield", "ShieldedPolicy", "shield"]

#: The defaults: the normalized edge margin under which the safe law takes over, and the
#: factor above it at which it hands back.
EDGE_MARGIN = 0.45
RELEASE = 1.5
#: The pitch margin [rad] to the Euler singularity (|theta| = pi/2, where the env ends an
#: episode) under which the safe law takes over: it turns no team rotation it is not asked
#: to by the relative errors.
ATTITUDE_MARGIN = 0.5
#: The certified velocity funnel's share of the safe law's own ``rho_v``.
VELOCITY_FUNNEL = 0.5


def _check_margin(name: str, value, hi: float) -> float:
    v = float(value)
    if not 0.0 < v < hi:
        raise ValueError(f"shield: {name} must be in (0, {hi:g}), got {value!r}")
    return v


class Shield:
    """An unbound shield around ``policy``.

    The judge binds it to each scenario's env (:meth:`bind`), so
    ``ppc_marl.evaluate(ppc_marl.shield(model), "default")`` works.

    Parameters
    ----------
    policy : any policy the judge accepts
        A controller name, an SB3 model, a path, a callable, ... (see
        :func:`ppc_marl.evaluate`).
    edge_margin : float
        Normalized edge margin in (0, 1) under which the safe law takes over.
    release : float
        Hands back once the margin is ``release`` times ``edge_margin`` (>= 1).
    disturbance_scale : float
        The disturbance bound the velocity certificate assumes, as a multiple of the
        scenario's stated one (the judge's guarantee map scales the disturbances).
    velocity_funnel : float
        The certified funnel's share (0, 1] of the safe law's own ``rho_v``.
    attitude_margin : float
        Pitch margin [rad] to the Euler singularity ``|theta| = pi/2`` under which the safe
        law takes over (back above ``release`` times it); in (0, pi/2).
    name : str, optional
        The name in reports (default ``shield(<policy's name>)``).

    Raises
    ------
    ValueError
        If ``policy`` is already a :class:`Shield`, an option is out of its range, or
        ``release * edge_margin >= 1`` (it could never hand back).
    """

    def __init__(
        self,
        policy,
        *,
        edge_margin: float = EDGE_MARGIN,
        release: float = RELEASE,
        disturbance_scale: float = 1.0,
        velocity_funnel: float = VELOCITY_FUNNEL,
        attitude_margin: float = ATTITUDE_MARGIN,
        name: str | None = None,
    ):
        if isinstance(policy, Shield):
            raise ValueError("shield: the policy is already shielded")
        self.policy = policy
        self.edge_margin = _check_margin("edge_margin", edge_margin, 1.0)
        self.release = float(release)
        if not self.release >= 1.0:
            raise ValueError(f"shield: release must be >= 1, got {release!r}")
        if self.edge_margin * self.release >= 1.0:
            raise ValueError(
                "shield: release * edge_margin must stay below 1 (it could never hand back), "
                f"got release={self.release:g}, edge_margin={self.edge_margin:g}"
            )
        self.disturbance_scale = float(disturbance_scale)
        if not self.disturbance_scale >= 0.0:
            raise ValueError(f"shield: disturbance_scale must be >= 0, got {disturbance_scale!r}")
        self.velocity_funnel = _check_margin("velocity_funnel", velocity_funnel, 1.0 + 1e-12)
        self.attitude_margin = _check_margin("attitude_margin", attitude_margin, 0.5 * np.pi)
        self.name = name

    @property
    def spec(self) -> str | None:
        """``"shield:<spec>"`` when the policy is a spec string, else None.

        Worker processes rebuild the shield from it.
        """
        return f"shield:{self.policy}" if isinstance(self.policy, str) else None

    def bind(self, env, inner=None) -> ShieldedPolicy:
        """The shield on ``env``'s scenario.

        Parameters
        ----------
        env : ppc_marl environment
            Any env of the scenario (layout, design constants, actuator limits).
        inner : callable, optional
            The policy's batched ``act(rows) -> actions``. Default: the policy itself when
            it is a registered controller's or ``"random"``'s name, has SB3-style
            ``predict``, or is a callable marked ``batched``; the judge
            (:func:`ppc_marl.evaluate`) resolves every other form (paths, specs, dict
            policies) and passes it here.

        Returns
        -------
        ShieldedPolicy

        Raises
        ------
        TypeError
            A policy of another form without ``inner``.
        """
        if inner is None:
            inner = _batched_act(self.policy, env)
        return ShieldedPolicy(env, inner, self)


def _batched_act(policy, env):
    """The batched ``act(rows)`` of the policy forms :meth:`Shield.bind` takes itself."""
    if isinstance(policy, str) and policy in (*CONTROLLERS, "random"):
        policy = policy_for(policy, env)
    if hasattr(policy, "predict"):
        return lambda rows: policy.predict(rows, deterministic=True)[0]
    if callable(policy) and getattr(policy, "batched", False):
        return policy
    raise TypeError(
        f"Shield.bind: a {type(policy).__name__} policy needs its batched act(rows) as "
        "inner=...; ppc_marl.evaluate(ppc_marl.shield(policy), ...) resolves any form"
    )


class ShieldedPolicy:
    """A :class:`Shield` bound to one env.

    It offers ``predict(rows)`` (SB3 style, row ``r`` is agent ``r % N``) and
    ``act(obs_dict)``.

    Parameters
    ----------
    env : ppc_marl environment
        Any env of the scenario (layout, design constants, actuator limits); the safe law
        (``ppc_sd``) is built on it.
    inner : callable
        The policy's batched ``act(rows) -> actions``, (R, size) rows to (R, 6) actions
        (normalized, as the env's action space).
    config : Shield
        The shield's options.

    Attributes
    ----------
    active : (R,) bool array
        Which rows of the last call the safe law acted on.
    steps, interventions : int
        Rows acted on, and rows the safe law acted on, since construction or reset.
    """

    def __init__(self, env, inner, config: Shield):
        self.config = config
        self.inner = inner
        self.safe = ControllerPolicy(env, "ppc_sd")
        self.layout = self.safe.layout
        self.agents = self.safe.agents
        self.bounds = plant_bounds(
            self.safe.scenario, config.disturbance_scale, config.velocity_funnel
        )
        self._scale = self.safe.scale
        self._view = LocalView(
            np.zeros((max(self.layout.n_slots, 1), SLOT.width)), np.zeros(OWN.width)
        )
        self._int = slice(_ppc_sd_module.M_INT, _ppc_sd_module.M_INT + 6)
        self.reset()

    def reset(self) -> None:
        """Forget the state: the hand-over flags, the counters and the safe law's memory."""
        self.active = np.zeros(0, dtype=bool)
        self.handed_over = np.zeros(0, dtype=bool)
        self.steps = 0
        self.interventions = 0
        self.safe.reset()

    @property
    def activity(self) -> float:
        """Fraction of the agent-steps whose action the shield changed (nan before any)."""
        return self.interventions / self.steps if self.steps else float("nan")

    def edge_margins(self, rows: np.ndarray) -> np.ndarray:
        """Each row's smallest normalized margin over its own edges.

        Parameters
        ----------
        rows : (R, size) float array
            Observation rows (the env's layout).

        Returns
        -------
        (R,) float array
            ``min(1 + xi_p / C_col, 1 - xi_p / C_con, 1 - |xi_q|)`` over the row's edges
            (``inf``: none; ``-inf`` where an error is NaN).
        """
        f = self.layout.split(rows)
        mask = f["mask"][..., 0] > 0.5
        xi_p = f["xi_p"][..., 0]
        c_col = np.where(mask, f["c_col"][..., 0], 1.0)  # padding slots hold zeros
        c_con = np.where(mask, f["c_con"][..., 0], 1.0)
        mp = np.minimum(1.0 + xi_p / c_col, 1.0 - xi_p / c_con)
        mq = 1.0 - np.abs(f["xi_q"]).max(axis=-1)
        m = np.where(mask, np.minimum(mp, mq), np.inf)
        m = np.where(np.isnan(m), -np.inf, m)
        return m.min(axis=-1) if m.shape[-1] else np.full(rows.shape[0], np.inf)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Shielded actions for ``(R, size)`` rows (SB3 style): ``(actions, None)``.

        Parameters
        ----------
        observation : (R, size) array
            Observation rows; row ``r`` is agent ``r % N``.
        state, episode_start : optional
            Ignored (SB3's signature).
        deterministic : bool
            Ignored (SB3's signature): the shield and the safe law are deterministic.

        Returns
        -------
        (actions, None)
            ``actions`` (R, 6), normalized as the env's action space: the safe law's on
            the rows handed over, the policy's clipped to the velocity certificate where
            it was clipped, the policy's elsewhere; float64 for float64 rows, float32
            otherwise.

        Raises
        ------
        ValueError
            If the rows are not ``(R, size)`` for the env's layout.
        """
        obs = np.asarray(observation)
        rows = np.ascontiguousarray(obs, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.layout.size:
            raise ValueError(
                f"shield: observation rows must be (R, {self.layout.size}), got {rows.shape}"
            )
        r = rows.shape[0]
        wanted = np.asarray(self.inner(rows), dtype=np.float64).reshape(r, 6)
        mem = self.safe.memory
        saved = mem[:, self._int].copy() if mem.shape[0] == r else None
        safe, _ = self.safe.predict(rows)
        c = self.config
        edge = self.edge_margins(rows)
        first = rows[:, self.layout.own["time"].start] == 0.0
        if self.handed_over.shape[0] != r:
            self.handed_over = np.zeros(r, dtype=bool)
        # the pitch's distance to the Euler singularity, where the env ends the episode: a
        # policy may turn the whole team there without any relative error growing
        pitch = 0.5 * np.pi - np.abs(rows[:, self.layout.own["euler"].start + 1])
        keep = self.handed_over & ~first
        keep &= (edge < c.release * c.edge_margin) | (pitch < c.release * c.attitude_margin)
        self.handed_over = (edge < c.edge_margin) | (pitch < c.attitude_margin) | keep
        if saved is not None:  # anti-windup: the integral advances only where it acts
            idle = ~self.handed_over & ~first
            self.safe.memory[idle, self._int] = saved[idle]
        # the policy's force, clipped to the velocity certificate
        finite = np.isfinite(self._scale)
        u = np.where(
            finite, np.clip(wanted, -1.0, 1.0) * np.where(finite, self._scale, 1.0), wanted
        )
        clipped = np.zeros(r, dtype=bool)
        certify_rows(
            rows, self.layout.own_size, self.layout.n_slots, self.safe.params,
            self.safe.row_agents, self.safe.memory, self.bounds, self._view, u, clipped,
        )  # fmt: skip
        certified = np.where(finite, u / np.where(finite, self._scale, 1.0), u)
        self.active = self.handed_over | clipped
        self.steps += r
        self.interventions += int(self.active.sum())
        out = np.where(
            self.handed_over[:, None], safe, np.where(clipped[:, None], certified, wanted)
        )
        return out.astype(np.float64 if obs.dtype == np.float64 else np.float32), None

    def act(self, observations: dict) -> dict:
        """Shielded actions for the ParallelEnv's observation dict.

        Parameters
        ----------
        observations : dict
            Every agent's observation (size,), keyed by agent name, in agent order.

        Returns
        -------
        dict
            Each agent's shielded action (6,), normalized as the env's action space.

        Raises
        ------
        ValueError
            If an agent's observation is missing or the agents are out of order.
        """
        names = list(observations)
        rows = np.array([observations[a] for a in names])
        if names != self.agents[: len(names)] or len(names) != len(self.agents):
            raise ValueError("shield: act() needs every agent's observation, in agent order")
        acts, _ = self.predict(rows)
        return dict(zip(names, acts, strict=True))

    def __call__(self, observations: dict) -> dict:
        """The same as :meth:`act`."""
        return self.act(observations)


def shield(policy, **options) -> Shield:
    """``policy`` behind a shield (see :class:`Shield` for the options).

    Parameters
    ----------
    policy : any policy the judge accepts
        A controller name, an SB3 model, a path, a callable, ... (see
        :func:`ppc_marl.evaluate`).
    **options
        :class:`Shield`'s keyword options (``edge_margin``, ``release``,
        ``disturbance_scale``, ``velocity_funnel``, ``attitude_margin``, ``name``).

    Returns
    -------
    Shield
        The unbound shield (the judge binds it to each scenario's env).
    """
    return Shield(policy, **options)
