"""The ``ppc-marl`` command: ``paper``, ``simulate``, ``check``, ``bench``, ``scenarios``."""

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
    from .checker import check_scenario

    ok = True
    for target in args.targets:
        try:
            report = check_scenario(target, episodes=args.episodes, seed=args.seed)
        except (ValueError, TypeError, FileNotFoundError) as exc:
            print(f"FAIL {target}: {exc}")
            ok = False
            continue
        print(f"ok   {target}: {report}")
    return 0 if ok else 1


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

    sc = sub.add_parser("check", help="validate scenarios and run PPC on them")
    sc.add_argument("targets", nargs="+", help="scenario names or .toml paths")
    sc.add_argument("--episodes", type=int, default=5)
    sc.add_argument("--seed", type=int, default=0)
    sc.set_defaults(func=cmd_check)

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
