"""Policies that act from observations only: one per registered controller, and random.

The registered controllers are PPC (the reference), the gradient baseline and zero.

Each agent's action comes from that agent's observation alone plus the controller's own
design constants (envelope rates, gains, actuator limits), which the paper transmits
off-line; never from masses, inertias or disturbances. The law is the controller's own
(:mod:`ppc_marl.controllers`), applied to the local view read back from the observation
(:func:`ppc_marl.task.observation.view_from_observation`).

Every policy offers

* ``act(obs_dict) -> action_dict`` for the PettingZoo env (also ``policy(obs_dict)``),
* ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, None)``
  for batched arrays ``(R, obs_size)`` (SB3 style); row ``r`` is agent ``r % N`` (the
  batched env's agent-major order), or a joint ``(N * obs_size,)`` vector.

Actions are float32, or float64 when the observations are (``obs_dtype=np.float64``):
then PPC through the env reproduces ``simulate(..., method="zoh")`` to rounding.
``held_at_bound`` counts the normalized errors the law had to hold at a bound.
"""

from __future__ import annotations

import numpy as np

from .controllers import controller
from .controllers.base import act_rows, margin_rows
from .core.aot import choose, layout_key
from .core.records import OWN, SLOT, LocalView

__all__ = [
    "ControllerPolicy",
    "PPCPolicy",
    "GradientPolicy",
    "ZeroPolicy",
    "RandomPolicy",
    "policy_for",
]


def _out_dtype(obs: np.ndarray):
    """Actions are float32 (the action space's dtype), float64 for float64 observations."""
    return np.float64 if obs.dtype == np.float64 else np.float32


def _base_env(env):
    base = getattr(env, "unwrapped", env)
    base = getattr(base, "par_env", base)  # the Gymnasium joint view wraps a ParallelEnv
    if not hasattr(base, "layout") or not hasattr(base, "scenario"):
        raise TypeError(
            f"a policy needs a ppc_marl environment (ParallelEnv, AEC, joint view, "
            f"FormationBatchEnv or SharedPolicyVecEnv), got {type(env).__name__}"
        )
    return base


class _ObsPolicy:
    """Shared plumbing: dict <-> rows, joint vectors, SB3-style ``predict``."""

    def __init__(self, env):
        base = _base_env(env)
        self.scenario = base.scenario
        self.layout = base.layout
        self.agents = list(base.possible_agents)
        # actuator limits (inf: the action is the force itself, unscaled and unclipped)
        self.scale = np.where(base.action_scale_is_limit, base.action_scale, np.inf).astype(float)
        self._n = len(self.agents)
        self._all_idx = np.arange(self._n, dtype=np.int64)

    def _compute(self, rows: np.ndarray, idx: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def act(self, observations: dict) -> dict:
        """Actions for every agent in ``observations`` (PettingZoo dict API).

        Parameters
        ----------
        observations : dict of str to (size,) array
            Observations by agent name (any subset of the env's agents).

        Returns
        -------
        dict of str to (6,) array
            Normalized actions by agent name; float64 for float64 observations, else
            float32.
        """
        names = list(observations)
        if not names:
            return {}
        if names == self.agents:
            idx = self._all_idx
        else:
            idx = np.array([self.agents.index(a) for a in names], dtype=np.int64)
        raw = np.array([observations[a] for a in names])
        acts = self._compute(np.ascontiguousarray(raw, dtype=np.float64), idx)
        return dict(zip(names, acts.astype(_out_dtype(raw)), strict=True))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style: ``(R, size)`` rows (row r is agent ``r % N``) or one joint vector.

        Parameters
        ----------
        observation : (R, size) or (N * size,) array_like
            Rows of per-agent observations, or the joint view's one vector.
        state, episode_start, deterministic
            Ignored (SB3's signature).

        Returns
        -------
        actions : (R, 6) or (N * 6,) array
            Normalized actions in the shape of the input (float64 for float64
            observations, else float32).
        state : None
            No recurrent state.
        """
        obs = np.asarray(observation)
        size = self.layout.size
        joint = obs.ndim == 1 and obs.shape[0] == self._n * size
        rows = np.ascontiguousarray(obs.reshape(-1, size), dtype=np.float64)
        idx = np.arange(rows.shape[0], dtype=np.int64) % self._n
        acts = self._compute(rows, idx)
        out = acts.reshape(-1) if joint else acts
        return out.astype(_out_dtype(obs)), None

    def __call__(self, observations: dict) -> dict:
        return self.act(observations)


class ControllerPolicy(_ObsPolicy):
    """A registered controller's law acting from observations.

    ``name`` is the controller's (see :mod:`ppc_marl.controllers`); ``options`` go to the
    controller's parameter packer (gradient: gains). A controller with memory (PPC's
    ``rho_v(0)``) sets it from each agent's first observation of an episode
    (``time == 0``): the policy's only internal state, per row of the calls it sees (so
    one instance per env, or per batch layout).

    Parameters
    ----------
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    name : str
        A registered controller's name.
    **options
        The controller's options (its ``pack``).

    Raises
    ------
    TypeError
        If ``env`` is not a ppc_marl environment, or an option is unknown.
    ValueError
        If ``name`` is not a registered controller.
    """

    def __init__(self, env, name: str, **options):
        super().__init__(env)
        self.controller = controller(name)
        self.params = self.controller.pack(self.scenario, **options)
        self._width = self.controller.mem_width
        self._mem = np.full((0, self._width), np.nan)
        self._rows_idx = None
        k = max(self.layout.n_slots, 1)
        self._view = LocalView(np.zeros((k, SLOT.width)), np.zeros(OWN.width))
        self._held = np.zeros(3)
        self._act = None  # (layout of the rows and indices, act_rows' build)

    @property
    def held_at_bound(self) -> int:
        """Normalized errors the law held at a bound since construction (or reset)."""
        return int(self._held.sum())

    def _compute(self, rows: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if idx is not self._rows_idx and (
            self._mem.shape[0] != rows.shape[0] or not np.array_equal(self._rows_idx, idx)
        ):
            self._mem = np.full((rows.shape[0], self._width), np.nan)
            # act() passes its one all-agents index array: kept as is, later calls skip the
            # comparison; other index arrays are callers' and copied
            self._rows_idx = idx if idx is self._all_idx else idx.copy()
        out = np.empty((rows.shape[0], 6))
        lay = self.layout
        args = (rows, lay.own_size, lay.n_slots, self.params, idx, self._mem, self.scale)
        args += (self._view, out, self._held)
        key = (layout_key(rows), layout_key(idx))
        if self._act is None or self._act[0] != key:
            self._act = (key, choose(act_rows, args))  # typed once: see core.aot
        self._act[1](*args)
        return out

    @property
    def row_agents(self) -> np.ndarray | None:
        """The agent index of each row of the last call (R,) (None before any)."""
        return self._rows_idx

    @property
    def memory(self) -> np.ndarray:
        """The law's memory, one row per row of the last call, ``(R, mem_width)``.

        Writable: a shield holds a law's integral action while another policy acts.
        """
        return self._mem

    def own_margins(self, rows: np.ndarray) -> np.ndarray:
        """The normalized margin of the law's own envelope on each row.

        PPC's is the velocity level; ``inf`` for a law without an envelope. It reads the
        memory the last call on these rows left: call it right after acting on them.

        Parameters
        ----------
        rows : (R, obs_size) array
            The observations the policy last acted on.

        Returns
        -------
        (R,) float array
            1 at zero error, 0 on the bound.

        Raises
        ------
        ValueError
            When the policy has not acted on that many rows.
        """
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        if self._mem.shape[0] != rows.shape[0]:
            raise ValueError("own_margins: act on these rows first (the law's memory)")
        out = np.empty(rows.shape[0])
        lay = self.layout
        args = (rows, lay.own_size, lay.n_slots, self.params, self._rows_idx, self._mem)
        margin_rows(*args, self._view, out)
        return out

    def reset(self) -> None:
        """Forget the memory (it is also re-set at every observation with ``time == 0``)."""
        self._mem = np.full((0, self._width), np.nan)
        self._rows_idx = None
        self._held[:] = 0.0


class PPCPolicy(ControllerPolicy):
    """The paper's protocol (``eq:vel_i_des``, ``eq:u_i``) computed from observations.

    ``rho_v(0) = rho_v0_gain |e_v(0)| + rho_v0_offset`` is set from each agent's first
    observation of an episode (``time == 0``).

    Parameters
    ----------
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    """

    def __init__(self, env):
        super().__init__(env, "ppc")


class GradientPolicy(ControllerPolicy):
    """The classic gradient baseline (:mod:`ppc_marl.controllers.gradient`) from observations.

    Parameters
    ----------
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    **gains
        ``k_p``, ``k_v``, ``k_q``, ``k_w``: override the defaults
        (:data:`ppc_marl.controllers.gradient.DEFAULTS`).
    """

    def __init__(self, env, **gains):
        super().__init__(env, "gradient", **gains)


class ZeroPolicy(ControllerPolicy):
    """Zero force and torque (the team falls under gravity).

    Parameters
    ----------
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    """

    def __init__(self, env):
        super().__init__(env, "zero")


class RandomPolicy(_ObsPolicy):
    """Uniform random actions in ``[-1, 1]`` from its own seeded generator.

    Components without an actuator limit get zero.

    Parameters
    ----------
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    seed : int, optional
        Seed of the policy's generator (None: fresh entropy).
    """

    def __init__(self, env, seed: int | None = None):
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def _compute(self, rows, idx):
        a = self.rng.uniform(-1.0, 1.0, (rows.shape[0], 6))
        return np.where(np.isinf(self.scale), a * 0.0, a)


#: The registered controllers with a policy class of their own (any other registered
#: controller gets a plain :class:`ControllerPolicy`). Not the judge's default list: that is
#: :func:`ppc_marl.controllers.default_policies`.
_NAMED = {"ppc": PPCPolicy, "gradient": GradientPolicy, "zero": ZeroPolicy}


def policy_for(name: str, env, **options) -> _ObsPolicy:
    """The observation policy of registered controller ``name`` (or ``"random"``).

    Parameters
    ----------
    name : str
        A registered controller's name, or ``"random"``.
    env : ParallelEnv, AEC env, joint view, FormationBatchEnv or SharedPolicyVecEnv
        A ppc_marl environment: its scenario, observation layout and action scales
        are read once.
    **options
        The controller's options (``"random"``: ``seed``).

    Returns
    -------
    ControllerPolicy or RandomPolicy
        :class:`PPCPolicy`, :class:`GradientPolicy` or :class:`ZeroPolicy` for their
        controllers, a :class:`ControllerPolicy` for any other one.

    Raises
    ------
    ValueError
        If ``name`` is neither registered nor ``"random"``.
    TypeError
        If ``env`` is not a ppc_marl environment, or an option is unknown.

    Examples
    --------
    >>> from ppc_marl import parallel_env
    >>> from ppc_marl.policies import policy_for
    >>> env = parallel_env(scenario="default")
    >>> observations, _ = env.reset(seed=0)
    >>> actions = policy_for("ppc", env).act(observations)
    >>> len(actions) == len(env.agents), actions["agent_0"].shape
    (True, (6,))
    """
    if name == "random":
        return RandomPolicy(env, **options)
    controller(name)  # a clear error for an unknown name
    cls = _NAMED.get(name)
    return cls(env, **options) if cls is not None else ControllerPolicy(env, name, **options)
