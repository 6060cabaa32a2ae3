"""``ppc-marl paper``'s fast path: figures drawn by worker processes are the in-process
figures pixel for pixel, and ``import ppc_marl`` leaves the envs, the judge and matplotlib
for first use while every public name still resolves."""

import subprocess
import sys

import numpy as np
import pytest

import ppc_marl
from ppc_marl.cli import main as cli_main
from ppc_marl.viz.paper import PAPER_FIGURE_NAMES, PaperFigureWorkers


@pytest.fixture(scope="module")
def short_roll():
    return ppc_marl.simulate("paper_n4", duration=0.05)


def _pixels(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGBA"))


@pytest.mark.parametrize("workers", [1, 2])
def test_worker_figures_are_the_in_process_figures(short_roll, tmp_path, workers):
    from ppc_marl.viz.plotting import paper_figures

    here = paper_figures(short_roll, tmp_path / "here")
    with PaperFigureWorkers(workers=workers) as pool:
        pool.submit(short_roll, tmp_path / "workers")
        there = pool.result()
    assert [p.name for p in there] == list(PAPER_FIGURE_NAMES)
    assert [p.name for p in here] == list(PAPER_FIGURE_NAMES)
    for a, b in zip(here, there, strict=True):
        assert b.parent == tmp_path / "workers"
        assert np.array_equal(_pixels(a), _pixels(b)), a.name


def test_workers_refuse_a_bad_count_and_a_result_before_submit():
    for bad in (3, -1, True, 1.5):
        with pytest.raises(ValueError, match="workers"):
            PaperFigureWorkers(workers=bad)
    with PaperFigureWorkers(workers=0) as pool, pytest.raises(RuntimeError, match="submit"):
        pool.result()


def test_cli_paper_with_and_without_workers_writes_the_same_files(tmp_path, capsys):
    for n in (0, 2):
        out = tmp_path / str(n)
        args = ["paper", "--out", str(out), "--duration", "0.05", "--method", "rk4"]
        assert cli_main([*args, "--figure-workers", str(n)]) == 0
    capsys.readouterr()
    names = sorted(p.name for p in (tmp_path / "0").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "2").iterdir())
    assert set(PAPER_FIGURE_NAMES) | {"trajectory.csv", "metrics.json"} == set(names)
    csv = [(tmp_path / n / "trajectory.csv").read_bytes() for n in ("0", "2")]
    assert csv[0] == csv[1]
    for name in PAPER_FIGURE_NAMES:
        assert np.array_equal(_pixels(tmp_path / "0" / name), _pixels(tmp_path / "2" / name))


def test_import_leaves_the_envs_the_judge_and_matplotlib_for_first_use():
    code = (
        "import sys, ppc_marl, gymnasium\n"
        "late = ('ppc_marl.environments', 'ppc_marl.evaluation', 'ppc_marl.rollout', "
        "'matplotlib', 'numba', 'pettingzoo')\n"
        "print([m for m in late if m in sys.modules])\n"
        "print('ppc_marl/Formation-v2' in gymnasium.registry)\n"
        "ppc_marl.simulate\n"
        "print('ppc_marl.rollout.simulate' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split("\n")
    assert out[:3] == ["[]", "True", "True"]


def test_every_public_name_resolves():
    optional = {"SharedPolicyVecEnv", "FormationTorchRLEnv"}  # their extras may be missing
    for name in sorted(set(ppc_marl.__all__) - optional):
        assert getattr(ppc_marl, name) is not None, name
    assert set(ppc_marl.__all__) <= set(dir(ppc_marl))
    with pytest.raises(AttributeError, match="no_such_name"):
        ppc_marl.no_such_name  # noqa: B018
