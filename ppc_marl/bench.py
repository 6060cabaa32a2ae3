"""``ppc-marl bench``: speed, compile time and memory, printed as a table and as JSON.

Every figure is measured in a fresh subprocess, ours and the peers' alike (PettingZoo
MPE2, VMAS on the CPU; never dependencies, skipped when absent), in windows that
alternate between the two sides of a comparison, best window of each side kept: slow
phases of a shared machine then hit both. Both sides of a throughput comparison act
with fixed uniform random actions, drawn once before the timed window.

Compile rows run in fresh processes with an empty kernel cache (a temporary
``PPC_MARL_CACHE_DIR``), then again with the cache that run left. Memory is each
process's peak resident set (VmHWM).
"""

from __future__ import annotations

import json
import math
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


# ---------------------------------------------------------------------- measurements
# (each runs in its own fresh process, see _child)
def _parallel_env_stepper():
    """ParallelEnv ``default``, PPC acting from observations: one env-step per call."""
    import ppc_marl

    env = ppc_marl.parallel_env("default")
    pol = ppc_marl.PPCPolicy(env)
    obs = [env.reset(seed=0)[0]]

    def step():
        obs[0] = env.step(pol.act(obs[0]))[0]
        if not env.agents:
            obs[0] = env.reset()[0]

    return step, 1


def _mpe2_stepper():
    """PettingZoo MPE2 ``simple_spread`` N=3, random actions: one env-step per call."""
    try:  # MPE2 ships simple_spread_v3 or (newer) simple_spread_v4
        from mpe2 import simple_spread_v4 as simple_spread
    except ImportError:
        try:
            from mpe2 import simple_spread_v3 as simple_spread
        except ImportError:
            return None
    env = simple_spread.parallel_env(N=3)
    env.reset(seed=0)
    spaces = {a: env.action_space(a) for a in env.possible_agents}

    def step():
        env.step({a: spaces[a].sample() for a in env.agents})
        if not env.agents:
            env.reset()

    return step, 1


def _batch_stepper(copies: int, policy: str = "random", terminate: bool = True):
    """FormationBatchEnv ``default``: ``copies * 4`` agent-steps per call.

    Fixed uniform random actions, or PPC acting from the observations.
    """
    import ppc_marl

    kw = {} if terminate else {"terminate_on": ()}
    venv = ppc_marl.FormationBatchEnv("default", n_copies=copies, seed=0, **kw)
    obs = [venv.reset()]
    actions = np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, 6)).astype(np.float32)
    ppc = ppc_marl.PPCPolicy(venv) if policy == "ppc" else None

    def step():
        obs[0] = venv.step(actions if ppc is None else ppc.predict(obs[0])[0])[0]

    return step, venv.num_envs


def _vmas_stepper(copies: int):
    """VMAS ``navigation``, 4 agents, CPU: ``copies * 4`` agent-steps per call.

    Fixed uniform random actions.
    """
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
    actions = [torch.rand(copies, 2, generator=gen) * 2 - 1 for _ in env.agents]
    return (lambda: env.step(actions)), copies * 4


def _torchrl_stepper(copies: int, which: str = "ours", terminate: bool = True):
    """A TorchRL env of ``copies`` teams of 4 stepped as a collector does.

    ``step_and_maybe_reset`` with fixed uniform random actions: ours
    (:class:`~ppc_marl.FormationTorchRLEnv` on ``default``) or TorchRL's ``VmasEnv``
    ``navigation`` on the CPU.
    """
    try:
        import torch

        if which == "ours":
            import ppc_marl

            kw = {} if terminate else {"terminate_on": ()}
            env = ppc_marl.FormationTorchRLEnv("default", n_copies=copies, seed=0, **kw)
        else:
            from torchrl.envs.libs.vmas import VmasEnv

            env = VmasEnv(
                "navigation",
                num_envs=copies,
                n_agents=4,
                device="cpu",
                continuous_actions=True,
                seed=0,
            )
    except ImportError:
        return None
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    spec = env.full_action_spec[("agents", "action")]
    gen = torch.Generator().manual_seed(0)
    action = (torch.rand(spec.shape, generator=gen) * 2 - 1).to(spec.dtype)
    td = [env.reset()]

    def step():
        td[0].set(("agents", "action"), action)
        td[0] = env.step_and_maybe_reset(td[0])[1]

    return step, copies * 4


STEPPERS = {
    "torchrl": _torchrl_stepper,
    "parallel_env": _parallel_env_stepper,
    "mpe2": _mpe2_stepper,
    "batch": _batch_stepper,
    "vmas": _vmas_stepper,
}


def serve(name: str, *args) -> None:
    """A benchmark child: build ``STEPPERS[name](*args)``, then step it on request.

    It warms the stepper, prints ``ready`` (or ``missing``), then for every ``go SECONDS``
    line on stdin steps for that long and prints the rate (units per second).
    """
    made = STEPPERS[name](*args)
    if made is None:
        print("missing", flush=True)
        return
    step, units = made
    for _ in range(5):
        step()
    print("ready", flush=True)
    for line in sys.stdin:
        seconds = float(line.split()[1])
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            step()
            n += 1
        print(n * units / (time.perf_counter() - t0), flush=True)


def _spawn(name: str, args: tuple):
    code = f"from ppc_marl.bench import serve; serve({name!r}, *{args!r})"
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PPC_MARL_QUIET": "1"},
    )
    status = proc.stdout.readline().strip()
    if status != "ready":
        proc.stdin.close()
        proc.wait()
        if status == "missing":
            return None
        raise RuntimeError(f"bench child {name}{args} failed to start")
    return proc


def _burst(proc, seconds: float) -> float:
    proc.stdin.write(f"go {seconds}\n")
    proc.stdin.flush()
    return float(proc.stdout.readline())


def _side_by_side(ours: tuple, theirs: tuple | None, pairs: int, burst: float) -> dict:
    """Both sides in fresh processes, alive together and taking turns (ABBA order).

    ``pairs`` bursts of ``burst`` seconds each, so that both see the same phases of a
    shared host. Medians of each side's rates and of the per-pair ratios.
    """
    procs = [_spawn(*ours), _spawn(*theirs) if theirs else None]
    rates: list[list[float]] = [[], []]
    try:
        for k in range(pairs):
            order = (0, 1) if k % 2 == 0 else (1, 0)
            for side in order:
                if procs[side] is not None:
                    rates[side].append(_burst(procs[side], burst))
    finally:
        for proc in procs:
            if proc is not None:
                proc.stdin.close()
                proc.wait()
    a = np.array(rates[0])
    out = {"ours": float(np.median(a)), "ours_best": float(a.max()), "bursts": pairs}
    if theirs and procs[1] is None:
        out["missing_peer"] = theirs[0]
    if rates[1]:
        b = np.array(rates[1])
        out |= {
            "theirs": float(np.median(b)),
            "theirs_best": float(b.max()),
            "ratio": float(np.median(a / b)),
        }
    return out


def judge_overhead(copies: int, cycles: int) -> dict:
    """``evaluate`` against a bare ``FormationBatchEnv.step`` loop: seconds per step.

    Same copies, same batched policy (PPC from the observations), the policy's calls
    timed and left out of both: seconds per step of each, and their ratio.
    """
    import ppc_marl

    def timed(policy):
        spent = [0.0]

        def act(rows):
            t = time.perf_counter()
            out = policy.predict(rows)[0]
            spent[0] += time.perf_counter() - t
            return out

        act.batched = True
        return act, spent

    opts = {"max_cycles": cycles, "terminate_on": ()}
    venv = ppc_marl.FormationBatchEnv("default", n_copies=copies, autoreset=False, **opts)
    ppc_marl.evaluate("ppc", "default", 2, max_cycles=5)  # warm every kernel of the judge
    best_env = best_judge = math.inf
    for _ in range(3):
        act, spent = timed(ppc_marl.PPCPolicy(venv))
        t0 = time.perf_counter()
        venv.seed_copies(range(copies))
        obs = venv.reset()
        for _ in range(cycles):
            obs, *_ = venv.step(act(obs))
        best_env = min(best_env, (time.perf_counter() - t0 - spent[0]) / cycles)
        act, spent = timed(ppc_marl.PPCPolicy(venv))
        t0 = time.perf_counter()
        rep = ppc_marl.evaluate(act, "default", copies, 0, **opts)
        best_judge = min(best_judge, (time.perf_counter() - t0 - spent[0]) / cycles)
        assert rep.summary["episodes"] == copies
    return {"env_step_s": best_env, "judge_step_s": best_judge, "ratio": best_judge / best_env}


def tree_per_agent_step(n_agents: int, periods: int) -> float:
    """One team on a random tree, PPC zoh, serial kernel: seconds per agent-step."""
    from ppc_marl import random_tree_scenario
    from ppc_marl.rollout.simulator import TeamSimulator

    tree = random_tree_scenario(n_agents, seed=1)
    sim = TeamSimulator(tree, 1)
    sim.reset([0])
    sim.advance(2, "ppc", "zoh")
    best = np.inf
    for _ in range(3):
        sim.reset([0])
        t0 = time.perf_counter()
        sim.advance(periods, "ppc", "zoh")
        best = min(best, time.perf_counter() - t0)
    return best / (periods * n_agents)


def judge_per_agent_step(n_agents: int, episodes: int, duration: float = 2.0) -> float:
    """The judge on a random tree (max degree 4), PPC: wall seconds per agent-step.

    ``ppc_marl.evaluate("ppc", tree, episodes)`` with the episodes shortened to
    ``duration`` [s]; the best of three timed runs after a warm-up (kernels compiled or
    loaded), divided by ``episodes * steps * n_agents``.

    Parameters
    ----------
    n_agents : int
        Team size of the random tree.
    episodes : int
        Episodes per timed run (batched copies).
    duration : float
        Simulated seconds per episode.

    Returns
    -------
    float
        Wall seconds per agent-step.
    """
    import ppc_marl

    tree = ppc_marl.random_tree_scenario(n_agents, seed=1, max_degree=4).replace(duration=duration)
    ppc_marl.evaluate("ppc", tree, 1, 0)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        rep = ppc_marl.evaluate("ppc", tree, episodes, 0)
        best = min(best, time.perf_counter() - t0)
        assert rep.summary["episodes"] == episodes
    return best / (episodes * tree.n_steps * n_agents)


def paper_run(method: str, rtol: float | None = None, atol: float | None = None) -> dict:
    """10 s of ``paper_n4`` (the ``ppc-marl paper`` run): wall seconds, rhs evaluations."""
    import ppc_marl

    tol = {"rtol": rtol, "atol": atol}
    ppc_marl.simulate("paper_n4", duration=0.01, method=method, **tol)  # warm-up (compile)
    t0 = time.perf_counter()
    roll = ppc_marl.simulate("paper_n4", duration=10.0, method=method, **tol)
    return {
        "wall_s": time.perf_counter() - t0,
        "rhs_evaluations": roll.stats["rhs_evaluations"],
        "held": roll.metrics["envelopes_held"],
    }


def first_use(what: str, t0: float | None = None) -> dict:
    """Seconds from import to a first use (``what``), in a fresh child.

    The first PPC-driven ParallelEnv step, or the first batched step of 1024 copies, or
    a first short ``simulate()``: seconds since ``t0`` (the child's
    ``time.perf_counter()`` before it imported anything; default: now), whether kernels
    compiled ahead of time were used, and the seconds numba compiled for.
    """
    t0 = time.perf_counter() if t0 is None else t0
    import ppc_marl

    from .core import aot
    from .environments.kernels import wait_for_helpers

    if what == "parallel_env":
        env = ppc_marl.parallel_env("default")
        pol = ppc_marl.PPCPolicy(env)
        obs, _ = env.reset(seed=0)
        env.step(pol.act(obs))
    elif what == "batch_env":
        venv = ppc_marl.FormationBatchEnv("default", n_copies=1024, seed=0)
        venv.reset()
        venv.step(np.zeros((venv.num_envs, 6), np.float32))
    elif what == "simulate":
        ppc_marl.simulate("paper_n4", duration=0.01)
    seconds = time.perf_counter() - t0
    wait_for_helpers()  # a helper compiling the parallel step must not disturb what follows
    return {
        "seconds": seconds,
        "ahead_of_time": bool(aot.exports()),
        "jit_compile_s": ppc_marl.core.jit.compile_seconds(),
    }


def prepare_kernels() -> bool:
    """Have the batched env's parallel step compiled (or loaded) before anything is timed.

    With kernels compiled ahead of time, a process with an empty cache steps on one core
    while a helper compiles it. True when the parallel step is in use afterwards.
    """
    import ppc_marl

    from .environments.engine import PARALLEL_MIN_COPIES
    from .environments.kernels import wait_for_helpers

    venv = ppc_marl.FormationBatchEnv("default", n_copies=PARALLEL_MIN_COPIES, seed=0)
    venv.reset()
    acts = np.zeros((venv.num_envs, 6), np.float32)
    venv.step(acts)
    wait_for_helpers()
    venv.step(acts)
    return venv.engine.kernels.parallel


def peak_rss_mb(code: str) -> float:
    exec(code, {"np": np})
    hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM")][0]
    return int(hwm.split()[1]) / 1024


def _child(fn: str, *args, env: dict | None = None, timed: bool = False):
    """Run ``fn(*args)`` of this module in a fresh process; its JSON result.

    ``timed``: pass the child's ``time.perf_counter()`` from before its first import,
    last.
    """
    start = "import time; t0 = time.perf_counter(); " if timed else ""
    call = f"{fn}(*{args!r}, t0)" if timed else f"{fn}(*{args!r})"
    code = f"{start}import json; from ppc_marl.bench import {fn}; print(json.dumps({call}))"
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {}), "PPC_MARL_QUIET": "1"},
    )
    lines = res.stdout.strip().splitlines()
    if res.returncode != 0 or not lines:
        raise RuntimeError(f"bench child {fn}{args} failed:\n{res.stderr[-2000:]}")
    return json.loads(lines[-1])


def run_bench(
    out: str | Path | None = "results/bench.json", quick: bool = False, benchmarl: bool = False
) -> dict:
    """Run the benchmarks, print a table and write JSON to ``out`` (None: don't write).

    Parameters
    ----------
    out : str or Path or None
        The JSON file written (its folder made); None writes none.
    quick : bool
        Fewer bursts (6 a side, not 20) and 256 copies instead of 1024.
    benchmarl : bool
        Also BenchMARL MAPPO on this env and on VMAS ``navigation`` with the same
        settings, two runs a side in ABBA order (about 4 minutes each at the full
        settings).

    Returns
    -------
    dict
        Every measurement: the command, the machine, first use, the continuous-time
        run, the envs against their peers, the judge's overhead, scaling and memory
        (and BenchMARL's frames per second).
    """
    pairs = 6 if quick else 20  # bursts per side, taking turns
    burst = 0.5
    copies = 256 if quick else 1024
    rows: list[tuple[str, float | None, str]] = []
    flags = (" --quick" if quick else "") + (" --benchmarl" if benchmarl else "")
    res: dict = {"command": "ppc-marl bench" + flags, "machine": _machine()}
    _first_use_rows(res, rows)
    res["parallel_step_ready"] = _child("prepare_kernels")
    _continuous_rows(res, rows)
    _env_rows(res, rows, pairs, burst, copies, quick)
    _scaling_and_memory_rows(res, rows)
    if benchmarl:
        _benchmarl_rows(res, rows, quick)
    _print_table(res, rows)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {out}")
    return res


def _first_use_rows(res: dict, rows: list) -> None:
    """Cold and warm first use, each in a fresh process."""
    comp = {}
    for what in ("parallel_env", "batch_env", "simulate"):
        with tempfile.TemporaryDirectory() as cache:  # each from an empty cache of its own
            env = {"PPC_MARL_CACHE_DIR": cache}
            cold = _child("first_use", what, env=env, timed=True)
            warm = _child("first_use", what, env=env, timed=True)
        comp[what] = {
            "cold_cache_s": cold["seconds"],
            "warm_cache_s": warm["seconds"],
            "ahead_of_time": cold["ahead_of_time"],
            "cold_jit_compile_s": cold["jit_compile_s"],
        }
    res["first_use"] = comp
    for what, label, target in (
        ("parallel_env", "first PPC-driven ParallelEnv step", 6),
        ("batch_env", "first batched step (1024 x 4)", 12),
        ("simulate", "first simulate() (paper_n4)", None),
    ):
        rows.append(
            (
                f"import to {label}, empty cache"
                + (" (AOT kernels)" if comp[what]["ahead_of_time"] else " (JIT only)")
                + (f" (target <= {target} s)" if target else ""),
                comp[what]["cold_cache_s"],
                "s",
            )
        )
        rows.append((f"import to {label}, warm cache", comp[what]["warm_cache_s"], "s"))


def _continuous_rows(res: dict, rows: list) -> None:
    """The paper run in continuous time against the solve_ivp reference."""
    from .rollout.simulator import DEFAULT_ATOL, DEFAULT_RTOL

    ours = _child("paper_run", "continuous")
    ref = _child("paper_run", "solve_ivp")
    same = _child("paper_run", "solve_ivp", DEFAULT_RTOL, DEFAULT_ATOL)
    res["paper_n4_10s"] = {"continuous": ours, "solve_ivp": ref, "solve_ivp_same_tol": same}
    tol = f"rtol={DEFAULT_RTOL:g}, atol={DEFAULT_ATOL:g}"
    rows.append((f"paper_n4 10 s, continuous ({tol}): wall (target <= 3 s)", ours["wall_s"], "s"))
    rows.append(("  right-hand-side evaluations", ours["rhs_evaluations"], ""))
    for label, r in (("rtol=atol=1e-8 (its default)", ref), (tol, same)):
        rows.append((f"paper_n4 10 s, solve_ivp DOP853 {label}: wall", r["wall_s"], "s"))
        rows.append(("  right-hand-side evaluations", r["rhs_evaluations"], ""))
        rows.append(
            (
                "  ratio solve_ivp / continuous wall (target >= 20)",
                r["wall_s"] / ours["wall_s"],
                "x",
            )
        )


def _env_rows(res: dict, rows: list, pairs: int, burst: float, copies: int, quick: bool) -> None:
    """The envs against their peers (fresh processes taking turns), the judge."""
    par = _side_by_side(("parallel_env", ()), ("mpe2", ()), pairs, burst)
    res["env_steps_per_s"] = par
    rows.append(("ParallelEnv default, PPC acting: env-steps/s (median)", par["ours"], "1/s"))
    if "theirs" in par:
        rows.append(("PettingZoo MPE2 simple_spread N=3, random actions", par["theirs"], "1/s"))
        rows.append(
            ("  ratio ParallelEnv / MPE2, median of pairs (target >= 3)", par["ratio"], "x")
        )
    vs = _side_by_side(("batch", (copies,)), ("vmas", (copies,)), pairs, burst)
    noterm = _side_by_side(("batch", (copies, "random", False)), ("vmas", (copies,)), pairs, burst)
    ppc = _side_by_side(("batch", (copies, "ppc")), None, max(3, pairs // 3), burst)
    res["batch_agent_steps_per_s"] = {
        "copies": copies,
        "random": vs,
        "random_no_termination": noterm,
        "ppc": ppc,
    }
    label = f"FormationBatchEnv {copies} x 4"
    rows.append((f"{label}, fixed random actions: agent-steps/s (median)", vs["ours"], "1/s"))
    rows.append(("  same, PPC acting from observations", ppc["ours"], "1/s"))
    rows.append(("  same, terminate_on=() (no resets, as VMAS's loop)", noterm["ours"], "1/s"))
    if "theirs" in vs:
        rows.append(
            (
                f"VMAS navigation 4 agents, {copies} envs, CPU, fixed random actions",
                vs["theirs"],
                "1/s",
            )
        )
        rows.append(
            ("  ratio FormationBatchEnv / VMAS, median of pairs (target >= 2)", vs["ratio"], "x")
        )
        rows.append(("  same ratio, terminate_on=()", noterm["ratio"], "x"))
    _torchrl_rows(res, rows, pairs, burst, copies)
    missing = sorted({r["missing_peer"] for r in (par, vs, noterm) if "missing_peer" in r})
    if missing:
        note = f"peers not installed: {', '.join(missing)} (pip install '.[bench]')"
        rows.append((note, None, ""))

    judge = _child("judge_overhead", 256 if quick else 1024, 100 if quick else 200)
    res["judge_overhead"] = judge
    rows.append(
        (
            "evaluate(batched policy) per step, policy calls excluded",
            judge["judge_step_s"] * 1e3,
            "ms",
        )
    )
    rows.append(
        ("  FormationBatchEnv.step loop, same copies and policy", judge["env_step_s"] * 1e3, "ms")
    )
    rows.append(("  ratio judge / env step (target <= 1.5)", judge["ratio"], "x"))


def _torchrl_rows(res: dict, rows: list, pairs: int, burst: float, copies: int) -> None:
    """FormationTorchRLEnv against TorchRL's VmasEnv, both stepped as a collector does."""
    import importlib.util

    if importlib.util.find_spec("torchrl") is None:
        return
    peer = ("torchrl", (copies, "vmas")) if importlib.util.find_spec("vmas") else None
    trl = _side_by_side(("torchrl", (copies, "ours")), peer, pairs, burst)
    res["torchrl_agent_steps_per_s"] = trl
    label = f"FormationTorchRLEnv {copies} x 4, step_and_maybe_reset, fixed random actions"
    rows.append((label, trl["ours"], "1/s"))
    if "theirs" in trl:
        rows.append(
            (f"TorchRL VmasEnv navigation 4 agents, {copies} envs, CPU", trl["theirs"], "1/s")
        )
        rows.append(("  ratio FormationTorchRLEnv / VmasEnv (target >= 2)", trl["ratio"], "x"))


def _benchmarl_run(task: str, frames: int, per_batch: int, envs: int) -> dict | str:
    """One BenchMARL MAPPO run in a fresh process: its result, or the error's tail."""
    # our kernels come from the cache, as in any run after the first (not timed)
    warm = (
        "import ppc_marl; ppc_marl.FormationTorchRLEnv('default', n_copies=2).rollout(3); "
        if task == "formation"
        else ""
    )
    code = (
        f"import json, tempfile; {warm}from ppc_marl.rl.benchmarl_run import run_benchmarl; "
        f"r = run_benchmarl(max_frames={frames}, frames_per_batch={per_batch}, "
        f"envs_per_worker={envs}, task={task!r}, out=tempfile.mkdtemp()); "
        "r.pop('experiment'); print(json.dumps(r))"
    )
    env = {**os.environ, "PPC_MARL_QUIET": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        return proc.stderr.strip()[-120:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _benchmarl_rows(res: dict, rows: list, quick: bool) -> None:
    """BenchMARL MAPPO frames/s, training included, on this env and on VMAS navigation.

    4 agents with the same settings, each run in a fresh process (our kernels loaded
    from the cache, not compiled, in the timed run). Two runs a side in ABBA order (this
    env, VMAS, VMAS, this env): a run takes minutes, and the host's speed drifts over
    that time by more than the difference measured.
    """
    frames, per_batch, envs = (12_000, 6_000, 60) if quick else (120_000, 60_000, 600)
    got: dict = {"formation": [], "vmas_navigation": []}
    for task in ("formation", "vmas_navigation", "vmas_navigation", "formation"):
        run = _benchmarl_run(task, frames, per_batch, envs)
        if isinstance(run, str):
            rows.append((f"BenchMARL MAPPO on {task}: failed ({run})", None, ""))
            return
        got[task].append(run)
    res["benchmarl_mappo"] = {"frames": frames, "frames_per_batch": per_batch, "envs": envs, **got}
    ours, vmas = (
        float(np.mean([r["frames_per_second"] for r in got[t]]))
        for t in ("formation", "vmas_navigation")
    )
    label = f"BenchMARL MAPPO, {envs} envs, {per_batch} frames/batch, mean of 2 runs (ABBA)"
    rows.append((f"{label}: this env", ours, "frames/s"))
    rows.append(("  same on VMAS navigation, 4 agents", vmas, "frames/s"))
    rows.append(("  ratio (target >= 1)", ours / vmas, "x"))


def _scaling_and_memory_rows(res: dict, rows: list) -> None:
    """Per-agent cost against team size; peak memory."""
    per = {n: _child("tree_per_agent_step", n, 2000 if n < 100 else 100) for n in (10, 1000)}
    res["per_agent_step_s"] = {str(k): v for k, v in per.items()}
    rows.append(("random tree N=10: time per agent-step (PPC zoh)", per[10] * 1e6, "us"))
    rows.append(("random tree N=1000: time per agent-step (PPC zoh)", per[1000] * 1e6, "us"))
    rows.append(("ratio N=1000 / N=10 (target <= 1.5)", per[1000] / per[10], "x"))
    judged = {n: _child("judge_per_agent_step", n, 128 if n < 100 else 2) for n in (10, 1024)}
    res["judge_per_agent_step_s"] = {str(k): v for k, v in judged.items()}
    rows.append(("judge, random tree N=10 (degree <= 4): per agent-step", judged[10] * 1e6, "us"))
    rows.append(("judge, random tree N=1024: per agent-step", judged[1024] * 1e6, "us"))
    rows.append(("ratio N=1024 / N=10 (target <= 1.5)", judged[1024] / judged[10], "x"))

    steps20 = "o = v.reset()\nfor _ in range(20): v.step(np.zeros((v.num_envs, 6), np.float32))"
    mem = {
        "batch_env_1024x4": _child(
            "peak_rss_mb",
            "import ppc_marl\nv = ppc_marl."
            "FormationBatchEnv('default', n_copies=1024, seed=0)\n" + steps20,
        ),
        "imports_core": _child("peak_rss_mb", "import ppc_marl"),
    }
    res["memory_mb"] = mem
    rows.append(("peak RSS, FormationBatchEnv 1024 x 4 (process)", mem["batch_env_1024x4"], "MB"))
    rows.append(("  of which imports alone (ppc_marl)", mem["imports_core"], "MB"))


def _print_table(res: dict, rows: list) -> None:
    print(f"command: {res['command']}")
    print("machine: " + ", ".join(f"{k}={v}" for k, v in res["machine"].items()))
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'value':>12}  unit")
    for name, val, unit in rows:
        shown = "-" if val is None else f"{val:.4g}"
        print(f"{name:<{w}}  {shown:>12}  {unit}")
