"""The compiled closed-loop paths against an independent numpy reference, and each other.

1. ``ppc_marl.simulate(..., method="rk4" | "zoh")`` (the numba kernel
   ``ppc_marl.sim.closed_loop.closed_loop``) against a closed loop written here in plain
   numpy from the equations: the plant of ``eq:system`` (unit quaternion, body rates,
   Euler's equations, the paper's sinusoidal disturbance plus held gust and constant
   bias), PPC in the paper's **vector** form ``eq:vel_des`` / ``eq:u`` (dense ``Dbar``,
   ``Fbar_p``, ``J^{-1}``), classical RK4. Nothing but scenario / graph data and the
   episode's draws (initial state, team parameters, initial gust, taken from a
   ``TeamSimulator`` reset exactly as ``simulate`` does it, and the package's
   ``rho_v(0)``, checked against the paper's rule) comes from the package. The gust
   noise the reference draws itself, from ``np.random.default_rng(seed)`` continued
   after the episode's draws (the loop draws it from the copy's stream at every period
   end).
2. The multi-core kernel (``closed_loop_parallel``, batches of ``PARALLEL_MIN_COPIES`` or
   more) against the same copies run one at a time (the serial kernel), bitwise.
3. The compiled episode start of a batch (``TeamSimulator(scn, B).reset(seeds)``) against
   one-copy starts, the ParallelEnv's ``reset(seed=s)`` and the batched env's copies,
   bitwise.

A note on the reference: inside an RK4 step the stage quaternions are not unit (norm
``1 + O(dt^2)``). Euler angles are read from them with the textbook ZYX formulas as they
are, without normalizing (only the step's result is renormalized), as the brief of the
plant says. Normalizing the stage quaternion first is an equally valid extension of the
vector field off the unit sphere (the sphere is invariant) but differs by O(dt^2 |omega|^2)
per stage, far above the 1e-10 checked here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ppc_marl
from ppc_marl.core.records import Count
from ppc_marl.core.rng import store_state
from ppc_marl.rollout import simulator as simulator_module
from ppc_marl.rollout.simulator import PARALLEL_MIN_COPIES, TeamSimulator

TOL = 1e-10


# ---------------------------------------------------------------------- the reference
def wrap(a):
    """Wrap to (-pi, pi] via the complex argument (independent of the package)."""
    return np.angle(np.exp(1j * np.asarray(a, dtype=float)))


def euler_zyx(quat: np.ndarray) -> np.ndarray:
    """Textbook ZYX Euler angles ``(phi, theta, psi)`` of quaternions ``(w, x, y, z)``, (N, 3)."""
    w, x, y, z = quat.T
    phi = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = np.arcsin(2.0 * (w * y - z * x))
    psi = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=1)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, row-wise, (N, 4)."""
    aw, av = a[:, :1], a[:, 1:]
    bw, bv = b[:, :1], b[:, 1:]
    w = aw * bw - np.sum(av * bv, axis=1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=1)


def jq_paper(phi: float, theta: float) -> np.ndarray:
    """The paper's ``J_q`` (eq:system): body rates to ZYX Euler rates."""
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


class Reference:
    """The disturbed team under PPC, from the equations, in numpy (one team)."""

    def __init__(self, scn, par, gust, rho_v0, gust_sigma=None):
        self.scn = scn
        n, m = scn.n_agents, scn.n_edges
        self.n, self.m = n, m
        self.edges = np.asarray(scn.graph.edges, dtype=int)
        d = np.zeros((n, m))
        for k, (tail, head) in enumerate(self.edges):
            d[tail, k] = 1.0
            d[head, k] = -1.0
        i3 = np.eye(3)
        self.dbar = np.zeros((6 * n, 6 * m))
        self.dbar[: 3 * n, : 3 * m] = np.kron(d, i3)
        self.dbar[3 * n :, 3 * m :] = np.kron(d, i3)
        self.par = np.array(par, dtype=float)
        self.gust = np.array(gust, dtype=float)
        self.gust_sigma = None if gust_sigma is None else np.array(gust_sigma, dtype=float)
        self.rho_v0 = np.array(rho_v0, dtype=float)
        self.u_max = np.array([scn.force_max] * 3 + [scn.torque_max] * 3, dtype=float)
        # per-agent velocity level: gamma, l_v, rho_inf (linear: rho_v_inf, angular: rho_omega_inf)
        self.gamma = np.broadcast_to(np.asarray(scn.gamma, dtype=float), (n,))
        self.l_v = np.broadcast_to(np.asarray(scn.l_v, dtype=float), (n,))
        self.rho_inf = np.concatenate(
            [
                np.repeat(np.broadcast_to(np.asarray(scn.rho_v_inf, float), (n,))[:, None], 3, 1),
                np.repeat(
                    np.broadcast_to(np.asarray(scn.rho_omega_inf, float), (n,))[:, None], 3, 1
                ),
            ],
            axis=1,
        )
        self.min_margin = np.inf  # smallest distance of any normalized error to its bound

    # envelopes ------------------------------------------------------------------
    def rho_pq(self, t):
        s = self.scn
        cmax = np.maximum(s.c_col, s.c_con)
        floor = s.rho_p_inf / cmax
        rho_p = (1.0 - floor) * np.exp(-s.l_p * t) + floor
        rho_q = (s.rho_q0 - s.rho_q_inf) * np.exp(-s.l_q * t) + s.rho_q_inf
        return np.broadcast_to(rho_p, (self.m,)), np.broadcast_to(rho_q, (self.m,))

    def rho_v(self, t):
        return (self.rho_v0 - self.rho_inf) * np.exp(-self.l_v[:, None] * t) + self.rho_inf

    # PPC, vector form --------------------------------------------------------------
    def vdes(self, p, eul, t):
        """``v_des = -J^{-1} Dbar Fbar_p^T r rho^{-1} eps`` (eq:vel_des), returned (N, 6)."""
        s, n, m = self.scn, self.n, self.m
        tails, heads = self.edges[:, 0], self.edges[:, 1]
        e_p = np.sum((p[tails] - p[heads]) ** 2, axis=1) - np.broadcast_to(s.d_des, (m,)) ** 2
        e_q = wrap(eul[tails] - eul[heads] - np.asarray(s.q_des))
        rho_p, rho_q = self.rho_pq(t)
        xi_p = e_p / rho_p
        xi_q = (e_q / rho_q[:, None]).ravel()
        cc = np.broadcast_to(s.c_col, (m,))
        cn = np.broadcast_to(s.c_con, (m,))
        self.min_margin = min(
            self.min_margin,
            np.min(1.0 + xi_p / cc),
            np.min(1.0 - xi_p / cn),
            np.min(1.0 - np.abs(xi_q)),
        )
        eps = np.concatenate(
            [np.log((1 + xi_p / cc) / (1 - xi_p / cn)), np.log((1 + xi_q) / (1 - xi_q))]
        )
        r = np.concatenate([(cc + cn) / ((cc + xi_p) * (cn - xi_p)), 2.0 / (1.0 - xi_q**2)])
        rho = np.concatenate([rho_p, np.repeat(rho_q, 3)])
        fbar = np.zeros((4 * m, 6 * m))
        for k in range(m):
            fbar[k, 3 * k : 3 * k + 3] = 2.0 * (p[tails[k]] - p[heads[k]])
        fbar[m:, 3 * m :] = np.eye(3 * m)
        jinv = np.eye(6 * n)
        for i in range(n):
            sl = slice(3 * n + 3 * i, 3 * n + 3 * i + 3)
            jinv[sl, sl] = np.linalg.inv(jq_paper(eul[i, 0], eul[i, 1]))
        v = -jinv @ (self.dbar @ (fbar.T @ (r * eps / rho)))
        return np.concatenate([v[: 3 * n].reshape(n, 3), v[3 * n :].reshape(n, 3)], axis=1)

    def control(self, x, t):
        """``u = -Gamma rho_v^{-1} r_v eps_v`` (eq:u), saturated at the actuator limits."""
        eul = euler_zyx(x[:, 3:7])
        vd = self.vdes(x[:, 0:3], eul, t)
        vel = np.concatenate([x[:, 7:10], x[:, 10:13]], axis=1)
        rv = self.rho_v(t)
        xi = (vel - vd) / rv
        self.min_margin = min(self.min_margin, np.min(1.0 - np.abs(xi)))
        u = -self.gamma[:, None] * (2.0 / (1.0 - xi**2)) * np.log((1 + xi) / (1 - xi)) / rv
        return np.clip(u, -self.u_max, self.u_max)

    # plant -------------------------------------------------------------------------
    def rhs(self, x, u, t):
        par = self.par
        m, inertia = par[:, 0], par[:, 1:4]
        amp, om_c, a1, a2 = par[:, 4], par[:, 5], par[:, 6], par[:, 7]
        p, quat, v, w = x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13]
        pos = np.concatenate([p, euler_zyx(quat)], axis=1)
        vel = np.concatenate([v, w], axis=1)
        dist = (amp * np.sin(om_c * t))[:, None] * (a1[:, None] * pos - a2[:, None] * vel)
        dist = dist + self.gust + par[:, 8:14]
        out = np.empty_like(x)
        out[:, 0:3] = v
        out[:, 3:7] = 0.5 * quat_mul(quat, np.concatenate([np.zeros((self.n, 1)), w], axis=1))
        g = np.array([0.0, 0.0, self.scn.gravity])
        out[:, 7:10] = (u[:, 0:3] - m[:, None] * g - dist[:, 0:3]) / m[:, None]
        out[:, 10:13] = (u[:, 3:6] - dist[:, 3:6] - np.cross(w, inertia * w)) / inertia
        return out

    def run(self, x0, n_periods, method, noise=None):
        """RK4 at the scenario's dt; returns states and actions at every period start + end.

        ``method``: "rk4" (controller at every RK4 stage) or "zoh" (controller at the
        period start, held through all stages of all K substeps). ``noise`` (P, N, 6): the
        gust's OU noise, one block per period (gust held within a period).
        """
        s = self.scn
        k_sub, dt = s.substeps, s.dt
        x = np.array(x0, dtype=float)
        xs, us = [], []
        for per in range(n_periods):
            tp = per * k_sub * dt
            u_hold = self.control(x, tp)
            xs.append(x.copy())
            us.append(u_hold.copy())
            for sub in range(k_sub):
                t = tp + sub * dt

                def f(xx, tt, u_hold=u_hold):
                    u = self.control(xx, tt) if method == "rk4" else u_hold
                    return self.rhs(xx, u, tt)

                k1 = f(x, t)
                k2 = f(x + 0.5 * dt * k1, t + 0.5 * dt)
                k3 = f(x + 0.5 * dt * k2, t + 0.5 * dt)
                k4 = f(x + dt * k3, t + dt)
                x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                x[:, 3:7] /= np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
            if noise is not None:  # exact OU step over the period, clipped
                a = math.exp(-s.control_period / s.gust_tau)
                g = a * self.gust + self.gust_sigma[:, None] * math.sqrt(1 - a * a) * noise[per]
                self.gust = np.clip(g, -s.gust_clip, s.gust_clip)
        xs.append(x.copy())
        us.append(self.control(x, n_periods * k_sub * dt))
        return np.stack(xs), np.stack(us)


def episode(scn, seed):
    """The draws ``simulate(scn, seed=seed)`` makes at the start: a one-copy reset."""
    sim = TeamSimulator(scn, 1)
    sim.reset([seed])
    return sim


#: How far into a seed's stream the search for an episode's end looks (raw 64-bit draws).
SEARCH = 1 << 20


def rng_after_episode(seed, sim):
    """``np.random.default_rng(seed)`` continued after the draws of ``sim``'s episode start
    (formation, plant, initial gust), by numpy alone: the number of raw draws they took is
    where the copy's stream (``sim.batch.state.stream[0]``) next outputs in the seed's raw
    sequence (the stream must be the seed's: an episode draws only from it)."""
    probe = np.random.default_rng()
    store_state(probe, sim.batch.state.stream[0])
    nxt = probe.bit_generator.random_raw(4)
    raw = np.random.default_rng(seed).bit_generator.random_raw(SEARCH + 4)
    hit = np.flatnonzero(
        (raw[:-3] == nxt[0]) & (raw[1:-2] == nxt[1]) & (raw[2:-1] == nxt[2]) & (raw[3:] == nxt[3])
    )
    assert len(hit) == 1, "the episode's stream is not default_rng(seed)'s"
    assert hit[0] > 0  # the episode drew something
    rng = np.random.default_rng(seed)
    rng.bit_generator.advance(int(hit[0]))
    return rng


def compare(scn, seed, duration, method, gusts=False):
    """Run the package and the reference; return (rollout, ref states, ref actions, ref)."""
    sim = episode(scn, seed)
    n_periods = max(1, int(round(duration / scn.control_period)))
    noise = None
    if gusts:
        assert scn.gust_sigma[1] > 0 and np.any(sim.gust != 0)
        # the loop draws one (N, 6) block per period, at its end, after the episode's draws
        rng = rng_after_episode(seed, sim)
        noise = np.stack([rng.standard_normal((scn.n_agents, 6)) for _ in range(n_periods)])
    else:
        assert not np.any(sim.gust)
    plant = sim.plant[0].copy()
    gust = sim.gust[0].copy()
    x0 = sim.x[0].copy()
    sim.advance(0, "ppc")  # no period: only PPC's memory rho_v(0) at the initial state
    rho_v0 = sim.memory("ppc")[0].copy()
    np.testing.assert_array_equal(sim.x[0], x0)
    # plant rows (PLANT): mass, inertia (3), A, omega_c, a1, a2, bias (6), gust sigma
    ref = Reference(scn, plant, gust, rho_v0, plant[:, 14])
    # rho_v(0) = gain |v(0) - v_des(0)| + offset (paper Sec. 5), from the reference's v_des
    vd0 = ref.vdes(x0[:, 0:3], euler_zyx(x0[:, 3:7]), 0.0)
    vel0 = np.concatenate([x0[:, 7:10], x0[:, 10:13]], axis=1)
    np.testing.assert_allclose(
        rho_v0, scn.rho_v0_gain * np.abs(vel0 - vd0) + scn.rho_v0_offset, rtol=1e-12
    )
    rx, ru = ref.run(x0, n_periods, method, noise)
    roll = ppc_marl.simulate(scn, controller="ppc", seed=seed, duration=duration, method=method)
    np.testing.assert_array_equal(roll.plant, plant)  # the same episode
    return roll, rx, ru, ref


def assert_same_trajectory(roll, rx, ru, ref):
    # every normalized error stayed strictly inside (the reference is the paper's law, no
    # boundary hold), and the package never held one either (paper_n4's velocity margin
    # does come down to about 2e-3 within these 50 ms)
    assert ref.min_margin > 0.0
    assert roll.stats["held_p"] == roll.stats["held_q"] == roll.stats["held_v"] == 0
    assert not roll.stats["diverged"]
    assert roll.p.shape == rx[..., 0:3].shape
    np.testing.assert_allclose(roll.t, np.arange(len(rx)) * roll.scenario.control_period)
    err = {
        "p": np.max(np.abs(roll.p - rx[..., 0:3])),
        "v": np.max(np.abs(roll.v - rx[..., 7:10])),
        "omega": np.max(np.abs(roll.omega - rx[..., 10:13])),
        "q": np.max(np.abs(wrap(roll.q - np.stack([euler_zyx(x[:, 3:7]) for x in rx])))),
    }
    assert max(err.values()) < TOL, err
    u_scale = max(1.0, float(np.max(np.abs(ru))))
    assert np.max(np.abs(roll.u - ru)) < TOL * u_scale, np.max(np.abs(roll.u - ru))


def nogust(name, **kw):
    return ppc_marl.load_scenario(name, gust_sigma=0.0, gust_clip=0.0, **kw)


# ---------------------------------------------------------------------- 1: vs the reference
def test_reference_plant_is_the_packages_rhs_at_a_random_state():
    """Sanity of the two plants side by side, before any closed loop (one evaluation)."""
    from ppc_marl.core.dynamics import rhs_at_time

    scn = ppc_marl.load_scenario("default")
    sim = episode(scn, 3)
    assert np.any(sim.gust != 0)
    rng = np.random.default_rng(7)
    x = sim.x[0].copy()
    x[:, 7:13] = rng.normal(0.0, 1.0, (scn.n_agents, 6))
    u = rng.normal(0.0, 5.0, (scn.n_agents, 6))
    out = np.zeros_like(x)
    rhs_at_time(x, u, 0.37, sim.plant[0], sim.gust[0], scn.gravity, out)
    ref = Reference(scn, sim.plant[0], sim.gust[0], np.ones((scn.n_agents, 6)))
    np.testing.assert_allclose(out, ref.rhs(x, u, 0.37), rtol=0, atol=1e-13)


def test_paper_n4_rk4_equals_reference():
    """The paper's scenario, its violent first 50 ms (500 RK4 steps at dt = 1e-4)."""
    scn = ppc_marl.load_scenario("paper_n4")
    assert scn.dt == 1e-4 and scn.gust_sigma[1] == 0
    roll, rx, ru, ref = compare(scn, 0, 0.05, "rk4")
    assert roll.stats["physics_steps"] == 500
    assert np.max(np.abs(ru)) > 10  # the near-collision start pushes hard
    assert_same_trajectory(roll, rx, ru, ref)


@pytest.mark.parametrize("method", ["rk4", "zoh"])
def test_default_without_gust_equals_reference(method):
    scn = nogust("default")
    roll, rx, ru, ref = compare(scn, 4, 1.0, method)
    assert roll.stats["physics_steps"] == 200
    # every evaluation of the law is counted: each of rk4's four stages, zoh's one a period
    expected_evals = 200 * 4 if method == "rk4" else 50
    assert roll.stats["controller_evaluations"] == expected_evals
    assert np.any(ref.par[:, 8:14] != 0) and np.any(ref.par[:, 4] != 0)  # bias, sinusoid on
    assert_same_trajectory(roll, rx, ru, ref)


@pytest.mark.parametrize("method", ["rk4", "zoh"])
def test_default_with_active_saturation_equals_reference(method):
    """Actuator limits low enough to clip (every stage in rk4, per period in zoh)."""
    scn = nogust("default", force_max=20.0, torque_max=10.0)
    roll, rx, ru, ref = compare(scn, 4, 1.0, method)
    assert roll.stats["saturated_components"] > 0
    assert np.any(np.abs(ru[..., 0:3]) == 20.0) or np.any(np.abs(ru[..., 3:6]) == 10.0)
    assert_same_trajectory(roll, rx, ru, ref)


def test_default_rk4_and_zoh_really_differ():
    """The two reference modes are not the same loop (else the zoh check proves little)."""
    scn = nogust("default")
    a = compare(scn, 4, 0.2, "rk4")[1]
    b = compare(scn, 4, 0.2, "zoh")[1]
    assert np.max(np.abs(a[..., 7:10] - b[..., 7:10])) > 1e-4


def test_random_tree_rk4_equals_reference():
    scn = ppc_marl.random_tree_scenario(7, seed=2, gust_sigma=0.0, gust_clip=0.0)
    assert scn.graph.max_degree >= 2  # a real tree, not a chain
    roll, rx, ru, ref = compare(scn, 1, 0.5, "rk4")
    assert_same_trajectory(roll, rx, ru, ref)


@pytest.mark.parametrize("method", ["rk4", "zoh"])
def test_default_with_gusts_equals_reference(method):
    """Gusts on: held per period, advanced by the exact OU step with the noise the
    reference draws from the seed's generator after the episode's draws."""
    scn = ppc_marl.load_scenario("default")
    roll, rx, ru, ref = compare(scn, 5, 0.3, method, gusts=True)
    assert_same_trajectory(roll, rx, ru, ref)
    # the gust really moved (else the noise would not have been checked)
    assert np.max(np.abs(ref.gust - episode(scn, 5).gust[0])) > 1e-3


# ---------------------------------------------------------------------- 2: parallel == serial
def _spy(monkeypatch, calls):
    """Record which kernel ``TeamSimulator.advance`` calls (and call it)."""
    for name in ("closed_loop", "closed_loop_parallel"):
        kern = getattr(simulator_module, name)

        def spy(*args, _kern=kern, _name=name):
            calls.append(_name)
            return _kern(*args)

        monkeypatch.setattr(simulator_module, name, spy)


def _run(sim, seeds, n_periods):
    sim.reset(seeds)
    assert np.any(sim.gust != 0)
    rec = sim.advance(n_periods, "ppc", "zoh", record_every=5)
    return dict(
        x=sim.x,
        counts=sim.counts,
        min_mp=sim.min_mp,
        min_mq=sim.min_mq,
        min_mv=sim.min_mv,
        min_d2=sim.min_d2,
        max_d2=sim.max_d2,
        gust=sim.gust,
        stream=sim.batch.state.stream,
        rho_v0=sim.memory("ppc"),
        t=sim.t,
        rec_x=rec.x,
        rec_u=rec.u,
        rec_t=rec.t,
    )


def test_parallel_kernel_equals_serial_bitwise(monkeypatch):
    scn = ppc_marl.load_scenario("default")
    assert PARALLEL_MIN_COPIES == 16
    batch, n_periods = 20, 25
    seeds = [99 + 3 * b for b in range(batch)]
    calls = []
    _spy(monkeypatch, calls)
    par = _run(TeamSimulator(scn, batch), seeds, n_periods)
    assert calls == ["closed_loop_parallel"]
    one = [_run(TeamSimulator(scn, 1), [s], n_periods) for s in seeds]
    assert calls[1:] == ["closed_loop"] * batch
    assert par["rec_x"].shape == (n_periods // 5 + 1, batch, scn.n_agents, 13)
    assert np.all(np.isfinite(par["rec_x"]))
    assert np.all(par["counts"][:, Count.STEPS] == n_periods * scn.substeps)
    # the copies differ from each other (so a copy mix-up would show)
    assert np.min(np.abs(np.diff(par["x"][:, :, 0:3], axis=0)).max(axis=(1, 2))) > 1e-3
    for key in par:
        if key.startswith("rec_"):  # (R, B, ...)
            ser = np.stack([o[key][:, 0] for o in one], axis=1)
        else:
            ser = np.stack([o[key][0] for o in one])
        np.testing.assert_array_equal(par[key], ser, err_msg=key)


# ---------------------------------------------------------------------- 3: episode starts
@pytest.mark.parametrize(
    "scn",
    [
        ppc_marl.load_scenario("default"),
        ppc_marl.random_tree_scenario(7, seed=2),
        ppc_marl.load_scenario("paper_n4"),
    ],
    ids=["default", "random_tree_n7", "paper_n4_explicit_formation"],
)
def test_batch_episode_start_equals_one_copy_and_env_resets(scn):
    """The compiled episode start of a batch (formation drawn, or given by the scenario)
    against one-copy starts of the same seeds, the ParallelEnv's ``reset(seed=s)`` and
    the batched env's copies seeded with ``seed_copies``."""
    seeds = [0, 1, 17, 12345]
    sim = TeamSimulator(scn, len(seeds))
    sim.reset([2024 + b for b in range(len(seeds))])  # an episode first, then overwritten
    sim.reset(seeds)
    env = ppc_marl.parallel_env(scn)
    venv = ppc_marl.FormationBatchEnv(scn, n_copies=len(seeds))
    venv.seed_copies(seeds)
    venv.reset()
    for b, s in enumerate(seeds):
        one = TeamSimulator(scn, 1)
        one.reset([s])
        np.testing.assert_array_equal(sim.x[b], one.x[0])
        np.testing.assert_array_equal(sim.plant[b], one.plant[0])
        np.testing.assert_array_equal(sim.gust[b], one.gust[0])
        np.testing.assert_array_equal(sim.batch.state.stream[b], one.batch.state.stream[0])
        np.testing.assert_array_equal(sim.batch.state.init[b], one.batch.state.init[0])
        mine, theirs = sim.initial_states[b], one.initial_states[0]
        for field in ("p", "q", "v", "omega"):
            np.testing.assert_array_equal(getattr(mine, field), getattr(theirs, field))
        env.reset(seed=s)
        eng = env.engine
        np.testing.assert_array_equal(eng.state.x[0], one.x[0])
        np.testing.assert_array_equal(eng.plant[0], one.plant[0])
        np.testing.assert_array_equal(eng.state.gust[0], one.gust[0])
        np.testing.assert_array_equal(eng.state.init[0], one.batch.state.init[0])
        np.testing.assert_array_equal(eng.state.stream[0], one.batch.state.stream[0])
        np.testing.assert_array_equal(venv.engine.state.x[b], one.x[0])
        np.testing.assert_array_equal(venv.engine.plant[b], one.plant[0])
        np.testing.assert_array_equal(venv.engine.state.gust[b], one.gust[0])
        np.testing.assert_array_equal(venv.engine.state.stream[b], one.batch.state.stream[0])
    assert np.all(sim.t == 0) and np.all(sim.batch.state.periods == 0)
    assert np.all(venv.engine.t == 0) and env.engine.t[0] == 0
    # the copies are distinct episodes (a copy mix-up would show)
    assert len({sim.plant[b].tobytes() for b in range(len(seeds))}) == len(seeds)
    env.close()
    venv.close()


def test_vec_env_reset_equals_one_copy_reset():
    """The vec env's reset: copy b seeded with s + b starts as a one-copy start of s + b."""
    pytest.importorskip("stable_baselines3", reason="the rl extra")
    venv = ppc_marl.SharedPolicyVecEnv("default", n_copies=3, seed=40)
    venv.reset()
    for b in range(3):
        one = TeamSimulator(venv.scenario, 1)
        one.reset([40 + b])
        eng = venv.engine
        np.testing.assert_array_equal(eng.state.x[b], one.x[0])
        np.testing.assert_array_equal(eng.plant[b], one.plant[0])
        np.testing.assert_array_equal(eng.state.gust[b], one.gust[0])
    venv.close()


def test_a_kernel_without_reference_counting_may_not_return_an_array():
    """Internal kernels run without numba's reference counting (``core.jit.kernel``): one
    that returns an array (even its own argument, which numba itself allows) would hand
    its caller a reference it never took, so compiling it is refused."""
    from ppc_marl.core.jit import kernel

    @kernel(internal=True)
    def same(a):
        return a

    @kernel
    def caller(a):
        return same(a).sum()

    with pytest.raises(TypeError, match="without reference counting"):
        caller(np.ones((2, 3)))

    @kernel(internal=True)
    def first_row_sum(a):
        row = a[0]  # a view, uncounted: fine, the caller owns ``a``
        return row.sum()

    @kernel
    def caller_ok(a):
        return first_row_sum(a)

    assert caller_ok(np.arange(6.0).reshape(2, 3)) == 3.0


def test_constant_arguments_do_not_make_more_specializations():
    """A kernel called with ``False`` and ``2`` (numba types them as literals) and with
    variables of the same types compiles once (``core.jit``): a copy per constant would
    recompile the env's episode start, its bookkeeping and more on every first use."""
    from ppc_marl.core.jit import kernel

    @kernel(internal=True)
    def pick(flag, col, a) -> float:
        return a[col] if flag else -a[col]

    @kernel
    def caller(flag, col, a) -> float:
        return pick(False, 2, a) + pick(True, 0, a) + pick(flag, col, a)

    a = np.arange(4.0)
    assert caller(True, 1, a) == -2.0 + 0.0 + 1.0  # hand values
    assert len(pick.signatures) == 1
    assert [str(t) for t in pick.signatures[0][:2]] == ["bool", "int64"]
