"""The sufficient control period T* (:func:`ppc_marl.sampling_bound`) and its constants.

Seeds 99_400-99_499 are used nowhere else in the suite.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ppc_marl
from ppc_marl.controllers import ppc_sd
from ppc_marl.controllers.reach import edge_coefficients, reach_bounds
from ppc_marl.controllers.sampled_bound import DriftBounds, funnel_floor
from ppc_marl.controllers.sampling_period import edge_condition, velocity_feasible


def test_funnel_floor_stays_below_the_funnel_on_the_period():
    # the exact exponential on a fine grid, shrinking and rising funnels alike
    rng = np.random.default_rng(99_400)
    s = np.linspace(0.0, 1.0, 201)
    for _ in range(200):
        rho0, rho_inf = rng.uniform(0.1, 5.0, 2)
        rate, period = rng.uniform(0.1, 5.0), rng.uniform(0.001, 0.2)
        exact = (rho0 - rho_inf) * np.exp(-rate * period * s) + rho_inf
        line = (1 - s) * rho0 + s * funnel_floor(rho0, rho_inf, rate, period)
        assert np.all(line <= exact + 1e-12)


@pytest.mark.parametrize("n", [3, 5, 8, 16])
def test_edge_condition_against_the_path_graphs_spectrum(n):
    # a path of n agents: edge Laplacian eigenvalues 2 - 2 cos(k pi / n), k = 1 .. n-1
    scn = ppc_marl.load_scenario("chain_n8").replace(n_agents=n, edges=None, topology="chain")
    got = edge_condition(scn)
    lo, hi = 2 - 2 * math.cos(math.pi / n), 2 + 2 * math.cos(math.pi / n)
    assert got["lambda_min"] == pytest.approx(lo)
    assert got["cond"] == pytest.approx(hi / lo)
    spread = math.sqrt(n - 1) * scn.attitude_spread
    assert got["orientation_ratio"] == pytest.approx(math.sqrt(hi / lo) * spread / scn.rho_q0[0])


def test_edge_condition_of_a_star():
    # k leaves: L_e = I + 11^T, eigenvalues 1 (k - 1 times) and k + 1
    got = edge_condition(ppc_marl.load_scenario("star_n5"))
    assert got["cond"] == pytest.approx(5.0)


def test_velocity_feasible_at_the_hand_derived_threshold():
    # one known mass and inertia, no gyroscopic term: the certified set for e = +-f rho is
    # not empty iff its width 2 rho_end / T - 2 D is positive, smallest at the smallest
    # funnel radius min(offset, rho_inf) = offset (1 < 1.5 on default): D* = f offset / T
    scn = ppc_marl.load_scenario("default").replace(mass=(1.5, 1.5), inertia=(0.7, 0.7))
    f, T = 0.5, scn.control_period
    threshold = f * scn.rho_v0_offset / T
    for d, want in ((0.99 * threshold, True), (1.01 * threshold, False)):
        drift = DriftBounds(d * 1.5, d * 0.7, 0.0, 0.0, 1.5, 0.7)
        ok, _ = velocity_feasible(scn, drift, 0.0, f)
        assert ok is want


def _ppc_sd_references(scn, r):
    """``ppc_sd``'s references along a rollout, from its relative states (its own law on
    arrays: :func:`edge_coefficients`, checked against hand values above)."""
    par = ppc_sd.pack(scn)
    tails, heads = scn.edges[:, 0], scn.edges[:, 1]
    rel = r.p[:, tails] - r.p[:, heads]
    g = edge_coefficients(r.e_p, r.rho_p, par, scn.c_col, scn.c_con, scn.d_des)
    v_des = np.zeros_like(r.v)
    np.add.at(v_des, (slice(None), tails), -g[..., None] * rel)
    np.add.at(v_des, (slice(None), heads), g[..., None] * rel)
    h = edge_coefficients(r.e_q, r.rho_q[..., None], par)
    b = np.zeros_like(r.v)
    np.add.at(b, (slice(None), tails), h)
    np.add.at(b, (slice(None), heads), -h)
    phi, theta = r.q[..., 0], r.q[..., 1]
    w_des = -np.stack(
        [
            b[..., 0] - np.sin(theta) * b[..., 2],
            np.cos(phi) * b[..., 1] + np.sin(phi) * np.cos(theta) * b[..., 2],
            -np.sin(phi) * b[..., 1] + np.cos(phi) * np.cos(theta) * b[..., 2],
        ],
        axis=-1,
    )
    return v_des, w_des


def _simulated_maxima(name, seed):
    scn = ppc_marl.load_scenario(name)
    r = ppc_marl.simulate(scn, controller="ppc_sd", seed=seed, method="zoh")
    v_des, w_des = _ppc_sd_references(scn, r)
    dt = np.diff(r.t)[:, None, None]
    return {
        "speed": float(np.max(np.linalg.norm(r.v, axis=-1))),
        "body_rate": float(np.max(np.linalg.norm(r.omega, axis=-1))),
        "position": float(np.max(np.abs(r.p))),
        "v_des": float(np.max(np.linalg.norm(v_des, axis=-1))),
        "v_des_rate": float(np.max(np.linalg.norm(np.diff(v_des, axis=0) / dt, axis=-1))),
        "omega_des": float(np.max(np.abs(w_des))),
        "omega_des_rate": float(np.max(np.abs(np.diff(w_des, axis=0) / dt))),
    }


def test_edge_coefficients_against_hand_values():
    scn = ppc_marl.load_scenario("default")
    par = ppc_sd.pack(scn)  # T = 20 ms, deg_max 2: caps 0.25 / 0.06 inside, 1 / 0.06 on a bound
    # distance, C = 3, d = 2, rho = 1, xi = 0.3: at 20 ms the cap binds, lo e / (4 r^2)
    lo, hi = 0.25 / 0.06, 1.0 / 0.06
    got = edge_coefficients(np.array(0.3), 1.0, par, 3.0, 3.0, 2.0)
    assert got == pytest.approx(lo * 0.3 / (4 * 4.3))
    # at 5 ms (caps 4x higher: 0.290) PPC's own 2 r eps / rho = 2 * 6 / (3.3 * 2.7) ln(1.1 / 0.9)
    fast = ppc_sd.pack(scn.replace(control_period=0.005))
    want = 2 * 6 / (3.3 * 2.7) * np.log(1.1 / 0.9)
    assert edge_coefficients(np.array(0.3), 1.0, fast, 3.0, 3.0, 2.0) == pytest.approx(want)
    # xi = 2.9 (margin 1/30): the cap, rate = hi - (hi - lo) m / 0.5
    rate = hi - (hi - lo) * (1 / 30) / 0.5
    got = edge_coefficients(np.array(2.9), 1.0, par, 3.0, 3.0, 2.0)
    assert got == pytest.approx(rate * 2.9 / (4 * (4 + 2.9)))
    # orientation at rho = 0.5, xi = 0.1: r eps / rho = 2 / 0.99 ln(1.1 / 0.9) / 0.5 = 0.8107
    # against the cap 0.5 * lo * 0.05 = 0.104: the cap
    assert edge_coefficients(np.array(0.05), 0.5, par) == pytest.approx(0.5 * lo * 0.05)
    # at rho = 1.5, xi = 0.01: PPC's 2 / (1 - 1e-4) ln(1.01 / 0.99) / 1.5 = 0.02667 < cap
    want = 2 / (1 - 1e-4) * np.log(1.01 / 0.99) / 1.5
    assert edge_coefficients(np.array(0.015), 1.5, par) == pytest.approx(want)


@pytest.mark.parametrize("name", ["default", "star_n5"])
def test_reach_bounds_exceed_what_simulation_shows(name):
    bounds = reach_bounds(ppc_marl.load_scenario(name))
    for seed in (99_410, 99_411):
        seen = _simulated_maxima(name, seed)
        for key, value in seen.items():
            assert value <= getattr(bounds, key), (key, value, getattr(bounds, key))


def test_sampling_bound_reports_what_limits_it():
    b = ppc_marl.sampling_bound("default")
    assert b.period == 0.0 and not b.inside
    assert b.certificate_width < 0.0
    assert "velocity certificate infeasible" in b.limited_by and "edge level" in b.limited_by
    assert "T_u = 0.045" in ppc_marl.sampling_bound("default", "ppc").limited_by
    with pytest.raises(ValueError, match="controller"):
        ppc_marl.sampling_bound("default", "gradient")
    with pytest.raises(ValueError, match="disturbance_scale"):
        ppc_marl.sampling_bound("default", disturbance_scale=-1.0)
    with pytest.raises(ValueError, match="pitch_max"):
        ppc_marl.sampling_bound("default", pitch_max=2.0)


def test_guarantee_map_draws_what_is_proven(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ppc_marl.viz.plotting import _draw_proven, _proven_periods, guarantee_map_figure

    scn = ppc_marl.load_scenario("default")
    periods, scales = [0.01, 0.02, 0.04, 0.08, 0.16], [0.0, 1.0]
    proven = _proven_periods(scn, scales)
    assert proven["T_u"] == pytest.approx(0.045) and proven["T*"] == {0.0: 0.0, 1.0: 0.0}
    fig, ax = plt.subplots()
    _draw_proven(ax, "ppc", periods, scales, proven)
    # T_u = 45 ms between the 40 ms (row 2) and 80 ms (row 3) rows, on a log scale
    (line,) = ax.lines
    assert line.get_ydata()[0] == pytest.approx(2 + math.log(45 / 40) / math.log(2))
    fig2, ax2 = plt.subplots()
    _draw_proven(ax2, "shield(zero)", periods, scales, proven)
    assert not ax2.lines and "no period proven" in ax2.texts[0].get_text()
    plt.close(fig)
    plt.close(fig2)
    rows = [
        {"policy": p, "control_period": t, "disturbance_scale": s, "violation_rate": 0.0}
        for p in ("ppc", "ppc_sd") for t in periods for s in scales
    ]  # fmt: skip
    assert guarantee_map_figure(rows, tmp_path / "map.png", scn).stat().st_size > 0
