"""Probe: can numba.pycc compile the env step ahead of time, and is it the same step?

Run from the repository root: ``python docs/aot/probe_step_range.py [OUT_DIR]``.

1. Builds an extension module ``aot_step`` (numba.pycc, ``target_cpu="host"``) exporting
   ``step_range`` for the signature the ParallelEnv's step uses (12 arguments, records
   of arrays), and prints how long that took in this process.
2. In a fresh process, imports it, then runs 2 x 2000 PPC-driven ParallelEnv steps with
   the AOT step and with the JIT one (alternating), and prints the wall time of each and
   whether every observation was bitwise equal.

Only ``step_range`` is compiled ahead of time here; the episode start, the scenario
draw and the policy still come from numba's JIT (and its cache). This is a feasibility
probe for issue 12's cold-start targets, not part of the package.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

CHECK = r"""
import os, sys, time
sys.path.insert(0, sys.argv[1])
os.environ["PPC_MARL_QUIET"] = "1"
import numpy as np
import ppc_marl
from ppc_marl.environments import engine
t0 = time.perf_counter()
import aot_step
print(f"import of the AOT module: {time.perf_counter() - t0:.3f} s")
JIT = engine.step_range

def run(n, kernel):
    engine.step_range = kernel
    env = ppc_marl.parallel_env("default")
    pol = ppc_marl.PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    seen = []
    t = time.perf_counter()
    for _ in range(n):
        if not env.agents:
            obs, _ = env.reset()
        obs = env.step(pol.act(obs))[0]
        seen.append(np.concatenate([obs[a] for a in sorted(obs)]) if obs else np.zeros(0))
    return time.perf_counter() - t, seen

for _ in range(2):
    ta, a = run(2000, aot_step.step_range)
    tj, j = run(2000, JIT)
    same = len(a) == len(j) and all(np.array_equal(x, y) for x, y in zip(a, j))
    print(f"2000 steps: AOT {ta:.3f} s, JIT {tj:.3f} s (AOT/JIT {ta / tj:.2f}); "
          f"bitwise equal: {same}")
"""


def main() -> int:
    out = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="ppc_marl_aot_")
    os.environ["PPC_MARL_QUIET"] = "1"
    from numba.pycc import CC

    import ppc_marl
    from ppc_marl.environments import step

    env = ppc_marl.parallel_env("default")  # compiles (or loads) the JIT step once,
    pol = ppc_marl.PPCPolicy(env)  # for its signature
    obs, _ = env.reset(seed=0)
    env.step(pol.act(obs))
    (signature,) = step.step_range.signatures
    cc = CC("aot_step")
    cc.output_dir = out
    cc.target_cpu = "host"
    cc.export("step_range", signature)(step.step_range.py_func)
    t0 = time.perf_counter()
    cc.compile()
    seconds = time.perf_counter() - t0
    print(f"pycc build of step_range ({len(signature)} arguments): {seconds:.1f} s")
    return subprocess.run([sys.executable, "-c", CHECK, out]).returncode


if __name__ == "__main__":
    sys.exit(main())
