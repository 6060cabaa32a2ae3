"""The sampled-data law ``ppc_sd`` and the shield (issue 25).

Seeds 99_100-99_999 are used nowhere else in the suite.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppc_marl
from ppc_marl.controllers import controller, ppc_sd
from ppc_marl.controllers.sampled_bound import certified_interval
from ppc_marl.evaluation.judge import _scaled_disturbance
from ppc_marl.policies import ControllerPolicy, ZeroPolicy


def _at(name: str, period: float, scale: float = 1.0):
    base = ppc_marl.load_scenario(name)
    over = _scaled_disturbance(base, scale)
    over["control_period"] = period
    return base.replace(**over)


# ------------------------------------------------------------------- ppc_sd's design
def test_pack_validates_options():
    scn = ppc_marl.load_scenario("default")
    with pytest.raises(TypeError, match="kappa_v"):
        ppc_sd.pack(scn, kappa=0.3)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="kappa_edge"):
            ppc_sd.pack(scn, kappa_edge=bad)
    with pytest.raises(ValueError, match="beta"):
        ppc_sd.pack(scn, beta=1.0)  # the sampled PI loop needs beta < 1


def test_gains_follow_the_period_and_the_stated_bounds():
    # hand-derived: the velocity cap is kappa_v m_min / T, the edge cap kappa / (T (deg + 1))
    scn = ppc_marl.load_scenario("default")
    for T in (0.02, 0.08):
        p = ppc_sd.pack(scn.replace(control_period=T), kappa_v=0.5, kappa_edge=0.3)
        gains = p.agent[:, ppc_sd.A_GAIN : ppc_sd.A_GAIN + 6]
        np.testing.assert_allclose(gains[:, :3], 0.5 * scn.mass[0] / T)
        np.testing.assert_allclose(gains[:, 3:], 0.5 * scn.inertia[0] / T)
        assert p.edge_rate_max == pytest.approx(0.3 / (T * (scn.graph.max_degree + 1)))
        assert p.edge_rate_boundary == pytest.approx(1.0 / (T * (scn.graph.max_degree + 1)))
        assert p.weight_ff == pytest.approx(0.5 * sum(scn.mass) * scn.gravity)


def test_boundary_rate_rises_to_the_bound():
    lo, hi, m0 = 2.0, 6.0, 0.5
    assert ppc_sd.boundary_rate(0.9, lo, hi, m0) == lo
    assert ppc_sd.boundary_rate(m0, lo, hi, m0) == lo
    assert ppc_sd.boundary_rate(0.25, lo, hi, m0) == pytest.approx(4.0)
    assert ppc_sd.boundary_rate(0.0, lo, hi, m0) == hi
    assert ppc_sd.boundary_rate(-1.0, lo, hi, m0) == hi


def test_integral_action_advances_once_per_period():
    # a caller evaluating the law twice at one time (a continuous-time reference) must not
    # advance the integral twice
    env = ppc_marl.parallel_env(scenario=_at("default", 0.02))
    pol = ControllerPolicy(env, "ppc_sd")
    obs, _ = env.reset(seed=99_100)
    a0 = pol.act(obs)
    obs, *_ = env.step(a0)
    pol.act(obs)
    integral = pol.memory[:, ppc_sd.M_INT : ppc_sd.M_INT + 6].copy()
    pol.act(obs)  # the same observation (same time) again
    np.testing.assert_array_equal(pol.memory[:, ppc_sd.M_INT : ppc_sd.M_INT + 6], integral)
    obs, *_ = env.step(pol.act(obs))
    pol.act(obs)
    assert not np.array_equal(pol.memory[:, ppc_sd.M_INT : ppc_sd.M_INT + 6], integral)


def test_ppc_sd_is_registered_and_judged_by_default():
    assert controller("ppc_sd").own_envelope
    assert "ppc_sd" in ppc_marl.controllers.default_policies()


@pytest.mark.parametrize(("period", "scale"), [(0.08, 8.0), (0.08, 1.0), (0.02, 4.0)])
def test_ppc_sd_holds_where_ppc_does_not(period, scale):
    # PPC leaves an envelope in every one of these episodes at 80 ms; the sampled-data law
    # holds them all (the measurement: PPC held 0 % of default's episodes at 80 ms)
    scn = _at("default", period, scale)
    sd = ppc_marl.evaluate("ppc_sd", scn, 20, 99_200)
    assert all(r["envelopes_held"] for r in sd.episodes), sd.violations[:3]
    if period == 0.08:
        ppc = ppc_marl.evaluate("ppc", scn, 20, 99_200)
        assert not any(r["envelopes_held"] for r in ppc.episodes)


def test_ppc_sd_final_error_at_20ms_within_twice_ppcs():
    scn = ppc_marl.load_scenario("default")
    sd = ppc_marl.evaluate("ppc_sd", scn, 20, 99_300).summary
    ppc = ppc_marl.evaluate("ppc", scn, 20, 99_300).summary
    assert sd["envelopes_held"] == 1.0
    assert sd["final_distance_error"] <= 2.0 * ppc["final_distance_error"]


# ------------------------------------------------------------------- the certificate
def test_certified_interval_against_hand_derived_values():
    # e' = u/m + bias + delta; m in [1, 2], |delta| <= 1, rho_end = 1, T = 0.1, e = 0:
    # u/m < (1 - 0)/0.1 - 0 - 1 = 9 for every m -> u < 9 (m = 1 binds for u > 0);
    # u/m > (-1 - 0)/0.1 - 0 + 1 = -9 -> u > -9
    ok, lo, hi = certified_interval(0.0, 1.0, 0.1, 1.0, 2.0, 0.0, 1.0, 100.0)
    assert ok and lo == pytest.approx(-9.0) and hi == pytest.approx(9.0)
    # gravity as the bias: u/m must exceed -10 + 9.81 + 1 = 0.81 -> u > 0.81 * m_hi = 1.62
    ok, lo, hi = certified_interval(0.0, 1.0, 0.1, 1.0, 2.0, -9.81, 1.0, 100.0)
    assert ok and lo == pytest.approx(2 * (-10 + 9.81 + 1)) and hi == pytest.approx(19.81 - 1)
    # the actuator limit cuts it; a too-large drift empties it
    assert certified_interval(0.0, 1.0, 0.1, 1.0, 2.0, -9.81, 1.0, 1.0)[0] is False
    assert certified_interval(0.0, 1.0, 0.1, 1.0, 2.0, 0.0, 11.0, 100.0)[0] is False


def test_certified_interval_keeps_the_error_inside_for_every_mass():
    # simulate e' = u/m + bias + delta with u at the interval's ends and the worst delta
    rng = np.random.default_rng(99_400)
    for _ in range(200):
        e, rho = rng.uniform(-0.9, 0.9), 1.0
        T, m_lo, m_hi = 0.05, 1.0, 2.0
        bias, drift = rng.uniform(-10, 10), rng.uniform(0, 3)
        ok, lo, hi = certified_interval(e, rho, T, m_lo, m_hi, bias, drift, np.inf)
        if not ok:
            continue
        for u in (lo + 1e-9 * abs(lo), hi - 1e-9 * abs(hi), 0.5 * (lo + hi)):
            for m in (m_lo, m_hi, 1.5):
                for d in (-drift, drift):
                    assert abs(e + T * (u / m + bias + d)) <= rho + 1e-9


# ------------------------------------------------------------------- the shield
def test_shield_validates_its_options():
    with pytest.raises(ValueError, match="edge_margin"):
        ppc_marl.shield("zero", edge_margin=1.2)
    with pytest.raises(ValueError, match="release"):
        ppc_marl.shield("zero", release=0.5)
    with pytest.raises(ValueError, match="never hand back"):
        ppc_marl.shield("zero", edge_margin=0.8, release=1.5)
    with pytest.raises(TypeError):
        ppc_marl.shield("zero", margin=0.3)
    with pytest.raises(ValueError, match="already shielded"):
        ppc_marl.shield(ppc_marl.shield("zero"))


def test_shield_is_decentralized():
    # agent i's shielded action depends on its own observation only: two shields driven in
    # lockstep, one of them seeing a non-neighbour's observation perturbed at every step,
    # give agent i the same action at every step (also after the shield acted on it)
    scn = ppc_marl.load_scenario("chain_n8")
    env = ppc_marl.parallel_env(scenario=scn)
    i, j = 0, 5
    assert j not in scn.graph.neighbours(i)
    sh = ppc_marl.shield(ZeroPolicy(env)).bind(env)
    twin = ppc_marl.shield(ZeroPolicy(env)).bind(env)
    rng = np.random.default_rng(99_501)
    obs, _ = env.reset(seed=99_500)
    acted_on_i = 0
    for _ in range(60):
        rows = np.array([obs[a] for a in env.agents], dtype=np.float64)
        other = rows.copy()
        other[j, :3] += rng.normal(0.0, 0.5, 3)  # the non-neighbour's velocity
        a, _ = sh.predict(rows)
        b, _ = twin.predict(other)
        np.testing.assert_array_equal(a[i], b[i])
        acted_on_i += bool(sh.active[i])
        obs, *_ = env.step(dict(zip(env.agents, a, strict=True)))
        if not env.agents:
            break
    assert acted_on_i > 0


#: Every shipped scenario, zero and random actions behind the shield. paper_n4 (an edge
#: starting at a normalized margin of 0.05) and random_n1024 (hub-hub orientation edges in
#: the tree's slow modes) were strict xfails with ppc_sd's kappa_edge = 0.5; with 0.25 both
#: hold.
SHIELDED_CASES = [
    (name, inner) for name in ppc_marl.scenario_names() for inner in ("zero", "random")
]


@pytest.mark.parametrize(("name", "inner"), SHIELDED_CASES)
def test_shielded_zero_and_random_hold_every_envelope(name, inner):
    # unshielded, zero force and random actions leave the envelopes within the first
    # seconds on every shipped scenario; behind the shield they hold them
    scn = ppc_marl.load_scenario(name)
    episodes = 1 if scn.n_agents > 200 else 3
    rep = ppc_marl.evaluate(ppc_marl.shield(inner), scn, episodes, 99_600)
    assert rep.summary["envelopes_held"] == 1.0, rep.violations[:3]
    assert 0.0 < rep.summary["shield_activity"] <= 1.0
    raw = ppc_marl.evaluate(inner, scn, episodes, 99_600)
    assert raw.summary["envelopes_held"] == 0.0


def test_shield_reports_activity_and_specs():
    rep = ppc_marl.evaluate("shield:zero", "default", 2, 99_700)
    assert rep.policy == "shield(zero)" and rep.kind.startswith("shielded")
    act = [r["shield_activity"] for r in rep.episodes]
    assert all(0.0 < a <= 1.0 for a in act)
    plain = ppc_marl.evaluate("ppc", "default", 2, 99_700)
    assert all(np.isnan(r["shield_activity"]) for r in plain.episodes)
    assert np.isnan(plain.summary["shield_activity"])


# ------------------------------------------------------------------- PPC's limit
def test_ppc_unstable_period_against_hand_derived_values_and_simulation():
    from ppc_marl.controllers.sampled_bound import ppc_unstable_period

    scn = ppc_marl.load_scenario("default")
    tu = ppc_unstable_period(scn)
    # default: gamma 25, rho_v_inf 1.5, m_min 1 -> k = 100 / 2.25, T_u = 2 / k = 45 ms;
    # rho_omega_inf 3, I_min 0.5 -> T_u = 2 * 0.5 * 9 / 100 = 90 ms
    assert tu.translational == pytest.approx(0.045)
    assert tu.rotational == pytest.approx(0.09)
    assert tu.period == pytest.approx(0.045)
    # below T_u PPC holds, well above it it never does (seeds of this file)
    below = ppc_marl.evaluate("ppc", _at("default", 0.03), 10, 99_800)
    above = ppc_marl.evaluate("ppc", _at("default", 0.08), 10, 99_800)
    assert below.summary["envelopes_held"] == 1.0
    assert above.summary["envelopes_held"] == 0.0


def test_check_prints_the_sampling_note(capsys):
    from ppc_marl.cli import main

    assert main(["check", "default", "--skip-env", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "T_u = 45 ms" in out and "below it" in out
    assert "no sufficient period T* is proven (velocity certificate infeasible" in out


def test_shield_keeps_the_team_off_the_euler_singularity():
    # a policy turning the whole team in pitch grows no relative error, but the env ends
    # the episode at the Euler singularity; the shield takes over near it
    def spin(rows):
        a = np.zeros((rows.shape[0], 6))
        a[:, 4] = 0.2
        return a

    spin.batched = True
    raw = ppc_marl.evaluate(spin, "default", 3, 99_900)
    assert raw.summary["envelopes_held"] == 0.0 and raw.summary["singular"] > 0.5
    rep = ppc_marl.evaluate(ppc_marl.shield(spin), "default", 3, 99_900)
    assert rep.summary["singular"] == 0.0 and rep.summary["envelopes_held"] == 1.0
