"""Tests for ppc_marl.scenario: loading, overrides, inheritance, validation, sampling,
packaging.

Expected values are derived by hand from the TOML files and the paper (see the comments),
not taken from earlier runs of the code.
"""

from __future__ import annotations

import importlib.util
import math
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ppc_marl import Scenario, load_scenario, random_tree_scenario, scenario_names
from ppc_marl.core import rng as R
from ppc_marl.core.sampling import sample_formation
from ppc_marl.scenario import InitialState
from ppc_marl.scenario.packing import pack_sampling, pack_topology

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
ENVS = REPO / "envs"


def _wrap(a):
    """Wrap to [-pi, pi) (|.| is what matters here)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _is_tree(n: int, edges) -> bool:
    """Independent tree check: n - 1 edges and connected (union-find)."""
    edges = [tuple(int(x) for x in e) for e in edges]
    if len(edges) != n - 1:
        return False
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in edges:
        ra, rb = find(a), find(b)
        if ra == rb:
            return False
        parent[ra] = rb
    return len({find(i) for i in range(n)}) == 1


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# A valid explicit 3-agent chain: |01| = |12| = 2 = d_des, radius 0.5 (d_col = 1),
# sensing 4 (d_con = 4), zero attitudes. Each validation test changes one thing.
CHAIN3 = dict(
    n_agents=3,
    positions=[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]],
    edges=[[0, 1], [1, 2]],
    radius=0.5,
    sensing_range=4.0,
    d_des=2.0,
)


def chain3(**changes) -> Scenario:
    kw = dict(CHAIN3)
    kw.update(changes)
    return Scenario(**kw)


def test_chain3_base_is_valid():
    scn = chain3()
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(scn.d_col, [1.0, 1.0])
    np.testing.assert_array_equal(scn.d_con, [4.0, 4.0])
    # eq:C_k: C_col = d^2 - d_col^2 = 4 - 1, C_con = d_con^2 - d^2 = 16 - 4
    np.testing.assert_allclose(scn.c_col, [3.0, 3.0])
    np.testing.assert_allclose(scn.c_con, [12.0, 12.0])


# ---------------------------------------------------------------------- shipped scenarios
def test_scenario_names_lists_the_envs_folder():
    on_disk = sorted(p.stem for p in ENVS.glob("*.toml"))
    assert on_disk, "no TOML files in envs/"
    assert scenario_names() == on_disk
    for required in ("default", "paper_n4"):
        assert required in on_disk


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_loads(name):
    scn = load_scenario(name)
    raw = tomllib.loads((ENVS / f"{name}.toml").read_text())
    assert scn.n_agents == raw["n_agents"]
    assert scn.name == raw.get("name", name)
    assert _is_tree(scn.n_agents, scn.edges)
    # a drawn (or the explicit) initial state passes the t=0 conditions
    scn.check_initial_state(scn.sample_initial_state(np.random.default_rng(123)))
    # the control period is a whole number of physics steps
    assert scn.substeps * scn.dt == pytest.approx(scn.control_period)


def test_shipped_topologies_by_hand():
    np.testing.assert_array_equal(load_scenario("default").edges, [[0, 1], [1, 2], [2, 3]])
    if "chain_n8" in scenario_names():
        np.testing.assert_array_equal(
            load_scenario("chain_n8").edges, [[i, i + 1] for i in range(7)]
        )
    if "star_n5" in scenario_names():
        np.testing.assert_array_equal(
            load_scenario("star_n5").edges, [[0, 1], [0, 2], [0, 3], [0, 4]]
        )
    if "random_n100" in scenario_names():
        scn = load_scenario("random_n100")
        assert scn.n_agents == 100 and _is_tree(100, scn.edges)
        assert np.bincount(scn.edges.ravel()).max() <= 3


def test_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ValueError, match=r"unknown scenario 'no_such_scenario'.*paper_n4"):
        load_scenario("no_such_scenario")


def test_missing_toml_path_raises(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_scenario(tmp_path / "absent.toml")


# ---------------------------------------------------------------------- paper_n4
def test_paper_n4_edges_and_constants():
    scn = load_scenario("paper_n4")
    assert scn.n_agents == 4
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2], [1, 3]])
    np.testing.assert_array_equal(scn.c_col, [5.25] * 3)
    np.testing.assert_array_equal(scn.c_con, [10.75] * 3)
    # the geometry that produces the printed constants: d_col = 2 r = 1, d_con = sqrt(17)
    np.testing.assert_array_equal(scn.d_col, [1.0] * 3)
    np.testing.assert_allclose(scn.d_con**2, [17.0] * 3, rtol=1e-12)
    np.testing.assert_array_equal(scn.d_des, [2.5] * 3)
    np.testing.assert_allclose(scn.q_des, [[math.pi / 4, 0.0, math.pi / 3]] * 3)
    assert not scn.is_sampled


def test_paper_n4_constants_follow_from_the_geometry():
    # without the explicit values, eq:C_k gives 2.5^2 - 1 = 5.25 and 17 - 2.5^2 = 10.75
    scn = load_scenario("paper_n4", C_col=None, C_con=None)
    np.testing.assert_allclose(scn.c_col, [5.25] * 3, rtol=1e-12)
    np.testing.assert_allclose(scn.c_con, [10.75] * 3, rtol=1e-12)


def test_paper_n4_initial_errors():
    scn = load_scenario("paper_n4")
    init = scn.sample_initial_state(np.random.default_rng(0))
    np.testing.assert_array_equal(
        init.p, [[0.0, 0.0, 0.0], [2.0, 2.0, 2.0], [2.0, 4.0, 4.0], [2.0, 3.0, 2.5]]
    )
    # squared lengths by hand: |01|^2 = 12, |12|^2 = 8, |13|^2 = 1 + 0.25 = 1.25
    expected = {(0, 1): 12.0 - 6.25, (1, 2): 8.0 - 6.25, (1, 3): 1.25 - 6.25}
    for k, (t, h) in enumerate(scn.edges.tolist()):
        e_p = float(np.sum((init.p[t] - init.p[h]) ** 2) - scn.d_des[k] ** 2)
        assert e_p == pytest.approx(expected[(t, h)], abs=1e-12)
    k13 = scn.edges.tolist().index([1, 3])
    e_p13 = np.sum((init.p[1] - init.p[3]) ** 2) - scn.d_des[k13] ** 2
    assert e_p13 == pytest.approx(-5.0, abs=1e-12)
    assert -scn.c_col[k13] < e_p13  # near-collision start: -5.0 > -5.25
    # all attitudes zero: e_q(0) = -q_des, max |e_q(0)| = pi/3 < rho_q0 = pi/2
    assert np.all(init.q == 0.0)
    assert np.all(scn.rho_q0 > math.pi / 3)


def test_paper_n4_sensing_topology_has_the_cycle_of_paper_notes_6():
    # agents 2 and 4 (1-based), i.e. 1 and 3, and 3-4 (2-3) sense each other at t=0
    with pytest.raises(ValueError, match="cycle") as exc:
        load_scenario("paper_n4", topology="sensing")
    m = re.search(r"cycle ((?:agent_\d+-)+agent_\d+)", str(exc.value))
    assert m
    cyc = [int(a) for a in re.findall(r"agent_(\d+)", m.group(1))]
    assert cyc[0] == cyc[-1] and len(cyc) == 4 and set(cyc) == {1, 2, 3}


# ---------------------------------------------------------------------- overrides
def test_override_n_agents_gives_a_longer_chain():
    scn = load_scenario("default", n_agents=6)
    assert scn.n_agents == 6
    assert scn.n_edges == 5
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]])
    assert scn.radius.shape == (6,) and scn.gamma.shape == (6,)
    assert scn.d_des.shape == (5,) and scn.q_des.shape == (5, 3)
    # the base is untouched
    assert load_scenario("default").n_agents == 4


def test_override_dt():
    scn = load_scenario("default", dt=0.001)
    assert scn.dt == 0.001
    assert scn.control_period == 0.02  # from default.toml
    assert scn.substeps == 20  # 0.02 / 0.001
    assert load_scenario("default").substeps == 4  # 0.02 / 0.005


def test_override_rejects_a_bad_dt():
    # 0.02 / 0.003 = 6.67
    with pytest.raises(ValueError, match=r"default\.toml.*control_period.*whole multiple.*dt"):
        load_scenario("default", dt=0.003)


def test_unknown_override_keys_raise_type_error():
    with pytest.raises(TypeError, match="n_agent") as exc:
        load_scenario("default", n_agent=6)
    assert "n_agent" in str(exc.value)
    with pytest.raises(TypeError) as exc:
        load_scenario("default", foo=1, bar_baz=2)
    assert "foo" in str(exc.value) and "bar_baz" in str(exc.value)


def test_replace_validates_and_rejects_unknown_keys():
    scn = load_scenario("default")
    assert scn.replace(n_agents=5).n_edges == 4
    with pytest.raises(TypeError, match="wobble"):
        scn.replace(wobble=1.0)
    with pytest.raises(ValueError, match="n_agents"):
        scn.replace(n_agents=1)
    with pytest.raises(TypeError, match="wobble"):
        random_tree_scenario(5, seed=0, wobble=1.0)


# ---------------------------------------------------------------------- TOML files
def test_unknown_toml_section_raises(tmp_path):
    f = _write(tmp_path / "s.toml", "n_agents = 4\n[graphs]\nedges = [[0, 1]]\n")
    with pytest.raises(ValueError, match=r"unknown section \[graphs\]"):
        load_scenario(f)


def test_unknown_toml_key_raises(tmp_path):
    f = _write(tmp_path / "k.toml", 'extends = "default"\n[graph]\ncolour = "red"\n')
    with pytest.raises(ValueError, match=r"unknown key 'colour' in \[graph\]"):
        load_scenario(f)


def test_misplaced_top_level_key_names_its_section(tmp_path):
    f = _write(tmp_path / "t.toml", 'extends = "default"\nradius = 0.4\n')
    with pytest.raises(ValueError, match=r"unknown top-level key 'radius'.*\[agents\]"):
        load_scenario(f)


def test_key_in_the_wrong_section_raises(tmp_path):
    f = _write(tmp_path / "w.toml", 'extends = "default"\n[agents]\ndt = 0.001\n')
    with pytest.raises(ValueError, match=r"unknown key 'dt' in \[agents\]"):
        load_scenario(f)


def test_missing_n_agents_raises(tmp_path):
    f = _write(tmp_path / "n.toml", "[agents]\nradius = 0.5\n")
    with pytest.raises(ValueError, match="n_agents is required"):
        load_scenario(f)


def test_toml_file_values_are_used(tmp_path):
    f = _write(
        tmp_path / "mine.toml",
        "n_agents = 3\n"
        "[agents]\nradius = 0.25\nsensing_range = 4.0\n"
        "[initial]\npositions = [[0, 0, 0], [3, 0, 0], [3, 3, 0]]\n"
        "[graph]\nd_des = 3.0\n"
        "[simulation]\ndt = 0.002\ncontrol_period = 0.01\n",
    )
    scn = load_scenario(f)
    assert scn.name == "mine"
    # no edges, no topology: the sensing graph, |01| = |12| = 3 < 4, |02| = sqrt(18) > 4
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(scn.radius, [0.25] * 3)
    np.testing.assert_array_equal(scn.d_col, [0.5, 0.5])
    assert scn.substeps == 5  # 0.01 / 0.002


def test_toml_sensing_topology(tmp_path):
    body = (
        "n_agents = 3\n"
        "[agents]\nradius = 0.25\nsensing_range = {s}\n"
        "[initial]\npositions = [[0, 0, 0], [3, 0, 0], [3, 3, 0]]\n"
        '[graph]\ntopology = "sensing"\nd_des = 3.0\n'
    )
    # |01| = |12| = 3, |02| = sqrt(18) = 4.243
    scn = load_scenario(_write(tmp_path / "a.toml", body.format(s=4.0)))
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2]])
    with pytest.raises(ValueError, match="cycle"):
        load_scenario(_write(tmp_path / "b.toml", body.format(s=4.5)))


# ---------------------------------------------------------------------- extends
def test_extends_shipped_scenario(tmp_path):
    f = _write(
        tmp_path / "child.toml",
        'extends = "default"\nn_agents = 5\n[simulation]\ndt = 0.001\n',
    )
    scn = load_scenario(f)
    base = load_scenario("default")
    assert scn.n_agents == 5 and scn.n_edges == 4
    assert scn.dt == 0.001 and scn.substeps == 20
    # everything else from default.toml
    assert scn.control_period == base.control_period == 0.02
    assert scn.distance_range == base.distance_range == (1.5, 2.4)
    np.testing.assert_array_equal(scn.q_des, [[0.0, 0.0, 0.5]] * 4)
    assert scn.rho_q0[0] == 1.5 and scn.gamma[0] == 25.0
    assert scn.name == "child"  # the base's name is not inherited


def test_extends_chain_of_files(tmp_path):
    base = _write(
        tmp_path / "base.toml",
        'extends = "default"\nname = "base"\nn_agents = 5\n[envelope]\nrho_q_inf = 0.4\n',
    )
    mid = _write(tmp_path / "mid.toml", f'extends = "{base}"\n[simulation]\ndt = 0.004\n')
    top = _write(tmp_path / "top.toml", f'extends = "{mid}"\nname = "top"\n[graph]\nd_des = 1.9\n')
    scn = load_scenario(top)
    assert scn.name == "top"
    assert scn.n_agents == 5  # from base
    assert scn.dt == 0.004 and scn.substeps == 5  # from mid (0.02 / 0.004)
    np.testing.assert_array_equal(scn.rho_q_inf, [0.4] * 4)  # from base
    np.testing.assert_array_equal(scn.d_des, [1.9] * 4)  # from top
    assert scn.gamma[0] == 25.0  # from default


def test_extends_explicit_choice_replaces_the_base_alternative(tmp_path):
    # paper_n4 has explicit positions and edges; the child samples and uses a chain
    f = _write(
        tmp_path / "sampled.toml",
        'extends = "paper_n4"\n'
        "[initial]\ndistance_range = [1.5, 3.5]\n"
        '[graph]\ntopology = "chain"\n',
    )
    scn = load_scenario(f)
    assert scn.is_sampled and scn.positions is None
    np.testing.assert_array_equal(scn.edges, [[0, 1], [1, 2], [2, 3]])
    np.testing.assert_array_equal(scn.c_col, [5.25] * 3)  # inherited explicit constants


def test_extends_relative_path_resolves_next_to_the_file(tmp_path, monkeypatch):
    """``extends = "base.toml"`` names the file beside the one that extends it."""
    d = tmp_path / "scenarios"
    d.mkdir()
    _write(d / "base.toml", 'extends = "default"\nn_agents = 5\n')
    child = _write(d / "child.toml", 'extends = "base.toml"\n[simulation]\ndt = 0.001\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scn = load_scenario(child)
    assert scn.n_agents == 5 and scn.dt == 0.001


def test_extends_cycle_raises(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    _write(a, f'extends = "{b}"\nn_agents = 4\n')
    _write(b, f'extends = "{a}"\nn_agents = 4\n')
    with pytest.raises(ValueError, match="cycle"):
        load_scenario(a)
    with pytest.raises(ValueError, match="cycle"):
        load_scenario(str(b))


def test_extends_itself_raises(tmp_path):
    s = tmp_path / "self.toml"
    _write(s, f'extends = "{s}"\nn_agents = 4\n')
    with pytest.raises(ValueError, match="cycle"):
        load_scenario(s)


# ---------------------------------------------------------------------- names and paths
def test_a_name_resolves_only_inside_envs(tmp_path, monkeypatch):
    """A bare name is a shipped scenario, never a file of the working directory."""
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "mine.toml", 'extends = "default"\nn_agents = 3\n')
    _write(tmp_path / "default", 'extends = "default"\nn_agents = 6\n')  # a decoy
    with pytest.raises(ValueError, match=r"unknown scenario 'mine'.*default"):
        load_scenario("mine")
    scn = load_scenario("default")
    assert scn.source == "envs/default.toml" and scn.n_agents == 4


def test_anything_else_is_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "mine.toml", 'extends = "default"\nn_agents = 5\n')
    _write(tmp_path / "default", 'extends = "default"\nn_agents = 6\n')
    (tmp_path / "sub").mkdir()
    _write(tmp_path / "sub" / "plain", 'extends = "default"\nn_agents = 7\n')
    assert load_scenario("mine.toml").n_agents == 5  # a .toml suffix: a relative path
    assert load_scenario(str(tmp_path / "mine.toml")).n_agents == 5
    assert load_scenario(Path("default")).n_agents == 6  # a Path is a path, even bare
    assert load_scenario("./default").n_agents == 6  # a separator: a path
    assert load_scenario("sub/plain").n_agents == 7
    # a path is never looked up in envs/: there is no default.toml here
    with pytest.raises(FileNotFoundError, match=r"default\.toml.*does not exist"):
        load_scenario("default.toml")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_scenario("./paper_n4")


def test_extends_by_name_ignores_a_file_of_that_name_beside_it(tmp_path):
    """``extends = "default"`` is the shipped scenario even next to a default.toml."""
    _write(
        tmp_path / "default.toml",
        "n_agents = 7\n[graph]\ntopology = 'chain'\n[initial]\ndistance_range = [1.5, 2.5]\n",
    )
    child = _write(tmp_path / "child.toml", 'extends = "default"\n[simulation]\ndt = 0.001\n')
    scn = load_scenario(child)
    assert scn.n_agents == 4 and scn.gamma[0] == 25.0  # envs/default.toml's values
    # ... while the path form takes the file beside it
    other = _write(tmp_path / "other.toml", 'extends = "default.toml"\n')
    assert load_scenario(other).n_agents == 7


def test_scenario_reference_of_another_type_is_refused():
    with pytest.raises(TypeError, match=r"name .*path.*got int 5"):
        load_scenario(5)


# ---------------------------------------------------------------------- bad files
@pytest.mark.parametrize("value", ["5", "1.5", "true", '["default"]'])
def test_extends_must_be_a_string_naming_the_file(tmp_path, value):
    f = _write(tmp_path / "ext.toml", f"extends = {value}\nn_agents = 4\n")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: extends must be .*string"):
        load_scenario(f)


@pytest.mark.parametrize(
    "text",
    [
        "n_agents = = 4\n",
        "n_agents = 4\n[agents\nradius = 0.5\n",
        'extends = "default\n',
        "n_agents = 4\nn_agents = 5\n",  # a key defined twice
    ],
)
def test_malformed_toml_names_the_file(tmp_path, text):
    f = _write(tmp_path / "bad.toml", text)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: malformed TOML"):
        load_scenario(f)


def test_malformed_base_file_is_the_one_named(tmp_path):
    base = _write(tmp_path / "base.toml", "n_agents = [\n")
    child = _write(tmp_path / "child.toml", 'extends = "base.toml"\n')
    with pytest.raises(ValueError, match=rf"^{re.escape(str(base))}: malformed TOML"):
        load_scenario(child)


@pytest.mark.parametrize(
    "data",
    [
        bytes(range(256)),  # not UTF-8
        b"\xff\xfe" + "n_agents = 4\n".encode("utf-16-le"),  # UTF-16 with a BOM
        b"n_agents = 4\x00\x01\x02\n",  # valid UTF-8, but control characters
        np.random.default_rng(0).bytes(512),
    ],
)
def test_binary_file_names_the_file(tmp_path, data):
    f = tmp_path / "blob.toml"
    f.write_bytes(data)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: (not a text file|malformed)"):
        load_scenario(f)


# ---------------------------------------------------------------------- integer fields
@pytest.mark.parametrize("field, value", [("tree_seed", 1.7), ("max_degree", 2.9)])
def test_integer_fields_refuse_fractions_not_truncate(field, value):
    pattern = rf"{field} must be an integer .*got {value}"
    with pytest.raises(ValueError, match=pattern):
        Scenario(n_agents=5, topology="random", distance_range=[1.5, 2.5], **{field: value})
    with pytest.raises(ValueError, match=rf"^envs/default\.toml: {pattern}"):
        load_scenario("default", topology="random", **{field: value})


def test_integer_fields_refused_from_a_toml_file_and_by_random_tree_scenario(tmp_path):
    f = _write(
        tmp_path / "seed.toml",
        'extends = "default"\n[graph]\ntopology = "random"\ntree_seed = 1.7\n',
    )
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: tree_seed must be an integer"):
        load_scenario(f)
    with pytest.raises(ValueError, match=r"tree_seed must be an integer .*1\.7"):
        random_tree_scenario(10, seed=1.7)
    with pytest.raises(ValueError, match=r"max_degree must be an integer .*2\.9"):
        random_tree_scenario(10, seed=1, max_degree=2.9)
    # a truncation would have given the tree of seed 1 (or max_degree 2): the integral
    # values themselves are accepted and give exactly their own tree
    a = random_tree_scenario(10, seed=2.0, max_degree=3.0)
    np.testing.assert_array_equal(a.edges, random_tree_scenario(10, seed=2).edges)
    assert a.tree_seed == 2 and a.max_degree == 3


@pytest.mark.parametrize("field, value", [("tree_seed", -1), ("max_degree", 1), ("tree_seed", "3")])
def test_integer_fields_refuse_out_of_range_or_non_numbers(field, value):
    with pytest.raises(ValueError, match=rf"{field} must be an integer"):
        Scenario(n_agents=5, topology="random", distance_range=[1.5, 2.5], **{field: value})


# ---------------------------------------------------------------------- duration
@pytest.mark.parametrize("duration", [0.01, 0.019, 1e-6])
def test_duration_shorter_than_one_control_period_is_refused(duration):
    # default.toml: control_period = 0.02 s
    with pytest.raises(
        ValueError,
        match=r"^envs/default\.toml: duration = .* must be at least one control period \(0\.02",
    ):
        load_scenario("default", duration=duration)
    with pytest.raises(ValueError, match=r"duration .*at least one control period"):
        chain3(duration=duration / 2.0)  # against chain3's control_period 0.01 s


def test_duration_of_exactly_one_control_period_is_one_step():
    scn = load_scenario("default", duration=0.02)
    assert scn.n_steps == 1
    assert chain3(duration=0.01).n_steps == 1


# ---------------------------------------------------------------------- non-numeric input
@pytest.mark.parametrize(
    "field, value",
    [
        ("mass", "heavy"),
        ("mass", ["light", "heavy"]),
        ("inertia", "big"),
        ("bias", [0.0, "x"]),
    ],
)
def test_non_numeric_range_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^{field} must be (numeric|a number)"):
        chain3(**{field: value})
    with pytest.raises(ValueError, match=rf"^envs/default\.toml: {field} must be"):
        load_scenario("default", **{field: value})


@pytest.mark.parametrize(
    "field, value",
    [
        ("radius", [0.5, [0.5, 0.5], 0.5]),
        ("radius", [[0.5], [0.5, 0.5], [0.5]]),
        ("sensing_range", [4.0, [], 4.0]),
        ("positions", [[0.0, 0.0, 0.0], [2.0, 0.0], [4.0, 0.0, 0.0]]),
    ],
)
def test_ragged_array_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^{field} must be .*(ragged|shape)"):
        chain3(**{field: value})


def test_ragged_radius_in_a_toml_file_names_file_and_field(tmp_path):
    f = _write(tmp_path / "r.toml", 'extends = "default"\n[agents]\nradius = [0.5, [0.5, 0.5]]\n')
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: radius must be .*ragged"):
        load_scenario(f)


def test_non_numeric_mass_in_a_toml_file_names_file_and_field(tmp_path):
    f = _write(tmp_path / "m.toml", 'extends = "default"\n[dynamics]\nmass = "heavy"\n')
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: mass must be numeric"):
        load_scenario(f)


@pytest.mark.parametrize(
    "edges",
    [
        "0-1, 1-2",
        ["0-1", "1-2"],
        [["0", "1"], ["1", "2"]],
        [[0, 1], [1, "2"]],
        [["a", "b"], ["b", "c"]],
    ],
)
def test_string_edges_name_the_field(edges):
    with pytest.raises(ValueError, match=r"^edges must"):
        chain3(edges=edges)


def test_string_edges_in_a_toml_file_name_file_and_field(tmp_path):
    f = _write(
        tmp_path / "e.toml",
        'extends = "paper_n4"\n[graph]\nedges = [["0", "1"], ["1", "2"], ["1", "3"]]\n',
    )
    with pytest.raises(ValueError, match=rf"^{re.escape(str(f))}: edges must"):
        load_scenario(f)


# ---------------------------------------------------------------------- random trees
def test_random_tree_scenario_is_a_tree():
    for n in (2, 3, 20, 57):
        scn = random_tree_scenario(n, seed=3)
        assert scn.n_agents == n
        assert _is_tree(n, scn.edges), scn.edges
        assert np.bincount(scn.edges.ravel(), minlength=n).max() <= 3  # max_degree 3
        assert scn.is_sampled


def test_random_tree_scenario_deterministic_per_seed():
    a = random_tree_scenario(20, seed=3)
    b = random_tree_scenario(20, seed=3)
    np.testing.assert_array_equal(a.edges, b.edges)
    others = [random_tree_scenario(20, seed=s).edges for s in (4, 5, 6)]
    assert any(not np.array_equal(a.edges, e) for e in others)
    assert not np.array_equal(a.edges, random_tree_scenario(20, seed=4).edges)


def test_random_tree_scenario_respects_max_degree():
    scn = random_tree_scenario(30, seed=1, max_degree=2)
    # degree <= 2 and a tree: a path
    assert _is_tree(30, scn.edges)
    assert np.bincount(scn.edges.ravel(), minlength=30).max() <= 2


def test_random_tree_scenario_needs_a_sampling_base():
    with pytest.raises(ValueError, match="samples"):
        random_tree_scenario(4, seed=0, base="paper_n4")


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("n", [1, 0, -3])
def test_too_few_agents(n):
    with pytest.raises(ValueError, match=r"n_agents must be (an integer )?>= 2"):
        Scenario(n_agents=n, topology="chain", distance_range=[1.5, 2.5])
    with pytest.raises(ValueError, match=r"n_agents.*>= 2"):
        load_scenario("default", n_agents=n)


@pytest.mark.parametrize("n", [2.5, "4", True])
def test_non_integer_agent_count(n):
    with pytest.raises(ValueError, match="n_agents must be an integer"):
        Scenario(n_agents=n, topology="chain", distance_range=[1.5, 2.5])


def test_sensing_graph_with_a_cycle():
    # an equilateral-ish triangle of side 2: everyone senses everyone (range 4)
    pos = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 1.7, 0.0]]
    with pytest.raises(ValueError, match=r"cycle agent_\d-agent_\d-agent_\d-agent_\d"):
        Scenario(n_agents=3, positions=pos, d_des=2.0)
    with pytest.raises(ValueError, match="cycle"):
        load_scenario("default", n_agents=3, positions=pos, topology="sensing")


def test_disconnected_sensing_graph():
    pos = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [20.0, 0.0, 0.0], [22.0, 0.0, 0.0]]
    with pytest.raises(ValueError, match=r"not connected.*agents \[2, 3\]"):
        Scenario(n_agents=4, positions=pos, d_des=2.0)


def test_sensing_topology_needs_positions():
    with pytest.raises(ValueError, match="positions"):
        Scenario(n_agents=3, topology="sensing", distance_range=[1.5, 2.5])


def test_unknown_topology():
    with pytest.raises(ValueError, match=r"topology must be one of.*'ring'"):
        Scenario(n_agents=3, topology="ring", distance_range=[1.5, 2.5])


def test_edges_and_topology_together():
    with pytest.raises(ValueError, match="either"):
        chain3(topology="chain")


def test_explicit_edges_must_form_a_tree():
    with pytest.raises(ValueError, match=r"not connected.*agents \[2\]"):
        chain3(edges=[[0, 1]])
    with pytest.raises(ValueError, match=r"edge 1 = \(1, 3\).*\[0, 2\]"):
        chain3(edges=[[0, 1], [1, 3]])
    with pytest.raises(ValueError, match="integer"):
        chain3(edges=[[0, 1], [1, 2.5]])


@pytest.mark.parametrize(
    "d_des, edge, agents",
    [
        ([2.0, 0.8], 1, (1, 2)),  # below d_col = 1
        ([4.5, 2.0], 0, (0, 1)),  # above d_con = 4
        ([1.0, 2.0], 0, (0, 1)),  # at d_col (open interval)
        ([2.0, 4.0], 1, (1, 2)),  # at d_con
    ],
)
def test_d_des_outside_open_interval(d_des, edge, agents):
    pat = (
        rf"edge {edge} \(agent_{agents[0]}, agent_{agents[1]}\): d_des = .* must lie in "
        r"\(d_col, d_con\) = \(1, 4\)"
    )
    with pytest.raises(ValueError, match=pat):
        chain3(d_des=d_des)


def test_d_des_uses_per_agent_radius_and_min_sensing():
    # edge 1 joins radius 0.5 + 1.2 = 1.7 and sensing min(4, 3) = 3
    pos = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.5, 0.0, 0.0]]
    scn = chain3(
        positions=pos, radius=[0.5, 0.5, 1.2], sensing_range=[4.0, 4.0, 3.0], d_des=[2.0, 2.5]
    )
    np.testing.assert_allclose(scn.d_col, [1.0, 1.7])
    np.testing.assert_allclose(scn.d_con, [4.0, 3.0])
    with pytest.raises(ValueError, match=r"edge 1 \(agent_1, agent_2\).*\(1\.7, 3\) m"):
        chain3(
            positions=pos, radius=[0.5, 0.5, 1.2], sensing_range=[4.0, 4.0, 3.0], d_des=[2.0, 1.6]
        )


def test_edge_colliding_at_t0():
    pos = [[0.0, 0.0, 0.0], [0.9, 0.0, 0.0], [2.9, 0.0, 0.0]]
    with pytest.raises(
        ValueError, match=r"edge 0 \(agent_0, agent_1\) collide at t=0: distance 0\.9 m.*\(1, 4\)"
    ):
        chain3(positions=pos)


def test_edge_touching_at_t0_counts_as_collision():
    pos = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]]  # |12| = 1 = d_col
    with pytest.raises(ValueError, match=r"edge 1 \(agent_1, agent_2\) collide"):
        chain3(positions=pos)


def test_edge_out_of_range_at_t0():
    pos = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [6.5, 0.0, 0.0]]  # |12| = 4.5 > 4
    with pytest.raises(
        ValueError,
        match=r"edge 1 \(agent_1, agent_2\) are out of sensing range at t=0: distance 4\.5 m",
    ):
        chain3(positions=pos)


def test_initial_error_outside_explicit_c_bounds():
    # |01| = 1.5: e_p(0) = 2.25 - 4 = -1.75 < -C_col = -1.5 (inside the geometric -3)
    pos = [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [3.5, 0.0, 0.0]]
    chain3(positions=pos)  # fine with the geometric C_col = 3
    with pytest.raises(ValueError, match=r"edge 0: e_p\(0\) = -1\.75 m\^2 must lie in"):
        chain3(positions=pos, C_col=1.5)


def test_rho_q0_below_initial_orientation_error_reports_smallest_valid_value():
    att = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, -0.7, 0.2]]
    # edge 1: e_q = q_1 - q_2 = (-0.3, 0.7, -0.2): max |e_q(0)| = 0.7
    chain3(attitudes=att, rho_q0=0.71)
    with pytest.raises(ValueError, match=r"edge 1 \(agent_1, agent_2\): rho_q0 = 0\.6") as exc:
        chain3(attitudes=att, rho_q0=0.6)
    assert re.search(r"max \|e_q\(0\)\| = 0\.7\b", str(exc.value))
    assert re.search(r"smallest valid value.*0\.7\b", str(exc.value))


def test_rho_q0_against_desired_offset():
    # zero attitudes, q_des = (0, 0, 1.234): e_q(0) = -q_des, max |e_q(0)| = 1.234
    with pytest.raises(ValueError, match=r"edge 0 .*1\.234") as exc:
        chain3(q_des=[0.0, 0.0, 1.234], rho_q0=1.2)
    assert "rho_q0" in str(exc.value)
    chain3(q_des=[0.0, 0.0, 1.234], rho_q0=1.24)


def test_rho_q0_uses_wrapped_orientation_error():
    # yaw 3.0 vs -3.0: the raw difference 6.0 wraps to 6 - 2 pi = -0.2832
    att = [[0.0, 0.0, 3.0], [0.0, 0.0, -3.0], [0.0, 0.0, -3.0]]
    chain3(attitudes=att, rho_q0=0.3, rho_q_inf=0.05)  # 0.2832 < 0.3: valid
    with pytest.raises(ValueError, match=r"edge 0 .*0\.283185"):
        chain3(attitudes=att, rho_q0=0.25, rho_q_inf=0.05)


@pytest.mark.parametrize("theta, agent", [(1.6, 2), (-math.pi / 2, 1), (1.55, 0)])
def test_initial_pitch_near_singularity(theta, agent):
    att = np.zeros((3, 3))
    att[agent, 1] = theta
    # default singularity_margin 0.05: |theta| < pi/2 - 0.05 = 1.520796
    with pytest.raises(ValueError, match=rf"agent_{agent}: initial pitch theta.*1\.5208"):
        chain3(attitudes=att.tolist(), rho_q0=math.pi)


def test_initial_pitch_margin_is_configurable():
    att = [[0.0, 1.4, 0.0], [0.0, 1.4, 0.0], [0.0, 1.4, 0.0]]
    chain3(attitudes=att)  # 1.4 < 1.5208
    with pytest.raises(ValueError, match=r"agent_0: initial pitch.*1\.3708"):
        chain3(attitudes=att, singularity_margin=0.2)  # pi/2 - 0.2 = 1.370796


@pytest.mark.parametrize(
    "field, value, pattern",
    [
        ("mass", 0.0, r"mass range \[0\.0, 0\.0\] must be > 0"),
        ("mass", [-1.0, 1.0], r"mass range \[-1\.0, 1\.0\] must be > 0"),
        ("mass", [0.0, 1.0], r"mass range .* must be > 0"),
        ("inertia", [0.0, 1.0], r"inertia range .* must be > 0"),
        ("inertia", -0.5, r"inertia range .* must be > 0"),
        ("mass", [2.0, 1.0], r"mass = \[2\.0, 1\.0\]: lo must be <= hi"),
        ("dt", 0.0, r"dt must be > 0"),
        ("dt", -1e-3, r"dt must be > 0"),
        ("control_period", 0.0, r"control_period must be > 0"),
        ("control_period", -0.01, r"control_period must be > 0"),
        ("duration", 0.0, r"duration must be > 0"),
        ("radius", 0.0, r"radius: agent 0 .* must be > 0"),
        ("radius", [0.5, -0.1, 0.5], r"radius: agent 1 .* must be > 0"),
        ("sensing_range", [4.0, 4.0, 0.0], r"sensing_range: agent 2 .* must be > 0"),
        ("gamma", [1.0, 0.0, 1.0], r"gamma: agent 1 .* must be > 0"),
        ("rho_p_inf", [0.1, -0.1], r"rho_p_inf: edge 1 .* must be > 0"),
        ("l_q", 0.0, r"l_q: edge 0 .* must be > 0"),
        ("dt", float("nan"), r"dt must be finite"),
        ("dt", "fast", r"dt must be a number"),
    ],
)
def test_non_positive_parameters(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        chain3(**{field: value})


@pytest.mark.parametrize(
    "dt, control_period",
    [(0.003, 0.01), (0.002, 0.001), (0.001, 0.0004), (0.004, 0.011)],
)
def test_control_period_not_a_whole_multiple_of_dt(dt, control_period):
    with pytest.raises(ValueError, match=r"control_period = .* whole multiple of dt = "):
        chain3(dt=dt, control_period=control_period)


@pytest.mark.parametrize(
    "dt, control_period, k", [(0.004, 0.012, 3), (1e-4, 1e-3, 10), (0.01, 0.01, 1)]
)
def test_control_period_whole_multiple_accepted(dt, control_period, k):
    assert chain3(dt=dt, control_period=control_period).substeps == k


def test_explicit_c_col_larger_than_geometry():
    # geometric C_col = 2^2 - 1^2 = 3
    with pytest.raises(
        ValueError, match=r"edge 0: C_col = 3\.5 m\^2 exceeds the geometric value 3 m\^2"
    ):
        chain3(C_col=3.5)
    with pytest.raises(ValueError, match=r"edge 1: C_col = .*\(0, 3\]"):
        chain3(C_col=[3.0, 3.01])
    np.testing.assert_array_equal(chain3(C_col=3.0).c_col, [3.0, 3.0])
    np.testing.assert_array_equal(chain3(C_col=[1.0, 2.0]).c_col, [1.0, 2.0])


def test_explicit_c_con_larger_than_geometry():
    # geometric C_con = 4^2 - 2^2 = 12
    with pytest.raises(ValueError, match=r"edge 0: C_con = 12\.5 .* geometric value 12 m\^2"):
        chain3(C_con=12.5)
    with pytest.raises(ValueError, match=r"C_col: edge 0 .* must be > 0"):
        chain3(C_col=0.0)


@pytest.mark.parametrize("rho_q_inf, rho_q0", [(0.5, 0.5), (0.8, 0.5), ([0.1, 1.6], 1.5)])
def test_rho_q_inf_not_below_rho_q0(rho_q_inf, rho_q0):
    with pytest.raises(ValueError, match=r"edge \d: rho_q_inf = .* must be < rho_q0"):
        chain3(rho_q_inf=rho_q_inf, rho_q0=rho_q0)


def test_rho_q0_above_pi():
    with pytest.raises(ValueError, match=r"edge 0: rho_q0 must be <= pi"):
        chain3(rho_q0=3.5)


@pytest.mark.parametrize(
    "field, value, pattern",
    [
        (
            "radius",
            [0.5, 0.5],
            r"radius must be .*one value per agent \(shape \(3,\)\), got shape \(2,\)",
        ),
        ("sensing_range", [4.0] * 4, r"sensing_range .* got shape \(4,\)"),
        ("positions", [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], r"positions .* got shape \(2, 3\)"),
        ("positions", [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], r"positions .* got shape \(3, 2\)"),
        ("attitudes", [[0.0, 0.0, 0.0]] * 2, r"attitudes .* got shape \(2, 3\)"),
        ("velocities", [0.0, 0.0], r"velocities .* got shape \(2,\)"),
        (
            "d_des",
            [2.0, 2.0, 2.0],
            r"d_des .*one value per edge \(shape \(2,\)\), got shape \(3,\)",
        ),
        ("q_des", [0.0, 0.5], r"q_des .* got shape \(2,\)"),
        ("gamma", [5.0, 5.0], r"gamma .*per agent .* got shape \(2,\)"),
        ("edges", [[0, 1, 2]], r"edges must be a list of \[tail, head\] pairs"),
    ],
)
def test_wrong_array_shapes(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        chain3(**{field: value})


def test_positions_and_distance_range_together():
    with pytest.raises(ValueError, match="either"):
        chain3(distance_range=[1.5, 2.5])


def test_sampled_distance_range_must_lie_inside_d_col_d_con():
    # default: d_col = 1, d_con = sqrt(7) = 2.64575
    with pytest.raises(ValueError, match=r"distance_range \[0\.9, 2\.0\].*\(1, 2\.64575\)"):
        load_scenario("default", distance_range=[0.9, 2.0])
    with pytest.raises(ValueError, match=r"distance_range.*\(1, 2\.64575\)"):
        load_scenario("default", distance_range=[1.5, 2.7])


def test_sampled_attitude_spread_must_be_below_rho_q0():
    with pytest.raises(ValueError, match=r"attitude_spread = 1\.5 rad must be < rho_q0"):
        load_scenario("default", attitude_spread=1.5)  # default rho_q0 = 1.5


def test_load_scenario_prefixes_the_source():
    with pytest.raises(ValueError, match=r"^envs/default\.toml: .*rho_q_inf"):
        load_scenario("default", rho_q_inf=2.0)


# ---------------------------------------------------------------------- sampling
def _assert_valid_initial(scn: Scenario, init: InitialState) -> None:
    n = scn.n_agents
    for a in (init.p, init.q, init.v, init.omega):
        assert a.shape == (n, 3) and np.all(np.isfinite(a))
    lo, hi = scn.distance_range
    t, h = scn.edges[:, 0], scn.edges[:, 1]
    lengths = np.linalg.norm(init.p[t] - init.p[h], axis=1)
    assert np.all(lengths >= lo - 1e-9) and np.all(lengths <= hi + 1e-9), lengths
    for i in range(n):
        for j in range(i + 1, n):
            gap = np.linalg.norm(init.p[i] - init.p[j])
            assert gap >= scn.radius[i] + scn.radius[j] + scn.clearance - 1e-9, (i, j, gap)
    e_q = _wrap(init.q[t] - init.q[h] - scn.q_des)
    assert np.abs(e_q).max() <= scn.attitude_spread + 1e-9
    assert np.all(np.abs(e_q).max(axis=1) < scn.rho_q0)
    assert np.all(np.abs(init.q[:, 1]) < math.pi / 2 - scn.singularity_margin)
    assert np.all(np.abs(init.v) <= scn.speed_range)
    assert np.all(np.abs(init.omega) <= scn.angular_speed_range)


def test_default_sampled_initial_states_satisfy_t0_conditions():
    scn = load_scenario("default")
    assert scn.is_sampled
    # the numbers the checks below rely on, from default.toml
    assert scn.distance_range == (1.5, 2.4) and scn.clearance == 0.2
    assert scn.attitude_spread == 0.6
    for seed in range(150):
        init = scn.sample_initial_state(np.random.default_rng(seed))
        _assert_valid_initial(scn, init)
        scn.check_initial_state(init)


@pytest.mark.parametrize("name", ["star_n5", "chain_n8"])
def test_other_sampled_scenarios_satisfy_t0_conditions(name):
    if name not in scenario_names():
        pytest.skip(f"{name} is not shipped")
    scn = load_scenario(name)
    for seed in range(25):
        _assert_valid_initial(scn, scn.sample_initial_state(np.random.default_rng(seed)))


def test_random_tree_sampled_initial_states_satisfy_t0_conditions():
    scn = random_tree_scenario(20, seed=3)
    for seed in range(10):
        _assert_valid_initial(scn, scn.sample_initial_state(np.random.default_rng(seed)))


def _as_initial(f: np.ndarray) -> InitialState:
    """An (N, 12) initial-state row block (p, q, v, omega) as an InitialState."""
    return InitialState(f[:, 0:3].copy(), f[:, 3:6].copy(), f[:, 6:9].copy(), f[:, 9:12].copy())


@pytest.mark.parametrize("which", ["default", "random_tree"])
def test_sample_formation_kernel_writes_a_valid_formation(which):
    """The compiled sampler, called directly: one (N, 12) row block per draw, valid at
    t = 0, centred on the origin, and the same draw as ``sample_initial_state``."""
    scn = load_scenario("default") if which == "default" else random_tree_scenario(12, seed=5)
    spec, topo = pack_sampling(scn), pack_topology(scn)
    for seed in range(20):
        st = R.state_from(np.random.default_rng(seed))
        f = np.full((scn.n_agents, 12), np.nan)
        assert sample_formation(st, spec, topo, f) is True
        init = _as_initial(f)
        _assert_valid_initial(scn, init)
        scn.check_initial_state(init)
        np.testing.assert_allclose(init.p.mean(axis=0), 0.0, atol=1e-12)
        g = np.random.default_rng(seed)
        ref = scn.sample_initial_state(g)
        np.testing.assert_array_equal(init.p, ref.p)
        np.testing.assert_array_equal(init.q, ref.q)
        assert (R.state_from(g) == st).all()  # both left the stream at the same place


def test_sample_formation_kernel_reports_an_impossible_formation():
    scn = load_scenario("default")
    # bodies 50 m apart cannot sit on edges of at most 2.4 m
    spec = pack_sampling(scn)._replace(clearance=50.0)
    f = np.zeros((scn.n_agents, 12))
    st = R.state_from(np.random.default_rng(0))
    assert sample_formation(st, spec, pack_topology(scn), f) is False


def test_sample_initial_state_is_deterministic_per_seed():
    scn = load_scenario("default")
    a = scn.sample_initial_state(np.random.default_rng(7))
    b = scn.sample_initial_state(np.random.default_rng(7))
    for x, y in ((a.p, b.p), (a.q, b.q), (a.v, b.v), (a.omega, b.omega)):
        np.testing.assert_array_equal(x, y)
    c = scn.sample_initial_state(np.random.default_rng(8))
    assert not np.allclose(a.p, c.p)
    assert not np.allclose(a.q, c.q)


def test_check_initial_state_rejects_bad_states():
    scn = load_scenario("default")
    init = scn.sample_initial_state(np.random.default_rng(0))
    p = init.p.copy()
    p[1] = p[0] + np.array([0.9, 0.0, 0.0])  # edge 0 shorter than d_col = 1
    with pytest.raises(ValueError, match=r"edge 0 \(agent_0, agent_1\) collide at t=0"):
        scn.check_initial_state(InitialState(p, init.q, init.v, init.omega))
    with pytest.raises(ValueError, match=r"initial p must have shape \(4, 3\)"):
        scn.check_initial_state(InitialState(init.p[:3], init.q, init.v, init.omega))
    v = init.v.copy()
    v[2, 0] = np.nan
    with pytest.raises(ValueError, match="initial v has a non-finite value"):
        scn.check_initial_state(InitialState(init.p, init.q, v, init.omega))


def test_explicit_initial_state_is_returned_unchanged():
    scn = chain3(velocities=[0.1, 0.0, -0.2], angular_velocities=[[0.0, 0.0, 0.0]] * 3)
    init = scn.sample_initial_state(np.random.default_rng(0))
    np.testing.assert_array_equal(init.p, CHAIN3["positions"])
    np.testing.assert_array_equal(init.v, [[0.1, 0.0, -0.2]] * 3)
    init2 = scn.sample_initial_state(np.random.default_rng(99))
    np.testing.assert_array_equal(init.p, init2.p)


# ---------------------------------------------------------------------- packaging
_IGNORE = shutil.ignore_patterns(
    ".git",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    "results",
    "runs",
    ".venv",
    "*.nbi",
    "*.nbc",
    "*.pyc",
)


def _source_copy(tmp_path: Path) -> Path:
    """A clean copy of the source tree (building in place would write build/ and egg-info
    into the shared checkout, and a stale build/lib could mask a packaging bug)."""
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=_IGNORE)
    return src


def _shipped_tomls() -> set[str]:
    return {f"ppc_marl/envs/{p.name}" for p in ENVS.glob("*.toml")}


def _package_modules() -> set[str]:
    """Every module of the package's source tree (its subpackages included): importing
    ``load_scenario`` from an installed copy imports ``ppc_marl``, which needs them all."""
    pkg = REPO / "ppc_marl"
    mods = {f"ppc_marl/{p.relative_to(pkg).as_posix()}" for p in pkg.rglob("*.py")}
    assert {"ppc_marl/scenario/model.py", "ppc_marl/scenario/loading.py"} <= mods
    return mods


def test_build_py_ships_the_scenario_files(tmp_path):
    """setuptools' build_py (what a wheel holds) maps envs/*.toml to ppc_marl/envs/."""
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("setuptools is not importable")
    src = _source_copy(tmp_path)
    out = tmp_path / "lib"
    proc = subprocess.run(
        [sys.executable, "-c", "import setuptools; setuptools.setup()", "build_py", "-d", str(out)],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    files = {str(p.relative_to(out)).replace("\\", "/") for p in out.rglob("*") if p.is_file()}
    assert {"ppc_marl/envs/paper_n4.toml", "ppc_marl/envs/default.toml"} <= files
    assert _shipped_tomls() <= files
    assert "ppc_marl/envs/__init__.py" in files  # importlib.resources needs the package
    # the scenario code (now the ppc_marl.scenario subpackage) and what it imports
    assert {
        "ppc_marl/scenario/__init__.py",
        "ppc_marl/scenario/model.py",
        "ppc_marl/scenario/loading.py",
        "ppc_marl/scenario/graph.py",
        "ppc_marl/scenario/packing.py",
        "ppc_marl/core/sampling.py",
    } <= files
    missing = _package_modules() - files
    assert not missing, f"modules left out of the build: {sorted(missing)}"
    assert (out / "ppc_marl/envs/paper_n4.toml").read_bytes() == (
        ENVS / "paper_n4.toml"
    ).read_bytes()


def _can_build_wheels_without_isolation() -> str | None:
    if importlib.util.find_spec("setuptools") is None:
        return "setuptools is not importable"
    has_wheel = importlib.util.find_spec("wheel") is not None
    has_native = importlib.util.find_spec("setuptools.command.bdist_wheel") is not None
    if not (has_wheel or has_native):
        return "neither the 'wheel' package nor setuptools' own bdist_wheel is importable"
    return None


def test_wheel_contains_the_scenario_files(tmp_path):
    reason = _can_build_wheels_without_isolation()
    if reason:
        pytest.skip(f"pip wheel --no-build-isolation cannot run: {reason}")
    src = _source_copy(tmp_path)
    dist = tmp_path / "dist"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            ".",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(dist),
        ],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=180,
    )
    log = proc.stdout + proc.stderr
    if proc.returncode != 0 and re.search(
        r"No module named '?(setuptools|wheel)|invalid command 'bdist_wheel'", log
    ):
        pytest.skip("setuptools/wheel not usable without build isolation")
    assert proc.returncode == 0, log
    wheels = list(dist.glob("ppc_marl-*.whl"))
    assert len(wheels) == 1, wheels
    with zipfile.ZipFile(wheels[0]) as zf:
        names = set(zf.namelist())
        assert "ppc_marl/envs/paper_n4.toml" in names
        assert "ppc_marl/envs/default.toml" in names
        assert _shipped_tomls() <= names
        assert "ppc_marl/envs/__init__.py" in names
        missing = _package_modules() - names
        assert not missing, f"modules left out of the wheel: {sorted(missing)}"
        assert zf.read("ppc_marl/envs/paper_n4.toml") == (ENVS / "paper_n4.toml").read_bytes()
