"""Scenarios: a frozen, validated description of one formation task.

A scenario is written as a TOML file with the sections below (every key optional
unless marked; unknown sections and keys raise). Per-agent and per-edge fields take a
scalar (broadcast) or one value per agent / edge. Field names are unique across
sections, so overrides are flat keywords: ``load_scenario("default", n_agents=6, dt=1e-3)``.

======================  =====================================================================
section                 keys
======================  =====================================================================
(top level)             ``name``, ``description``, ``n_agents`` (required), ``extends``
                        (a shipped scenario name or a path: its keys are the defaults)
``[agents]``            ``radius`` r_i [m], ``sensing_range`` s_i [m]
``[initial]``           explicit: ``positions`` (N x 3) [m], ``attitudes`` (N x 3 ZYX Euler) [rad],
                        ``velocities`` (N x 3) [m/s], ``angular_velocities`` (N x 3 body) [rad/s];
                        sampling (when ``positions`` is absent): ``distance_range`` [m],
                        ``attitude_range`` [rad], ``attitude_spread`` [rad], ``speed_range``
                        [m/s], ``angular_speed_range`` [rad/s], ``clearance`` [m]
``[graph]``             ``edges`` (M x 2, tail/head, 0-based) or ``topology`` in
                        {sensing, chain, star, random} (+ ``tree_seed``, ``max_degree``);
                        ``d_des`` [m], ``q_des`` (3 per edge) [rad]
``[envelope]``          ``rho_p_inf`` [m^2], ``l_p`` [1/s], ``rho_q0``, ``rho_q_inf`` [rad],
                        ``l_q`` [1/s], ``C_col``, ``C_con`` [m^2] (default: from the geometry)
``[velocity]``          ``gamma``, ``rho_v_inf`` [m/s], ``rho_omega_inf`` [rad/s] (default:
                        ``rho_v_inf``), ``l_v`` [1/s], ``rho_v0_gain``,
                        ``rho_v0_offset`` (``rho_v0 = gain |e_v(0)| + offset``)
``[dynamics]``          ``mass`` [kg] and ``inertia`` [kg m^2] ranges, ``gravity`` [m/s^2]
``[disturbance]``       ``sinusoid_amplitude``, ``sinusoid_frequency`` [rad/s], ``sinusoid_a1``,
                        ``sinusoid_a2`` ranges; ``gust_sigma`` range, ``gust_tau`` [s],
                        ``gust_clip``; ``bias`` range (per component, symmetric draw)
``[simulation]``        ``dt`` [s], ``control_period`` [s], ``duration`` [s],
                        ``singularity_margin`` [rad]
``[actuator]``          ``force_max`` [N], ``torque_max`` [N m] (``inf``: unbounded)
======================  =====================================================================

Errors are raised at construction, naming the field, agent or edge and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from ..core import aot
from ..core.kinematics import wrap_angles
from ..core.rng import state_from, store_state
from ..core.sampling import sample_formation
from .feasibility import formation_failure_message
from .graph import Graph, check_tree, sensing_edges

__all__ = ["Scenario", "InitialState", "SECTIONS", "FIELD_SECTION", "TOPOLOGIES"]

# field -> TOML section. Field names are unique across sections (flat overrides).
SECTIONS: dict[str, tuple[str, ...]] = {
    "": ("name", "description", "n_agents"),
    "agents": ("radius", "sensing_range"),
    "initial": (
        "positions",
        "attitudes",
        "velocities",
        "angular_velocities",
        "distance_range",
        "attitude_range",
        "attitude_spread",
        "speed_range",
        "angular_speed_range",
        "clearance",
    ),
    "graph": ("edges", "topology", "tree_seed", "max_degree", "d_des", "q_des"),
    "envelope": ("rho_p_inf", "l_p", "rho_q0", "rho_q_inf", "l_q", "C_col", "C_con"),
    "velocity": ("gamma", "rho_v_inf", "rho_omega_inf", "l_v", "rho_v0_gain", "rho_v0_offset"),
    "dynamics": ("mass", "inertia", "gravity"),
    "disturbance": (
        "sinusoid_amplitude",
        "sinusoid_frequency",
        "sinusoid_a1",
        "sinusoid_a2",
        "gust_sigma",
        "gust_tau",
        "gust_clip",
        "bias",
    ),
    "simulation": ("dt", "control_period", "duration", "singularity_margin"),
    "actuator": ("force_max", "torque_max"),
}
FIELD_SECTION = {f: s for s, fs in SECTIONS.items() for f in fs}
TOPOLOGIES = ("sensing", "chain", "star", "random")
#: Largest magnitude of an initial state's component (p [m], q [rad], v [m/s], omega
#: [rad/s]): beyond it the state is no rigid-body formation, and float32 observations
#: of it would overflow.
INITIAL_BOUNDS = {"p": 1e6, "q": 1e3, "v": 1e4, "omega": 1e4}


def _as_float(name: str, value, *, positive=False, nonneg=False, finite=True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v}")
    if positive and not v > 0:
        raise ValueError(f"{name} must be > 0, got {v}")
    if nonneg and not v >= 0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    return v


def _has_text(value) -> bool:
    """A string anywhere in ``value`` (numpy would turn ``"0"`` into 0.0 silently)."""
    if isinstance(value, (str, bytes)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_text(v) for v in value)
    return (
        isinstance(value, np.ndarray)
        and value.dtype.kind in "SUO"
        and value.size > 0
        and (value.dtype.kind != "O" or any(_has_text(v) for v in value.ravel().tolist()))
    )


def _float_array(name: str, value) -> np.ndarray:
    """``value`` as a float array, or a ValueError naming the field."""
    if _has_text(value):
        raise ValueError(f"{name} must be numeric, got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a number or a regular (non-ragged) array of numbers, got {value!r}"
        ) from None


def _as_int(name: str, value, *, minimum: int) -> int:
    """An integer field: integral values only (``1.7`` is refused, not truncated)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if not float(value).is_integer():
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    v = int(value)
    if v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {v}")
    return v


def _range(name: str, value, *, positive=False, nonneg=True) -> tuple[float, float]:
    """A (lo, hi) range; a scalar means (v, v)."""
    arr = np.atleast_1d(_float_array(name, value))
    if arr.shape == (1,):
        arr = np.array([arr[0], arr[0]])
    if arr.shape != (2,):
        raise ValueError(f"{name} must be a scalar or a [lo, hi] pair, got {value!r}")
    lo, hi = (_as_float(name, v, positive=positive, nonneg=nonneg) for v in arr)
    if lo > hi:
        raise ValueError(f"{name} = [{lo}, {hi}]: lo must be <= hi")
    return (lo, hi)


def _per(name: str, value, count: int, what: str, *, width: int = 0) -> np.ndarray:
    """Broadcast a scalar (or a width-vector) to ``count`` rows; check the shape."""
    arr = _float_array(name, value)
    shape = (count,) if width == 0 else (count, width)
    if arr.ndim == 0 or (width and arr.shape == (width,)):
        arr = np.broadcast_to(arr, shape)
    if arr.shape != shape:
        raise ValueError(
            f"{name} must be a scalar{' or a ' + str(width) + '-vector' if width else ''} "
            f"or have one value per {what} (shape {shape}), got shape {arr.shape}"
        )
    arr = np.array(arr, dtype=float)
    bad = np.flatnonzero(~np.isfinite(arr).reshape(count, -1).all(axis=1))
    if len(bad):
        raise ValueError(f"{name}: {what} {int(bad[0])} has a non-finite value")
    arr.setflags(write=False)
    return arr


def _check_positive(name: str, arr: np.ndarray, what: str) -> None:
    bad = np.flatnonzero(~(arr.reshape(len(arr), -1) > 0).all(axis=1))
    if len(bad):
        raise ValueError(f"{name}: {what} {int(bad[0])} has {arr[bad[0]]}; must be > 0")


@dataclass(frozen=True)
class InitialState:
    """One initial state of the team (float64, agent-major).

    Parameters
    ----------
    p : (N, 3) array [m]
        Positions.
    q : (N, 3) array [rad]
        ZYX Euler angles ``(phi, theta, psi)``.
    v : (N, 3) array [m/s]
        Inertial linear velocities.
    omega : (N, 3) array [rad/s]
        Body angular rates.
    """

    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    omega: np.ndarray


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated formation scenario (see the module docstring for the TOML layout).

    Derived quantities are properties: :attr:`graph`, :attr:`d_col`, :attr:`d_con`,
    :attr:`c_col`, :attr:`c_con`, :attr:`substeps`, :attr:`n_steps`. Per-agent fields
    take a scalar (broadcast) or one value per agent (N,), per-edge fields one per edge
    (M,); after construction they are read-only float arrays of that length.

    Parameters
    ----------
    n_agents : int
        Number of agents N, at least 2.
    name, description : str
        Label and free text (not validated).
    radius, sensing_range : float or (N,) array_like [m]
        Agent radius ``r_i`` and sensing range ``s_i``, each > 0.
    positions : (N, 3) array_like or None [m]
        Explicit initial positions; None samples the formation per episode from
        ``distance_range`` (exactly one of the two is given).
    attitudes, velocities, angular_velocities : float or (N, 3) array_like
        Explicit initial ZYX Euler angles [rad], inertial velocities [m/s] and body
        rates [rad/s].
    distance_range : float or (lo, hi) or None [m]
        Edge lengths of a sampled formation, inside ``(d_col, d_con)`` of every edge and
        with ``e_p(0)`` inside ``(-C_col, C_con)``.
    attitude_range, attitude_spread : float [rad]
        Sampled formation: largest ``|theta|`` of an agent (< pi/2 -
        ``singularity_margin``) and largest ``|e_q(0)|`` of an edge (< ``rho_q0``).
    speed_range, angular_speed_range : float [m/s], [rad/s]
        Sampled formation: largest initial speed and body rate.
    clearance : float [m]
        Sampled formation: least gap between any two agents beyond ``r_i + r_j``.
    edges : (M, 2) int array_like or None
        Explicit tree (tail, head; 0-based); exclusive with ``topology``.
    topology : {"sensing", "chain", "star", "random"} or None
        A generated tree; None (without ``edges``) means ``"sensing"``, which needs
        explicit ``positions``.
    tree_seed, max_degree : int
        Seed (>= 0) and largest degree (>= 2) of the ``"random"`` topology.
    d_des : float or (M,) array_like [m]
        Desired edge lengths, inside ``(d_col, d_con)``.
    q_des : float or (M, 3) array_like [rad]
        Desired relative attitudes ``q_l - q_m``.
    rho_p_inf, l_p : float or (M,) array_like
        Distance envelope's floor [m^2] and decay rate [1/s] (``eq:rho_p``).
    rho_q0, rho_q_inf, l_q : float or (M,) array_like
        Orientation envelope's start (<= pi) and floor (< ``rho_q0``) [rad] and decay
        rate [1/s] (``eq:rho_q``).
    C_col, C_con : float or (M,) array_like or None [m^2]
        Collision and connectivity constants (``eq:C_k``); None takes the geometric
        values ``d_des^2 - d_col^2`` and ``d_con^2 - d_des^2``, a given value may not
        exceed them.
    gamma, rho_v_inf, rho_omega_inf, l_v : float or (N,) array_like
        PPC's velocity level per agent: the gain, the velocity envelopes' floors [m/s],
        [rad/s] (``rho_omega_inf`` None: ``rho_v_inf``) and decay rate [1/s].
    rho_v0_gain, rho_v0_offset : float
        ``rho_v(0) = gain |e_v(0)| + offset``; gain >= 1, offset > 0.
    mass, inertia : float or (lo, hi) [kg], [kg m^2]
        Ranges the plant is drawn from per episode, lo > 0.
    gravity : float [m/s^2]
        Gravitational acceleration, >= 0.
    sinusoid_amplitude, sinusoid_frequency, sinusoid_a1, sinusoid_a2 : float or (lo, hi)
        Ranges of ``A``, ``omega_c`` [rad/s], ``a1`` and ``a2`` of the state-dependent
        sinusoid ``A sin(omega_c t) (a1 x - a2 x_dot)``.
    gust_sigma : float or (lo, hi)
        Range of the gust's standard deviation (an Ornstein-Uhlenbeck process).
    gust_tau, gust_clip : float
        The gust's time constant [s] (> 0) and clip (> 0 when ``gust_sigma`` is).
    bias : float or (lo, hi)
        Range of the constant bias per component (symmetric draw).
    dt, control_period, duration : float [s]
        Physics step, control period (a whole multiple of ``dt``) and episode length
        (at least one control period).
    singularity_margin : float [rad]
        In (0, pi/2): pitches stay below ``pi/2 - singularity_margin`` (Assumption 1).
    force_max, torque_max : float [N], [N m]
        Actuator limits per component, > 0 (``inf``: unbounded).
    source : str
        Where the scenario came from (a file label); not compared.

    Raises
    ------
    ValueError
        If a field is out of its range or of the wrong shape, the graph is not a tree,
        or the initial state (explicit, or one draw of the sampler) violates a t = 0
        condition; the message names the field, agent or edge and the allowed range.

    Examples
    --------
    >>> from ppc_marl.scenario.model import Scenario
    >>> scn = Scenario(n_agents=3, topology="chain", distance_range=(1.8, 2.2))
    >>> scn.edges.tolist(), scn.n_steps
    ([[0, 1], [1, 2]], 1000)
    """

    n_agents: int
    name: str = "custom"
    description: str = ""
    # agents
    radius: Any = 0.5
    sensing_range: Any = 4.0
    # initial state
    positions: Any = None
    attitudes: Any = 0.0
    velocities: Any = 0.0
    angular_velocities: Any = 0.0
    distance_range: Any = None
    attitude_range: float = 0.0
    attitude_spread: float = 0.0
    speed_range: float = 0.0
    angular_speed_range: float = 0.0
    clearance: float = 0.0
    # graph
    edges: Any = None
    topology: str | None = None
    tree_seed: int = 0
    max_degree: int = 3
    d_des: Any = 2.0
    q_des: Any = 0.0
    # envelopes
    rho_p_inf: Any = 0.1
    l_p: Any = 1.0
    rho_q0: Any = math.pi / 2
    rho_q_inf: Any = 0.1
    l_q: Any = 1.0
    C_col: Any = None
    C_con: Any = None
    # velocity level
    gamma: Any = 5.0
    rho_v_inf: Any = 0.1
    rho_omega_inf: Any = None
    l_v: Any = 1.0
    rho_v0_gain: float = 2.0
    rho_v0_offset: float = 0.5
    # dynamics
    mass: Any = (0.2, 1.0)
    inertia: Any = (0.2, 1.0)
    gravity: float = 9.81
    # disturbances
    sinusoid_amplitude: Any = 0.0
    sinusoid_frequency: Any = 0.0
    sinusoid_a1: Any = 0.0
    sinusoid_a2: Any = 0.0
    gust_sigma: Any = 0.0
    gust_tau: float = 1.0
    gust_clip: float = 0.0
    bias: Any = 0.0
    # simulation
    dt: float = 1e-3
    control_period: float = 1e-2
    duration: float = 10.0
    singularity_margin: float = 0.05
    # actuators
    force_max: float = math.inf
    torque_max: float = math.inf
    source: str = field(default="", compare=False)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        # every field checked, in dependency order (each step may use the ones before)
        s = object.__setattr__
        s(self, "_spec", {f.name: getattr(self, f.name) for f in dataclasses.fields(self)})
        self._validate_agents()
        self._validate_time()
        self._validate_dynamics()
        self._validate_graph(self.n_agents)
        self._validate_edges()
        self._validate_velocity_level()
        self._validate_initial(self.n_agents, len(self.edges))

    def _validate_agents(self) -> None:
        """n_agents, radii, sensing ranges."""
        s = object.__setattr__
        n = self.n_agents
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise ValueError(f"n_agents must be an integer >= 2, got {n!r}")
        n = int(n)
        if n < 2:
            raise ValueError(f"n_agents must be >= 2, got {n}")
        s(self, "n_agents", n)

        radius = _per("radius", self.radius, n, "agent")
        _check_positive("radius", radius, "agent")
        sensing = _per("sensing_range", self.sensing_range, n, "agent")
        _check_positive("sensing_range", sensing, "agent")
        s(self, "radius", radius)
        s(self, "sensing_range", sensing)

    def _validate_time(self) -> None:
        """Physics step, control period, duration, singularity margin."""
        s = object.__setattr__
        dt = _as_float("dt", self.dt, positive=True)
        cp = _as_float("control_period", self.control_period, positive=True)
        k = cp / dt
        if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
            raise ValueError(
                f"control_period = {cp} s must be a whole multiple of dt = {dt} s "
                f"(control_period / dt = {k:.6g})"
            )
        s(self, "dt", dt)
        s(self, "control_period", cp)
        dur = _as_float("duration", self.duration, positive=True)
        if dur < cp:
            raise ValueError(
                f"duration = {dur} s must be at least one control period ({cp} s): an "
                "episode has duration / control_period steps"
            )
        s(self, "duration", dur)
        sm = _as_float("singularity_margin", self.singularity_margin, positive=True)
        if sm >= math.pi / 2:
            raise ValueError(f"singularity_margin must be in (0, pi/2), got {sm}")
        s(self, "singularity_margin", sm)

    def _validate_dynamics(self) -> None:
        """Mass and inertia ranges, gravity, disturbances, actuator limits."""
        s = object.__setattr__
        for name in ("mass", "inertia"):
            lo, hi = _range(name, getattr(self, name), nonneg=False)
            if not lo > 0:
                raise ValueError(f"{name} range [{lo}, {hi}] must be > 0 (lo > 0)")
            s(self, name, (lo, hi))
        s(self, "gravity", _as_float("gravity", self.gravity, nonneg=True))
        for name in (
            "sinusoid_amplitude",
            "sinusoid_frequency",
            "sinusoid_a1",
            "sinusoid_a2",
            "gust_sigma",
            "bias",
        ):
            s(self, name, _range(name, getattr(self, name)))
        s(self, "gust_tau", _as_float("gust_tau", self.gust_tau, positive=True))
        s(self, "gust_clip", _as_float("gust_clip", self.gust_clip, nonneg=True))
        if self.gust_sigma[1] > 0 and self.gust_clip == 0:
            raise ValueError("gust_clip must be > 0 when gust_sigma is > 0 (the gust is bounded)")
        for name in ("force_max", "torque_max"):
            s(self, name, _as_float(name, getattr(self, name), positive=True, finite=False))

    def _validate_edges(self) -> None:
        """Per-edge formation, envelopes and the collision / connectivity constants."""
        s = object.__setattr__
        m = len(self.edges)
        radius, sensing = self.radius, self.sensing_range
        d_des = _per("d_des", self.d_des, m, "edge")
        _check_positive("d_des", d_des, "edge")
        s(self, "d_des", d_des)
        q_des = _per("q_des", self.q_des, m, "edge", width=3)
        s(self, "q_des", q_des)
        for name in ("rho_p_inf", "l_p", "rho_q0", "rho_q_inf", "l_q"):
            arr = _per(name, getattr(self, name), m, "edge")
            _check_positive(name, arr, "edge")
            s(self, name, arr)
        bad = np.flatnonzero(self.rho_q_inf >= self.rho_q0)
        if len(bad):
            k0 = int(bad[0])
            raise ValueError(
                f"edge {k0}: rho_q_inf = {self.rho_q_inf[k0]} must be < rho_q0 = {self.rho_q0[k0]}"
            )
        bad = np.flatnonzero(self.rho_q0 > math.pi)
        if len(bad):
            raise ValueError(f"edge {int(bad[0])}: rho_q0 must be <= pi (errors are wrapped)")

        t, h = self.edges[:, 0], self.edges[:, 1]
        d_col = radius[t] + radius[h]
        d_con = np.minimum(sensing[t], sensing[h])
        for k0 in range(m):
            if not d_col[k0] < d_des[k0] < d_con[k0]:
                raise ValueError(
                    f"edge {k0} (agent_{t[k0]}, agent_{h[k0]}): d_des = {d_des[k0]:.6g} m must lie "
                    f"in (d_col, d_con) = ({d_col[k0]:.6g}, {d_con[k0]:.6g}) m"
                )
        c_col_geo = d_des**2 - d_col**2
        c_con_geo = d_con**2 - d_des**2
        for name, geo in (("C_col", c_col_geo), ("C_con", c_con_geo)):
            val = getattr(self, name)
            if val is None:
                arr = geo.copy()
                arr.setflags(write=False)
            else:
                arr = _per(name, val, m, "edge")
                _check_positive(name, arr, "edge")
                bad = np.flatnonzero(arr > geo * (1 + 1e-9))
                if len(bad):
                    k0 = int(bad[0])
                    raise ValueError(
                        f"edge {k0}: {name} = {arr[k0]:.6g} m^2 exceeds the geometric value "
                        f"{geo[k0]:.6g} m^2; a larger value would not keep the agents "
                        f"{'apart' if name == 'C_col' else 'connected'} "
                        f"(allowed: (0, {geo[k0]:.6g}])"
                    )
            s(self, name, arr)

    def _validate_velocity_level(self) -> None:
        """PPC's velocity level, per agent."""
        s = object.__setattr__
        n = self.n_agents
        if self.rho_omega_inf is None:
            s(self, "rho_omega_inf", self.rho_v_inf)
        for name in ("gamma", "rho_v_inf", "rho_omega_inf", "l_v"):
            arr = _per(name, getattr(self, name), n, "agent")
            _check_positive(name, arr, "agent")
            s(self, name, arr)
        g = _as_float("rho_v0_gain", self.rho_v0_gain)
        if g < 1:
            raise ValueError(f"rho_v0_gain must be >= 1 so that rho_v(0) > |e_v(0)|, got {g}")
        off = _as_float("rho_v0_offset", self.rho_v0_offset, positive=True)
        s(self, "rho_v0_gain", g)
        s(self, "rho_v0_offset", off)

    def _validate_graph(self, n: int) -> None:
        s = object.__setattr__
        if self.edges is not None and self.topology is not None:
            raise ValueError("give either [graph] edges or topology, not both")
        topo = self.topology
        if self.edges is not None:
            e = _float_array("edges", self.edges)
            if e.size == 0 or e.ndim != 2 or e.shape[1] != 2:
                raise ValueError(f"edges must be a list of [tail, head] pairs, got shape {e.shape}")
            if not np.all(np.isfinite(e)) or not np.all(np.equal(np.mod(e, 1), 0)):
                bad = int(np.flatnonzero(~np.all(np.isfinite(e) & (np.mod(e, 1) == 0), axis=1))[0])
                raise ValueError(
                    f"edges must hold integer agent indices; edge {bad} is {e[bad].tolist()}"
                )
            e = e.astype(np.int64)
        else:
            if topo is None:
                topo = "sensing"
            if topo not in TOPOLOGIES:
                raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topo!r}")
            s(self, "tree_seed", _as_int("tree_seed", self.tree_seed, minimum=0))
            s(self, "max_degree", _as_int("max_degree", self.max_degree, minimum=2))
            if topo == "chain":
                e = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
            elif topo == "star":
                e = np.stack([np.zeros(n - 1, int), np.arange(1, n)], axis=1)
            elif topo == "random":
                e = _random_tree_edges(n, self.tree_seed, self.max_degree)
            else:
                if self.positions is None:
                    raise ValueError(
                        "topology = 'sensing' needs explicit [initial] positions; "
                        "give edges or a topology for a sampled initial formation"
                    )
                pos = _per("positions", self.positions, n, "agent", width=3)
                e = np.asarray(sensing_edges(pos, self.sensing_range), dtype=np.int64).reshape(
                    -1, 2
                )
        s(self, "topology", topo)
        check_tree(n, e)
        e = np.ascontiguousarray(e)
        e.setflags(write=False)
        s(self, "edges", e)

    def _validate_initial(self, n: int, m: int) -> None:
        s = object.__setattr__
        s(self, "velocities", _per("velocities", self.velocities, n, "agent", width=3))
        s(
            self,
            "angular_velocities",
            _per("angular_velocities", self.angular_velocities, n, "agent", width=3),
        )
        att = _per("attitudes", self.attitudes, n, "agent", width=3)
        s(self, "attitudes", att)
        for name in (
            "attitude_range",
            "attitude_spread",
            "speed_range",
            "angular_speed_range",
            "clearance",
        ):
            s(self, name, _as_float(name, getattr(self, name), nonneg=True))
        theta_max = math.pi / 2 - self.singularity_margin
        if self.positions is not None:
            pos = _per("positions", self.positions, n, "agent", width=3)
            s(self, "positions", pos)
            if self.distance_range is not None:
                raise ValueError("give either [initial] positions or distance_range, not both")
            self.check_initial_state(self.explicit_initial_state())
            return
        # sampled formation
        if self.distance_range is None:
            raise ValueError("[initial] needs positions or a distance_range to sample from")
        lo, hi = _range("distance_range", self.distance_range, positive=True)
        s(self, "distance_range", (lo, hi))
        t, h = self.edges[:, 0], self.edges[:, 1]
        for k0 in range(m):
            if not (self.d_col[k0] < lo and hi < self.d_con[k0]):
                raise ValueError(
                    f"distance_range [{lo}, {hi}] m must lie inside (d_col, d_con) = "
                    f"({self.d_col[k0]:.6g}, {self.d_con[k0]:.6g}) m of edge {k0} "
                    f"(agent_{t[k0]}, agent_{h[k0]})"
                )
            for dist in (lo, hi):
                ep = dist**2 - self.d_des[k0] ** 2
                if not -self.C_col[k0] < ep < self.C_con[k0]:
                    raise ValueError(
                        f"edge {k0}: a distance of {dist} m gives e_p(0) = {ep:.6g} m^2 outside "
                        f"(-C_col, C_con) = ({-self.C_col[k0]:.6g}, {self.C_con[k0]:.6g}); "
                        "narrow distance_range"
                    )
        bad = np.flatnonzero(self.attitude_spread >= self.rho_q0)
        if len(bad):
            raise ValueError(
                f"attitude_spread = {self.attitude_spread} rad must be < rho_q0 = "
                f"{self.rho_q0[bad[0]]} of edge {int(bad[0])} (it bounds |e_q(0)|)"
            )
        if self.attitude_range >= theta_max:
            raise ValueError(
                f"attitude_range = {self.attitude_range} rad must be < pi/2 - singularity_margin "
                f"= {theta_max:.6g}"
            )
        # one draw at construction proves the sampler can satisfy the constraints
        self.check_initial_state(self.sample_initial_state(np.random.default_rng(0)))

    # ------------------------------------------------------------------ derived values
    @cached_property
    def graph(self) -> Graph:
        """The scenario's tree as a :class:`Graph` on ``n_agents`` with its ``edges``."""
        return Graph(self.n_agents, self.edges)

    @property
    def n_edges(self) -> int:
        """Number of edges M (``n_agents - 1``: the graph is a tree)."""
        return len(self.edges)

    @property
    def d_col(self) -> np.ndarray:
        """Collision distance per edge, ``r_l + r_m`` [m]."""
        return self.radius[self.edges[:, 0]] + self.radius[self.edges[:, 1]]

    @property
    def d_con(self) -> np.ndarray:
        """Connectivity distance per edge, ``min(s_l, s_m)`` [m]."""
        return np.minimum(
            self.sensing_range[self.edges[:, 0]], self.sensing_range[self.edges[:, 1]]
        )

    @property
    def c_col(self) -> np.ndarray:
        """``C_col`` per edge [m^2] (``eq:C_k``, or the explicit value)."""
        return self.C_col

    @property
    def c_con(self) -> np.ndarray:
        """``C_con`` per edge [m^2] (``eq:C_k``, or the explicit value)."""
        return self.C_con

    @property
    def substeps(self) -> int:
        """Physics steps per control period K."""
        return int(round(self.control_period / self.dt))

    @property
    def n_steps(self) -> int:
        """Control periods in ``duration``."""
        return int(round(self.duration / self.control_period))

    @property
    def is_sampled(self) -> bool:
        """True when the initial formation is drawn per episode."""
        return self.positions is None

    @property
    def has_disturbance(self) -> bool:
        """True when a disturbance can be drawn (a sinusoid, gust or bias range above 0)."""
        return self.sinusoid_amplitude[1] > 0 or self.gust_sigma[1] > 0 or self.bias[1] > 0

    @property
    def spec(self) -> dict:
        """The inputs this scenario was built from (before broadcasting and derivation)."""
        return dict(self._spec)

    def replace(self, **overrides) -> Scenario:
        """A validated copy with ``overrides`` (flat field names; unknown names raise).

        Parameters
        ----------
        **overrides
            Flat field names and their new values (see :class:`Scenario`); a new
            ``positions`` drops ``distance_range`` and a new ``edges`` drops
            ``topology`` (and the other way round).

        Returns
        -------
        Scenario
            A new scenario built from this one's inputs (:attr:`spec`) and ``overrides``.
        """
        from .loading import apply_overrides

        return apply_overrides(self, overrides)

    def to_dict(self) -> dict:
        """Plain-Python dict of every field (arrays as lists), nested by TOML section.

        Returns
        -------
        dict
            Top-level fields at the top, the others under their section's name (the
            keys of ``SECTIONS``); fields that are None are left out.
        """
        out: dict[str, Any] = {}
        for sec, names in SECTIONS.items():
            tgt = out if sec == "" else out.setdefault(sec, {})
            for name in names:
                val = getattr(self, name)
                if val is None:
                    continue
                if isinstance(val, np.ndarray):
                    val = val.tolist()
                elif isinstance(val, tuple):
                    val = list(val)
                tgt[name] = val
        return out

    # ------------------------------------------------------------------ initial states
    def explicit_initial_state(self) -> InitialState:
        """The explicit ``[initial]`` state (copies of the scenario's arrays).

        Returns
        -------
        InitialState
            ``p`` = ``positions`` [m], ``q`` = ``attitudes`` [rad], ``v`` = ``velocities``
            [m/s], ``omega`` = ``angular_velocities`` [rad/s], each (N, 3).

        Raises
        ------
        ValueError
            If the scenario samples its initial formation (no ``positions``).
        """
        if self.positions is None:
            raise ValueError(f"scenario {self.name!r} samples its initial formation")
        return InitialState(
            np.array(self.positions),
            np.array(self.attitudes),
            np.array(self.velocities),
            np.array(self.angular_velocities),
        )

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        """The initial state for one episode: explicit, or drawn from ``rng``.

        The draw is valid by construction: every edge length in ``distance_range``,
        every pair of agents at least ``r_i + r_j + clearance`` apart, every
        ``|e_q(0)|`` below ``attitude_spread < rho_q0`` and every pitch within
        ``attitude_range`` (< pi/2 - singularity_margin). The tree is grown from agent_0
        outward; edge directions are random around the parent edge's direction.

        Parameters
        ----------
        rng : numpy.random.Generator
            The episode's generator; not used when the state is explicit.

        Returns
        -------
        InitialState
            Arrays of shape (N, 3).
        """
        if self.positions is not None:
            return self.explicit_initial_state()
        return _sample_formation(self, rng)

    def check_initial_state(self, init: InitialState) -> None:
        """Raise ``ValueError`` if ``init`` violates a t=0 condition of the paper.

        Parameters
        ----------
        init : InitialState
            The state to check, arrays of shape (N, 3).

        Raises
        ------
        ValueError
            If an array has the wrong shape, a non-finite value or a component beyond
            ``INITIAL_BOUNDS``; a pitch reaches ``pi/2 - singularity_margin``
            (Assumption 1); an edge's distance is outside ``(d_col, d_con)``
            (``eq:at t=0``) or its ``e_p(0)`` outside ``(-C_col, C_con)``
            (``eq:ppc_time_0``); or ``max |e_q(0)| >= rho_q0`` (``eq:rho_q_0``).
        """
        n = self.n_agents
        for name, arr in (("p", init.p), ("q", init.q), ("v", init.v), ("omega", init.omega)):
            a = np.asarray(arr)
            if a.shape != (n, 3):
                raise ValueError(f"initial {name} must have shape ({n}, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"initial {name} has a non-finite value")
            bound = INITIAL_BOUNDS[name]
            big = np.flatnonzero(np.abs(a).max(axis=1) > bound)
            if len(big):
                i = int(big[0])
                raise ValueError(
                    f"agent_{i}: initial {name} = {a[i].tolist()} is beyond the physical range "
                    f"|{name}| <= {bound:g} (per component)"
                )
        theta_max = math.pi / 2 - self.singularity_margin
        bad = np.flatnonzero(np.abs(init.q[:, 1]) >= theta_max)
        if len(bad):
            i = int(bad[0])
            raise ValueError(
                f"agent_{i}: initial pitch theta = {init.q[i, 1]:.6g} rad must satisfy "
                f"|theta| < pi/2 - singularity_margin = {theta_max:.6g} (Assumption 1)"
            )
        t, h = self.edges[:, 0], self.edges[:, 1]
        dist = np.linalg.norm(init.p[t] - init.p[h], axis=1)
        for k0 in range(len(t)):
            if not self.d_col[k0] < dist[k0] < self.d_con[k0]:
                what = "collide" if dist[k0] <= self.d_col[k0] else "are out of sensing range"
                raise ValueError(
                    f"edge {k0} (agent_{t[k0]}, agent_{h[k0]}) {what} at t=0: distance "
                    f"{dist[k0]:.6g} m must lie in (d_col, d_con) = "
                    f"({self.d_col[k0]:.6g}, {self.d_con[k0]:.6g}) m (eq:at t=0)"
                )
            ep = dist[k0] ** 2 - self.d_des[k0] ** 2
            if not -self.C_col[k0] < ep < self.C_con[k0]:
                raise ValueError(
                    f"edge {k0}: e_p(0) = {ep:.6g} m^2 must lie in (-C_col, C_con) = "
                    f"({-self.C_col[k0]:.6g}, {self.C_con[k0]:.6g}) (eq:ppc_time_0)"
                )
        eq0 = wrap_angles(init.q[t] - init.q[h] - self.q_des)
        worst = np.abs(eq0).max(axis=1)
        bad = np.flatnonzero(worst >= self.rho_q0)
        if len(bad):
            k0 = int(bad[0])
            raise ValueError(
                f"edge {k0} (agent_{t[k0]}, agent_{h[k0]}): rho_q0 = {self.rho_q0[k0]:.6g} rad "
                f"must exceed max |e_q(0)| = {worst[k0]:.6g} rad (eq:rho_q_0); the smallest "
                f"valid value is any number > {worst[k0]:.6g}"
            )


def _random_tree_edges(n: int, seed: int, max_degree: int) -> np.ndarray:
    """A random recursive tree: agent j attaches to a random earlier agent of degree < max."""
    rng = np.random.default_rng(seed)
    deg = np.zeros(n, dtype=int)
    edges = []
    for j in range(1, n):
        open_ = np.flatnonzero(deg[:j] < max_degree)
        parent = int(rng.choice(open_))
        edges.append((parent, j))
        deg[parent] += 1
        deg[j] += 1
    return np.asarray(edges, dtype=np.int64)


def _sample_formation(scn: Scenario, rng: np.random.Generator) -> InitialState:
    from .packing import pack_sampling, pack_topology

    st = state_from(rng)
    f = np.zeros((scn.n_agents, 12))
    ok = aot.call(sample_formation, st, pack_sampling(scn), pack_topology(scn), f)
    store_state(rng, st)
    if not ok:
        raise ValueError(formation_failure_message(scn))
    return InitialState(f[:, 0:3].copy(), f[:, 3:6].copy(), f[:, 6:9].copy(), f[:, 9:12].copy())
