"""Closed-loop behaviour: PPC's guarantees, the integrators against scipy, determinism.

Methods (``ppc_marl.rollout.simulate``): ``"rk4"`` fixed-step RK4 with the controller at
every stage, ``"zoh"`` the controller held per control period, ``"continuous"`` the
adaptive Dormand-Prince 5(4) that never holds a normalized error at its bound and ends
the run at a true envelope exit, ``"solve_ivp"`` scipy's reference.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.cli import main as cli_main
from ppc_marl.rollout.metrics import DENSE_MAX_BODIES, pairwise_collisions, settling_time


@pytest.fixture(scope="module")
def paper_roll():
    return ppc_marl.simulate("paper_n4", controller="ppc", seed=0, method="rk4")


def test_paper_n4_rk4_holds_every_envelope(paper_roll):
    r = paper_roll
    m = r.metrics
    # margins are tracked at every one of the 100,000 physics steps
    assert r.stats["physics_steps"] == 100_000
    assert m["envelopes_held"] and m["velocity_envelopes_held"]
    assert m["min_margin_p"] > 0 and m["min_margin_q"] > 0 and m["min_margin_v"] > 0
    assert m["collision_steps"] == 0 and m["connectivity_loss_steps"] == 0
    assert m["any_pair_collision_samples"] == 0
    assert m["held_at_bound"] == 0 and not m["diverged"]
    # the recorded samples agree: inside (-C_col rho_p, C_con rho_p) and |e_q| < rho_q
    assert np.all(r.e_p > r.lower_p) and np.all(r.e_p < r.upper_p)
    assert np.all(np.abs(r.e_q) < r.rho_q[..., None])
    assert np.all(np.abs(r.e_v) < r.rho_v)
    # the formation is reached: final errors inside the steady-state band
    scn = r.scenario
    assert np.all(np.abs(r.e_p[-1]) < scn.rho_p_inf)
    assert np.all(np.abs(r.e_q[-1]) < scn.rho_q_inf[:, None])
    # the relation the formation reaches is q_l - q_m -> q_des (PAPER-NOTES 1)
    rel = r.q[-1, scn.edges[:, 0]] - r.q[-1, scn.edges[:, 1]]
    np.testing.assert_allclose(rel, scn.q_des, atol=scn.rho_q_inf[0])


def test_paper_n4_initial_conditions_as_in_paper_notes(paper_roll):
    r = paper_roll
    # edge 1-3 starts at xi_p = -5.0 against -C_col = -5.25 (PAPER-NOTES 7)
    assert r.xi_p[0, 2] == pytest.approx(-5.0)
    assert r.scenario.c_col[2] == pytest.approx(5.25)
    # rho_v(0) = 2 |e_v(0)| + 0.5 reaches about 58 for agents 2 and 4 (1-based)
    assert 50 < r.rho_v[0, 1].max() < 65
    assert 50 < r.rho_v[0, 3].max() < 65


@pytest.mark.parametrize("case", range(10))
def test_ppc_holds_on_random_trees(case):
    rng = np.random.default_rng(1000 + case)
    n = int(rng.integers(3, 31))
    scn = ppc_marl.random_tree_scenario(n, seed=case, duration=5.0)
    roll = ppc_marl.simulate(scn, controller="ppc", seed=case, method="zoh")
    plant = roll.plant  # (N, PLANT.width): mass, inertia (3), A, omega_c, a1, a2, bias (6), ...
    # masses, inertias and disturbances are random and nonzero
    assert np.ptp(plant[:, 0]) > 0 and np.ptp(plant[:, 1:4]) > 0
    assert np.abs(plant[:, 4]).max() > 0 and np.abs(plant[:, 8:14]).max() > 0
    m = roll.metrics
    assert m["envelopes_held"], (n, m["min_margin_p"], m["min_margin_q"])
    assert m["velocity_envelopes_held"], (n, m["min_margin_v"])
    assert m["collision_steps"] == 0 and m["connectivity_loss_steps"] == 0


def test_rk4_closed_loop_converges_to_solve_ivp_at_fourth_order():
    dur = 0.5
    ref = ppc_marl.simulate("paper_n4", duration=dur, method="solve_ivp", rtol=1e-12, atol=1e-12)
    errs = []
    for dt in (1e-4, 5e-5, 2.5e-5):
        scn = ppc_marl.load_scenario("paper_n4", dt=dt)
        a = ppc_marl.simulate(scn, duration=dur, method="rk4")
        np.testing.assert_allclose(a.t, ref.t)
        errs.append(np.abs(a.v[-1] - ref.v[-1]).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.5), (errs, orders)
    assert errs[-1] < 1e-7


def test_solve_ivp_with_gusts_matches_rk4():
    # gusts are held per control period in both; default's physics step is 5 ms
    a = ppc_marl.simulate("default", seed=3, duration=1.0, method="rk4")
    b = ppc_marl.simulate(
        "default", seed=3, duration=1.0, method="solve_ivp", rtol=1e-10, atol=1e-10
    )
    assert b.scenario.gust_sigma[1] > 0
    np.testing.assert_allclose(a.t, b.t)
    np.testing.assert_allclose(a.p, b.p, atol=1e-5)
    np.testing.assert_allclose(a.v, b.v, atol=1e-4)


def test_solve_ivp_event_stops_at_envelope_exit():
    # without control the team falls and the envelopes are left
    a = ppc_marl.simulate("default", controller="zero", seed=1, duration=4.0, method="rk4")
    assert not a.metrics["envelopes_held"]
    t_exit = a.stats["first_violation_time"]
    b = ppc_marl.simulate("default", controller="zero", seed=1, duration=4.0, method="solve_ivp")
    assert b.t[-1] == pytest.approx(t_exit, abs=2 * a.scenario.dt)
    assert b.t[-1] < 4.0


def test_adaptive_continuous_matches_tight_solve_ivp():
    """The adaptive method at its default tolerances against scipy at 1e-10 on the
    paper's violent start (a seed used nowhere else: other team parameters)."""
    a = ppc_marl.simulate("paper_n4", seed=31337, duration=0.5, method="continuous")
    b = ppc_marl.simulate(
        "paper_n4", seed=31337, duration=0.5, method="solve_ivp", rtol=1e-10, atol=1e-10
    )
    np.testing.assert_array_equal(a.plant, b.plant)  # the same episode
    assert a.metrics["envelopes_held"] and b.metrics["envelopes_held"]
    assert not a.exits and not b.exits
    np.testing.assert_allclose(a.t, b.t)
    assert a.t[-1] == pytest.approx(0.5)
    np.testing.assert_allclose(a.p, b.p, rtol=0, atol=1e-6)
    assert a.stats["physics_steps"] > 0


def test_adaptive_continuous_never_holds_at_a_bound():
    r = ppc_marl.simulate("paper_n4", controller="ppc", seed=0, duration=1.0, method="continuous")
    assert r.stats["held_p"] + r.stats["held_q"] + r.stats["held_v"] == 0
    assert r.metrics["held_at_bound"] == 0
    assert not r.metrics["diverged"] and not r.stats["exited"]
    assert r.t[-1] == pytest.approx(1.0)
    assert r.stats["physics_steps"] > 0


@pytest.mark.parametrize("method", ["continuous", "solve_ivp"])
def test_leaving_an_envelope_is_reported_and_ends_the_run(method):
    """With 20 N of force PPC cannot keep paper_n4's envelopes: the run ends at the exit."""
    scn = ppc_marl.load_scenario("paper_n4", force_max=20.0)
    duration = 1.0
    r = ppc_marl.simulate(scn, controller="ppc", seed=0, duration=duration, method=method)
    m = r.metrics
    assert not m["envelopes_held"] or not m["velocity_envelopes_held"]
    assert r.exits
    for e in r.exits:
        assert 0.0 <= e["time"] <= r.t[-1] + 1e-12
        assert e["level"] in ("p", "q", "v")
        if e["level"] == "v":
            assert e["edge"] is None and 0 <= e["agent"] < scn.n_agents
        else:
            assert e["agent"] is None and 0 <= e["edge"] < scn.n_edges
        assert e["margin"] <= 0.0
    first = r.exits[0]
    assert r.t[-1] < duration
    assert r.t[-1] == pytest.approx(first["time"], abs=1e-12)
    assert r.stats["exited"]
    assert np.all(np.isfinite(r.p)) and np.all(np.isfinite(r.u))


def test_adaptive_and_solve_ivp_find_the_same_exit():
    scn = ppc_marl.load_scenario("paper_n4", force_max=20.0)
    a = ppc_marl.simulate(scn, seed=0, duration=1.0, method="continuous")
    b = ppc_marl.simulate(scn, seed=0, duration=1.0, method="solve_ivp", rtol=1e-10, atol=1e-10)
    ea, eb = a.exits[0], b.exits[0]
    assert (ea["level"], ea["edge"], ea["agent"]) == (eb["level"], eb["edge"], eb["agent"])
    assert ea["time"] == pytest.approx(eb["time"], abs=1e-6)


def test_zoh_and_rk4_differ_but_agree_at_fine_period():
    scn = ppc_marl.load_scenario("default", control_period=0.005)
    a = ppc_marl.simulate(scn, seed=2, duration=1.0, method="rk4")
    b = ppc_marl.simulate(scn, seed=2, duration=1.0, method="zoh")
    assert np.abs(a.p - b.p).max() > 0
    # one-step hold at dt: first-order difference, small at 5 ms
    np.testing.assert_allclose(a.p, b.p, atol=5e-3)


def test_seeded_rollouts_are_reproducible_and_seed_dependent():
    a = ppc_marl.simulate("default", seed=5, duration=1.0, method="zoh")
    b = ppc_marl.simulate("default", seed=5, duration=1.0, method="zoh")
    c = ppc_marl.simulate("default", seed=6, duration=1.0, method="zoh")
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.u, b.u)
    assert np.abs(a.p[0] - c.p[0]).max() > 1e-3


def test_gradient_baseline_runs_without_guarantee_bookkeeping_errors():
    r = ppc_marl.simulate("default", controller="gradient", seed=0, method="zoh")
    assert np.all(np.isfinite(r.p)) and np.all(np.isfinite(r.u))
    # the relative formation improves from its start
    err0 = np.abs(r.distance[0] - r.scenario.d_des).max()
    err1 = np.abs(r.distance[-1] - r.scenario.d_des).max()
    assert err1 < err0


def test_settling_time_on_hand_values():
    t = np.arange(6.0)
    assert settling_time(t, np.array([0, 0, 1, 0, 1, 1], bool)) == 4.0
    assert settling_time(t, np.ones(6, bool)) == 0.0
    assert settling_time(t, np.array([1, 1, 1, 1, 1, 0], bool)) == np.inf


def test_pairwise_collisions_on_hand_values_and_both_paths():
    """Two unit spheres 1.9 m apart touch, 2.1 m apart do not; a NaN sample is skipped;
    the dense path (few bodies) and the k-d tree path count the same samples."""
    r = np.ones(3)
    far = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0]])
    near = far.copy()
    near[1] = [0.0, 1.9, 0]
    apart = far.copy()
    apart[1] = [0.0, 2.1, 0]
    nan = near.copy()
    nan[2, 0] = np.nan
    assert pairwise_collisions(np.stack([far, near, apart, nan, near]), r) == 2
    rng = np.random.default_rng(7)
    n = DENSE_MAX_BODIES + 1
    p = rng.uniform(0.0, 12.0, size=(40, n, 3))
    radius = rng.uniform(0.2, 0.6, size=n)
    dense = pairwise_collisions(p[:, :-1], radius[:-1])  # N = DENSE_MAX_BODIES: dense
    brute = sum(
        any(
            np.linalg.norm(f[a] - f[b]) <= radius[a] + radius[b]
            for a in range(n - 1)
            for b in range(a + 1, n - 1)
        )
        for f in p[:, :-1]
    )
    assert 0 < dense == brute < 40
    tree = pairwise_collisions(p, radius)  # one body more: the k-d tree
    brute = sum(
        any(
            np.linalg.norm(f[a] - f[b]) <= radius[a] + radius[b]
            for a in range(n)
            for b in range(a + 1, n)
        )
        for f in p
    )
    assert tree == brute


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="controller"):
        ppc_marl.simulate("default", controller="lqr")
    with pytest.raises(ValueError, match="method"):
        ppc_marl.simulate("default", method="euler")
    with pytest.raises(ValueError, match="duration"):
        ppc_marl.simulate("default", duration=-1.0)


def test_rollout_csv_has_named_columns(tmp_path, paper_roll):
    path = tmp_path / "traj.csv"
    paper_roll.to_csv(path)
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "t"
    for name in ("p_0_x", "q_3_psi", "u_1_tz", "e_p_2", "rho_q_0", "e_q_1_theta", "dist_0"):
        assert name in header
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (paper_roll.n_samples, len(header))


def test_cli_paper_writes_figures_and_csv(tmp_path, capsys):
    rc = cli_main(["paper", "--out", str(tmp_path), "--duration", "1.0"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "every envelope held" in out
    for f in (
        "fig2_distance_errors.png",
        "fig3_orientation_errors.png",
        "fig4_distances.png",
        "fig5_velocity_errors.png",
        "fig6_inputs.png",
        "trajectory.csv",
        "metrics.json",
    ):
        assert (tmp_path / f).stat().st_size > 1000 or f == "metrics.json"


def test_cli_render_writes_an_animated_gif(tmp_path):
    from PIL import Image

    out = tmp_path / "episode.gif"
    rc = cli_main(["render", "default", "--steps", "20", "--every", "10", "--out", str(out)])
    assert rc == 0
    im = Image.open(out)
    # the reset frame, then one every 10 steps
    assert im.n_frames == 3
    assert im.size == (480, 480)


def test_paper_figures_draw_every_agent_and_write_pngs(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from ppc_marl.viz.plotting import paper_figures, plot_inputs, plot_velocity_errors

    roll = ppc_marl.simulate("paper_n4", duration=0.05)
    made = paper_figures(roll, tmp_path)
    figures = (
        (2, "distance_errors"),
        (3, "orientation_errors"),
        (4, "distances"),
        (5, "velocity_errors"),
        (6, "inputs"),
    )
    assert [p.name for p in made] == [f"fig{k}_{s}.png" for k, s in figures]
    for p in made:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    n = roll.scenario.n_agents
    for fn, per_axis in ((plot_velocity_errors, 9), (plot_inputs, 3)):  # lines per panel
        fig = fn(roll)
        axes = fig.axes
        assert len(axes) == 2 * n
        assert [a.get_title(loc="left") for a in axes[::2]] == [f"agent_{i}" for i in range(n)]
        assert all(len(a.get_lines()) == per_axis for a in axes)
        matplotlib.pyplot.close(fig)
