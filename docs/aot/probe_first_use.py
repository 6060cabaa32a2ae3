"""Probe: the first-use times with the kernels compiled ahead of time (numba.pycc).

Run from the repository root: ``python docs/aot/probe_first_use.py``.

Builds one extension module with the four serial kernels that the first PPC-driven
ParallelEnv step and the first batched step call from Python (``sample_formation``,
``start_range``, ``act_rows``, ``step_range``), each exported through
a thin entry function whose only statement calls the package's kernel: every kernel
body keeps the package's compile options (``error_model="numpy"`` above all; pycc's own
are numba's defaults). Then, each in a fresh process with an empty kernel cache
(``PPC_MARL_CACHE_DIR``), with the AOT kernels and with numba's JIT:

* import to the first PPC-driven ParallelEnv step, and the observations after 300 steps;
* import to the first batched step (1024 x 4, fixed uniform random actions), the
  observations after 300 steps, and the agent-steps/s of 200 more steps with the CPU
  time per wall second. The AOT run steps every copy with the serial ``step_range``:
  the JIT's parallel kernel calls numba's threading layer (``numba_parallel_for``),
  which an AOT module cannot link, and pycc itself compiles ``prange`` as a serial loop.

The observations of the AOT and the JIT runs are compared bit for bit. This is a
feasibility probe for the cold-start targets, not part of the package: the package
compiles with numba's JIT only.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

ENTRIES = """
from ppc_marl.controllers.base import act_rows
from ppc_marl.core.sampling import sample_formation
from ppc_marl.environments.step import start_range, step_range


def sample_formation_entry(stream, spec, topo, out):
    return sample_formation(stream, spec, topo, out)


def start_range_entry(copies, given, spec, batch, setup, task, obs, failed):
    start_range(copies, given, spec, batch, setup, task, obs, failed)


def act_rows_entry(obs, own_size, n_slots, params, agent_of_row, mem, scale, view, out, held):
    act_rows(obs, own_size, n_slots, params, agent_of_row, mem, scale, view, out, held)


def step_range_entry(lo, hi, inputs, plant, state, monitor, topo, design, physics, spec,
                     task, out):
    step_range(lo, hi, inputs, plant, state, monitor, topo, design, physics, spec, task, out)

"""

RUN = r"""
import os, resource, sys, tempfile, time
t0 = time.perf_counter()
os.environ["PPC_MARL_CACHE_DIR"] = tempfile.mkdtemp()
os.environ["PPC_MARL_QUIET"] = "1"
what, mode, folder = sys.argv[1:4]
import numpy as np
import ppc_marl
from ppc_marl import policies
from ppc_marl.environments import engine, parallel
from ppc_marl.scenario import model
if mode == "aot":
    sys.path.insert(0, folder)
    import ppc_marl_aot_probe as aot
    model.sample_formation = parallel.sample_formation = aot.sample_formation
    engine.start_range, engine.step_range = aot.start_range, aot.step_range
    engine.step_parallel = lambda chunks, inputs, *rest: aot.step_range(
        0, inputs.frozen.shape[0], inputs, *rest)
    policies.act_rows = aot.act_rows
if what == "parallel_env":
    env = ppc_marl.parallel_env("default")
    pol = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    obs = env.step(pol.act(obs))[0]
    first = time.perf_counter() - t0
    for _ in range(300):
        if not env.agents:
            obs, _ = env.reset()
        obs = env.step(pol.act(obs))[0]
    final = np.concatenate([obs[a] for a in sorted(obs)])
    rate = ""
else:
    venv = ppc_marl.FormationBatchEnv("default", n_copies=1024, seed=0)
    venv.reset()
    acts = np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)
    final = venv.step(acts)[0]
    first = time.perf_counter() - t0
    for _ in range(300):
        final = venv.step(acts)[0]
    r0, t = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for _ in range(200):
        venv.step(acts)
    dt, r1 = time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF)
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    rate = f"; {200 * venv.num_envs / dt / 1e6:.2f} M agent-steps/s, CPU/wall {cpu / dt:.2f}"
np.save(os.path.join(folder, f"{what}_{mode}.npy"), final)
compiled = ppc_marl.core.jit.compile_seconds()
print(f"{what} {mode}: import to first step {first:.2f} s (numba compiled {compiled:.1f} s){rate}")
"""


def build(folder: str) -> float:
    """Build ``ppc_marl_aot_probe`` in ``folder``; returns the pycc seconds."""
    os.environ["PPC_MARL_QUIET"] = "1"
    import numba
    from numba.pycc import CC

    from ppc_marl.bench import first_use

    for what in ("parallel_env", "batch_env"):  # the JIT kernels' own signatures
        first_use(what)
    path = os.path.join(folder, "ppc_marl_aot_entries.py")
    with open(path, "w") as f:
        f.write(ENTRIES)
    sys.path.insert(0, folder)
    import ppc_marl_aot_entries as entries

    cc = CC("ppc_marl_aot_probe")
    cc.output_dir = folder
    cc.target_cpu = "host"
    for name in ("sample_formation", "start_range", "act_rows", "step_range"):
        (signature,) = getattr(entries, name).signatures
        cc.export(name, signature)(numba.njit(getattr(entries, f"{name}_entry")).py_func)
    t0 = time.perf_counter()
    cc.compile()
    return time.perf_counter() - t0


def main() -> int:
    import numpy as np

    folder = tempfile.mkdtemp(prefix="ppc_marl_aot_")
    print(f"pycc build of the four kernels: {build(folder):.1f} s (in {folder})")
    for what in ("parallel_env", "batch_env"):
        for mode in ("aot", "jit"):
            subprocess.run([sys.executable, "-c", RUN, what, mode, folder], check=True)
        a, j = (np.load(os.path.join(folder, f"{what}_{m}.npy")) for m in ("aot", "jit"))
        print(
            f"  {what}: AOT and JIT observations after 300 steps bitwise equal: "
            f"{np.array_equal(a, j)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
