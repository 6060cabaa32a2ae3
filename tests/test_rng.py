"""The compiled PCG64 streams (``ppc_marl.core.rng``) against NumPy's own ``Generator``.

The reference is always ``np.random.default_rng``: every draw, and the stream state
after it, must be bit-identical.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppc_marl.core import rng as R
from ppc_marl.core.jit import kernel
from ppc_marl.core.records import PLANT
from ppc_marl.rollout.simulator import TeamSimulator
from ppc_marl.scenario import load_scenario

# the package's own compile decorator: its cache is keyed by the package's sources, so a
# change in rng.py can never leave these test kernels running stale machine code


@kernel
def _mixed(st, n, hi_int):
    out = np.empty((n, 4))
    for k in range(n):
        out[k, 0] = R.uniform(st, -2.0, 3.0)
        out[k, 1] = R.standard_normal(st)
        out[k, 2] = R.bounded_uint32(st, 1)
        out[k, 3] = R.bounded_uint32(st, hi_int)
    return out


@kernel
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
        ref[k] = (
            gen.uniform(-2, 3),
            gen.standard_normal(),
            gen.integers(0, 2),
            gen.integers(0, 7),
        )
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
        np.testing.assert_array_equal(
            _normals(row.copy(), 10), np.random.default_rng(s).standard_normal(10)
        )


def test_non_pcg64_generators_are_refused():
    with pytest.raises(TypeError, match="PCG64"):
        R.state_from(np.random.Generator(np.random.MT19937(0)))


def _numpy_plant(scn, g: np.random.Generator) -> np.ndarray:
    """One copy's team parameters (N, PLANT.width) drawn by NumPy, field after field over
    the agents: mass (N), inertia (N, 3), amp, freq, a1, a2 (N each), bias magnitudes
    (N, 6), bias signs (integers(0, 2), 0 -> negative), gust sigma (N)."""
    n = scn.n_agents
    ref = np.empty((n, PLANT.width))
    ref[:, PLANT.slice("mass")] = g.uniform(*scn.mass, n)[:, None]
    ref[:, PLANT.slice("inertia")] = g.uniform(*scn.inertia, (n, 3))
    for name, rng_ in (
        ("amp", scn.sinusoid_amplitude),
        ("freq", scn.sinusoid_frequency),
        ("a1", scn.sinusoid_a1),
        ("a2", scn.sinusoid_a2),
    ):
        ref[:, PLANT.slice(name)] = g.uniform(*rng_, n)[:, None]
    mag = g.uniform(*scn.bias, (n, 6))
    ref[:, PLANT.slice("bias")] = np.where(g.integers(0, 2, (n, 6)) == 1, mag, -mag)
    ref[:, PLANT.slice("gust_sigma")] = g.uniform(*scn.gust_sigma, n)[:, None]
    return ref


def test_plant_layout_is_the_documented_one():
    """mass, inertia (3), amp, freq, a1, a2, bias (6), gust_sigma: 15 columns."""
    starts = {k: PLANT.start(k) for k in PLANT.names}
    assert starts == dict(mass=0, inertia=1, amp=4, freq=5, a1=6, a2=7, bias=8, gust_sigma=14)
    assert PLANT.width == 15


@pytest.mark.parametrize("name", ["default", "paper_n4"])
@pytest.mark.parametrize("seeds", [[21], [21, 5, 9]])
def test_team_parameters_are_numpys_draws_in_the_documented_order(name, seeds):
    """An episode start draws, from copy ``b``'s ``default_rng(seeds[b])``: the formation
    (sampled scenarios only), the team parameters field by field, the initial gust; the
    same draws made by NumPy give the same plant, gust and final stream state."""
    scn = load_scenario(name)
    sim = TeamSimulator(scn, len(seeds))
    sim.reset(seeds)
    assert sim.plant.shape == (len(seeds), scn.n_agents, PLANT.width)
    for b, seed in enumerate(seeds):
        g = np.random.default_rng(seed)
        if scn.is_sampled:
            # the formation comes first; its own content is tested in test_scenario.py
            init = scn.sample_initial_state(g)
            got = sim.initial_states[b]
            for x, y in (
                (got.p, init.p),
                (got.q, init.q),
                (got.v, init.v),
                (got.omega, init.omega),
            ):
                np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_array_equal(sim.initial_states[b].p, scn.positions)
        np.testing.assert_array_equal(sim.plant[b], _numpy_plant(scn, g))
        # the bias magnitudes inside their range (the signs are tested below)
        bias = sim.plant[b][:, PLANT.slice("bias")]
        assert np.all((np.abs(bias) >= scn.bias[0]) & (np.abs(bias) <= scn.bias[1]))
        if scn.gust_sigma[1] > 0:
            sigma = sim.plant[b][:, PLANT.slice("gust_sigma")]
            ref_gust = np.clip(sigma * g.standard_normal((scn.n_agents, 6)), -1.0, 1.0)
            assert scn.gust_clip == 1.0
            np.testing.assert_array_equal(sim.gust[b], ref_gust)
        else:
            np.testing.assert_array_equal(sim.gust[b], 0.0)
        # and the compiled start leaves the stream where NumPy's draws leave it
        assert _as_generator(sim.batch.state.stream[b]).bit_generator.state == (
            g.bit_generator.state
        )


def test_default_scenario_draws_both_bias_signs_and_spread_parameters():
    """Guards against a reference that is trivially equal (e.g. all ranges collapsed)."""
    scn = load_scenario("default")
    sim = TeamSimulator(scn, 8)
    sim.reset(range(8))
    plant = sim.plant.reshape(-1, PLANT.width)
    bias = plant[:, PLANT.slice("bias")]
    assert (bias > 0).any() and (bias < 0).any()
    for col in range(PLANT.width):
        assert np.unique(plant[:, col]).size == plant.shape[0]  # no two agents alike
    mass = plant[:, PLANT.start("mass")]
    assert np.all((mass >= 1.0) & (mass <= 2.0))  # default.toml: mass = [1, 2]
