"""A shield for any policy: it acts as the policy while an agent's own edges and its own
velocity are well inside their envelopes, and hands that agent over to the sampled-data
law (``ppc_sd``) near a bound.

The contract is safe-control-gym's safety filter (``certify_action(state, action)`` and
whether it changed anything), decentralized: each agent decides from its own local
observation only (its edges' normalized errors and its own velocity against the safe
law's funnel), so perturbing a non-neighbour leaves its shielded action unchanged.

Per agent ``i`` at every control period, with the normalized margins of the
observation (``1`` at zero error, ``0`` on a bound)::

    m_edge,i = min over i's edges of  min(1 + xi_p / C_col, 1 - xi_p / C_con, 1 - |xi_q|)
    m_vel,i  = 1 - max_c |v_c - v_des,c| / rho_v,c      (the safe law's own funnel)

the safe law takes over when ``m_edge < edge_margin`` or ``m_vel < velocity_margin``
and hands back once both exceed ``release`` times them (hysteresis: no chattering at the
threshold). While the policy acts, the safe law still sees every observation (its
funnel memory is set at the episode's first one), but its integral action is held
(anti-windup), so it takes over with the weight estimate it last had.

The margins: an agent handed over at ``m_edge`` has its edges' errors still moving for
the periods the safe law needs to turn its velocity around; ``edge_margin`` must cover
that travel, and ``velocity_margin`` keeps the velocity a learned policy left within
the reach of one period of the safe law. :func:`ppc_marl.sampling_bound` reports what
the margins cover; the defaults were measured (``docs/theory/sampled_data.md``).
"""

from __future__ import annotations

import numpy as np

from .controllers import controller
from .controllers import ppc_sd as _ppc_sd_module
from .policies import ControllerPolicy

__all__ = ["Shield", "ShieldedPolicy", "shield"]

#: The defaults: the normalized margins under which the safe law takes over, and the
#: factor above them at which it hands back.
EDGE_MARGIN = 0.3
VELOCITY_MARGIN = 0.3
RELEASE = 1.5


def _check_margin(name: str, value, hi: float) -> float:
    v = float(value)
    if not 0.0 < v < hi:
        raise ValueError(f"shield: {name} must be in (0, {hi:g}), got {value!r}")
    return v


class Shield:
    """An unbound shield around ``policy``: the judge binds it to each scenario's env
    (:meth:`bind`), so ``ppc_marl.evaluate(ppc_marl.shield(model), "default")`` works.

    Parameters
    ----------
    policy : any policy the judge accepts
        A controller name, an SB3 model, a path, a callable, ... (see
        :func:`ppc_marl.evaluate`).
    safe : str
        The registered controller that takes over (default ``"ppc_sd"``).
    edge_margin, velocity_margin : float
        Normalized margins (0, 1) under which it takes over.
    release : float
        Hands back once both margins exceed ``release`` times their thresholds (> 1).
    name : str, optional
        The name in reports (default ``shield(<policy's name>)``).
    """

    def __init__(
        self,
        policy,
        *,
        safe: str = "ppc_sd",
        edge_margin: float = EDGE_MARGIN,
        velocity_margin: float = VELOCITY_MARGIN,
        release: float = RELEASE,
        name: str | None = None,
    ):
        if isinstance(policy, Shield):
            raise ValueError("shield: the policy is already shielded")
        self.policy = policy
        self.safe = controller(safe).name
        self.edge_margin = _check_margin("edge_margin", edge_margin, 1.0)
        self.velocity_margin = _check_margin("velocity_margin", velocity_margin, 1.0)
        self.release = float(release)
        if not self.release >= 1.0:
            raise ValueError(f"shield: release must be >= 1, got {release!r}")
        if max(self.edge_margin, self.velocity_margin) * self.release >= 1.0:
            raise ValueError(
                "shield: release * margin must stay below 1 (it could never hand back), got "
                f"release={self.release:g}, margins {self.edge_margin:g}, "
                f"{self.velocity_margin:g}"
            )
        self.name = name

    @property
    def spec(self) -> str | None:
        """``"shield:<spec>"`` when the policy is a spec string (worker processes rebuild
        it from that), else None."""
        return f"shield:{self.policy}" if isinstance(self.policy, str) else None

    def bind(self, env, inner=None) -> ShieldedPolicy:
        """The shield on ``env``'s scenario; ``inner`` is the policy's batched
        ``act(rows) -> actions`` (default: the judge's resolution of ``policy``)."""
        if inner is None:
            from .evaluation.policy_spec import resolve_policy

            inner = resolve_policy(self.policy, env).act
        return ShieldedPolicy(env, inner, self)


class ShieldedPolicy:
    """A :class:`Shield` bound to one env: ``predict(rows)`` (SB3 style, row ``r`` is agent
    ``r % N``) and ``act(obs_dict)``.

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
        self.safe = ControllerPolicy(env, config.safe)
        self.layout = self.safe.layout
        self.agents = self.safe.agents
        self._int = (
            slice(_ppc_sd_module.M_INT, _ppc_sd_module.M_INT + 6)
            if config.safe == "ppc_sd"
            else None
        )
        self.reset()

    def reset(self) -> None:
        """Forget the state: the hand-over flags, the counters and the safe law's memory."""
        self.active = np.zeros(0, dtype=bool)
        self.steps = 0
        self.interventions = 0
        self.safe.reset()

    @property
    def activity(self) -> float:
        """Fraction of the agent-steps acted on by the safe law (nan before any)."""
        return self.interventions / self.steps if self.steps else float("nan")

    def edge_margins(self, rows: np.ndarray) -> np.ndarray:
        """Each row's smallest normalized margin over its own edges (R,) (``inf``: none)."""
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
        """Shielded actions for ``(R, size)`` rows (SB3 style): ``(actions, None)``."""
        rows = np.ascontiguousarray(np.asarray(observation, dtype=np.float64))
        if rows.ndim != 2 or rows.shape[1] != self.layout.size:
            raise ValueError(
                f"shield: observation rows must be (R, {self.layout.size}), got {rows.shape}"
            )
        r = rows.shape[0]
        wanted = np.asarray(self.inner(rows), dtype=np.float64).reshape(r, 6)
        saved = None
        if self._int is not None and self.safe.memory.shape[0] == r:
            saved = self.safe.memory[:, self._int].copy()
        safe, _ = self.safe.predict(rows)
        edge = self.edge_margins(rows)
        vel = self.safe.own_margins(rows)
        c = self.config
        danger = (edge < c.edge_margin) | (vel < c.velocity_margin)
        first = rows[:, self.layout.own["time"].start] == 0.0
        if self.active.shape[0] != r:
            self.active = np.zeros(r, dtype=bool)
        keep = self.active & ~first
        keep &= (edge < c.release * c.edge_margin) | (vel < c.release * c.velocity_margin)
        self.active = danger | keep
        if saved is not None:  # anti-windup: the integral advances only where it acts
            idle = ~self.active & ~first
            self.safe.memory[idle, self._int] = saved[idle]
        self.steps += r
        self.interventions += int(self.active.sum())
        out = np.where(self.active[:, None], safe, wanted)
        return out.astype(np.float32 if observation.dtype != np.float64 else np.float64), None

    def act(self, observations: dict) -> dict:
        """Shielded actions for the ParallelEnv's observation dict."""
        names = list(observations)
        rows = np.array([observations[a] for a in names])
        if names != self.agents[: len(names)] or len(names) != len(self.agents):
            raise ValueError("shield: act() needs every agent's observation, in agent order")
        acts, _ = self.predict(rows)
        return dict(zip(names, acts, strict=True))

    def __call__(self, observations: dict) -> dict:
        return self.act(observations)


def shield(policy, **options) -> Shield:
    """``policy`` behind a shield (see :class:`Shield` for the options)."""
    return Shield(policy, **options)
