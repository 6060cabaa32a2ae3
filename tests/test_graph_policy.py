"""The permutation-invariant graph policy (ppc_marl.rl.graph_policy, issue 24 item 2):
slot order, padding contents and the number of slots have no effect; SB3 trains it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import ppc_marl
from ppc_marl.rl.graph_policy import (
    GraphFeaturesExtractor,
    GraphNet,
    graph_policy_kwargs,
    layout_for_size,
)
from ppc_marl.task.observation import OWN_SIZE, SLOT_SIZE, ObservationLayout

torch.set_num_threads(1)


def _net(seed: int, observe_position: bool = False) -> GraphNet:
    torch.manual_seed(seed)
    return GraphNet(observe_position, hidden=16, features_dim=8).double().eval()


def _obs(rng, layout: ObservationLayout, degree: int, batch: int = 3) -> np.ndarray:
    """Random observations with ``degree`` live slots first, the rest zero (as the env)."""
    o = np.zeros((batch, layout.size))
    own = layout.own
    for s in own.values():
        o[:, s] = rng.normal(size=(batch, s.stop - s.start))
    for k in range(degree):
        for name in ("rel_p", "e_q", "d_des", "e_p", "xi_p", "xi_q", "rho_p", "rho_q"):
            s = layout.slot(k, name)
            o[:, s] = rng.normal(size=(batch, s.stop - s.start))
        o[:, layout.slot(k, "mask")] = 1.0
    return o


def _slots(o, layout):
    return o[:, layout.own_size :].reshape(len(o), layout.n_slots, SLOT_SIZE)


def _run(net, o) -> np.ndarray:
    with torch.no_grad():
        return net(torch.as_tensor(o)).numpy()


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_slots=st.integers(1, 6),
    data=st.data(),
)
def test_permuting_the_slots_leaves_the_output_unchanged(seed, n_slots, data):
    rng = np.random.default_rng(seed)
    layout = ObservationLayout(n_slots)
    degree = data.draw(st.integers(1, n_slots))
    o = _obs(rng, layout, degree)
    perm = np.asarray(data.draw(st.permutations(range(n_slots))))
    p = o.copy()
    p[:, layout.own_size :] = _slots(o, layout)[:, perm].reshape(len(o), -1)
    net = _net(24201)
    np.testing.assert_allclose(_run(net, p), _run(net, o), rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    garbage=st.floats(-1e6, 1e6, allow_nan=False),
    nonfinite=st.sampled_from([None, np.nan, np.inf, -np.inf]),
)
def test_garbage_in_padded_slots_has_no_effect(seed, garbage, nonfinite):
    rng = np.random.default_rng(seed)
    layout = ObservationLayout(4)
    degree = int(rng.integers(1, 4))
    o = _obs(rng, layout, degree)
    g = o.copy()
    pad = _slots(g, layout)[:, degree:]  # a view into g
    pad[...] = garbage * rng.normal(size=pad.shape)
    if nonfinite is not None:
        pad[..., 3] = nonfinite
    pad[..., 0] = 0.0  # still padding: mask = 0
    net = _net(24202)
    out = _run(net, g)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, _run(net, o))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), extra=st.integers(1, 8))
def test_more_padding_slots_have_no_effect(seed, extra):
    rng = np.random.default_rng(seed)
    small = ObservationLayout(4)
    o = _obs(rng, small, int(rng.integers(1, 5)))
    big = np.zeros((len(o), small.size + extra * SLOT_SIZE))
    big[:, : small.size] = o
    net = _net(24203)
    # equal up to the summation order of the extra zeros
    np.testing.assert_allclose(_run(net, big), _run(net, o), rtol=0, atol=1e-12)


def test_the_output_depends_on_live_slots_and_own_fields():
    """Not trivially invariant: a live slot's content and the own fields matter."""
    rng = np.random.default_rng(24204)
    layout = ObservationLayout(4)
    o = _obs(rng, layout, 3)
    net = _net(24205)
    for where in (layout.slot(1, "e_p"), layout.own["v"]):
        c = o.copy()
        c[:, where] += 1.0
        assert np.abs(_run(net, c) - _run(net, o)).max() > 1e-6


def test_the_env_observations_are_invariant_under_a_relabelled_tree():
    """Real observations: one agent's slots reordered give the same features."""
    env = ppc_marl.parallel_env("star_n5")
    obs, _ = env.reset(seed=24206)
    o = np.asarray(obs["agent_0"], dtype=np.float64)[None]
    layout = env.layout
    s = _slots(o, layout)
    assert s[0, :, 0].tolist() == [1, 1, 1, 1]
    p = o.copy()
    p[:, layout.own_size :] = s[:, [2, 0, 3, 1]].reshape(1, -1)
    net = _net(24207)
    np.testing.assert_allclose(_run(net, p), _run(net, o), atol=1e-12)


def test_layout_for_size_and_bad_input():
    assert layout_for_size(OWN_SIZE + 4 * SLOT_SIZE) == ObservationLayout(4)
    assert layout_for_size(OWN_SIZE + 3 + 2 * SLOT_SIZE) == ObservationLayout(2, True)
    with pytest.raises(ValueError, match="observation size 20"):
        layout_for_size(20)
    with pytest.raises(ValueError, match="hidden must be an integer"):
        GraphNet(hidden=0)
    with pytest.raises(ValueError, match="observation width"):
        _net(1)(torch.zeros(2, OWN_SIZE + 5, dtype=torch.float64))
    with pytest.raises(ValueError, match="unknown options"):
        graph_policy_kwargs(width=3)
    with pytest.raises(ValueError, match="already name the extractor"):
        graph_policy_kwargs({"features_extractor_class": torch.nn.Identity})


def test_position_layout():
    net = _net(24208, observe_position=True)
    layout = ObservationLayout(4, True)
    o = _obs(np.random.default_rng(24209), layout, 2)
    assert _run(net, o).shape == (3, 8)


def test_sb3_ppo_trains_saves_and_loads_it(tmp_path):
    from stable_baselines3 import PPO

    venv = ppc_marl.SharedPolicyVecEnv("default", n_copies=2, seed=24210)
    kw = graph_policy_kwargs({"net_arch": [16]}, hidden=16, features_dim=16)
    model = PPO(
        "MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=24211, policy_kwargs=kw
    )
    assert isinstance(model.policy.features_extractor, GraphFeaturesExtractor)
    before = [p.detach().clone() for p in model.policy.features_extractor.parameters()]
    model.learn(total_timesteps=256)
    after = list(model.policy.features_extractor.parameters())
    assert any((a != b).any() for a, b in zip(after, before, strict=True))  # the encoder is trained
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    assert isinstance(loaded.policy.features_extractor, GraphFeaturesExtractor)
    obs = venv.reset()
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(a1, a2, atol=1e-6)
    venv.close()


def test_training_uses_it_for_every_baseline_it_fits(tmp_path):
    from ppc_marl.rl.training import _model, _policy_kwargs

    assert _policy_kwargs({"policy_kwargs": {"net_arch": [8]}}, "mlp") == {"net_arch": [8]}
    venv = ppc_marl.SharedPolicyVecEnv("default", n_copies=1, seed=24212)
    for algo in ("ppo", "ppo_lag", "residual_ppo", "sac", "dagger"):
        cfg = {"policy_kwargs": {"net_arch": [8]}, "graph": {"hidden": 8, "features_dim": 8}}
        model = _model(algo, venv, cfg, 24213, None, "default", "graph")
        pol = model.policy
        fe = pol.actor.features_extractor if hasattr(pol, "actor") else pol.features_extractor
        assert isinstance(fe, GraphFeaturesExtractor), algo
    venv.close()


def test_ppc_marl_train_offers_every_net():
    # the CLI's --net choices are written without importing torch: they must stay NETS
    from ppc_marl.cli import build_parser
    from ppc_marl.rl.graph_policy import NETS

    p = build_parser()
    assert p.parse_args(["train", "dagger", "--net", "graph"]).net == "graph"
    assert p.parse_args(["train", "ppo"]).net == "mlp"
    sub = next(a for a in p._subparsers._group_actions if a.choices).choices["train"]
    net = next(a for a in sub._actions if "--net" in a.option_strings)
    assert tuple(net.choices) == tuple(NETS)
