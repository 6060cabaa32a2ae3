"""Long evaluations survive interruption: ``ppc-marl evaluate --resume`` continues a run
killed mid-way from the pieces it kept and ends with the files of an uninterrupted run;
on Ray, a worker killed mid-run costs only its task (retried), the files those of the
local run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from ppc_marl.cli import main
from ppc_marl.evaluation.partial import PARTIAL_DIR, PartialResults

TABLES = ("episodes.csv", "violations.csv", "guarantee_map.csv", "summary.json", "summary.md")

# 3 (scenario, policy) reports and 2 x 2 x 2 map cells, each a fraction of a second
ARGS = [
    "--policies", "ppc", "gradient", "zero", "--episodes", "2", "--seed", "3",
    "--map-episodes", "1", "--periods", "0.02", "0.04", "--scales", "1", "2",
    "--workers", "1", "--no-plots",
]  # fmt: skip


def _same_tables(a, b) -> None:
    for name in TABLES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_resume_after_a_kill_gives_the_files_of_an_uninterrupted_run(tmp_path, capsys):
    ref, out = tmp_path / "ref", tmp_path / "killed"
    assert main(["evaluate", "--out", str(ref), *ARGS]) == 0
    capsys.readouterr()
    pieces = out / PARTIAL_DIR
    cmd = [sys.executable, "-c", "import sys; from ppc_marl.cli import main; sys.exit(main())"]
    proc = subprocess.Popen(
        [*cmd, "evaluate", "--out", str(out), *ARGS],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 300  # a cold kernel cache compiles first
        while not (pieces.is_dir() and any(pieces.glob("*.pkl"))):
            assert proc.poll() is None, "the run ended before writing a piece"
            assert time.monotonic() < deadline, "no piece written in 300 s"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    kept = len(list(pieces.glob("*.pkl")))
    assert 1 <= kept < 11 and not (out / "summary.json").exists()

    assert main(["evaluate", "--out", str(out), "--resume", *ARGS]) == 0
    note = [ln for ln in capsys.readouterr().err.splitlines() if "resumed" in ln]
    assert note and f"resumed {kept} of 11" in note[-1]
    _same_tables(ref, out)
    # a run that ends leaves its files only
    assert not pieces.exists() and not (ref / PARTIAL_DIR).exists()


def test_resume_reuses_only_pieces_whose_inputs_match(tmp_path, capsys, monkeypatch):
    def args(*policies, seed=0):
        return ["--policies", *policies, "--episodes", "2", "--seed", str(seed)] + [
            "--map-episodes", "0", "--no-plots",
        ]  # fmt: skip

    out, ref = tmp_path / "out", tmp_path / "ref"
    # runs that leave their pieces, as a killed run does
    monkeypatch.setattr(PartialResults, "finish", lambda self: None)
    assert main(["evaluate", "--out", str(out), *args("ppc", "zero")]) == 0
    assert main(["evaluate", "--out", str(out), "--resume", *args("ppc", "zero", seed=1)]) == 0
    assert "resumed 0 of 2" in capsys.readouterr().err
    assert main(["evaluate", "--out", str(out), "--resume", *args("zero", "ppc", seed=1)]) == 0
    assert "resumed 2 of 2" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["evaluate", "--out", str(ref), *args("zero", "ppc", seed=1)]) == 0
    for name in ("episodes.csv", "summary.json", "summary.md"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    # a run without --resume starts over, and one that ends deletes its pieces
    assert main(["evaluate", "--out", str(out), *args("zero", "ppc", seed=1)]) == 0
    assert "resumed" not in capsys.readouterr().err
    assert not (out / PARTIAL_DIR).exists()


def test_a_piece_is_keyed_by_the_policy_files_content(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "actor.npz").write_bytes(b"one")
    first = PartialResults.key("report", str(model), episodes=2)
    assert first == PartialResults.key("report", str(model), episodes=2)
    assert first != PartialResults.key("report", str(model), episodes=3)
    (model / "actor.npz").write_bytes(b"two")
    assert first != PartialResults.key("report", str(model), episodes=2)
    assert PartialResults.key("report", object(), episodes=2) is None


_KILLER = """
import os
import signal
from pathlib import Path

from ppc_marl.policies import PPCPolicy

MARK = Path({mark!r})
DRIVER = {driver}


def ppc_once(env):
    # PPC, but the first Ray worker to build it kills itself (the driver never does)
    if os.getpid() != DRIVER and not MARK.exists():
        MARK.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return PPCPolicy(env)
"""


def test_a_ray_worker_killed_mid_run_costs_only_its_task(tmp_path):
    pytest.importorskip("ray", reason="the rllib extra")
    from ppc_marl.evaluation.judge import run_evaluation

    mark = tmp_path / "killed_once"
    factory = tmp_path / "killer.py"
    factory.write_text(_KILLER.format(mark=str(mark), driver=os.getpid()))
    kw = dict(
        policies=[f"{factory}:ppc_once", "zero"],
        episodes=2,
        seed=4,
        periods=(0.02, 0.04),
        scales=(1.0,),
        map_episodes=1,
        plots=False,
    )
    run_evaluation(out=tmp_path / "local", workers=1, **kw)
    assert not mark.exists()
    run_evaluation(out=tmp_path / "ray", backend="ray", **kw)
    assert mark.exists() and int(mark.read_text()) != os.getpid()
    _same_tables(tmp_path / "local", tmp_path / "ray")
