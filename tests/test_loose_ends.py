"""Issue 26: a saved report's figures, drawn lines decimated, one default list of policies,
public helpers instead of private reaches, numba's internals behind one function, a short
BenchMARL run, the team's steady sink under PPC."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import ppc_marl
from ppc_marl import controllers
from ppc_marl.controllers import CONTROLLERS, Controller, default_policies
from ppc_marl.core import jit
from ppc_marl.viz.plotting import envelope_decimate

CYCLES = 40


# ------------------------------------------------------------ 1. a saved report's figures
def _failing_report():
    """PPC at a 70 ms control period: some of these episodes leave an envelope, not all."""
    scn = ppc_marl.load_scenario("default").replace(control_period=0.07)
    rep = ppc_marl.evaluate("ppc", scn, episodes=4, seed=0, max_cycles=CYCLES)
    assert rep.worst(1)[0] != rep.seeds[0] or not rep.episodes[0]["envelopes_held"]
    return rep


def test_save_writes_the_satisfaction_plot_and_the_worst_episode(tmp_path):
    import matplotlib.pyplot as plt

    rep = _failing_report()
    made = rep.save(tmp_path / "out")
    names = [p.name for p in made]
    tables = ["episodes.csv", "violations.csv", "report.json", "report.md"]
    assert names == [*tables, f"satisfaction_{rep.scenario}.png", "episode_errors.png"]
    for name in names[4:]:
        img = plt.imread(tmp_path / "out" / name)
        assert img.ndim == 3 and min(img.shape[:2]) > 50
    # the figure's episode is the worst one, and replaying it reproduces its violations
    worst = rep.worst_episode()
    seed = rep.worst(1)[0]
    assert worst.seeds == [seed] and worst.trace is not None
    assert worst.violations == rep.violations_of(seed)
    assert worst.episodes[0] == next(r for r in rep.episodes if r["seed"] == seed)


def test_save_without_figures_writes_the_tables_only(tmp_path):
    rep = ppc_marl.evaluate("zero", "default", episodes=1, max_cycles=5)
    made = rep.save(tmp_path / "plain", figures=False)
    assert [p.name for p in made] == ["episodes.csv", "violations.csv", "report.json", "report.md"]
    assert sorted(p.name for p in (tmp_path / "plain").iterdir()) == sorted(p.name for p in made)
    with pytest.raises(TypeError, match="figures"):
        rep.save(tmp_path / "bad", figures="no")


def test_a_pickled_report_has_no_replay_and_still_saves_its_trace(tmp_path):
    import pickle

    rep = ppc_marl.evaluate("zero", "default", episodes=2, max_cycles=5, trace=True)
    back = pickle.loads(pickle.dumps(rep))
    assert back.replay is None and back.summary == pytest.approx(rep.summary, nan_ok=True)
    assert back.worst_episode() is back  # falls back to its own trace
    assert "episode_errors.png" in [p.name for p in back.save(tmp_path / "p")]


# ------------------------------------------------------------- 2. decimated drawn lines
def test_envelope_decimate_keeps_every_bins_extremes_in_time_order():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 10.0, 100_001)
    y = np.sin(7 * t) + 0.3 * rng.standard_normal(t.size)
    td, yd = envelope_decimate(t, y, bins=500)
    assert len(td) <= 2 * 500 + 2 and np.all(np.diff(td) > 0)
    assert td[0] == t[0] and td[-1] == t[-1]
    assert yd.min() == y.min() and yd.max() == y.max()
    # every run of samples keeps its smallest and largest value
    width = -(-t.size // 500)
    for start in range(0, t.size, width * 37):
        run = slice(start, start + width)
        inside = (td >= t[run][0]) & (td <= t[run][-1])
        assert yd[inside].min() == y[run].min() and yd[inside].max() == y[run].max()
    # short lines are drawn as they are
    short_t, short_y = envelope_decimate(t[:800], y[:800], bins=500)
    assert short_t is not None and np.array_equal(short_y, y[:800])


def test_envelope_decimate_refuses_bad_input():
    with pytest.raises(ValueError, match="1-D"):
        envelope_decimate(np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="bins"):
        envelope_decimate(np.zeros(5), np.zeros(5), bins=0)


def _drawn(t, y):
    """The line drawn as the paper's figures draw it (7 in wide, 110 dpi), as pixels."""
    import io

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 2.5))
    ax.plot(t, y, lw=1.2)
    ax.set_xlim(0, 10)
    ax.set_ylim(-1.1, 1.1)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    buf.seek(0)
    return plt.imread(buf)


def _differ(a, b) -> float:
    """Fraction of pixels whose colour differs by more than a quarter of the range."""
    assert a.shape == b.shape
    return float((np.abs(a - b).max(axis=2) > 0.25).mean())


def test_a_decimated_line_looks_like_every_sample():
    """Drawn at a paper figure's size, the decimated copy of a smooth line is the same
    picture, and of a noisy one differs in a few antialiased pixels of its band's edge,
    several times fewer than an every-50th-sample copy of the same size."""
    t = np.linspace(0.0, 10.0, 100_001)
    smooth = np.exp(-t) * np.sin(5 * t)
    assert _differ(_drawn(t, smooth), _drawn(*envelope_decimate(t, smooth))) < 1e-4
    rng = np.random.default_rng(1)
    noisy = np.exp(-t) * np.sin(40 * t) + 0.02 * rng.standard_normal(t.size)
    full = _drawn(t, noisy)
    ink = _differ(full, np.ones_like(full))
    thin = _differ(full, _drawn(*envelope_decimate(t, noisy)))
    naive = _differ(full, _drawn(t[::50], noisy[::50]))
    assert thin < 0.1 * ink and naive > 3 * thin, (ink, thin, naive)


# ----------------------------------------------------------- 3. one default policy list
def test_default_policies_are_the_flagged_controllers_in_table_order():
    flagged = tuple(n for n, c in CONTROLLERS.items() if c.default_baseline)
    assert default_policies() == flagged
    assert default_policies()[0] == "ppc"  # the reference first
    assert set(default_policies()) <= set(controllers.names())


def test_registering_a_controller_does_not_join_the_default_list(monkeypatch):
    before = default_policies()
    zero = CONTROLLERS["zero"].module
    monkeypatch.setitem(CONTROLLERS, "new_law", Controller("new_law", "a test law", zero))
    assert "new_law" in controllers.names() and default_policies() == before
    monkeypatch.setitem(
        CONTROLLERS, "new_law", Controller("new_law", "a test law", zero, default_baseline=True)
    )
    assert default_policies() == (*before, "new_law")


def test_evaluate_command_judges_the_registry_default_list(monkeypatch, tmp_path):
    from ppc_marl import cli
    from ppc_marl.evaluation import judge

    seen = {}

    def fake_run(**kwargs):
        seen.update(kwargs)
        (tmp_path / "summary.md").write_text("")
        return {"summary": {"default": {}}, "files": []}

    monkeypatch.setattr(judge, "run_evaluation", fake_run)
    monkeypatch.setattr(judge, "find_models", lambda root: ([], None))
    zero = CONTROLLERS["zero"].module
    monkeypatch.setitem(
        CONTROLLERS, "flagged", Controller("flagged", "a test law", zero, default_baseline=True)
    )
    assert cli.main(["evaluate", "--out", str(tmp_path), "--map-episodes", "0"]) == 0
    assert seen["policies"] == list(default_policies())
    assert seen["policies"][-1] == "flagged"


def test_the_named_policy_classes_are_registered_controllers():
    from ppc_marl import policies

    assert set(policies._NAMED) <= set(controllers.names())
    env = ppc_marl.parallel_env("default")
    for name, cls in policies._NAMED.items():
        assert isinstance(policies.policy_for(name, env), cls)
        assert policies.policy_for(name, env).controller.name == name


# --------------------------------------------------------------- 5. no private reaches
def test_positive_int_is_public_and_checks():
    from ppc_marl.environments.options import positive_int

    assert positive_int("n", np.int64(3)) == 3 and type(positive_int("n", 3)) is int
    with pytest.raises(TypeError, match="max_cycles"):
        positive_int("max_cycles", True)
    with pytest.raises(ValueError, match="max_cycles must be >= 1"):
        positive_int("max_cycles", 0)
    batch = ppc_marl.FormationBatchEnv("default", n_copies=1)
    with pytest.raises(ValueError, match="max_cycles"):
        batch.max_cycles = 0


def test_joint_action_space_is_every_agents_box_tiled():
    import gymnasium

    joint = gymnasium.make("ppc_marl/Formation-v2").unwrapped
    par = joint.par_env
    n = par.scenario.n_agents
    for a in par.possible_agents:
        box = par.action_space(a)
        assert np.array_equal(joint.action_space.low[:6], box.low)
    assert joint.action_space.shape == (6 * n,)
    assert np.array_equal(joint.action_space.high, np.tile(par.action_space("agent_0").high, n))


def test_uncounted_kernels_are_known_without_an_attribute_on_numba():
    from ppc_marl.controllers.base import to_action
    from ppc_marl.core.dynamics import rhs_given

    assert jit.is_uncounted(rhs_given)  # kernel(internal=True)
    assert not jit.is_uncounted(to_action)  # a plain kernel, counted
    assert not jit.is_uncounted(object()) and not jit.is_uncounted(len)
    assert not hasattr(rhs_given, "_ppc_marl_uncounted")


# ------------------------------------------------- 5. numba's internals, in one function
def test_numba_still_has_the_private_names_load_from_disk_cache_uses(tmp_path):
    """Fails loudly when a numba release renames what the package relies on."""
    import numba

    @numba.njit(cache=True)
    def f(x):
        return x + 1

    owners = {"dispatcher": f, "cache": f._cache, "targetctx": f.targetctx}
    missing = [f"{o}.{n}" for o, n in jit.NUMBA_INTERNALS if not hasattr(owners[o], n)]
    assert not missing, f"numba {numba.__version__} lacks {missing}: update core.jit"
    assert callable(f._cache.load_overload) and callable(f.add_overload)


_CACHED_MODULE = """
import numba

@numba.njit(cache=True)
def twice(x):
    return 2.0 * x
"""

_LOAD = """
import sys
sys.path.insert(0, sys.argv[1])
from numba.core import event
import numba
from ppc_marl.core.jit import load_from_disk_cache
import mod

compiled = []
class L(event.Listener):
    def on_start(self, ev): compiled.append(ev)
    def on_end(self, ev): pass
event.register("numba:compile", L())
sig = (numba.float64,)
assert sig not in mod.twice.overloads
loaded = load_from_disk_cache(mod.twice, sig)
print(loaded, sig in mod.twice.overloads, mod.twice(4.0), len(compiled))
"""


def test_load_from_disk_cache_loads_without_compiling(tmp_path):
    (tmp_path / "mod.py").write_text(textwrap.dedent(_CACHED_MODULE))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run(code):
        out = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path)], env=env, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr
        return out.stdout.split()

    # an empty cache: nothing to load, nothing compiled by the loader
    assert run(_LOAD)[:2] == ["False", "False"]
    # (the call above compiled twice(float64) into the cache) now it loads, no compile
    loaded, present, value, compiles = run(_LOAD)
    assert (loaded, present, value, compiles) == ("True", "True", "8.0", "0")


# ----------------------------------------------------- 6. a user's first short BenchMARL run
def test_short_benchmarl_run_defaults_the_batch_to_its_frames(tmp_path, capsys):
    pytest.importorskip("benchmarl", reason="the torchrl extra")
    from ppc_marl.rl.benchmarl_run import FRAMES_PER_BATCH, main

    assert 600 < FRAMES_PER_BATCH
    out = tmp_path / "short"
    assert main(["--max-frames", "600", "--envs-per-worker", "3", "--out", str(out)]) == 0
    log = capsys.readouterr().out
    assert (
        f"frames per batch: 600 (the smaller of --max-frames and the default {FRAMES_PER_BATCH}"
        in log
    )
    assert list(out.rglob("checkpoint_600.pt"))
    costs = list(out.rglob("collection_agents_info_cost.csv"))
    assert len(costs[0].read_text().strip().splitlines()) == 1  # one batch: one iteration


# ------------------------------------------------------- 9. the team sinks under PPC
def test_ppc_team_sinks_at_a_steady_rate_inside_its_velocity_envelope():
    """What the spec page and the README say: PPC holds the formation with a steady
    downward velocity error inside rho_v; nothing holds the altitude."""
    from ppc_marl.viz.plotting import plot_team_drift

    roll = ppc_marl.simulate("default", controller="ppc", seed=3, method="zoh")
    assert roll.metrics["envelopes_held"]
    vz = roll.v[:, :, 2].mean(axis=1)
    late = vz[len(vz) // 2 :]
    assert late.mean() < 0 and late.std() < 0.05 * abs(late.mean())  # steady
    sink = roll.p[-1, :, 2].mean() - roll.p[0, :, 2].mean()
    assert sink < 0.5 * late.mean() * roll.t[-1]  # most of the run at that rate
    assert np.all(np.abs(roll.e_v[:, :, 2]) < roll.rho_v[:, :, 2])
    fig = plot_team_drift({"default": roll})
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert labels == [f"default: {late.mean():.2f} m/s"]
    with pytest.raises(ValueError, match="at least one"):
        plot_team_drift({})
