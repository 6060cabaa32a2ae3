"""The kernels compiled ahead of time (``ppc_marl.core.aot``) against numba's JIT.

The module builds them once into a temporary folder, as the install does, and checks
that the envs and the policy really call them, that they give the JIT's results bit for
bit, and that every mismatch (sources, versions, argument types, a switch-off) falls
back to the JIT kernels.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import ppc_marl
from ppc_marl import aot_build
from ppc_marl.controllers.base import act_rows
from ppc_marl.core import aot
from ppc_marl.environments.step import start_range, step_range

pytestmark = pytest.mark.skipif(
    shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None,
    reason="numba.pycc needs a C compiler",
)

FIRST_STEP_KERNELS = {"sample_formation", "start_range", "act_rows", "step_range"}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("aot")
    manifest = aot_build.build(folder)
    yield folder, manifest
    aot.use(None)


@pytest.fixture
def compiled(built):
    aot.use(built[0])
    yield built[0]
    aot.use(None)


@pytest.fixture
def jit_only(tmp_path):
    aot.use(tmp_path)  # a folder without a build
    yield
    aot.use(None)


def _parallel_env_run(steps: int):
    env = ppc_marl.parallel_env("default")
    pol = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=3)
    seen = []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        obs = env.step(pol.act(obs))[0]
        seen.append(np.concatenate([obs[a] for a in sorted(obs)]))
    return np.array(seen), env, pol


def _batch_run(steps: int, copies: int, **kw):
    venv = ppc_marl.FormationBatchEnv("default", n_copies=copies, seed=5, **kw)
    venv.reset()
    acts = np.random.default_rng(1).uniform(-1, 1, (steps, venv.num_envs, 6)).astype(np.float32)
    return np.array([venv.step(a)[0] for a in acts]), venv


def test_the_build_covers_the_kernels_a_first_step_calls(built):
    folder, manifest = built
    assert set(manifest["kernels"]) == FIRST_STEP_KERNELS
    assert manifest["source_hash"] == ppc_marl.core.jit.source_hash()
    aot.use(folder)
    try:
        table = aot.exports()
        assert set(table) == FIRST_STEP_KERNELS
        assert all(callable(fn) for builds in table.values() for _, fn in builds)
    finally:
        aot.use(None)


def test_parallel_env_and_ppc_on_compiled_kernels_equal_the_jit_bit_for_bit(built):
    aot.use(built[0])
    try:
        with_aot, env, pol = _parallel_env_run(400)  # crosses episode ends (autoreset off)
        assert env.engine.kernels.compiled
        assert env.engine.kernels.serial is not step_range
        assert env.engine.kernels.start_build is not start_range
        assert pol._act[1] is not act_rows
    finally:
        aot.use(None)
    aot.use(Path(tempfile.mkdtemp()))
    try:
        with_jit, env, pol = _parallel_env_run(400)
        assert env.engine.kernels.serial is step_range and pol._act[1] is act_rows
    finally:
        aot.use(None)
    assert np.array_equal(with_aot, with_jit)


def test_batched_env_serial_on_compiled_kernels_equals_the_jit_bit_for_bit(built):
    aot.use(built[0])
    try:
        with_aot, venv = _batch_run(300, copies=8)  # below the parallel threshold
        assert venv.engine.kernels.compiled
    finally:
        aot.use(None)
    aot.use(Path(tempfile.mkdtemp()))
    try:
        with_jit, venv = _batch_run(300, copies=8)
        assert not venv.engine.kernels.compiled
    finally:
        aot.use(None)
    assert np.array_equal(with_aot, with_jit)


def test_other_argument_types_take_the_jit_kernel(compiled):
    """float64 observations were not compiled ahead of time: the step, the start and the
    policy's law go to numba's dispatcher, and the env still runs."""
    obs, venv = _batch_run(5, copies=4, obs_dtype=np.float64)
    assert obs.dtype == np.float64 and np.isfinite(obs).all()
    eng = venv.engine
    assert eng.kernels.serial is step_range and eng.kernels.start_build is start_range
    args = eng.step_arguments(np.zeros(4, bool), np.zeros((4, 4, 6)), obs.shape[-1])[1]
    assert aot.choose(step_range, (0, 4, *args)) is step_range
    assert aot.choose(step_range, (0.0, 4, *args)) is step_range  # a float bound


@pytest.mark.parametrize("field", ["source_hash", "numba", "numpy", "cpu"])
def test_a_build_for_other_sources_versions_or_cpus_is_not_used(built, tmp_path, field):
    folder, manifest = built
    for path in folder.glob(f"{aot.MODULE}*"):
        shutil.copy(path, tmp_path / path.name)
    (tmp_path / aot.MANIFEST).write_text(json.dumps({**manifest, field: "0.0.other"}))
    aot.use(tmp_path)
    try:
        assert aot.exports() == {}
        env = ppc_marl.parallel_env("default")
        env.reset(seed=0)
        assert env.engine.kernels.start_build is start_range
    finally:
        aot.use(None)


def test_switched_off_by_the_environment(built, monkeypatch):
    monkeypatch.setenv("PPC_MARL_AOT", "0")
    aot.use(built[0])
    try:
        assert aot.exports() == {}
    finally:
        aot.use(None)


def test_a_manifest_without_its_module_is_not_used(built, tmp_path):
    shutil.copy(built[0] / aot.MANIFEST, tmp_path / aot.MANIFEST)
    aot.use(tmp_path)
    try:
        assert aot.exports() == {}
    finally:
        aot.use(None)


SWITCH = r"""
import json, os, sys, tempfile, time
sys.path.insert(0, sys.argv[3])  # the package under test, not the one in the working directory
os.environ["PPC_MARL_CACHE_DIR"] = tempfile.mkdtemp()  # nothing compiled yet
os.environ["PPC_MARL_QUIET"] = "1"
import numpy as np
from ppc_marl.core import aot
aot.use(sys.argv[1])
import ppc_marl
venv = ppc_marl.FormationBatchEnv("default", n_copies=64, seed=5)
venv.reset()
rng = np.random.default_rng(1)
obs, serial, t0 = [], 0, time.perf_counter()
def switched():
    return venv.engine.kernels is not None and venv.engine.kernels.parallel
while not switched() and time.perf_counter() - t0 < 600:
    a = rng.uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)
    obs.append(venv.step(a)[0])
    serial += 1
for _ in range(20):
    a = rng.uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)
    obs.append(venv.step(a)[0])
np.save(sys.argv[2], np.array(obs))
print(json.dumps({"serial": serial, "parallel": venv.engine.kernels.parallel,
                  "compiled": ppc_marl.core.jit.compile_seconds()}))
"""


@pytest.mark.slow
def test_batched_env_steps_serially_until_the_helper_compiled_the_parallel_kernel(built, tmp_path):
    """In a process with an empty kernel cache, the batched env's first steps run on the
    compiled serial kernel while a helper process compiles the parallel one; then it
    switches, and every observation equals a JIT-only run's bit for bit."""
    out = tmp_path / "obs.npy"
    # a working directory holding another ppc_marl: the helper must not import that one
    elsewhere = tmp_path / "elsewhere" / "ppc_marl"
    elsewhere.mkdir(parents=True)
    (elsewhere / "__init__.py").write_text("raise ImportError('not the package under test')\n")
    root = str(Path(ppc_marl.__file__).resolve().parents[1])
    res = subprocess.run(
        [sys.executable, "-c", SWITCH, str(built[0]), str(out), root],
        cwd=elsewhere.parent,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["parallel"], report
    assert report["serial"] >= 1
    assert report["compiled"] == 0.0  # the process itself never compiled
    seen = np.load(out)
    aot.use(tmp_path / "none")
    try:
        venv = ppc_marl.FormationBatchEnv("default", n_copies=64, seed=5)
        venv.reset()
        rng = np.random.default_rng(1)
        for k in range(len(seen)):
            a = rng.uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)
            assert np.array_equal(venv.step(a)[0], seen[k]), f"step {k}"
    finally:
        aot.use(None)
