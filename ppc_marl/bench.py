"""``ppc-marl bench``: speed and memory of the hot paths, printed as a table and as JSON.

Each figure is the best of a few repetitions after a warm-up (compile excluded),
except the compile rows, which run in fresh subprocesses with an empty and then a warm
numba cache.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["run_bench"]


def _machine() -> dict:
    import numba
    import scipy

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _compile_times() -> dict:
    code = (
        "import time; t=time.perf_counter(); import ppc_marl; "
        "ppc_marl.simulate('paper_n4', duration=0.002); "
        "print(time.perf_counter()-t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_cache_s", "warm_cache_s"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                 text=True, check=True)  # fmt: skip
            out[label] = float(res.stdout.strip().splitlines()[-1])
    return out


def run_bench(out: str | Path | None = "results/bench.json", quick: bool = False) -> dict:
    """Run the benchmarks, print a table and write JSON to ``out`` (None: don't write)."""
    from . import random_tree_scenario, simulate
    from .scenario import load_scenario
    from .simulator import TeamSimulator

    repeat = 1 if quick else 3
    rows: list[tuple[str, float, str]] = []
    res: dict = {"command": "ppc-marl bench" + (" --quick" if quick else ""),
                 "machine": _machine()}  # fmt: skip

    comp = _compile_times()
    res["compile"] = comp
    rows.append(("first use, empty numba cache (import + compile + tiny run)",
                 comp["cold_cache_s"], "s"))  # fmt: skip
    rows.append(("first use, warm numba cache (new process)", comp["warm_cache_s"], "s"))

    simulate("paper_n4", duration=0.01)  # warm-up in this process
    t_paper = _best(lambda: simulate("paper_n4", duration=10.0, method="continuous"), repeat)
    res["paper_n4_continuous_10s_s"] = t_paper
    rows.append(("paper_n4, continuous, 10 s simulated at dt=1e-4 (wall)", t_paper, "s"))

    scn = load_scenario("default")
    batch = 256 if quick else 1024

    def batched():
        sim = TeamSimulator(scn, batch)
        rng = np.random.default_rng(0)
        sim.reset(rng)
        sim.advance(scn.n_steps, sim.draw_noise(rng, scn.n_steps), "ppc", "zoh")

    t_b = _best(batched, repeat)
    agent_steps = batch * scn.n_steps * scn.n_agents
    res["default_ppc_zoh_batched"] = {"copies": batch, "agent_steps_per_s": agent_steps / t_b}
    rows.append((f"default, PPC zoh, {batch} copies x {scn.n_steps} steps: agent-steps/s",
                 agent_steps / t_b, "1/s"))  # fmt: skip

    per_agent = {}
    for n, b in ((10, 100), (1000, 1)):
        tree = random_tree_scenario(n, seed=1)

        def run(tree=tree, b=b):
            sim = TeamSimulator(tree, b)
            rng = np.random.default_rng(0)
            sim.reset(rng)
            sim.advance(100, sim.draw_noise(rng, 100), "ppc", "zoh")

        per_agent[n] = _best(run, repeat) / (100 * n * b)
        rows.append((f"random tree N={n}: time per agent-step (PPC zoh)", per_agent[n] * 1e6, "us"))
    res["per_agent_step_s"] = {str(k): v for k, v in per_agent.items()}
    res["n1000_over_n10"] = per_agent[1000] / per_agent[10]
    rows.append(("ratio N=1000 / N=10 per agent-step", res["n1000_over_n10"], "x"))

    print(f"command: {res['command']}")
    print("machine: " + ", ".join(f"{k}={v}" for k, v in res["machine"].items()))
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'value':>12}  unit")
    for name, val, unit in rows:
        print(f"{name:<{w}}  {val:>12.4g}  {unit}")
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {out}")
    return res
