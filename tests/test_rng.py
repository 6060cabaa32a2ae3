"""The compiled PCG64 streams (``ppc_marl.rng``) against NumPy's own ``Generator``.

The reference is always ``np.random.default_rng``: every draw, and the stream state
after it, must be bit-identical.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from ppc_marl import rng as R
from ppc_marl.dynamics import TeamParameters
from ppc_marl.sampling import sample_team
from ppc_marl.scenario import load_scenario


@njit(cache=True)
def _mixed(st, n, hi_int):
    out = np.empty((n, 4))
    for k in range(n):
        out[k, 0] = R.uniform(st, -2.0, 3.0)
        out[k, 1] = R.standard_normal(st)
        out[k, 2] = R.bounded_uint32(st, 1)
        out[k, 3] = R.bounded_uint32(st, hi_int)
    return out


@njit(cache=True)
def _normals(st, n):
    out = np.empty(n)
    for k in range(n):
        out[k] = R.standard_normal(st)
    return out


@pytest.mark.parametrize("seed", [0, 1, 7, 2**40 + 3])
def test_interleaved_draws_equal_numpys(seed):
    gen = np.random.default_rng(seed)
    st = R.state_from(gen)
    got = _mixed(st, 500, 6)
    ref = np.empty((500, 4))
    for k in range(500):
        ref[k] = (gen.uniform(-2, 3), gen.standard_normal(), gen.integers(0, 2),
                  gen.integers(0, 7))  # fmt: skip
    np.testing.assert_array_equal(got, ref)
    # the state after the draws is NumPy's too (including the buffered 32-bit half)
    assert gen.bit_generator.state == _as_generator(st).bit_generator.state


def test_a_million_normals_cover_the_ziggurat_tail():
    gen = np.random.default_rng(3)
    got = _normals(R.state_from(gen), 1_000_000)
    np.testing.assert_array_equal(got, gen.standard_normal(1_000_000))
    assert np.abs(got).max() > 4.0  # the tail branch (layer 0) was taken


def _as_generator(st) -> np.random.Generator:
    gen = np.random.default_rng(0)
    R.store_state(gen, st)
    return gen


def test_store_state_hands_the_stream_back_to_numpy():
    gen = np.random.default_rng(11)
    twin = np.random.default_rng(11)
    st = R.state_from(gen)
    _mixed(st, 3, 4)
    R.store_state(gen, st)
    twin.uniform(size=3)  # the same 12 draws by NumPy
    for _ in range(3):
        twin.standard_normal(), twin.integers(0, 2), twin.integers(0, 5)
    np.testing.assert_array_equal(gen.standard_normal(5), twin.standard_normal(5))


def test_seeded_states_rows_are_default_rng_streams():
    seeds = [5, 6, 1000]
    states = R.seeded_states(seeds)
    assert states.shape == (3, R.STATE_SIZE) and states.dtype == np.uint64
    for row, s in zip(states, seeds, strict=True):
        np.testing.assert_array_equal(_normals(row.copy(), 10),
                                      np.random.default_rng(s).standard_normal(10))  # fmt: skip


def test_non_pcg64_generators_are_refused():
    with pytest.raises(TypeError, match="PCG64"):
        R.state_from(np.random.Generator(np.random.MT19937(0)))


def test_team_parameters_are_numpys_draws_in_the_documented_order():
    """``sample_team`` against the same draws made by NumPy, field by field."""
    scn = load_scenario("default")
    batch, n = 3, scn.n_agents
    team = TeamParameters.sample(scn, np.random.default_rng(21), batch)
    g = np.random.default_rng(21)
    ref = np.empty((batch, n, 14))
    ref[..., 0] = g.uniform(*scn.mass, (batch, n))
    ref[..., 1:4] = g.uniform(*scn.inertia, (batch, n, 3))
    for col, rng_ in ((4, scn.sinusoid_amplitude), (5, scn.sinusoid_frequency),
                      (6, scn.sinusoid_a1), (7, scn.sinusoid_a2)):  # fmt: skip
        ref[..., col] = g.uniform(*rng_, (batch, n))
    mag = g.uniform(*scn.bias, (batch, n, 6))
    ref[..., 8:] = np.where(g.integers(0, 2, (batch, n, 6)) == 1, mag, -mag)
    sigma = g.uniform(*scn.gust_sigma, (batch, n))
    np.testing.assert_array_equal(team.params, ref)
    np.testing.assert_array_equal(team.gust_sigma, sigma)
    # and the compiled kernel leaves the stream where NumPy's draws leave it
    st = R.state_from(np.random.default_rng(21))
    par, sig = np.empty((batch, n, 14)), np.empty((batch, n))
    ranges = [np.asarray(r, dtype=float) for r in (scn.mass, scn.inertia,
              scn.sinusoid_amplitude, scn.sinusoid_frequency, scn.sinusoid_a1, scn.sinusoid_a2,
              scn.bias, scn.gust_sigma)]  # fmt: skip
    sample_team(st, par, sig, *ranges)
    assert _as_generator(st).bit_generator.state == g.bit_generator.state
