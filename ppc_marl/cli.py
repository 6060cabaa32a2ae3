"""The ``ppc-marl`` command.

Its subcommands: ``evaluate``, ``paper``, ``train``, ``simulate``, ``render``, ``check``,
``bench``, ``scenarios``.

A user error (an unknown scenario, a bad value) is one line on stderr and exit status 2;
a check that fails is exit status 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["main", "UsageError"]


#: Top-level modules of the ``rl`` extra (a missing one is a one-line error).
RL_EXTRA = ("stable_baselines3", "torch", "yaml")


class UsageError(Exception):
    """A bad command line, reported as one line with exit status 2."""


def _metrics_table(metrics: dict) -> str:
    keys = [
        "envelopes_held",
        "velocity_envelopes_held",
        "min_margin_p",
        "min_margin_q",
        "min_margin_v",
        "violation_steps",
        "collision_steps",
        "connectivity_loss_steps",
        "singular_steps",
        "held_at_bound",
        "settling_time",
        "final_distance_error_max",
        "final_e_q_max",
        "integral_u2",
        "saturation_fraction",
        "max_abs_force",
        "max_abs_torque",
    ]
    rows = []
    for k in keys:
        v = metrics[k]
        rows.append(f"  {k:<26} {v:.6g}" if isinstance(v, float) else f"  {k:<26} {v}")
    return "\n".join(rows)


def _write_rollout(roll, out: Path, figures: bool, workers=None) -> list[Path]:
    """The CSV, the metrics and (``figures``) Figs. 2-6.

    The figures are drawn by ``workers`` (a started
    :class:`~ppc_marl.viz.paper.PaperFigureWorkers`) while this process writes the CSV.
    """
    out.mkdir(parents=True, exist_ok=True)
    if figures and workers is not None:
        workers.submit(roll, out)
    roll.to_csv(out / "trajectory.csv")
    (out / "metrics.json").write_text(json.dumps(roll.metrics, indent=2) + "\n")
    made = [out / "trajectory.csv", out / "metrics.json"]
    if figures and workers is not None:
        made += workers.result()
    elif figures:
        from .viz.plotting import paper_figures

        made += paper_figures(roll, out)
    return made


def _print_exits(roll) -> None:
    for e in roll.exits:
        where = f"edge {e['edge']}" if e["edge"] is not None else f"agent_{e['agent']}"
        print(
            f"  envelope left: level {e['level']}, {where}, at t = {e['time']:.6g} s "
            f"(margin reached {e['margin']:.3g})"
        )


def cmd_paper(args) -> int:
    from .rollout.simulate import simulate
    from .viz.paper import PaperFigureWorkers, auto_workers

    # worker processes import matplotlib while this one simulates, then draw the figures
    # while it writes the CSV
    n = auto_workers() if args.figure_workers is None else args.figure_workers
    with PaperFigureWorkers(workers=n) as workers:
        t0 = time.perf_counter()
        roll = simulate(
            "paper_n4",
            controller="ppc",
            seed=args.seed,
            duration=args.duration,
            method=args.method,
            rtol=args.rtol,
            atol=args.atol,
        )
        wall = time.perf_counter() - t0
        made = _write_rollout(roll, Path(args.out), figures=True, workers=workers)
    m = roll.metrics
    tol = f", rtol={roll.metrics['rtol']:g}, atol={roll.metrics['atol']:g}" if "rtol" in m else ""
    print(
        f"paper_n4 reproduction: PPC, method={args.method}{tol}, seed={args.seed}, "
        f"{roll.t[-1]:.3g} s simulated in {wall:.2f} s wall (compile included on first use)"
    )
    print("minimum normalized margins over every step (1: zero error, 0: on the bound):")
    for k, (mp, mq) in enumerate(
        zip(m["min_margin_p_per_edge"], m["min_margin_q_per_edge"], strict=True)
    ):
        a, b = roll.scenario.edges[k]
        print(f"  edge {k} ({a}-{b}): distance {mp:.4f}  orientation {mq:.4f}")
    per_agent = "  ".join(f"{v:.4f}" for v in m["min_margin_v_per_agent"])
    print(f"  velocity level per agent: {per_agent}")
    _print_exits(roll)
    print(_metrics_table(m))
    print("wrote " + ", ".join(str(p) for p in made))
    held = m["envelopes_held"] and m["velocity_envelopes_held"]
    print("every envelope held with margin > 0" if held else "AN ENVELOPE WAS LEFT")
    return 0 if held or args.method not in ("continuous", "solve_ivp") else 1


def cmd_simulate(args) -> int:
    from .rollout.simulate import simulate
    from .scenario import load_scenario

    scn = load_scenario(args.scenario)
    roll = simulate(
        scn, controller=args.controller, seed=args.seed, duration=args.duration, method=args.method
    )
    print(f"{scn.name}: controller={args.controller}, method={args.method}, seed={args.seed}")
    _print_exits(roll)
    print(_metrics_table(roll.metrics))
    if args.out:
        made = _write_rollout(roll, Path(args.out), figures=args.figures)
        print("wrote " + ", ".join(str(p) for p in made))
    return 0


def cmd_check(args) -> int:
    import contextlib
    import io

    from .checker import check_env, check_scenario
    from .environments.parallel import parallel_env
    from .scenario import load_scenario

    ok = True
    for target in args.targets:
        try:
            report = check_scenario(target, episodes=args.episodes, seed=args.seed)
            print(f"ok   {target}: scenario: {report}")
            print(f"     {target}: sampling: {_sampling_note(load_scenario(target))}")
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


def _sampling_note(scn) -> str:
    """One line on the scenario's control period against PPC's T_u and the proven T*.

    PPC's sampled-data limit T_u (necessary) and the sufficient period T* of
    :func:`ppc_marl.sampling_bound`.
    """
    from .controllers.sampled_bound import ppc_unstable_period
    from .controllers.sampling_period import sampling_bound

    tu = ppc_unstable_period(scn)
    t = scn.control_period
    verdict = "below it" if t < tu.period else "ABOVE it: PPC's velocity loop diverges there"
    bound = sampling_bound(scn)
    if bound.inside:
        proven = f"inside its guarantee: T* = {1e3 * bound.period:.3g} ms (ppc_sd, shielded)"
    elif bound.period > 0.0:
        proven = f"OUTSIDE its guarantee: T* = {1e3 * bound.period:.3g} ms (ppc_sd, shielded)"
    else:
        proven = f"no sufficient period T* is proven ({bound.limited_by})"
    return (
        f"control period {1e3 * t:g} ms; PPC's sampled velocity loop is unstable above "
        f"T_u = {1e3 * tu.period:.3g} ms ({verdict}; necessary, not sufficient); {proven}"
    )


def _have_rl_extra() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in RL_EXTRA)


def cmd_evaluate(args) -> int:
    from .controllers import default_policies
    from .evaluation.judge import find_models, run_evaluation

    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.map_episodes < 0:
        raise UsageError(f"--map-episodes must be >= 0, got {args.map_episodes}")
    if args.address and args.backend != "ray":
        raise UsageError("--address needs --backend ray")
    policies = args.policies or None
    if policies is None:
        models, where = find_models(args.models)
        if where is None:
            print(
                f"note: no shipped models found (looked for {args.models} here and in the "
                "source tree); evaluating the analytic policies only",
                file=sys.stderr,
            )
        if models and not _have_rl_extra():
            print(
                f"note: skipping the {len(models)} shipped models: loading them needs the rl "
                "extra (pip install 'ppc_marl[rl]')",
                file=sys.stderr,
            )
            models = []
        policies = [*default_policies(), *models]
    policies = [*policies, *(p for p in args.policy if p not in policies)]
    if args.shield:
        policies += [f"shield:{p}" for p in policies if str(p) not in ("ppc_sd", "zero")]
    t0 = time.perf_counter()
    res = run_evaluation(
        out=args.out,
        scenarios=tuple(args.scenarios),
        policies=policies,
        episodes=args.episodes,
        seed=args.seed,
        periods=tuple(args.periods),
        scales=tuple(args.scales),
        map_episodes=args.map_episodes,
        workers=args.workers,
        plots=not args.no_plots,
        on_error=args.on_error,
        backend=args.backend + (f":{args.address}" if args.address else ""),
        resume=args.resume,
    )
    print((Path(args.out) / "summary.md").read_text())
    print(f"wrote {args.out}/: {', '.join(res['files'])} ({time.perf_counter() - t0:.0f} s)")
    return 0 if res["summary"] else 1


def cmd_train(args) -> int:
    from .rl.training import run_from_args

    return run_from_args(args)


def cmd_render(args) -> int:
    import numpy as np
    from PIL import Image

    from .environments.parallel import parallel_env
    from .evaluation import evaluate, resolve_policy
    from .viz.plotting import episode_errors_figure

    # the episode judged first: its violations choose the highlighted edges
    report = evaluate(args.policy, args.scenario, episodes=1, seed=args.seed, trace=True)
    events = report.violations
    env = parallel_env(args.scenario, render_mode="rgb_array")
    env.highlight_edges = tuple(dict.fromkeys(v["edge"] for v in events))
    policy = resolve_policy(args.policy, env)
    if policy.reset is not None:
        policy.reset()
    obs, _ = env.reset(seed=args.seed)
    frames = [Image.fromarray(env.render())]
    step = 0
    while env.agents and step < args.steps:
        if policy.per_episode:
            acts = policy.act(obs)
        else:
            rows = policy.act(np.stack([obs[a] for a in env.possible_agents]))
            acts = dict(zip(env.possible_agents, np.asarray(rows, np.float32), strict=True))
        obs, *_ = env.step(acts)
        step += 1
        if step % args.every == 0 or not env.agents:
            frames.append(Image.fromarray(env.render()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ms = int(1000 * env.scenario.control_period * args.every)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=ms, loop=0)
    figure = episode_errors_figure(report, out.with_name(out.stem + "_errors.png"))
    print(
        f"wrote {out}: {len(frames)} frames, {step} steps of {env.scenario.name} "
        f"({report.policy}, seed {args.seed}); {figure}: errors against envelopes"
    )
    for v in events:
        level = f" ({v['level']})" if v["level"] else ""
        print(
            f"  t = {v['time']:.4f} s: {v['kind']}{level} on edge {v['edge']} "
            f"(agents {v['agents'][0]}-{v['agents'][1]}), margin {v['margin']:.4g}"
        )
    if not events:
        print("  no violation: every envelope held, no collision, no lost link")
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import load_scenario, scenario_names

    for name in scenario_names():
        scn = load_scenario(name)
        print(
            f"{name:<14} N={scn.n_agents:<4} M={scn.n_edges:<4} T={scn.control_period:g}s "
            f"dt={scn.dt:g}s  {scn.description}"
        )
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    run_bench(out=args.out, quick=args.quick, benchmarl=args.benchmarl)
    return 0


def _positive(kind):
    def parse(text):
        v = kind(text)
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The ``ppc-marl`` argument parser (choices derived from the registries)."""
    from .controllers import names as controller_names

    controllers = list(controller_names())
    p = argparse.ArgumentParser(prog="ppc-marl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    _add_simulation_commands(sub, controllers)
    _add_policy_commands(sub, controllers)
    _add_tool_commands(sub, controllers)
    return p


def _add_simulation_commands(sub, controllers: list) -> None:
    from .rollout.simulate import SIMULATE_METHODS

    sp = sub.add_parser("paper", help="reproduce the paper's simulation (Figs. 2-6, CSV)")
    sp.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    sp.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    sp.add_argument(
        "--duration",
        type=_positive(float),
        default=10.0,
        help="simulated time [s] (default: %(default)s)",
    )
    sp.add_argument(
        "--method",
        default="continuous",
        choices=list(SIMULATE_METHODS),
        help="integration method (default: %(default)s)",
    )
    sp.add_argument(
        "--rtol",
        type=_positive(float),
        default=None,
        help="relative tolerance of the continuous methods (default: the package's, 1e-10)",
    )
    sp.add_argument(
        "--atol",
        type=_positive(float),
        default=None,
        help="absolute tolerance of the continuous methods (default: the package's, 1e-11)",
    )
    sp.add_argument(
        "--figure-workers",
        type=int,
        choices=(0, 1, 2),
        default=None,
        help="processes drawing the figures while the CSV is written, 0: in this one "
        "(default: 2 when two cores are free, else 0)",
    )
    sp.set_defaults(func=cmd_paper)

    ss = sub.add_parser("simulate", help="simulate a scenario in closed loop")
    ss.add_argument(
        "scenario", nargs="?", default="default", help="name or .toml path (default: %(default)s)"
    )
    ss.add_argument(
        "--controller",
        default="ppc",
        choices=controllers,
        help="controller law (default: %(default)s)",
    )
    ss.add_argument(
        "--method",
        default="zoh",
        choices=list(SIMULATE_METHODS),
        help="integration method (default: %(default)s)",
    )
    ss.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    ss.add_argument(
        "--duration",
        type=_positive(float),
        default=None,
        help="simulated time [s] (default: the scenario's duration)",
    )
    ss.add_argument(
        "--out", default=None, help="write CSV, metrics.json (and figures) here (default: none)"
    )
    ss.add_argument(
        "--figures", action="store_true", help="with --out: also the figures (default: off)"
    )
    ss.set_defaults(func=cmd_simulate)

    sc = sub.add_parser("check", help="validate scenarios, run PPC on them and check the env")
    sc.add_argument("targets", nargs="+", help="scenario names or .toml paths")
    sc.add_argument(
        "--episodes",
        type=_positive(int),
        default=5,
        help="seeded PPC episodes per scenario (default: %(default)s)",
    )
    sc.add_argument("--seed", type=int, default=0, help="first seed (default: %(default)s)")
    sc.add_argument(
        "--env-cycles",
        type=_positive(int),
        default=1000,
        help="episode length for the env checks: the scenario's, capped at this "
        "(default: %(default)s)",
    )
    sc.add_argument(
        "--skip-env",
        action="store_true",
        help="only the scenario checks (default: the env checks too)",
    )
    sc.set_defaults(func=cmd_check)


def _add_policy_commands(sub, controllers: list) -> None:
    _add_evaluate_command(sub, controllers)
    _add_train_and_render_commands(sub, controllers)


def _add_evaluate_command(sub, controllers: list) -> None:
    from .controllers import default_policies

    se = sub.add_parser("evaluate", help="judge policies against PPC's envelope guarantees")
    se.add_argument(
        "--out", default="results/evaluate", help="output folder (default: %(default)s)"
    )
    se.add_argument(
        "--scenarios",
        nargs="+",
        default=["default"],
        help="scenario names or .toml paths; the guarantee map uses the first (default: default)",
    )
    se.add_argument(
        "--policies",
        nargs="*",
        default=None,
        help=f"only these: {', '.join(controllers)}, model folders, .zip files or "
        f"module:function (default: {', '.join(default_policies())} and every shipped model)",
    )
    se.add_argument(
        "--policy",
        nargs="+",
        action="extend",
        default=[],
        metavar="SPEC",
        help="judge these too, beside the default ones: a .zip, a run folder, "
        "module:function or file.py:function (returning a policy) (default: none)",
    )
    se.add_argument(
        "--shield",
        action="store_true",
        help="also judge every policy (but zero and ppc_sd) behind ppc_marl.shield, as "
        "'shield:<policy>' rows with the shield's activity (default: off)",
    )
    se.add_argument(
        "--on-error",
        choices=["raise", "fail"],
        default="raise",
        help="a policy failing mid-episode: stop with its error, or score the episode failed "
        "(default: %(default)s)",
    )
    se.add_argument(
        "--models",
        default="baselines/models",
        help="folder of shipped models, here or in the source tree (default: %(default)s)",
    )
    se.add_argument(
        "--episodes",
        type=int,
        default=100,
        help="seeded episodes per policy (default: %(default)s)",
    )
    se.add_argument(
        "--seed", type=int, default=0, help="the first episode's seed (default: %(default)s)"
    )
    se.add_argument(
        "--periods",
        type=_positive(float),
        nargs="+",
        default=[0.01, 0.02, 0.04, 0.08, 0.12, 0.16],
        help="guarantee map: control periods [s] (default: %(default)s)",
    )
    se.add_argument(
        "--scales",
        type=float,
        nargs="+",
        default=[0.0, 1.0, 2.0, 4.0, 8.0],
        help="guarantee map: disturbance scales (default: %(default)s)",
    )
    se.add_argument(
        "--map-episodes",
        type=int,
        default=10,
        help="guarantee map: episodes per cell, 0 for no map (default: %(default)s)",
    )
    se.add_argument(
        "--workers",
        type=_positive(int),
        default=2,
        help="local processes for the guarantee map's cells (default: %(default)s)",
    )
    se.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="ray: every (scenario, policy) and map cell as a Ray task (the rllib extra), run "
        "again if its worker dies (default: %(default)s)",
    )
    se.add_argument(
        "--address",
        default=None,
        help="with --backend ray: 'auto' or 'ray://HOST:PORT' (default: a local Ray)",
    )
    se.add_argument(
        "--no-plots", action="store_true", help="write no figures (default: write them)"
    )
    se.add_argument(
        "--resume",
        action="store_true",
        help="continue a run that did not end (killed, say) in the same --out: reuse the "
        "finished (scenario, policy) and map cells it kept in OUT/partial whose inputs match, "
        "compute the rest; the files end as an uninterrupted run's (default: off, start over)",
    )
    se.set_defaults(func=cmd_evaluate)


def _add_train_and_render_commands(sub, controllers: list) -> None:
    from .rl.options import add_train_arguments

    st = sub.add_parser("train", help="train a stable-baselines3 baseline")
    add_train_arguments(st)
    st.set_defaults(func=cmd_train)

    sr = sub.add_parser("render", help="an animated GIF of one episode")
    sr.add_argument(
        "scenario", nargs="?", default="default", help="name or .toml path (default: %(default)s)"
    )
    sr.add_argument(
        "--policy",
        default="ppc",
        help=f"{', '.join([*controllers, 'random'])}, a .zip, a run folder or module:function "
        "(default: %(default)s)",
    )
    sr.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    sr.add_argument(
        "--steps",
        type=_positive(int),
        default=250,
        help="env steps to run at most (default: %(default)s)",
    )
    sr.add_argument(
        "--every",
        type=_positive(int),
        default=5,
        help="render every this many steps (default: %(default)s)",
    )
    sr.add_argument(
        "--out",
        default="results/render.gif",
        help="the GIF; FILE_errors.png goes beside it (default: %(default)s)",
    )
    sr.set_defaults(func=cmd_render)


def _add_tool_commands(sub, controllers: list) -> None:
    sl = sub.add_parser("scenarios", help="list the shipped scenarios")
    sl.set_defaults(func=cmd_scenarios)

    sb = sub.add_parser("bench", help="measure speed and memory; print a table, write JSON")
    sb.add_argument(
        "--out", default="results/bench.json", help="the JSON file (default: %(default)s)"
    )
    sb.add_argument(
        "--quick", action="store_true", help="fewer repetitions (default: the full table)"
    )
    sb.add_argument(
        "--benchmarl",
        action="store_true",
        help="also BenchMARL MAPPO here and on VMAS navigation (the torchrl extra; ~10 min) "
        "(default: off)",
    )
    sb.set_defaults(func=cmd_bench)


def main(argv: list[str] | None = None) -> int:
    """Run the ``ppc-marl`` command (the console script's entry point).

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program's name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 on success, 1 when a check fails, 2 on a user error (an
        unknown scenario, a bad value, a missing ``rl`` extra), which is one line on
        stderr, not a traceback.

    Raises
    ------
    ModuleNotFoundError
        When a module other than the ``rl`` extra's (:data:`RL_EXTRA`) is missing.
    SystemExit
        From ``argparse``, on arguments that do not parse (status 2) and ``--help``
        (status 0).
    """
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        # bad input (a scenario, a value): one line, not a traceback
        print(f"ppc-marl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if exc.name not in RL_EXTRA:
            raise
        print(
            f"ppc-marl {args.command}: error: this needs the rl extra ({exc.name} is "
            "missing): pip install 'ppc_marl[rl]'",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
