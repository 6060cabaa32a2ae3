"""The ``ppc-marl`` command: ``evaluate``, ``paper``, ``train``, ``simulate``, ``render``,
``check``, ``bench``, ``scenarios``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["main"]


def _metrics_table(metrics: dict) -> str:
    keys = [
        "envelopes_held", "velocity_envelopes_held", "min_margin_p", "min_margin_q",
        "min_margin_v", "violation_steps", "collision_steps", "connectivity_loss_steps",
        "singular_steps", "settling_time", "final_distance_error_max", "final_e_q_max",
        "integral_u2", "saturation_fraction", "max_abs_force", "max_abs_torque",
    ]  # fmt: skip
    rows = []
    for k in keys:
        v = metrics[k]
        rows.append(f"  {k:<26} {v:.6g}" if isinstance(v, float) else f"  {k:<26} {v}")
    return "\n".join(rows)


def _write_rollout(roll, out: Path, figures: bool) -> list[Path]:
    from .plotting import paper_figures

    out.mkdir(parents=True, exist_ok=True)
    roll.to_csv(out / "trajectory.csv")
    (out / "metrics.json").write_text(json.dumps(roll.metrics, indent=2) + "\n")
    made = [out / "trajectory.csv", out / "metrics.json"]
    if figures:
        made += paper_figures(roll, out)
    return made


def cmd_paper(args) -> int:
    from .simulate import simulate

    t0 = time.perf_counter()
    roll = simulate("paper_n4", controller="ppc", seed=args.seed, duration=args.duration,
                    method=args.method)  # fmt: skip
    wall = time.perf_counter() - t0
    made = _write_rollout(roll, Path(args.out), figures=True)
    m = roll.metrics
    print(
        f"paper_n4 reproduction: PPC, method={args.method}, seed={args.seed}, "
        f"{roll.t[-1]:.3g} s simulated in {wall:.2f} s wall (compile included on first use)"
    )
    print("minimum normalized margins over every physics step (1: zero error, 0: on the bound):")
    for k, (mp, mq) in enumerate(zip(m["min_margin_p_per_edge"], m["min_margin_q_per_edge"],
                                     strict=True)):  # fmt: skip
        a, b = roll.scenario.edges[k]
        print(f"  edge {k} ({a}-{b}): distance {mp:.4f}  orientation {mq:.4f}")
    per_agent = "  ".join(f"{v:.4f}" for v in m["min_margin_v_per_agent"])
    print(f"  velocity level per agent: {per_agent}")
    print(_metrics_table(m))
    print("wrote " + ", ".join(str(p) for p in made))
    held = m["envelopes_held"] and m["velocity_envelopes_held"]
    print("every envelope held with margin > 0" if held else "AN ENVELOPE WAS LEFT")
    return 0 if held or args.method != "continuous" else 1


def cmd_simulate(args) -> int:
    from .scenario import load_scenario
    from .simulate import simulate

    scn = load_scenario(args.scenario)
    roll = simulate(scn, controller=args.controller, seed=args.seed, duration=args.duration,
                    method=args.method)  # fmt: skip
    print(f"{scn.name}: controller={args.controller}, method={args.method}, seed={args.seed}")
    print(_metrics_table(roll.metrics))
    if args.out:
        made = _write_rollout(roll, Path(args.out), figures=args.figures)
        print("wrote " + ", ".join(str(p) for p in made))
    return 0


def cmd_check(args) -> int:
    import contextlib
    import io

    from .checker import check_env, check_scenario
    from .env import parallel_env
    from .scenario import load_scenario

    ok = True
    for target in args.targets:
        try:
            report = check_scenario(target, episodes=args.episodes, seed=args.seed)
            print(f"ok   {target}: scenario: {report}")
            if args.skip_env:
                continue
            cycles = min(load_scenario(target).n_steps, args.env_cycles)
            with contextlib.redirect_stdout(io.StringIO()):  # PettingZoo prints as it goes
                summary = check_env(parallel_env(target, max_cycles=cycles), seed=args.seed)
            print(f"ok   {target}: env: {summary}")
        except (ValueError, TypeError, FileNotFoundError, AssertionError) as exc:
            print(f"FAIL {target}: {exc}")
            ok = False
    return 0 if ok else 1


def cmd_evaluate(args) -> int:
    from .evaluation import run_evaluation

    t0 = time.perf_counter()
    res = run_evaluation(
        out=args.out, scenarios=tuple(args.scenarios), policies=args.policies or None,
        episodes=args.episodes, seed=args.seed, periods=tuple(args.periods),
        scales=tuple(args.scales), map_episodes=args.map_episodes, workers=args.workers,
        models_root=args.models, plots=not args.no_plots,
    )  # fmt: skip
    print((Path(args.out) / "summary.md").read_text())
    print(f"wrote {args.out}/: episodes.csv, summary.json, summary.md, guarantee_map.csv, "
          f"figures ({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return 0 if res["summary"] else 1


def cmd_train(args) -> int:
    from .training import main as train_main

    rest = [args.algo, "--scenario", args.scenario, "--seed", str(args.seed), "--runs", args.runs,
            "--configs", args.configs]  # fmt: skip
    if args.name:
        rest += ["--name", args.name]
    if args.timesteps:
        rest += ["--timesteps", str(args.timesteps)]
    if args.resume:
        rest += ["--resume", args.resume]
    return train_main(rest)


def cmd_render(args) -> int:
    from PIL import Image

    from .env import parallel_env
    from .policies import GradientPolicy, PPCPolicy, RandomPolicy, ZeroPolicy

    env = parallel_env(args.scenario, render_mode="rgb_array")
    policy = {"ppc": PPCPolicy, "gradient": GradientPolicy, "zero": ZeroPolicy,
              "random": RandomPolicy}[args.policy](env)  # fmt: skip
    obs, _ = env.reset(seed=args.seed)
    frames = [Image.fromarray(env.render())]
    step = 0
    while env.agents and step < args.steps:
        obs, *_ = env.step(policy.act(obs))
        step += 1
        if step % args.every == 0 or not env.agents:
            frames.append(Image.fromarray(env.render()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ms = int(1000 * env.scenario.control_period * args.every)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=ms, loop=0)
    print(f"wrote {out}: {len(frames)} frames, {step} steps of {env.scenario.name} "
          f"({args.policy}, seed {args.seed})")  # fmt: skip
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import load_scenario, scenario_names

    for name in scenario_names():
        scn = load_scenario(name)
        print(f"{name:<14} N={scn.n_agents:<4} M={scn.n_edges:<4} T={scn.control_period:g}s "
              f"dt={scn.dt:g}s  {scn.description}")  # fmt: skip
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    run_bench(out=args.out, quick=args.quick)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ppc-marl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("paper", help="reproduce the paper's simulation (Figs. 2-6, CSV)")
    sp.add_argument("--out", default="results/paper", help="output folder")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--duration", type=float, default=10.0)
    sp.add_argument("--method", default="continuous", choices=["continuous", "zoh", "solve_ivp"])
    sp.set_defaults(func=cmd_paper)

    ss = sub.add_parser("simulate", help="simulate a scenario in closed loop")
    ss.add_argument("scenario", nargs="?", default="default", help="name or .toml path")
    ss.add_argument("--controller", default="ppc", choices=["ppc", "gradient", "zero"])
    ss.add_argument("--method", default="zoh", choices=["continuous", "zoh", "solve_ivp"])
    ss.add_argument("--seed", type=int, default=0)
    ss.add_argument("--duration", type=float, default=None)
    ss.add_argument("--out", default=None, help="write CSV, metrics.json (and figures)")
    ss.add_argument("--figures", action="store_true", help="with --out: also the figures")
    ss.set_defaults(func=cmd_simulate)

    sc = sub.add_parser("check", help="validate scenarios, run PPC on them and check the env")
    sc.add_argument("targets", nargs="+", help="scenario names or .toml paths")
    sc.add_argument("--episodes", type=int, default=5)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument(
        "--env-cycles",
        type=int,
        default=1000,
        help="episode length for the env checks (the scenario's, capped)",
    )
    sc.add_argument("--skip-env", action="store_true", help="only the scenario checks")
    sc.set_defaults(func=cmd_check)

    se = sub.add_parser("evaluate", help="judge policies against PPC's envelope guarantees")
    se.add_argument("--out", default="results/evaluate")
    se.add_argument("--scenarios", nargs="+", default=["default"])
    se.add_argument(
        "--policies",
        nargs="*",
        default=None,
        help="ppc, gradient, zero and/or model folders (default: all shipped)",
    )
    se.add_argument("--models", default="baselines/models", help="folder of shipped models")
    se.add_argument("--episodes", type=int, default=100)
    se.add_argument("--seed", type=int, default=0)
    se.add_argument(
        "--periods",
        type=float,
        nargs="+",
        default=[0.01, 0.02, 0.04, 0.06, 0.08],
        help="guarantee map: control periods [s]",
    )
    se.add_argument(
        "--scales",
        type=float,
        nargs="+",
        default=[0.0, 1.0, 2.0, 4.0, 8.0],
        help="guarantee map: disturbance scales",
    )
    se.add_argument("--map-episodes", type=int, default=20)
    se.add_argument("--workers", type=int, default=2)
    se.add_argument("--no-plots", action="store_true")
    se.set_defaults(func=cmd_evaluate)

    st = sub.add_parser("train", help="train a stable-baselines3 baseline")
    st.add_argument("algo", choices=["ppo", "residual_ppo", "sac"])
    st.add_argument("--scenario", default="default")
    st.add_argument("--name", default=None)
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--timesteps", type=int, default=None)
    st.add_argument("--runs", default="runs")
    st.add_argument("--configs", default="baselines/configs")
    st.add_argument("--resume", default=None)
    st.set_defaults(func=cmd_train)

    sr = sub.add_parser("render", help="an animated GIF of one episode")
    sr.add_argument("scenario", nargs="?", default="default")
    sr.add_argument("--policy", default="ppc", choices=["ppc", "gradient", "zero", "random"])
    sr.add_argument("--seed", type=int, default=0)
    sr.add_argument("--steps", type=int, default=250, help="env steps to run at most")
    sr.add_argument("--every", type=int, default=5, help="render every this many steps")
    sr.add_argument("--out", default="results/render.gif")
    sr.set_defaults(func=cmd_render)

    sl = sub.add_parser("scenarios", help="list the shipped scenarios")
    sl.set_defaults(func=cmd_scenarios)

    sb = sub.add_parser("bench", help="measure speed and memory; print a table, write JSON")
    sb.add_argument("--out", default="results/bench.json")
    sb.add_argument("--quick", action="store_true", help="fewer repetitions")
    sb.set_defaults(func=cmd_bench)

    args = p.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
