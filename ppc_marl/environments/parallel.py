"""The PettingZoo ParallelEnv of the formation task and its AEC form.

Both are a one-copy view of the compiled step and episode start
(:mod:`ppc_marl.environments.step`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from ..core import aot
from ..core.dynamics import unpack_state
from ..core.records import INIT, ME_WIN_MP, ME_WIN_MQ, Count
from ..core.rng import seeded_states
from ..core.sampling import sample_formation
from ..scenario import InitialState, Scenario
from ..task.actions import ActionBox
from ..task.observation import ObservationLayout
from ..task.reward import TERM_NAMES
from .engine import StepEngine
from .options import parse_env_args, validate_seed
from .step import A_COST, A_REWARD, A_SATURATED, C_DONE, C_REASON, C_TRUNCATED

__all__ = ["FormationParallelEnv", "parallel_env", "env", "raw_env", "to_aec"]


class FormationParallelEnv(ParallelEnv):
    """Formation of N disturbed rigid bodies: a PettingZoo ``ParallelEnv`` (``formation_v2``).

    Each agent is a 6-DOF rigid body (unknown mass and inertia, gravity, disturbances)
    that must hold desired distances and relative orientations to its initial
    neighbours in a tree, inside PPC's envelopes, without collisions or lost links.
    The physics is the scenario's: K RK4 substeps per control period with the action
    held (zero-order hold).

    **Agents**: ``agent_0 ... agent_{N-1}``; all finish together.

    **Observation** (``Box(-inf, inf, (size,), float32)``, named slices in
    ``env.layout``, see :mod:`ppc_marl.task.observation`): own velocity, body rates, ZYX
    Euler angles, the first two columns of R, time; then ``n_slots`` neighbour slots, one
    per initial neighbour, the rest padded with ``mask = 0``: ``p_i - p_j``, the edge's
    orientation error seen from i, ``d_des``, ``e_p``, ``xi_p``, ``xi_q``, the current
    envelopes, ``C_col``, ``C_con``.
    Nothing from non-neighbours; the absolute position only with ``observe_position``.
    The size is the same on every team whose largest degree is at most ``n_slots`` (4
    by default: every shipped scenario), so one shared policy runs on any of them.

    **Action** (``Box(-1, 1, (6,), float32)``): force and body torque as fractions of
    the scenario's ``force_max`` / ``torque_max``; clipped, ``infos[a]["saturated"]``
    flags it. Components whose limit is infinite are unscaled and unbounded [N, N m].

    **Reward** (per agent, terms in ``infos[a]["reward_<term>"]``, summing to it; see
    :mod:`ppc_marl.task.reward`):

    ===============  =================================================================
    term             value (averaged over the agent's edges E_i)
    ===============  =================================================================
    distance         ``-w |e_p| / rho_p_inf``
    orientation      ``-w mean_n |e_q,n| / rho_q_inf``
    effort           ``-w mean(a^2)``
    envelope         ``-w`` x edges of i whose envelope was left during the step
    constraint       ``-w`` x edges of i that collided or lost connectivity
    band             ``+w`` x fraction of E_i inside the steady-state band
    ===============  =================================================================

    Weights: ``reward_weights`` (defaults in :class:`ppc_marl.task.reward.RewardWeights`).
    ``team_reward=True``: every agent gets the team mean of each term.

    **Cost** (``infos[a]["cost"]``, Safety-Gymnasium sense): the number of the agent's
    edges whose envelope was left during the step (checked at every physics step), plus
    those that collided or lost connectivity.

    **Termination**: all agents, at the first collision or connectivity loss on any edge
    or an attitude within ``singularity_margin`` of ``|theta| = pi/2``
    (``terminate_on``; ``"envelope"`` can be added); ``infos[a]["termination_code"]``
    (0 while the episode goes on; names in ``ppc_marl.REASONS``).
    A non-finite or degenerate state always terminates (``"diverged"``) as a failure:
    every edge of every agent counts as left, collided and disconnected (cost >= 1,
    reward no better than a collision's), and the observation returned is zeros.
    **Truncation**: after ``max_cycles`` steps (default ``duration / control_period``).

    **Altitude is not held**: the task is distances and relative orientations only, and
    PPC (model-free, no integral action) holds gravity with a steady velocity error
    inside ``rho_v``, so under PPC the whole team sinks at a steady rate:
    ``simulate("default", controller="ppc", seed=3, method="zoh")`` sinks at 0.31 m/s
    (centroid z about -3.2 m after 10 s, every envelope held; ``chain_n8`` the same).
    See ``docs/figures/team_drift.png`` (:func:`ppc_marl.viz.plotting.plot_team_drift`).

    **Arguments** (keyword; unknown names raise ``TypeError``):

    ====================  ==========================================================
    ``scenario``          name, path or :class:`Scenario` (default ``"default"``)
    ``render_mode``       ``None``, ``"human"`` or ``"rgb_array"`` (``"human"``
                          without a display warns and draws nothing)
    ``max_cycles``        steps before truncation (an integer >= 1)
    ``observe_position``  add the own absolute position to the observation
    ``reward_weights``    dict of term weights
    ``team_reward``       share the team mean
    ``terminate_on``      subset of ``("collision", "connectivity", "singularity",
                          "envelope")``
    ``obs_dtype``         ``np.float32`` (default) or ``np.float64``
    ``render_size``       ``(width, height)`` of ``rgb_array`` frames [px], 16-4096
    ``n_slots``           neighbour slots of the observation (an integer >= the
                          largest degree; default ``max(4, largest degree)``)
    any scenario field    an override, e.g. ``n_agents=6`` (validated)
    ====================  ==========================================================

    **Seeding**: ``reset(seed=s)`` (an integer >= 0) fixes the whole episode (initial
    formation, masses, inertias, disturbance parameters and gust noise); ``reset()``
    continues the stream. ``reset(options={"initial_state": {"p": ..., "q": ...,
    "v": ..., "omega": ...}})`` overrides (validated) parts of the drawn state.

    **Infos** (every agent, the same keys and shapes at reset and at every step, numbers
    and fixed-shape arrays only, so that any trainer can stack them; S = ``layout.n_slots``):
    ``reward_<term>`` for each reward term, ``cost``, ``xi_p`` (S,), ``xi_q`` (S, 3),
    ``margin_p`` and ``margin_q`` (S,) (the step's smallest normalized margins of the
    slot's edge), ``slot_mask`` (S,) bool (a padding slot reads as an edge at zero error:
    ``xi`` 0, margins 1), ``saturated``,
    ``envelope_violated``, ``termination_code`` (int) and ``t`` [s].

    **Version history**: ``formation_v0``: first release. ``formation_v1``: the infos
    above (flat reward terms, a numeric termination code, per-slot arrays padded to the
    observation's slots, the same keys at reset); observations, rewards and episodes
    are unchanged. ``formation_v2``: the observation has ``n_slots`` = 4 neighbour slots
    by default on every team (``v1``: the scenario's largest degree), so its size no
    longer depends on the team; rewards and episodes are unchanged.

    Parameters
    ----------
    scenario : str, Path or Scenario
        A scenario name, a ``.toml`` path or a scenario (default ``"default"``).
    **kwargs
        The options of the **Arguments** table above and flat scenario overrides.

    Raises
    ------
    TypeError
        If an argument is neither an option nor a scenario field, or has the wrong type.
    ValueError
        If an option's value or the scenario is invalid.
    """

    metadata = {
        "name": "formation_v2",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 25,
        "is_parallelizable": True,
    }

    def __init__(self, scenario: str | Scenario = "default", **kwargs):
        scn, opts = parse_env_args(scenario, kwargs)
        self._init_args = (scenario, dict(kwargs))
        self.scenario = scn
        self.options = opts
        self.render_mode = opts.render_mode
        self.max_cycles = opts.max_cycles
        self.obs_dtype = opts.obs_dtype
        self.render_size = opts.render_size
        self.layout = ObservationLayout(opts.n_slots, opts.observe_position)
        self.engine = StepEngine(
            scn,
            1,
            weights=opts.weights,
            team_reward=opts.team_reward,
            terminate_on=opts.terminate_on,
            max_cycles=opts.max_cycles,
            n_slots=self.layout.n_slots,
            observe_position=opts.observe_position,
            obs_dtype=opts.obs_dtype,
            autoreset=False,
        )
        self.possible_agents = [f"agent_{i}" for i in range(scn.n_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        box = ActionBox(*self.engine.box)
        self.action_scale = box.scale.copy()
        self.action_scale_is_limit = box.limit > 0
        self._low = box.low.astype(np.float32)
        self._high = box.high.astype(np.float32)
        obs_space = spaces.Box(-np.inf, np.inf, (self.layout.size,), dtype=self.obs_dtype)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {
            a: spaces.Box(self._low, self._high, dtype=np.float32) for a in self.possible_agents
        }
        self.state_space = spaces.Box(-np.inf, np.inf, (scn.n_agents * 12 + 1,), np.float32)
        self._renderer = None
        self._last_margins = np.ones(scn.n_edges)
        #: Edges drawn highlighted by ``render`` (``ppc-marl render`` marks violations so).
        self.highlight_edges: tuple[int, ...] = ()
        self.cycles = 0
        self.episode_min_margin = np.ones(scn.n_edges)
        self._frozen = np.zeros(1, dtype=bool)
        self._actions = np.zeros((1, scn.n_agents, 6))
        self._started = False
        topo = self.engine.setup.topo
        ptr, edge_of = topo.ptr, topo.inc[:, 1]
        # agent i's slots are incidences ptr[i]:ptr[i + 1]; gathers for all agents at once
        self._slot_edges = edge_of.copy()
        agent_of_row = np.repeat(np.arange(scn.n_agents), np.diff(ptr))
        slot_of_row = np.arange(len(edge_of)) - ptr[agent_of_row]
        size = self.layout.size
        xi_p0 = self.layout.slot(0, "xi_p").start
        xi_q0 = self.layout.slot(0, "xi_q").start
        from ..task.observation import SLOT_SIZE

        base = agent_of_row * size + slot_of_row * SLOT_SIZE
        self._xi_p_flat = base + xi_p0
        self._xi_q_flat = (base + xi_q0)[:, None] + np.arange(3)
        # the infos' per-slot arrays have the observation's n_slots (padding: see _infos)
        slots = np.arange(self.layout.n_slots)
        self._slot_mask = slots[None, :] < np.diff(ptr)[:, None]  # (N, n_slots)
        self._slot_rows = np.where(self._slot_mask, ptr[:-1, None] + slots[None, :], 0)
        if self.render_mode == "human":
            self._make_renderer()

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent):
        """PettingZoo ParallelEnv.observation_space: the observation space of ``agent``.

        Parameters
        ----------
        agent : str
            An agent name, ``"agent_0"`` ... ``"agent_{N-1}"`` (another raises KeyError).

        Returns
        -------
        gymnasium.spaces.Box
            ``Box(-inf, inf, (layout.size,), obs_dtype)``, one object shared by every agent;
            ``env.layout`` names its slices.
        """
        return self.observation_spaces[agent]

    def action_space(self, agent):
        """PettingZoo ParallelEnv.action_space: the action space of ``agent``.

        Parameters
        ----------
        agent : str
            An agent name, ``"agent_0"`` ... ``"agent_{N-1}"`` (another raises KeyError).

        Returns
        -------
        gymnasium.spaces.Box
            ``Box(low, high, (6,), float32)``: force then body torque as fractions of the
            scenario's ``force_max`` / ``torque_max``, bounds ``[-1, 1]``; a component whose
            limit is infinite is unbounded (the force or torque itself [N, N m]).
        """
        return self.action_spaces[agent]

    @property
    def num_agents(self) -> int:
        """PettingZoo: the number of live agents (N during an episode, else 0)."""
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        """PettingZoo: the number of possible agents N."""
        return len(self.possible_agents)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        """PettingZoo ParallelEnv.reset: start an episode with every agent live.

        Parameters
        ----------
        seed : int, optional
            An integer >= 0: restarts the env's stream, which fixes the whole episode
            (initial formation, masses, inertias, disturbance parameters and gust noise).
            ``None`` continues the stream.
        options : dict, optional
            Only ``"initial_state"`` is used (other keys warn): a dict with any of ``p``
            [m], ``q`` (ZYX Euler) [rad], ``v`` [m/s], ``omega`` [rad/s], each (N, 3), that
            replace those parts of the drawn state (validated).

        Returns
        -------
        observations : dict of str to ndarray
            Each agent's first observation, shape ``(layout.size,)``, dtype ``obs_dtype``.
        infos : dict of str to dict
            Each agent's info, with the keys of :meth:`step` (zero reward terms and cost,
            the initial errors and margins, ``termination_code`` 0).

        Raises
        ------
        TypeError, ValueError
            For an invalid seed or option (nothing changes then, the stream included), or
            when no valid initial formation could be sampled.
        """
        # transactional: nothing changes (the stream included) if anything is rejected
        eng = self.engine
        stream = (
            seeded_states([validate_seed(seed)])[0]
            if seed is not None
            else eng.state.stream[0].copy()
        )
        initial = self._initial_from_options(options, stream)
        eng.state.stream[0] = stream
        obs = np.zeros((1, self.scenario.n_agents, self.layout.size), self.obs_dtype)
        if initial is not None:
            eng.state.init[0] = initial
        failed = eng.start([0], obs, given=initial is not None)
        if failed[0]:
            raise ValueError(
                f"scenario {self.scenario.name!r}: could not sample a valid initial formation"
            )
        self._started = True
        self.cycles = 0
        self.agents = list(self.possible_agents)
        self.episode_min_margin = np.ones(self.scenario.n_edges)
        self._last_margins = np.ones(self.scenario.n_edges)
        self._obs_arr = obs[0]
        n = self.scenario.n_agents
        win = eng.monitor.edge[0]  # the start's bookkeeping: the margins at t = 0
        infos = self._infos(
            obs[0],
            win[:, ME_WIN_MP],
            win[:, ME_WIN_MQ],
            np.zeros((n, len(TERM_NAMES))),
            np.zeros(n),
            np.zeros(n, bool),
            np.zeros(self.scenario.n_edges, bool),
            0,
            0.0,
        )
        return {a: obs[0, self._index[a]] for a in self.agents}, infos

    def _initial_from_options(self, options, stream) -> np.ndarray | None:
        """The (N, 12) initial state an ``initial_state`` option asks for, validated.

        The stream (a copy) is advanced past the scenario's own draw, which the option edits.
        """
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - {"initial_state"})
        if unknown:
            warnings.warn(
                f"reset options {unknown} are not used; valid: ['initial_state']", stacklevel=3
            )
        given = options.get("initial_state")
        if given is None:
            return None
        if not isinstance(given, Mapping):
            raise TypeError(f"initial_state must be a dict with keys p, q, v, omega, got {given!r}")
        bad = sorted(set(given) - {"p", "q", "v", "omega"})
        if bad:
            raise ValueError(f"initial_state: unknown field(s) {bad}; valid: p, q, v, omega")
        scn, eng = self.scenario, self.engine
        n = scn.n_agents
        f = np.zeros((n, INIT.width))
        if scn.is_sampled:
            if not aot.call(sample_formation, stream, eng.spec, eng.setup.topo, f):
                raise ValueError(f"scenario {scn.name!r}: could not sample a valid formation")
        else:
            f[:] = eng.spec.init
        for key, val in given.items():
            try:
                arr = np.asarray(val, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"initial_state[{key!r}] must be numeric, got {val!r}") from None
            if arr.shape != (n, 3):
                raise ValueError(
                    f"initial_state[{key!r}] must have shape ({n}, 3), got {arr.shape}"
                )
            f[:, INIT.slice(key)] = arr
        scn.check_initial_state(InitialState(*(f[:, INIT.slice(k)] for k in INIT.names)))
        return f

    def validate_actions(self, actions) -> np.ndarray:
        """The live agents' actions stacked (N, 6) float64; raise ValueError naming the agent.

        Parameters
        ----------
        actions : dict of str to (6,) array_like
            One action per live agent, no more.

        Returns
        -------
        ndarray of float64, shape (N, 6)
            The actions in the order of ``agents``.

        Raises
        ------
        ValueError
            If ``actions`` is not a mapping, misses a live agent, names an unknown or
            finished one, or an action is not 6 finite numbers (naming the agent).
        """
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict agent -> (6,) array, got {type(actions)}")
        agents = self.agents
        if len(actions) != len(agents) or not all(a in actions for a in agents):
            missing = [a for a in agents if a not in actions]
            if missing:
                raise ValueError(f"actions missing for live agent(s) {missing}")
            extra = sorted(map(str, set(actions) - set(agents)))
            raise ValueError(f"actions given for unknown or finished agent(s) {extra}")
        try:
            stacked = np.array([actions[a] for a in agents])
        except (ValueError, TypeError):
            stacked = None
        if (
            stacked is None
            or stacked.shape != (len(agents), 6)
            or stacked.dtype.kind not in "fiu"
            or not np.isfinite(stacked).all()
        ):
            for a in agents:  # find the culprit for the message
                self.validate_action(a, actions[a])
        return stacked.astype(np.float64)

    def validate_action(self, agent, action) -> None:
        """Raise ValueError (naming ``agent``) unless ``action`` is 6 finite numbers.

        Parameters
        ----------
        agent : str
            The agent's name, for the message.
        action : array_like
            Its action.

        Raises
        ------
        ValueError
            If the dtype is not numeric, the shape is not (6,) or a value is non-finite.
        """
        arr = np.asarray(action)
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{agent}: action dtype must be numeric, got {arr.dtype}")
        if arr.shape != (6,):
            raise ValueError(f"{agent}: action must have shape (6,), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{agent}: action has a non-finite value {arr.tolist()}")

    def step(self, actions):
        """PettingZoo ParallelEnv.step: advance every agent by one control period.

        The actions are clipped to the action box and held for the scenario's K RK4
        substeps (zero-order hold). When the episode ends (all agents together),
        ``env.agents`` becomes empty. With ``render_mode="human"`` the step is drawn.

        Parameters
        ----------
        actions : dict of str to array_like
            One finite action, shape (6,), for every live agent (exactly the names in
            ``env.agents``): force then body torque as fractions of ``force_max`` /
            ``torque_max``.

        Returns
        -------
        observations : dict of str to ndarray
            Each agent's new observation, shape ``(layout.size,)`` (zeros once the state
            diverged).
        rewards : dict of str to float
            Each agent's reward, the sum of its ``reward_terms``.
        terminations : dict of str to bool
            The same for every agent: whether the episode terminated (a collision,
            connectivity loss, singularity, divergence or, if asked, an envelope exit).
        truncations : dict of str to bool
            The same for every agent: whether ``max_cycles`` steps were reached.
        infos : dict of str to dict
            Per agent: ``reward_<term>`` (float, one per reward term), ``cost`` (float),
            ``xi_p`` (S,) and ``xi_q`` (S, 3), the normalized errors of the agent's
            neighbour slots (S = ``layout.n_slots``; a padding slot has ``xi`` 0 and
            margins 1, as an edge at zero error), ``margin_p`` and
            ``margin_q`` (S,), their smallest normalized margins over the step's physics
            steps (1 at zero error, <= 0 outside the envelope), ``slot_mask`` (S,) bool,
            ``saturated`` (the action was clipped), ``envelope_violated`` (one of the
            agent's edges left its envelope during the step), ``termination_code`` (int:
            0, or the index of the reason in ``ppc_marl.REASONS``) and
            ``t`` [s].

        Raises
        ------
        RuntimeError
            If every agent is already done (call ``reset()``).
        ValueError
            If an action is missing, extra, non-numeric, of the wrong shape or non-finite
            (the message names the agent); nothing changes then.
        """
        if not self.agents:
            raise RuntimeError(
                "step() called after every agent is done (terminated or truncated); call reset()"
            )
        self._actions[0] = self.validate_actions(actions)  # raises before anything changes
        eng = self.engine
        out = eng.step(self._frozen, self._actions, self.layout.size)
        self.cycles += 1
        win = eng.monitor.edge[0]
        mp, mq = win[:, ME_WIN_MP].copy(), win[:, ME_WIN_MQ].copy()
        self._last_margins = np.minimum(mp, mq)
        np.minimum(self.episode_min_margin, self._last_margins, out=self.episode_min_margin)
        obs_arr = out.obs[0]
        self._obs_arr = obs_arr
        live = self.agents
        code = int(out.copy[0, C_REASON])
        terminated = code > 0
        truncated = bool(out.copy[0, C_TRUNCATED])
        agent_out = out.agent[0]
        rewards_l = agent_out[:, A_REWARD].tolist()
        every = self._infos(
            obs_arr,
            mp,
            mq,
            out.terms[0].T,
            agent_out[:, A_COST],
            agent_out[:, A_SATURATED] > 0,
            out.flags[0, :, 0] > 0,
            code,
            float(eng.t[0]),
        )
        obs, rewards, infos = {}, {}, {}
        for a in live:
            i = self._index[a]
            obs[a] = obs_arr[i]
            rewards[a] = rewards_l[i]
            infos[a] = every[a]
        terminations = dict.fromkeys(live, terminated)
        truncations = dict.fromkeys(live, truncated)
        if bool(out.copy[0, C_DONE]):
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _infos(self, obs_arr, mp, mq, terms, costs, saturated, left, code, t) -> dict:
        """Every agent's info (the same keys and shapes at reset and at every step).

        ``obs_arr`` (N, size), ``mp``, ``mq`` (M,) the step's smallest margins, ``terms``
        (N, N_TERMS), ``costs`` (N,), ``saturated`` (N,) bool, ``left`` (M,) bool: the
        edges whose envelope was left, ``code`` the termination code, ``t`` [s].
        """
        flat = obs_arr.reshape(-1)
        rows, mask = self._slot_rows, self._slot_mask
        xi_p = np.where(mask, flat[self._xi_p_flat][rows], 0.0)
        xi_q = np.where(mask[..., None], flat[self._xi_q_flat][rows], 0.0)
        edges = self._slot_edges[rows]
        # a padding slot reads as an edge at zero error: xi 0, margin 1 (so a min over the
        # slots needs no mask)
        m_p = np.where(mask, np.asarray(mp)[edges], 1.0)
        m_q = np.where(mask, np.asarray(mq)[edges], 1.0)
        violated = (np.asarray(left)[edges] & mask).any(axis=1).tolist()
        terms_l, costs_l = np.asarray(terms).tolist(), np.asarray(costs).tolist()
        sat_l = np.asarray(saturated).tolist()
        infos = {}
        for a, i in self._index.items():
            info = {f"reward_{name}": terms_l[i][j] for j, name in enumerate(TERM_NAMES)}
            info.update(
                cost=costs_l[i],
                xi_p=xi_p[i],
                xi_q=xi_q[i],
                margin_p=m_p[i],
                margin_q=m_q[i],
                slot_mask=mask[i],
                saturated=sat_l[i],
                envelope_violated=violated[i],
                termination_code=int(code),
                t=t,
            )
            infos[a] = info
        return infos

    @property
    def diverged(self) -> bool:
        """Whether the current episode's state diverged."""
        return bool(self.engine.monitor.counts[0, Count.DIVERGED])

    # ------------------------------------------------------------------ extras
    def state(self) -> np.ndarray:
        """Global state: per agent p, ZYX q, v, omega (12 each), then t; float32.

        Returns
        -------
        ndarray of float32, shape (N * 12 + 1,)
            Agent-major ``p`` [m], ``q`` [rad], ``v`` [m/s], ``omega`` [rad/s], then the
            time [s] (``state_space``).
        """
        p, q, v, w = unpack_state(self.engine.state.x[0])
        flat = np.concatenate([p, q, v, w], axis=1).ravel()
        return np.concatenate([flat, self.engine.t[:1]]).astype(np.float32)

    def _make_renderer(self):
        from ..viz.render import FrameRenderer

        self._renderer = FrameRenderer(self.render_size, human=self.render_mode == "human")

    def render(self):
        """PettingZoo/Gymnasium render: draw the formation at the current state.

        Bodies with their axes, edges coloured by their margin over the last step; a
        non-finite state is drawn with its non-finite values zeroed.

        Returns
        -------
        ndarray or None
            With ``render_mode="rgb_array"``, the frame, (height, width, 3) uint8 of
            ``render_size``; ``None`` with ``"human"`` (drawn in a window) and, after a
            warning, without a render mode.
        """
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if self._renderer is None:
            self._make_renderer()
        from ..core.kinematics import rotation_matrix

        p, q, _, _ = unpack_state(self.engine.state.x[0])
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            p, q = np.nan_to_num(p), np.nan_to_num(q)
        rot = np.stack([rotation_matrix(*qi) for qi in q])
        title = f"{self.scenario.name}  t = {self.engine.t[0]:.2f} s"
        return self._renderer.draw(
            p,
            rot,
            self.scenario.edges,
            self._last_margins,
            self.scenario.radius,
            title,
            highlight=self.highlight_edges,
        )

    def close(self):
        """PettingZoo ParallelEnv.close: close the renderer's figure, if one is open.

        The env stays usable; rendering again opens a new figure.
        """
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def fresh_copy(self, **changes) -> FormationParallelEnv:
        """A new env built with the same arguments (``changes`` replace some of them).

        Parameters
        ----------
        **changes
            Arguments of the constructor (options or scenario fields) that replace this
            env's.

        Returns
        -------
        FormationParallelEnv
            A new env of this env's class, not reset.
        """
        scenario, kwargs = self._init_args
        return type(self)(scenario, **{**kwargs, **changes})

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


class _AECWrapper(parallel_to_aec_wrapper):
    """``parallel_to_aec`` that checks each agent's action when it is given.

    A rejected action raises at once and leaves the cycle as it was (PettingZoo's wrapper
    would store it and fail at every later step until a reset).
    """

    def step(self, action):
        agent = self.agent_selection
        if action is not None and not (self.terminations[agent] or self.truncations[agent]):
            self.env.unwrapped.validate_action(agent, action)
        super().step(action)


def parallel_env(scenario: str | Scenario = "default", **kwargs) -> FormationParallelEnv:
    """The ParallelEnv (see :class:`FormationParallelEnv` for the arguments).

    Parameters
    ----------
    scenario : str, Path or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    **kwargs
        Env options and scenario overrides.

    Returns
    -------
    FormationParallelEnv
        The env, not reset.

    Examples
    --------
    >>> from ppc_marl import parallel_env
    >>> env = parallel_env(scenario="default", n_agents=3)
    >>> observations, infos = env.reset(seed=0)
    >>> env.agents
    ['agent_0', 'agent_1', 'agent_2']
    """
    return FormationParallelEnv(scenario, **kwargs)


def to_aec(par: FormationParallelEnv):
    """The AEC form of a ParallelEnv (``parallel_to_aec``, checking actions as given).

    Parameters
    ----------
    par : FormationParallelEnv
        The env to wrap.

    Returns
    -------
    pettingzoo.utils.wrappers.OrderEnforcingWrapper
        An AEC env around ``par``; a rejected action raises at once and leaves the cycle
        as it was.
    """
    return wrappers.OrderEnforcingWrapper(_AECWrapper(par))


def raw_env(scenario: str | Scenario = "default", **kwargs):
    """The AEC form without PettingZoo's order-enforcing wrapper.

    Parameters
    ----------
    scenario : str, Path or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    **kwargs
        Env options and scenario overrides (see :class:`FormationParallelEnv`).

    Returns
    -------
    pettingzoo.AECEnv
        ``parallel_to_aec`` of a new ParallelEnv, checking each action as it is given.
    """
    return _AECWrapper(FormationParallelEnv(scenario, **kwargs))


def env(scenario: str | Scenario = "default", **kwargs):
    """The AEC form (``parallel_to_aec`` of the ParallelEnv, checking actions as given).

    Parameters
    ----------
    scenario : str, Path or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    **kwargs
        Env options and scenario overrides (see :class:`FormationParallelEnv`).

    Returns
    -------
    pettingzoo.utils.wrappers.OrderEnforcingWrapper
        The AEC env (:func:`to_aec` of a new ParallelEnv).
    """
    return to_aec(FormationParallelEnv(scenario, **kwargs))
