"""Scenario checks: validation at load time plus PPC closed-loop runs on sampled episodes.

``check_scenario`` is what ``ppc-marl check my.toml`` runs; the test suite runs it on
every file in ``envs/``.
"""

from __future__ import annotations

import numpy as np

from .core.records import Count
from .rollout.simulator import TeamSimulator
from .scenario import InitialState, Scenario, load_scenario

__all__ = ["ENV_GROUPS", "EnvCheckError", "check_env", "check_scenario"]


def check_scenario(
    target: str | Scenario, episodes: int = 5, seed: int = 0, duration: float | None = None
) -> str:
    """Validate a scenario and run PPC on ``episodes`` seeded episodes of it.

    The controller runs as the scenario intends it: in continuous time (the adaptive
    method) for a continuous-time scenario (``dt <= 1e-4``, as the paper's), else sampled
    at the control period. Raises ``ValueError`` naming the episode and the envelope when
    PPC leaves an envelope or the state diverges; returns a one-line summary otherwise.

    Parameters
    ----------
    target : str or Scenario
        A scenario name, a ``.toml`` path or a scenario.
    episodes : int
        Episodes run (seeds ``seed, seed + 1, ...``), at least 1; a scenario with an
        explicit formation runs one.
    seed : int
        Seed of the first episode.
    duration : float, optional
        Seconds simulated (rounded to whole control periods, at least one); default the
        scenario's ``duration``.

    Returns
    -------
    str
        A one-line summary: team size, episodes, the method and the smallest normalized
        margins of the distance, orientation and velocity envelopes.

    Raises
    ------
    ValueError
        If ``episodes`` is not an integer >= 1, the scenario is invalid, the state
        diverges, or PPC leaves an envelope (naming the episode and the edge or agent).
    """
    scn = load_scenario(target) if not isinstance(target, Scenario) else target
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    method = "continuous" if scn.dt <= 1e-4 else "zoh"
    n_periods = scn.n_steps if duration is None else max(1, round(duration / scn.control_period))
    batch = episodes if scn.is_sampled else 1
    sim = TeamSimulator(scn, batch)
    sim.reset([seed + b for b in range(batch)])
    sim.advance(n_periods, "ppc", method)
    for b in range(batch):
        if sim.counts[b, Count.DIVERGED]:
            raise ValueError(f"{scn.name}: episode {b}: the state diverged under PPC")
        for label, arr, what in (
            ("distance", sim.min_mp[b], "edge"),
            ("orientation", sim.min_mq[b], "edge"),
            ("velocity", sim.min_mv[b], "agent"),
        ):
            worst = int(np.argmin(arr))
            if arr[worst] <= 0:
                raise ValueError(
                    f"{scn.name}: episode {b}: PPC ({method}) left the {label} envelope of "
                    f"{what} {worst} (normalized margin {arr[worst]:.4g})"
                )
    return (
        f"N={scn.n_agents}, M={scn.n_edges}, {batch} episode(s), PPC ({method}) held every "
        f"envelope; smallest margins p {sim.min_mp.min():.3f}, q {sim.min_mq.min():.3f}, "
        f"v {sim.min_mv.min():.3f}"
    )


class EnvCheckError(AssertionError):
    """A breach found by :func:`check_env`; the message names the check and the agent."""


def _fail(check: str, msg: str):
    raise EnvCheckError(f"check_env [{check}]: {msg}")


def _episode(par, seed: int, policy=None, max_steps: int | None = None):
    """Run one episode with seeded random actions (or ``policy``); record everything."""
    obs, infos = par.reset(seed=seed)
    rng = np.random.default_rng(seed + 12345)
    rec = [("reset", obs, infos)]
    steps = 0
    while par.agents and (max_steps is None or steps < max_steps):
        if policy is None:
            acts = {a: rng.uniform(-1, 1, 6).astype(np.float32) for a in par.agents}
            acts = {
                a: np.where(np.isinf(par.action_space(a).high), 0.0, v).astype(np.float32)
                for a, v in acts.items()
            }
        else:
            acts = policy.act(obs)
        out = par.step(acts)
        obs = out[0]
        rec.append(("step", *out))
        steps += 1
    return rec


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b or (a != a and b != b)


#: Contract groups of :func:`check_env`, in the order they run.
ENV_GROUPS = ("pettingzoo", "determinism", "spaces", "reward", "locality")


def check_env(
    env,
    *,
    seed: int = 0,
    num_cycles: int = 200,
    render: bool = True,
    groups: tuple[str, ...] | list[str] | None = None,
) -> dict:
    """Run the ecosystem's env tests and stricter ones on a ppc_marl ParallelEnv.

    Parameters
    ----------
    env : FormationParallelEnv
        The env (or a wrapper of it); fresh copies of it are checked, not ``env`` itself.
    seed : int
        Seed of the checked episodes.
    num_cycles : int
        Episode length of PettingZoo's tests (capped by the env's ``max_cycles``).
    render : bool
        Run PettingZoo's ``render_test`` (``rgb_array`` only where there is no display).
    groups : sequence of str, optional
        The contract groups to run (default all, see ``ENV_GROUPS``):

        ``pettingzoo``
            ``parallel_api_test``, ``api_test`` on the AEC form, ``render_test``,
            ``max_cycles_test`` and ``state_test``.
        ``determinism``
            Two envs reset with one seed give the same whole trajectory; another seed
            gives another first observation (sampled scenarios).
        ``spaces``
            Over a full episode of seeded random actions: observations inside their
            space with its dtype and shape, finite; rewards Python ``float`` and
            terminations ``bool``.
        ``reward``
            The ``reward_<term>`` values of every info sum to the reward; ``cost`` is a float.
        ``locality``
            Perturbing a non-neighbour's initial state leaves an agent's first
            observation and PPC action unchanged.

    Returns
    -------
    dict
        One entry per group run, saying what was checked.

    Raises
    ------
    EnvCheckError
        On any breach, naming the group, the step and the agent.
    """
    from .environments.parallel import FormationParallelEnv

    base = getattr(env, "unwrapped", env)
    if not isinstance(base, FormationParallelEnv):
        raise TypeError(f"check_env needs a FormationParallelEnv, got {type(env).__name__}")
    chosen = ENV_GROUPS if groups is None else tuple(groups)
    unknown = [g for g in chosen if g not in ENV_GROUPS]
    if unknown:
        raise ValueError(f"check_env: unknown group(s) {unknown}; groups are {list(ENV_GROUPS)}")
    summary: dict = {"scenario": base.scenario.name}
    episode: list = []  # the full-length seeded episode, recorded once for the groups using it

    def full_episode():
        if not episode:
            episode.extend(_episode(base.fresh_copy(render_mode=None, terminate_on=()), seed))
        return episode

    for group in ENV_GROUPS:
        if group not in chosen:
            continue
        if group == "pettingzoo":
            summary[group] = _pettingzoo_tests(base, min(num_cycles, base.max_cycles), render)
        elif group == "locality":
            summary[group] = _locality(base, seed)
        else:
            summary[group] = _CHECKS[group](base, full_episode(), seed)
    return summary


def _pettingzoo_tests(base, short: int, render: bool) -> str:
    import types
    import warnings

    from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test
    from pettingzoo.test.state_test import state_test

    from .environments.parallel import to_aec as parallel_to_aec
    from .viz.render import has_display

    fresh = base.fresh_copy
    module = types.SimpleNamespace(
        parallel_env=lambda **kw: fresh(render_mode=None, **kw),
        env=lambda **kw: parallel_to_aec(fresh(render_mode=None, **kw)),
    )
    headless = not has_display()

    def make(render_mode=None):
        e = fresh(render_mode="rgb_array" if headless else render_mode)
        if headless:
            e.metadata = {**e.metadata, "render_modes": ["rgb_array"]}
        return parallel_to_aec(e)

    tests = [
        ("parallel_api_test", lambda: parallel_api_test(fresh(render_mode=None), num_cycles=short)),
        ("api_test", lambda: api_test(parallel_to_aec(fresh(render_mode=None)), num_cycles=short)),
        (
            "state_test",
            lambda: state_test(parallel_to_aec(fresh(render_mode=None)), fresh(render_mode=None)),
        ),
        ("max_cycles_test", lambda: max_cycles_test(module)),
    ]
    if render:
        tests.append(("render_test", lambda: render_test(make)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PettingZoo warns about unbounded Boxes
        for name, run in tests:
            try:
                run()
            except EnvCheckError:
                raise
            except AssertionError as exc:  # PettingZoo's bare asserts: say which test
                detail = str(exc) or "an assertion failed (an episode may have ended early)"
                _fail("pettingzoo", f"PettingZoo's {name}: {detail}")
    return ", ".join(n.removesuffix("_test") for n, _ in tests) + " passed"


def _determinism(base, a: list, seed: int) -> str:
    fresh = base.fresh_copy
    b = _episode(fresh(render_mode=None, terminate_on=()), seed)
    if not _same(a, b):
        first = next(k for k, (x, y) in enumerate(zip(a, b, strict=False)) if not _same(x, y))
        _fail("determinism", f"two envs reset with seed={seed} differ at step {first}")
    c = _episode(fresh(render_mode=None, terminate_on=()), seed + 1, max_steps=1)
    if _same(a[0][1], c[0][1]) and base.scenario.is_sampled:
        _fail("determinism", "different seeds gave the same first observation")
    return f"{len(a) - 1} steps identical across two envs with seed={seed}"


def _spaces(base, a: list, seed: int) -> str:
    probe = base.fresh_copy(render_mode=None)
    for k, rec in enumerate(a):
        for agent, o in rec[1].items():
            space = probe.observation_space(agent)
            if o.dtype != space.dtype or o.shape != space.shape:
                _fail(
                    "spaces",
                    f"step {k}, {agent}: observation {o.dtype}{o.shape}, space "
                    f"{space.dtype}{space.shape}",
                )
            if not np.all(np.isfinite(o)):
                _fail("spaces", f"step {k}, {agent}: non-finite observation under random actions")
            if not space.contains(o):
                _fail("spaces", f"step {k}, {agent}: observation outside its space")
        if rec[0] == "reset":
            continue
        _, _, rew, term, trunc, _ = rec
        for agent in rew:
            if type(rew[agent]) is not float:
                _fail("spaces", f"step {k}, {agent}: reward is {type(rew[agent]).__name__}")
            if not np.isfinite(rew[agent]):
                _fail("spaces", f"step {k}, {agent}: non-finite reward")
            if type(term[agent]) is not bool or type(trunc[agent]) is not bool:
                _fail("spaces", f"step {k}, {agent}: terminations/truncations must be bool")
    _infos_fixed(a)
    return (
        f"{len(a)} observations and infos (fixed keys and shapes) and {len(a) - 1} steps of "
        "rewards and flags checked"
    )


def _info_shapes(info) -> dict:
    """``{key: shape}`` of one info, or a failure naming a value that is no number or array."""
    shapes = {}
    for key, value in info.items():
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            return {key: f"a {type(value).__name__} (not a number or numeric array)"}
        shapes[key] = arr.shape
    return shapes


def _infos_fixed(a: list) -> None:
    """Check that every info (reset, steps, agents) has the keys and shapes of the first.

    What trainers that stack infos into tensors (TorchRL, BenchMARL) need.
    """
    first = None
    for k, rec in enumerate(a):
        for agent, info in rec[-1].items():
            shapes = _info_shapes(info)
            bad = [key for key, s in shapes.items() if isinstance(s, str)]
            if bad:
                _fail("spaces", f"step {k}, {agent}: info {bad[0]!r} is {shapes[bad[0]]}")
            if first is None:
                first = shapes
            elif shapes != first:
                diff = sorted(set(shapes.items()) ^ set(first.items()))
                _fail(
                    "spaces",
                    f"step {k}, {agent}: info keys or shapes differ from the reset's: {diff}",
                )


def _reward(base, a: list, seed: int) -> str:
    for k, rec in enumerate(a[1:], start=1):
        _, _, rew, _, _, infos = rec
        for agent in rew:
            info = infos[agent]
            if type(info["cost"]) is not float:
                _fail("reward", f"step {k}, {agent}: cost is {type(info['cost']).__name__}")
            total = sum(v for key, v in info.items() if key.startswith("reward_"))
            if not np.isclose(total, rew[agent], rtol=1e-12, atol=1e-12):
                _fail("reward", f"step {k}, {agent}: terms sum to {total}, reward {rew[agent]}")
    return f"reward terms sum to the reward on {len(a) - 1} steps"


_CHECKS = {"determinism": _determinism, "spaces": _spaces, "reward": _reward}


def _locality(base, seed: int) -> str:
    """A non-neighbour's initial state does not reach agent i (observation nor PPC action)."""
    from .policies import PPCPolicy

    fresh = base.fresh_copy
    scn = base.scenario
    nonlocal_pairs = [
        (i, j)
        for i in range(scn.n_agents)
        for j in range(scn.n_agents)
        if j != i and j not in scn.graph.neighbours(i)
    ]
    # every non-neighbour j of every agent i (capped), perturbing all of j's state
    rng = np.random.default_rng(seed + 7)
    if len(nonlocal_pairs) > 24:
        pick = rng.choice(len(nonlocal_pairs), 24, replace=False)
        nonlocal_pairs = [nonlocal_pairs[k] for k in sorted(pick)]
    e1 = fresh(render_mode=None)
    o1, _ = e1.reset(seed=seed)
    u1 = PPCPolicy(e1).act(o1)
    st = InitialState(*(e1.engine.state.init[0][:, c : c + 3].copy() for c in (0, 3, 6, 9)))
    for i, j in nonlocal_pairs:
        fields = {k: np.array(getattr(st, k)) for k in ("p", "q", "v", "omega")}
        for key, size in (("p", 1e-3), ("q", 1e-3), ("v", 0.05), ("omega", 0.05)):
            fields[key][j] += size * rng.choice([-1.0, 1.0], 3)
        try:
            scn.check_initial_state(InitialState(**fields))
        except ValueError:
            continue  # that perturbation would make the start invalid; skip the pair
        e2 = fresh(render_mode=None)
        o2, _ = e2.reset(seed=seed, options={"initial_state": fields})
        ai, aj = f"agent_{i}", f"agent_{j}"
        if np.array_equal(o1[aj], o2[aj]):
            _fail("locality", f"perturbing {aj} did not change its own observation")
        if not np.array_equal(o1[ai], o2[ai]):
            _fail("locality", f"{ai}'s observation depends on non-neighbour {aj}")
        if not np.array_equal(u1[ai], PPCPolicy(e2).act(o2)[ai]):
            _fail("locality", f"{ai}'s PPC action depends on non-neighbour {aj}")
    if not nonlocal_pairs:
        return "every agent neighbours every other: nothing to check"
    return f"{len(nonlocal_pairs)} (agent, non-neighbour) pairs checked"
