"""Performance functions and error transforms (paper Sec. 4.2-4.3) against hand values.

Every expected number below is computed by hand (or from the paper's closed form with
``math``), never read back from the package.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppc_marl.core.envelopes import (
    BOUNDARY_HOLD,
    clamp_open,
    edge_margins,
    eps_dist,
    eps_sym,
    in_band,
    margin_dist,
    margin_sym,
    r_dist,
    r_sym,
    rho_exp,
    rho_exp_array,
    rho_p_at,
    rho_p_floor,
    rho_p_normalized,
)

# ---------------------------------------------------------------------- rho(t)


@pytest.mark.parametrize(
    "t, rho0, rho_inf, rate, expected",
    [
        (0.0, 3.0, 1.0, 0.5, 3.0),
        (2.0, 3.0, 1.0, 0.5, 2.0 * math.exp(-1.0) + 1.0),
        (1.0, 1.5, 0.5, math.log(2.0), 1.0),  # half of the gap left after one half-life
        (50.0, 1.5, 0.5, 2.0, 0.5),  # 1.0 * exp(-100) is below double resolution of 0.5
        (0.25, 0.3, 0.3, 7.0, 0.3),  # constant envelope
    ],
)
def test_rho_exp_hand_values(t, rho0, rho_inf, rate, expected):
    assert rho_exp(t, rho0, rho_inf, rate) == pytest.approx(expected, rel=1e-14, abs=1e-15)


def test_rho_exp_is_decreasing_towards_its_floor():
    ts = np.linspace(0.0, 10.0, 101)
    vals = np.array([rho_exp(t, 2.0, 0.2, 0.7) for t in ts])
    assert np.all(np.diff(vals) < 0)
    assert np.all(vals > 0.2)


@pytest.mark.parametrize(
    "rho_p_inf, c_col, c_con, l_p",
    [(2.0, 3.0, 3.0, 0.3), (1.0, 5.25, 10.75, 1.0), (0.5, 4.0, 2.0, 2.5)],
)
def test_rho_p_normalized_limits(rho_p_inf, c_col, c_con, l_p):
    assert rho_p_normalized(0.0, rho_p_inf, c_col, c_con, l_p) == pytest.approx(1.0, rel=1e-15)
    floor = rho_p_inf / max(c_col, c_con)
    late = rho_p_normalized(1e3, rho_p_inf, c_col, c_con, l_p)
    assert late == pytest.approx(floor, rel=1e-14)
    # the steady-state squared-distance band is rho_p_inf: max(C) * rho_p(inf) = rho_p_inf
    assert max(c_col, c_con) * late == pytest.approx(rho_p_inf, rel=1e-14)


def test_rho_p_normalized_hand_point():
    # paper's simulation values: C_col = 5.25, C_con = 10.75, rho_p_inf = 1.075, l = 1
    # floor = 1.075 / 10.75 = 0.1; rho(1) = 0.9 e^-1 + 0.1
    val = rho_p_normalized(1.0, 1.075, 5.25, 10.75, 1.0)
    assert val == pytest.approx(0.9 * math.exp(-1.0) + 0.1, rel=1e-14)
    # same with the larger constant on the collision side: max() must pick C_col
    val = rho_p_normalized(2.0, 0.8, 8.0, 2.0, 0.5)
    assert val == pytest.approx(0.9 * math.exp(-1.0) + 0.1, rel=1e-14)


def test_rho_p_at_from_its_floor_hand_values():
    # rho_p(t) = (1 - floor) exp(-l_p t) + floor
    assert rho_p_at(0.0, 0.1, 1.0) == 1.0
    assert rho_p_at(1.0, 0.1, 1.0) == pytest.approx(0.9 * math.exp(-1.0) + 0.1, rel=1e-14)
    assert rho_p_at(2.0, 0.25, math.log(2.0)) == pytest.approx(0.75 / 4.0 + 0.25, rel=1e-14)
    assert rho_p_at(1e3, 0.4, 0.5) == pytest.approx(0.4, rel=1e-14)


def test_rho_p_floor_is_rho_p_inf_over_the_larger_constant():
    # per edge: 1.075 / max(5.25, 10.75) = 0.1, 0.8 / max(8, 2) = 0.1, 2 / max(3, 3) = 2/3
    floor = rho_p_floor([1.075, 0.8, 2.0], np.array([5.25, 8.0, 3.0]), np.array([10.75, 2.0, 3.0]))
    np.testing.assert_allclose(floor, [0.1, 0.1, 2.0 / 3.0], rtol=1e-14)
    # the one definition: rho_p_normalized's late value is that floor
    for k, (rpi, cc, cn) in enumerate(((1.075, 5.25, 10.75), (0.8, 8.0, 2.0), (2.0, 3.0, 3.0))):
        late = rho_p_normalized(1e3, rpi, cc, cn, 1.0)
        assert late == pytest.approx(floor[k], rel=1e-14)
        assert rho_p_at(0.7, floor[k], 1.3) == pytest.approx(
            rho_p_normalized(0.7, rpi, cc, cn, 1.3), rel=1e-15
        )


def test_rho_exp_array_hand_values_and_broadcasting():
    t = np.array([0.0, 2.0, 50.0])
    np.testing.assert_allclose(
        rho_exp_array(t, 3.0, 1.0, 0.5),
        [3.0, 2.0 * math.exp(-1.0) + 1.0, 2.0 * math.exp(-25.0) + 1.0],
        rtol=1e-14,
    )
    # per-edge parameters broadcast against a column of times: (T, 1) x (M,) -> (T, M)
    out = rho_exp_array(
        t[:, None], np.array([1.5, 0.3]), np.array([0.5, 0.3]), np.array([2.0, 7.0])
    )
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out[:, 1], 0.3, rtol=1e-15)  # constant envelope
    np.testing.assert_allclose(out[:, 0], [1.5, math.exp(-4.0) + 0.5, 0.5], rtol=1e-14)


# ---------------------------------------------------------------------- transforms


def test_eps_dist_and_r_dist_hand_values():
    # xi = 1, C_col = 2, C_con = 3: ln((1 + 1/2) / (1 - 1/3)) = ln(1.5 / (2/3)) = ln(9/4)
    assert eps_dist(1.0, 2.0, 3.0) == pytest.approx(math.log(9.0 / 4.0), rel=1e-14)
    # r = (2 + 3) / ((2 + 1)(3 - 1)) = 5/6
    assert r_dist(1.0, 2.0, 3.0) == pytest.approx(5.0 / 6.0, rel=1e-14)
    # xi = -1.5, C_col = 2, C_con = 3: ln(0.25 / 1.5) = ln(1/6); r = 5 / (0.5 * 4.5) = 20/9
    assert eps_dist(-1.5, 2.0, 3.0) == pytest.approx(math.log(1.0 / 6.0), rel=1e-14)
    assert r_dist(-1.5, 2.0, 3.0) == pytest.approx(20.0 / 9.0, rel=1e-14)
    # at zero error: eps = 0, r = 1/C_col + 1/C_con
    assert eps_dist(0.0, 2.0, 3.0) == 0.0
    assert r_dist(0.0, 2.0, 3.0) == pytest.approx(1.0 / 2.0 + 1.0 / 3.0, rel=1e-14)


def test_eps_sym_and_r_sym_hand_values():
    assert eps_sym(0.5) == pytest.approx(math.log(3.0), rel=1e-14)  # ln(1.5 / 0.5)
    assert r_sym(0.5) == pytest.approx(8.0 / 3.0, rel=1e-14)  # 2 / 0.75
    assert eps_sym(-0.8) == pytest.approx(math.log(0.2 / 1.8), rel=1e-14)
    assert r_sym(-0.8) == pytest.approx(2.0 / 0.36, rel=1e-14)
    assert eps_sym(0.0) == 0.0
    assert r_sym(0.0) == 2.0
    # eps_sym = 2 artanh(xi)
    for xi in (-0.99, -0.3, 0.1, 0.7, 0.999):
        assert eps_sym(xi) == pytest.approx(2.0 * math.atanh(xi), rel=1e-12)


@pytest.mark.parametrize("c_col, c_con", [(2.0, 3.0), (5.25, 10.75), (3.0, 3.0), (9.0, 0.5)])
def test_r_dist_is_derivative_of_eps_dist(c_col, c_con):
    h = 1e-6
    for frac in (-0.95, -0.5, -0.1, 0.0, 0.2, 0.6, 0.95):
        xi = frac * (c_con if frac > 0 else c_col)
        fd = (eps_dist(xi + h, c_col, c_con) - eps_dist(xi - h, c_col, c_con)) / (2 * h)
        assert r_dist(xi, c_col, c_con) == pytest.approx(fd, rel=1e-6)
        assert r_dist(xi, c_col, c_con) > 0  # increasing transform


def test_r_sym_is_derivative_of_eps_sym():
    h = 1e-7
    for xi in (-0.97, -0.6, -0.2, 0.0, 0.35, 0.8, 0.97):
        fd = (eps_sym(xi + h) - eps_sym(xi - h)) / (2 * h)
        assert r_sym(xi) == pytest.approx(fd, rel=1e-6)
        assert r_sym(xi) >= 2.0


def test_transforms_odd_and_zero_at_zero():
    for xi in (0.01, 0.3, 0.77, 0.999):
        assert eps_sym(-xi) == pytest.approx(-eps_sym(xi), rel=1e-14)
        assert r_sym(-xi) == pytest.approx(r_sym(xi), rel=1e-14)
        # symmetric distance interval: odd; asymmetric: mirror identity
        assert eps_dist(-xi, 2.5, 2.5) == pytest.approx(-eps_dist(xi, 2.5, 2.5), rel=1e-13)
        assert eps_dist(-xi, 2.0, 3.0) == pytest.approx(-eps_dist(xi, 3.0, 2.0), rel=1e-13)
    assert eps_sym(0.0) == 0.0
    assert eps_dist(0.0, 5.25, 10.75) == 0.0
    # sign: positive error -> positive transformed error
    assert eps_dist(0.1, 2.0, 3.0) > 0 > eps_dist(-0.1, 2.0, 3.0)


def test_transforms_blow_up_at_the_bounds():
    c_col, c_con = 2.0, 3.0
    prev_hi = prev_lo = prev_s = 0.0
    for k in range(2, 11, 2):
        d = 10.0**-k
        x_hi, x_lo, x_s = c_con - d, -c_col + d, 1.0 - d
        hi = eps_dist(x_hi, c_col, c_con)
        lo = eps_dist(x_lo, c_col, c_con)
        s = eps_sym(x_s)
        # by hand, with the distance to the bound that double precision actually holds
        # (the transforms are ill-conditioned there: ~1e-16 / d absolute rounding):
        # eps_p(C_con - a) = ln((1 + (C_con - a)/C_col) C_con / a),
        # eps_p(-C_col + b) = ln((b / C_col) / (1 + (C_col - b)/C_con)), eps(1 - c) = ln((2 - c)/c)
        a_, b_, c_ = c_con - x_hi, x_lo + c_col, 1.0 - x_s
        assert hi == pytest.approx(math.log((1 + x_hi / c_col) * c_con / a_), abs=1e-4)
        assert lo == pytest.approx(math.log((b_ / c_col) / (1 - x_lo / c_con)), abs=1e-4)
        assert s == pytest.approx(math.log((1.0 + x_s) / c_), abs=1e-4)
        assert hi > prev_hi and lo < prev_lo and s > prev_s
        prev_hi, prev_lo, prev_s = hi, lo, s
    assert prev_hi > 20 and prev_lo < -20 and prev_s > 20
    assert r_sym(1.0 - 1e-12) > 1e11
    assert r_dist(c_con - 1e-12, c_col, c_con) > 1e11
    assert r_dist(-c_col + 1e-12, c_col, c_con) > 1e11


# ---------------------------------------------------------------------- clamp_open


def test_boundary_hold_is_small_positive():
    assert 0 < BOUNDARY_HOLD < 1e-3


@pytest.mark.parametrize("lo, hi", [(-1.0, 1.0), (-2.0, 3.0), (-5.25, 10.75)])
def test_clamp_open_holds_at_the_bound(lo, hi):
    pad = BOUNDARY_HOLD * (hi - lo)
    # inside: unchanged, not flagged
    for xi in (0.0, lo + 2 * pad, hi - 2 * pad, 0.5 * (lo + hi), 0.3 * hi):
        val, held = clamp_open(xi, lo, hi)
        assert val == xi and not held
    # at or beyond the upper bound
    for xi in (hi, hi - 0.5 * pad, hi + 1.0, 1e300, math.inf):
        val, held = clamp_open(xi, lo, hi)
        assert held
        assert val == pytest.approx(hi - pad, rel=1e-15)
        assert lo < val < hi
    # at or beyond the lower bound
    for xi in (lo, lo + 0.5 * pad, lo - 1.0, -1e300, -math.inf):
        val, held = clamp_open(xi, lo, hi)
        assert held
        assert val == pytest.approx(lo + pad, rel=1e-15)
        assert lo < val < hi
    # NaN: held at zero error (no push; every interval here contains 0), flagged
    val, held = clamp_open(math.nan, lo, hi)
    assert held
    assert val == 0.0


def test_clamped_transform_is_finite():
    for xi in (1.0, 2.0, math.inf, -math.inf, math.nan, -1.0):
        held_xi, held = clamp_open(xi, -1.0, 1.0)
        assert held
        assert math.isfinite(eps_sym(held_xi)) and math.isfinite(r_sym(held_xi))
    for xi in (3.0, -2.0, 10.0, math.nan):
        held_xi, held = clamp_open(xi, -2.0, 3.0)
        assert held
        assert math.isfinite(eps_dist(held_xi, 2.0, 3.0))
        assert math.isfinite(r_dist(held_xi, 2.0, 3.0))
    # the held value is BOUNDARY_HOLD * width inside: eps(1 - 2e-6) = ln((2 - 2e-6) / 2e-6)
    held_xi, _ = clamp_open(1.0, -1.0, 1.0)
    pad = 2.0 * BOUNDARY_HOLD
    assert eps_sym(held_xi) == pytest.approx(math.log((2.0 - pad) / pad), rel=1e-9)


# ---------------------------------------------------------------------- margins


def test_margin_dist_hand_values_and_signs():
    assert margin_dist(0.0, 2.0, 3.0) == 1.0
    assert margin_dist(1.0, 2.0, 3.0) == pytest.approx(2.0 / 3.0, rel=1e-15)  # min(1.5, 2/3)
    assert margin_dist(-1.0, 2.0, 3.0) == pytest.approx(0.5, rel=1e-15)  # min(0.5, 4/3)
    assert margin_dist(3.0, 2.0, 3.0) == pytest.approx(0.0, abs=1e-15)  # at C_con
    assert margin_dist(-2.0, 2.0, 3.0) == pytest.approx(0.0, abs=1e-15)  # at -C_col
    assert margin_dist(3.3, 2.0, 3.0) < 0  # beyond connectivity
    assert margin_dist(-2.2, 2.0, 3.0) < 0  # beyond collision
    assert margin_dist(2.9, 2.0, 3.0) > 0 and margin_dist(-1.9, 2.0, 3.0) > 0


def test_margin_sym_hand_values_and_signs():
    assert margin_sym(0.0) == 1.0
    assert margin_sym(0.25) == 0.75
    assert margin_sym(-0.25) == 0.75
    assert margin_sym(1.0) == 0.0
    assert margin_sym(-1.0) == 0.0
    assert margin_sym(1.5) == -0.5
    assert margin_sym(-1.5) == -0.5


def test_edge_margins_hand_values():
    # e_p = 1.5 m^2 against rho_p = 0.5: xi = 3, C = (2, 6): min(1 + 3/2, 1 - 3/6) = 0.5;
    # e_q = (0.1, -0.3, 0.2) against rho_q = 0.4: 1 - 0.3/0.4 = 0.25
    mp, mq = edge_margins(1.5, 0.1, -0.3, 0.2, 0.5, 0.4, 2.0, 6.0)
    assert mp == pytest.approx(0.5, rel=1e-15)
    assert mq == pytest.approx(0.25, rel=1e-14)
    # collision side: e_p = -0.75, rho_p = 0.5: xi = -1.5, min(1 - 1.5/2, 1 + 1.5/6) = 0.25
    mp, mq = edge_margins(-0.75, 0.0, 0.0, 0.0, 0.5, 0.4, 2.0, 6.0)
    assert mp == pytest.approx(0.25, rel=1e-15) and mq == 1.0
    # outside: both negative (xi = 4 > C_con = 3; |e_q| = 0.6 > rho_q = 0.4)
    mp, mq = edge_margins(2.0, 0.6, 0.0, 0.0, 0.5, 0.4, 2.0, 3.0)
    assert mp == pytest.approx(1.0 - 4.0 / 3.0, rel=1e-14)
    assert mq == pytest.approx(-0.5, rel=1e-14)


@pytest.mark.parametrize(
    "e_p, q",
    [
        (math.nan, (0.0, 0.0, 0.0)),
        (math.inf, (0.0, 0.0, 0.0)),
        (-math.inf, (0.0, 0.0, 0.0)),
        (0.0, (math.nan, 0.0, 0.0)),
        (0.0, (0.0, math.inf, 0.0)),
        (0.0, (0.0, 0.0, -math.inf)),
    ],
)
def test_edge_margins_of_a_non_finite_error_are_minus_inf(e_p, q):
    mp, mq = edge_margins(e_p, *q, 0.5, 0.4, 2.0, 3.0)
    if math.isfinite(e_p):
        assert mp == 1.0
    else:
        assert mp == -math.inf
    if all(math.isfinite(v) for v in q):
        assert mq == 1.0
    else:
        assert mq == -math.inf


def test_in_band_hand_values():
    # |e_p| <= rho_p_inf = 0.2 and every |e_q,n| <= rho_q_inf = 0.1, bounds included
    assert in_band(0.0, 0.0, 0.0, 0.0, 0.2, 0.1)
    assert in_band(0.2, 0.1, -0.1, 0.1, 0.2, 0.1)
    assert in_band(-0.2, -0.1, 0.05, 0.0, 0.2, 0.1)
    assert not in_band(0.21, 0.0, 0.0, 0.0, 0.2, 0.1)
    assert not in_band(-0.21, 0.0, 0.0, 0.0, 0.2, 0.1)
    for k in range(3):
        q = [0.0, 0.0, 0.0]
        q[k] = -0.11
        assert not in_band(0.0, *q, 0.2, 0.1)
    assert not in_band(math.nan, 0.0, 0.0, 0.0, 0.2, 0.1)
    assert not in_band(0.0, 0.0, math.nan, 0.0, 0.2, 0.1)
