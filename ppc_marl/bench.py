"""``ppc-marl bench``: speed and memory of the hot paths, printed as a table and as JSON.

Each figure is the best of a few repetitions after a warm-up (compile excluded),
except the compile rows, which run in fresh subprocesses with an empty and then a warm
numba cache. Peers (PettingZoo MPE2, VMAS) are measured in fresh subprocesses of the same
run when installed (they are never dependencies), in windows alternating with ours;
each side keeps its best window. Memory is each process's peak RSS.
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


_FIRST_USE = {
    "simulate": "ppc_marl.simulate('paper_n4', duration=0.002)",
    "vec_env": (
        "v = ppc_marl.SharedPolicyVecEnv('default', n_copies=4, seed=0); v.reset(); "
        "v.step(np.zeros((v.num_envs, 6), np.float32))"
    ),
}


def _compile_times() -> dict:
    """First use (import + compile or cache load + a tiny run) in fresh processes, with an
    empty numba cache and then with the cache that run left."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for what, call in _FIRST_USE.items():
            code = (
                "import time; t=time.perf_counter(); import numpy as np, ppc_marl; "
                f"{call}; print(time.perf_counter()-t)"
            )
            for label in ("cold_cache_s", "warm_cache_s"):
                res = subprocess.run(
                    [sys.executable, "-c", code],
                    env=env,
                    capture_output=True,
                    text=True,
                    check=True,
                )
                out[f"{what}_{label}"] = float(res.stdout.strip().splitlines()[-1])
    return out


def _env_steps_per_s(seconds: float) -> float:
    from .environments.parallel import parallel_env
    from .policies import PPCPolicy

    env = parallel_env("default")
    pol = PPCPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(pol.act(obs))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs, *_ = env.step(pol.act(obs))
        n += 1
        if not env.agents:
            obs, _ = env.reset()
    return n / (time.perf_counter() - t0)


def _mpe2_steps_per_s(seconds: float) -> float | None:
    try:  # MPE2 ships simple_spread_v3 or, since 0.0.2 / 1.x, simple_spread_v4
        from mpe2 import simple_spread_v4 as simple_spread
    except ImportError:
        try:
            from mpe2 import simple_spread_v3 as simple_spread
        except ImportError:
            return None
    env = simple_spread.parallel_env(N=3)
    env.reset(seed=0)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step({a: spaces[a].sample() for a in env.agents})
        n += 1
        if not env.agents:
            env.reset()
    return n / (time.perf_counter() - t0)


def _vec_agent_steps_per_s(copies: int, seconds: float, policy: str, **env_kwargs) -> float:
    from .policies import PPCPolicy
    from .rl.vec_env import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv("default", n_copies=copies, seed=0, **env_kwargs)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    ppc = PPCPolicy(venv) if policy == "ppc" else None

    def act(o):
        if ppc is not None:
            return ppc.predict(o)[0]
        return rng.uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)

    for _ in range(5):
        obs, *_ = venv.step(act(obs))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs, *_ = venv.step(act(obs))
        n += 1
    return n * venv.num_envs / (time.perf_counter() - t0)


def _vmas_agent_steps_per_s(copies: int, seconds: float) -> float | None:
    try:
        import torch
        import vmas
    except ImportError:
        return None
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    env = vmas.make_env(
        "navigation", num_envs=copies, device="cpu", n_agents=4, seed=0, continuous_actions=True
    )
    env.reset()
    gen = torch.Generator().manual_seed(0)

    def act():  # uniform actions in the agents' [-1, 1] boxes, drawn in one tensor op each
        return [torch.rand(copies, 2, generator=gen) * 2 - 1 for _ in env.agents]

    for _ in range(5):
        env.step(act())
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(act())
        n += 1
    return n * copies * 4 / (time.perf_counter() - t0)


def _in_subprocess(fn: str, *args):
    """Run a peer's measurement in a fresh process (no thread pools of ours around)."""
    code = f"from ppc_marl.bench import {fn}; print({fn}(*{args!r}))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    last = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else "None"
    return None if last == "None" else float(last)


def _rss_mb(code: str) -> float:
    """Peak RSS [MB] of a fresh process running ``code`` (VmHWM; ru_maxrss would carry
    the parent's peak across fork + exec on Linux)."""
    prog = (
        "import numpy as np\n" + code + "\nhwm = [l for l in open('/proc/self/status') "
        "if l.startswith('VmHWM')][0]\nprint(int(hwm.split()[1]) / 1024)"
    )
    res = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, check=True)
    return float(res.stdout.strip().splitlines()[-1])


def run_bench(out: str | Path | None = "results/bench.json", quick: bool = False) -> dict:
    """Run the benchmarks, print a table and write JSON to ``out`` (None: don't write)."""
    from .rollout.simulate import simulate
    from .rollout.simulator import TeamSimulator
    from .scenario import load_scenario, random_tree_scenario

    repeat = 1 if quick else 3
    rows: list[tuple[str, float, str]] = []
    res: dict = {"command": "ppc-marl bench" + (" --quick" if quick else ""), "machine": _machine()}

    comp = _compile_times()
    res["compile"] = comp
    for what, label in (("simulate", "simulate()"), ("vec_env", "SharedPolicyVecEnv")):
        rows.append(
            (
                f"first use of {label}, empty numba cache (import + compile + tiny run)",
                comp[f"{what}_cold_cache_s"],
                "s",
            )
        )
        rows.append(
            (
                f"first use of {label}, warm numba cache (new process)",
                comp[f"{what}_warm_cache_s"],
                "s",
            )
        )

    simulate("paper_n4", duration=0.01)  # warm-up in this process
    t_paper = _best(lambda: simulate("paper_n4", duration=10.0, method="continuous"), repeat)
    res["paper_n4_continuous_10s_s"] = t_paper
    rows.append(("paper_n4, continuous, 10 s simulated at dt=1e-4 (wall)", t_paper, "s"))

    scn = load_scenario("default")
    batch = 256 if quick else 1024

    def batched():
        sim = TeamSimulator(scn, batch)
        sim.reset(range(batch))
        sim.advance(scn.n_steps, "ppc", "zoh")

    t_b = _best(batched, repeat)
    agent_steps = batch * scn.n_steps * scn.n_agents
    res["default_ppc_zoh_batched"] = {"copies": batch, "agent_steps_per_s": agent_steps / t_b}
    rows.append(
        (
            f"default, PPC zoh, {batch} copies x {scn.n_steps} steps: agent-steps/s",
            agent_steps / t_b,
            "1/s",
        )
    )

    per_agent = {}
    for n, periods in ((10, 2000), (1000, 100)):
        tree = random_tree_scenario(n, seed=1)

        def run(tree=tree, periods=periods):
            sim = TeamSimulator(tree, 1)  # one team, serial kernel
            sim.reset([0])
            sim.advance(periods, "ppc", "zoh")

        per_agent[n] = _best(run, repeat) / (periods * n)
        rows.append((f"random tree N={n}: time per agent-step (PPC zoh)", per_agent[n] * 1e6, "us"))
    res["per_agent_step_s"] = {str(k): v for k, v in per_agent.items()}
    res["n1000_over_n10"] = per_agent[1000] / per_agent[10]
    rows.append(("ratio N=1000 / N=10 per agent-step", res["n1000_over_n10"], "x"))

    # each comparison with a peer alternates windows of ours and the peer's, `rounds`
    # times, and keeps the best of each: slow phases of a shared machine hit both sides
    secs = 1.0 if quick else 2.0
    rounds = 1 if quick else 3
    env_sps = mpe = 0.0
    for _ in range(rounds):
        env_sps = max(env_sps, _env_steps_per_s(secs))
        mpe = max(mpe, _in_subprocess("_mpe2_steps_per_s", secs) or 0.0)
    mpe = mpe or None
    res["env_steps_per_s"] = {"ppc_marl_default_ppc": env_sps, "mpe2_simple_spread_n3": mpe}
    rows.append(("ParallelEnv default, PPC acting: env-steps/s", env_sps, "1/s"))
    if mpe:
        rows.append(("PettingZoo MPE2 simple_spread N=3, random actions: env-steps/s", mpe, "1/s"))
        rows.append(("ratio ppc_marl / MPE2", env_sps / mpe, "x"))
    copies = 256 if quick else 1024
    vec_rand = vec_noterm = vmas_sps = 0.0
    for _ in range(rounds):
        vec_rand = max(vec_rand, _vec_agent_steps_per_s(copies, secs, "random"))
        vmas_sps = max(vmas_sps, _in_subprocess("_vmas_agent_steps_per_s", copies, secs) or 0.0)
        # VMAS's loop never resets; the same here: no early termination, no resets
        vec_noterm = max(
            vec_noterm, _vec_agent_steps_per_s(copies, secs, "random", terminate_on=())
        )
    vmas_sps = vmas_sps or None
    vec_ppc = max(_vec_agent_steps_per_s(copies, secs, "ppc") for _ in range(rounds))
    res["vec_agent_steps_per_s"] = {
        "copies": copies,
        "random": vec_rand,
        "ppc": vec_ppc,
        "random_no_termination": vec_noterm,
        "vmas_navigation_4_agents": vmas_sps,
    }
    res["peer_rounds"] = rounds
    rows.append(
        (f"SharedPolicyVecEnv {copies} x 4, random actions: agent-steps/s", vec_rand, "1/s")
    )
    rows.append((f"SharedPolicyVecEnv {copies} x 4, PPC actions: agent-steps/s", vec_ppc, "1/s"))
    rows.append(
        (
            f"SharedPolicyVecEnv {copies} x 4, random, no termination: agent-steps/s",
            vec_noterm,
            "1/s",
        )
    )
    if vmas_sps:
        rows.append(
            (f"VMAS navigation 4 agents, {copies} envs, CPU: agent-steps/s", vmas_sps, "1/s")
        )
        rows.append(("ratio ppc_marl (random) / VMAS", vec_rand / vmas_sps, "x"))
        rows.append(("ratio ppc_marl (random, no termination) / VMAS", vec_noterm / vmas_sps, "x"))
    steps20 = "o = v.reset()\nfor _ in range(20): v.step(np.zeros((v.num_envs, 6), np.float32))"
    mem_batch = _rss_mb(
        "import ppc_marl\nv = ppc_marl.FormationBatchEnv('default', "
        "n_copies=1024, seed=0)\n" + steps20
    )
    mem_vec = _rss_mb(
        "import ppc_marl\nv = ppc_marl.SharedPolicyVecEnv('default', "
        "n_copies=1024, seed=0)\n" + steps20
    )
    mem_base = _rss_mb("import ppc_marl, stable_baselines3")
    mem_big = _rss_mb(
        "import ppc_marl\ne = ppc_marl.parallel_env(ppc_marl.random_tree_scenario(1000, seed=1))\n"
        "o, _ = e.reset(seed=0)\nfor _ in range(20): o, *_ = e.step({a: np.zeros(6, np.float32) "
        "for a in e.agents})"
    )
    mem_core = _rss_mb("import ppc_marl")
    res["memory_mb"] = {
        "batch_env_1024x4": mem_batch,
        "vec_env_1024x4": mem_vec,
        "imports_with_sb3": mem_base,
        "env_n1000": mem_big,
        "imports_core": mem_core,
    }
    rows.append(("peak RSS, FormationBatchEnv 1024 x 4 (process, no SB3/torch)", mem_batch, "MB"))
    rows.append(("peak RSS, SharedPolicyVecEnv 1024 x 4 (process, SB3 + torch)", mem_vec, "MB"))
    rows.append(("  of which imports alone (ppc_marl + stable_baselines3)", mem_base, "MB"))
    rows.append(("peak RSS, ParallelEnv N=1000 (process)", mem_big, "MB"))
    rows.append(("  of which imports alone (ppc_marl)", mem_core, "MB"))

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
