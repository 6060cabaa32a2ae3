"""The PettingZoo ParallelEnv of the formation task, its AEC form and the Gymnasium
joint view. Thin adapters over the simulator (physics) and the task (reward, cost, end).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from .actions import action_box, clip_and_scale
from .closed_loop import STAT_DIVERGED, STAT_SING_STEPS
from .controllers.ppc import team_errors
from .dynamics import unpack_state
from .observation import ObservationLayout, observe_copy, observe_team
from .scenario import SECTIONS, InitialState, Scenario, load_scenario
from .simulator import TeamSimulator
from .task import FormationTask

__all__ = ["FormationParallelEnv", "FormationJointEnv", "parallel_env", "env", "raw_env"]

_ENV_OPTIONS = {
    "render_mode": None,
    "max_cycles": None,
    "observe_position": False,
    "reward_weights": None,
    "team_reward": False,
    "terminate_on": ("collision", "connectivity", "singularity"),
    "obs_dtype": np.float32,
    "render_size": (480, 480),
}
_SCENARIO_FIELDS = {f for fs in SECTIONS.values() for f in fs}


class FormationParallelEnv(ParallelEnv):
    """Formation of N disturbed rigid bodies: a PettingZoo ``ParallelEnv`` (``formation_v0``).

    Each agent is a 6-DOF rigid body (unknown mass and inertia, gravity, disturbances)
    that must hold desired distances and relative orientations to its initial
    neighbours in a tree, inside PPC's envelopes, without collisions or lost links.
    The physics is the scenario's: K RK4 substeps per control period with the action
    held (zero-order hold).

    **Agents**: ``agent_0 ... agent_{N-1}``; all finish together.

    **Observation** (``Box(-inf, inf, (size,), float32)``, named slices in
    ``env.layout``, see :mod:`ppc_marl.observation`): own velocity, body rates, ZYX
    Euler angles, the first two columns of R, time; then one slot per initial neighbour
    (padded with a mask): ``p_i - p_j``, the edge's orientation error seen from i,
    ``d_des``, ``e_p``, ``xi_p``, ``xi_q``, the current envelopes, ``C_col``, ``C_con``.
    Nothing from non-neighbours; the absolute position only with ``observe_position``.

    **Action** (``Box(-1, 1, (6,), float32)``): force and body torque as fractions of
    the scenario's ``force_max`` / ``torque_max``; clipped, ``infos[a]["saturated"]``
    flags it. Components whose limit is infinite are unscaled and unbounded [N, N m].

    **Reward** (per agent, terms in ``infos[a]["reward_terms"]``, summing to it):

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

    Weights: ``reward_weights`` (defaults in :class:`ppc_marl.task.RewardWeights`).
    ``team_reward=True``: every agent gets the team mean of each term.

    **Cost** (``infos[a]["cost"]``, Safety-Gymnasium sense): the number of the agent's
    edges whose envelope was left during the step (checked at every physics step), plus
    those that collided or lost connectivity.

    **Termination**: all agents, at the first collision or connectivity loss on any edge
    or an attitude within ``singularity_margin`` of ``|theta| = pi/2``
    (``terminate_on``; ``"envelope"`` can be added); ``infos[a]["termination_reason"]``.
    A non-finite state always terminates (``"diverged"``).
    **Truncation**: after ``max_cycles`` steps (default ``duration / control_period``).

    **Arguments** (keyword; unknown names raise ``TypeError``):

    ====================  ==========================================================
    ``scenario``          name, path or :class:`Scenario` (default ``"default"``)
    ``render_mode``       ``None``, ``"human"`` or ``"rgb_array"``
    ``max_cycles``        steps before truncation
    ``observe_position``  add the own absolute position to the observation
    ``reward_weights``    dict of term weights
    ``team_reward``       share the team mean
    ``terminate_on``      subset of ``("collision", "connectivity", "singularity",
                          "envelope")``
    ``obs_dtype``         ``np.float32`` (default) or ``np.float64``
    ``render_size``       ``(width, height)`` of ``rgb_array`` frames
    any scenario field    an override, e.g. ``n_agents=6`` (validated)
    ====================  ==========================================================

    **Seeding**: ``reset(seed=s)`` fixes the whole episode (initial formation, masses,
    inertias, disturbance parameters and gust noise); ``reset(options={"initial_state":
    {"p": ..., "q": ..., "v": ..., "omega": ...}})`` overrides (validated) parts of it.

    **Version history**: ``formation_v0``: first release.
    """

    metadata = {
        "name": "formation_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 25,
        "is_parallelizable": True,
    }

    def __init__(self, scenario: str | Scenario = "default", **kwargs):
        opts = dict(_ENV_OPTIONS)
        overrides = {}
        for key, val in kwargs.items():
            if key in opts:
                opts[key] = val
            elif key in _SCENARIO_FIELDS:
                overrides[key] = val
            else:
                raise TypeError(
                    f"unknown argument {key!r}; valid: {', '.join(sorted(opts))} or a scenario "
                    f"field ({', '.join(sorted(_SCENARIO_FIELDS))})"
                )
        self._init_args = (scenario, dict(kwargs))
        if isinstance(scenario, Scenario):
            scn = scenario.replace(**overrides) if overrides else scenario
        else:
            scn = load_scenario(scenario, **overrides)
        if opts["render_mode"] not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {opts['render_mode']!r}"
            )
        if np.dtype(opts["obs_dtype"]) not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"obs_dtype must be float32 or float64, got {opts['obs_dtype']}")
        self.scenario = scn
        self.render_mode = opts["render_mode"]
        self.max_cycles = int(opts["max_cycles"] or scn.n_steps)
        if self.max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {self.max_cycles}")
        self.obs_dtype = np.dtype(opts["obs_dtype"])
        self.render_size = tuple(opts["render_size"])
        self.task = FormationTask(scn, opts["reward_weights"], opts["team_reward"],
                                  tuple(opts["terminate_on"]))  # fmt: skip
        self.layout = ObservationLayout(scn.graph.max_degree, bool(opts["observe_position"]))
        self.possible_agents = [f"agent_{i}" for i in range(scn.n_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        limits = np.array([scn.force_max] * 3 + [scn.torque_max] * 3)
        finite = np.isfinite(limits)
        self.action_scale = np.where(finite, limits, 1.0)
        self.action_scale_is_limit = finite
        self._low = np.where(finite, -1.0, -np.inf).astype(np.float32)
        self._high = np.where(finite, 1.0, np.inf).astype(np.float32)
        obs_space = spaces.Box(-np.inf, np.inf, (self.layout.size,), dtype=self.obs_dtype)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {
            a: spaces.Box(self._low, self._high, dtype=np.float32) for a in self.possible_agents
        }
        self._box = action_box(self)
        self.state_space = spaces.Box(-np.inf, np.inf, (scn.n_agents * 12 + 1,), np.float32)
        self.sim = TeamSimulator(scn, 1)
        self._obs = np.zeros((1, scn.n_agents, self.layout.size))
        self._scratch_euler = np.zeros((scn.n_agents, 3))
        self._e_p = np.zeros(scn.n_edges)
        self._e_q = np.zeros((scn.n_edges, 3))
        self._rho = np.zeros((scn.n_edges, 2))
        self._rng = np.random.default_rng()
        self._renderer = None
        self._last_margins = np.ones(scn.n_edges)
        self.cycles = 0
        self.episode_min_margin = np.ones(scn.n_edges)
        ptr, edg = self.sim.ptr, self.sim.edg
        self._agent_edges = [edg[ptr[i] : ptr[i + 1]].copy() for i in range(scn.n_agents)]
        lay = self.layout
        # indices of xi_p (deg,) and xi_q (deg, 3) in agent i's used slots
        self._xi_index = [
            (
                np.array([lay.slot(s, "xi_p").start for s in range(len(e))], dtype=np.intp),
                np.array([np.arange(lay.slot(s, "xi_q").start, lay.slot(s, "xi_q").stop)
                          for s in range(len(e))], dtype=np.intp).reshape(-1, 3),
            )
            for e in self._agent_edges
        ]  # fmt: skip
        # the same for all agents at once, agent i's rows being [ptr[i], ptr[i + 1]): one
        # gather per info field and step instead of one per agent
        size = lay.size
        self._slot_rows = [(int(ptr[i]), int(ptr[i + 1])) for i in range(scn.n_agents)]
        self._csr_edges = edg.copy()
        self._xi_p_flat = np.concatenate([i * size + ix[0] for i, ix in enumerate(self._xi_index)])
        self._xi_q_flat = np.concatenate([i * size + ix[1] for i, ix in enumerate(self._xi_index)])
        if self.render_mode == "human":
            self._make_renderer()

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        # transactional: nothing changes (the generator included) if the options are rejected
        rng = np.random.default_rng(seed) if seed is not None else copy.deepcopy(self._rng)
        initial = self._initial_from_options(options, rng)
        self._rng = rng
        self.sim.reset(self._rng, initial)
        self.cycles = 0
        self.agents = list(self.possible_agents)
        self.episode_min_margin = np.ones(self.scenario.n_edges)
        self._last_margins = np.ones(self.scenario.n_edges)
        obs = self._observe()
        infos = {a: {"t": 0.0} for a in self.agents}
        return obs, infos

    def _initial_from_options(self, options: dict | None, rng) -> InitialState | None:
        if not options:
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
        bad = sorted(set(given) - {"p", "q", "v", "omega"})
        if bad:
            raise ValueError(f"initial_state: unknown field(s) {bad}; valid: p, q, v, omega")
        # draw the scenario's own state first so the generator advances identically
        base = self.scenario.sample_initial_state(rng)
        fields = {k: np.array(getattr(base, k), dtype=float) for k in ("p", "q", "v", "omega")}
        n = self.scenario.n_agents
        for key, val in given.items():
            arr = np.asarray(val, dtype=float)
            if arr.shape != (n, 3):
                raise ValueError(
                    f"initial_state[{key!r}] must have shape ({n}, 3), got {arr.shape}"
                )
            fields[key] = arr
        state = InitialState(**fields)
        self.scenario.check_initial_state(state)
        return state

    def _observe(self, errors_ready: bool = False) -> dict:
        """Observations at the current state; ``errors_ready``: ``self._e_p``, ``_e_q`` and
        ``_scratch_euler`` already hold this state's edge errors (a step computed them)."""
        sim = self.sim
        args = (sim.x[0], float(sim.t[0]), sim.edge_f, sim.ptr, sim.nbr, sim.edg, sim.sgn,
                self.layout.n_slots, self.layout.observe_position, self._scratch_euler,
                self._e_p, self._e_q, self._rho, self._obs[0])  # fmt: skip
        if errors_ready:
            observe_team(*args)
        else:
            observe_copy(args[0], args[1], sim.edges, *args[2:])
        obs = self._obs[0].astype(self.obs_dtype)
        self._obs_arr = obs
        return {a: obs[self._index[a]] for a in self.agents}

    def _validate_actions(self, actions) -> np.ndarray:
        """Stack the live agents' actions (N, 6); raise ValueError naming the agent."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict agent -> (6,) array, got {type(actions)}")
        agents = self.agents
        if len(actions) != len(agents) or not all(a in actions for a in agents):
            missing = [a for a in agents if a not in actions]
            if missing:
                raise ValueError(f"actions missing for live agent(s) {missing}")
            extra = sorted(set(actions) - set(agents))
            raise ValueError(f"actions given for unknown or finished agent(s) {extra}")
        try:
            stacked = np.array([actions[a] for a in agents], dtype=None)
        except ValueError:
            stacked = None
        if (stacked is None or stacked.shape != (len(agents), 6) or stacked.dtype.kind not in "fiu"
                or not np.isfinite(stacked).all()):  # fmt: skip
            for a in agents:  # find the culprit for the message
                arr = np.asarray(actions[a])
                if arr.dtype.kind not in "fiu":
                    raise ValueError(f"{a}: action dtype must be numeric, got {arr.dtype}")
                if arr.shape != (6,):
                    raise ValueError(f"{a}: action must have shape (6,), got {arr.shape}")
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"{a}: action has a non-finite value {arr.tolist()}")
        if len(agents) == self.scenario.n_agents:
            return stacked.astype(np.float64)
        out = np.zeros((self.scenario.n_agents, 6))
        out[[self._index[a] for a in agents]] = stacked
        return out

    def step(self, actions):
        if not self.agents:
            raise RuntimeError(
                "step() called after every agent is done (terminated or truncated); call reset()"
            )
        raw = self._validate_actions(actions)  # raises before anything changes
        n = self.scenario.n_agents
        actions_norm, u, saturated = np.empty((n, 6)), np.empty((n, 6)), np.empty(n, bool)
        clip_and_scale(raw, *self._box, actions_norm, u, saturated)
        sim = self.sim
        sing_before = sim.stats[0, STAT_SING_STEPS]
        sim.min_mp.fill(np.inf)
        sim.min_mq.fill(np.inf)
        sim.min_d2.fill(np.inf)
        sim.max_d2.fill(-np.inf)
        noise = sim.draw_noise(self._rng, 1)
        sim.step_external(u, noise)
        self.cycles += 1
        diverged = bool(sim.stats[0, STAT_DIVERGED])
        singular = bool(sim.stats[0, STAT_SING_STEPS] > sing_before)
        team_errors(sim.x[0], sim.edges, sim.edge_f, self._scratch_euler, self._e_p, self._e_q)
        out = self.task.evaluate(self._e_p, self._e_q, actions_norm, sim.min_mp[0], sim.min_mq[0],
                                 sim.min_d2[0], sim.max_d2[0], singular, diverged)  # fmt: skip
        mp, mq = sim.min_mp[0].copy(), sim.min_mq[0].copy()
        self._last_margins = np.minimum(mp, mq)
        np.minimum(self.episode_min_margin, self._last_margins, out=self.episode_min_margin)
        live = self.agents
        if diverged:
            self._obs[:] = 0.0
            obs_arr = self._obs[0].astype(self.obs_dtype)
            obs = {a: obs_arr[self._index[a]] for a in live}
        else:
            obs = self._observe(errors_ready=True)
            obs_arr = self._obs_arr
        truncated = self.cycles >= self.max_cycles and not out.terminated
        terms = out.terms.T.tolist()
        rewards_l = out.rewards.tolist()
        costs_l = out.costs.tolist()
        sat_l = saturated.tolist()
        viol_l = out.agent_violations.tolist()
        t_now = float(sim.t[0])
        names = self.task.term_names
        flat = obs_arr.reshape(-1)
        xi_p, xi_q = flat[self._xi_p_flat], flat[self._xi_q_flat]
        mp_rows, mq_rows = mp[self._csr_edges], mq[self._csr_edges]
        rewards, infos = {}, {}
        for a in live:
            i = self._index[a]
            lo, hi = self._slot_rows[i]
            rewards[a] = rewards_l[i]
            infos[a] = {
                "reward_terms": dict(zip(names, terms[i], strict=True)),
                "cost": costs_l[i],
                "xi_p": xi_p[lo:hi],
                "xi_q": xi_q[lo:hi],
                "margin_p": mp_rows[lo:hi],
                "margin_q": mq_rows[lo:hi],
                "saturated": sat_l[i],
                "envelope_violated": viol_l[i] > 0,
                "termination_reason": out.reason,
                "t": t_now,
            }
        terminations = dict.fromkeys(live, bool(out.terminated))
        truncations = dict.fromkeys(live, bool(truncated))
        if out.terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------ extras
    def state(self) -> np.ndarray:
        """Global state: per agent p, ZYX q, v, omega (12 each), then t; float32."""
        p, q, v, w = unpack_state(self.sim.x[0])
        flat = np.concatenate([p, q, v, w], axis=1).ravel()
        return np.concatenate([flat, self.sim.t[:1]]).astype(np.float32)

    def _make_renderer(self):
        from .render import FrameRenderer

        self._renderer = FrameRenderer(self.render_size, human=self.render_mode == "human")

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if self._renderer is None:
            self._make_renderer()
        from .kinematics import rotation_matrix

        p, q, _, _ = unpack_state(self.sim.x[0])
        rot = np.stack([rotation_matrix(*qi) for qi in q])
        title = f"{self.scenario.name}  t = {self.sim.t[0]:.2f} s"
        return self._renderer.draw(p, rot, self.scenario.edges, self._last_margins,
                                   self.scenario.radius, title)  # fmt: skip

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def fresh_copy(self, **changes) -> FormationParallelEnv:
        """A new env built with the same arguments (``changes`` replace some of them)."""
        scenario, kwargs = self._init_args
        return type(self)(scenario, **{**kwargs, **changes})

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


def parallel_env(scenario: str | Scenario = "default", **kwargs) -> FormationParallelEnv:
    """The ParallelEnv (see :class:`FormationParallelEnv` for the arguments)."""
    return FormationParallelEnv(scenario, **kwargs)


def raw_env(scenario: str | Scenario = "default", **kwargs):
    """The AEC form without PettingZoo's order-enforcing wrapper."""
    return parallel_to_aec_wrapper(FormationParallelEnv(scenario, **kwargs))


def env(scenario: str | Scenario = "default", **kwargs):
    """The AEC form (``parallel_to_aec`` of the ParallelEnv)."""
    return parallel_to_aec(FormationParallelEnv(scenario, **kwargs))


class FormationJointEnv(gymnasium.Env):
    """Centralized Gymnasium view of the formation task (``ppc_marl/Formation-v0``).

    Joint observation ``(N * size,)`` float32 (agent-major concatenation of the local
    observations) to joint action ``(N * 6,)``; reward: the team mean of the agents'
    rewards; ``terminated`` / ``truncated``: the team's; ``info["cost"]``: the team's
    total cost, ``info["agents"]``: every agent's info. Arguments as the ParallelEnv.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(self, scenario: str | Scenario = "default", **kwargs):
        self.par_env = FormationParallelEnv(scenario, **kwargs)
        par = self.par_env
        self.render_mode = par.render_mode
        n = par.scenario.n_agents
        size = par.layout.size
        self.observation_space = spaces.Box(-np.inf, np.inf, (n * size,), dtype=par.obs_dtype)
        self.action_space = spaces.Box(np.tile(par._low, n), np.tile(par._high, n),
                                       dtype=np.float32)  # fmt: skip
        self._n = n

    @property
    def scenario(self) -> Scenario:
        return self.par_env.scenario

    def _joint(self, obs: dict) -> np.ndarray:
        return np.concatenate([obs[a] for a in self.par_env.possible_agents])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return self._joint(obs), {"agents": infos}

    def step(self, action):
        a = np.asarray(action)
        if a.shape != (self._n * 6,):
            raise ValueError(f"action must have shape ({self._n * 6},), got {a.shape}")
        acts = {name: a[6 * i : 6 * i + 6] for i, name in enumerate(self.par_env.agents)}
        obs, rew, term, trunc, infos = self.par_env.step(acts)
        reward = float(np.mean(list(rew.values())))
        info = {"cost": float(sum(i["cost"] for i in infos.values())), "agents": infos}
        reasons = {i["termination_reason"] for i in infos.values()} - {None}
        if reasons:
            info["termination_reason"] = reasons.pop()
        return self._joint(obs), reward, bool(any(term.values())), bool(any(trunc.values())), info

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()
