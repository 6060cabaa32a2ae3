"""stable-baselines3 baselines: one policy shared by all agents on the batched env.

Decentralized: each agent acts on its own local observation. ``baselines/train.py`` and
``ppc-marl train``.

=================  =================================================================
algo               what
=================  =================================================================
``ppo``            PPO with parameter sharing
``ppo_lag``        PPO-Lagrangian: the cost against a limit, a learned multiplier
                   (:mod:`ppc_marl.rl.lagrangian`)
``residual_ppo``   PPO on a bounded residual added to PPC's action
                   (:mod:`ppc_marl.rl.residual`)
``sac``            SAC with parameter sharing (off-policy, one replay buffer of every
                   agent's transitions)
``sacfd``          SAC from PPC's demonstrations (a second buffer mixed into every
                   batch, a behaviour-cloning actor step; :mod:`ppc_marl.rl.sacfd`)
``dagger``         DAgger: the network learns PPC's action from the local observation
                   (:mod:`ppc_marl.rl.imitation`)
=================  =================================================================

A run writes ``runs/NAME/``: ``model.zip``, ``config.yaml`` (the resolved config, with
the command that made it), ``monitor.csv`` (SB3 monitor: episode return and length),
``learning_curve.csv`` (the policy judged periodically, :mod:`ppc_marl.rl.curves`) and
``checkpoints/``. Hyperparameters live in ``baselines/configs/ALGO.yaml``, keyed by
scenario name.

``--net graph`` (``train(..., net="graph")``) puts the permutation-invariant graph
extractor (:mod:`ppc_marl.rl.graph_policy`; its options under the config's ``graph`` key)
before every algorithm's network. A config's ``teams`` key (a
:class:`~ppc_marl.scenario.distribution.TeamDistribution` spec, e.g. ``{n_agents: [2, 8],
max_degree: [2, 4]}``) trains on copies of different teams (:data:`TEAM_ALGOS`); the
learning curve is still judged on ``scenario``.

A run never destroys an earlier one: every argument is checked before anything is
written; an existing run folder is refused unless ``overwrite`` (replace it) or
``resume`` (continue its model up to the total and append to its monitor). An
interrupted run (Ctrl-C) saves ``model.zip`` and ``config.yaml`` marked
``interrupted: true``, which ``resume`` continues.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .options import ALGOS, add_train_arguments

__all__ = [
    "train",
    "load_config",
    "ALGOS",
    "TEAM_ALGOS",
    "main",
    "run_from_args",
    "add_net_argument",
]
_ENV_KEYS = ("n_copies", "max_cycles", "reward_weights", "team_reward", "terminate_on")
# config keys that are not SB3 arguments: the env's, the run's and each algorithm's own
_LAGRANGE_KEYS = ("cost_limit", "lr_lambda", "lambda_init")
_DEMO_KEYS = ("demo_steps", "demo_fraction", "bc_weight")
#: Algorithms that train on a team distribution (a config's ``teams`` key).
TEAM_ALGOS = ("ppo", "ppo_lag", "sac", "dagger")


def load_config(algo: str, scenario: str, config_dir: str | Path = "baselines/configs") -> dict:
    """The hyperparameters of ``algo`` for ``scenario`` (falls back to the ``default`` key).

    Parameters
    ----------
    algo : str
        One of :data:`~ppc_marl.rl.options.ALGOS`.
    scenario : str
        The key looked up in ``config_dir/ALGO.yaml``.
    config_dir : str or Path
        The folder of the ``ALGO.yaml`` files.

    Returns
    -------
    dict
        A copy of the scenario's entry (or of ``default``).

    Raises
    ------
    ValueError
        If ``algo`` is unknown, or the file has neither the scenario's nor a
        ``default`` entry.
    FileNotFoundError
        If ``config_dir/ALGO.yaml`` does not exist.
    """
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    path = Path(config_dir) / f"{algo}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no config file {path}")
    table = yaml.safe_load(path.read_text()) or {}
    key = scenario if scenario in table else "default"
    if key not in table:
        raise ValueError(f"{path}: no entry for scenario {scenario!r} and no 'default' entry")
    return dict(table[key])


def _set_threads() -> None:
    """Torch threads: ``$PPC_MARL_TORCH_THREADS``, else two (or the cores, if fewer).

    Two runs side by side on two cores want one each (oversubscribed threads spin).
    """
    import torch

    n = os.environ.get("PPC_MARL_TORCH_THREADS")
    n = int(n) if n else max(1, min(2, os.cpu_count() or 1))
    torch.set_num_threads(max(1, n))


def _progress_callback(total: int):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class TqdmCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(
                total=total,
                initial=self.model.num_timesteps,
                unit="step",
                desc="train",
                mininterval=2.0,
            )

        def _on_step(self) -> bool:
            self.bar.n = self.model.num_timesteps
            self.bar.refresh() if self.n_calls % 50 == 0 else None
            return True

        def _on_training_end(self) -> None:
            self.bar.n = self.model.num_timesteps
            self.bar.close()

    return TqdmCallback()


def make_train_env(
    algo: str, scenario: str, cfg: dict, seed: int, run_dir: Path, append: bool = False
):
    """The training environment of ``algo`` with a monitor CSV in ``run_dir``.

    The shared batched env (a :class:`~ppc_marl.rl.vec_env.TeamsVecEnv` with the
    config's ``teams``), inside ``VecMonitor`` (which logs the true reward), inside the
    algorithm's wrapper if it has one (residual or Lagrangian).

    Parameters
    ----------
    algo : str
        The algorithm.
    scenario : str
        The scenario (without ``teams``).
    cfg : dict
        The run's config: env options, ``n_copies`` (default 32), ``teams``, ``beta``,
        the Lagrangian's settings.
    seed : int
        Seeds the env's copies.
    run_dir : Path
        Where ``monitor.csv`` is written.
    append : bool
        Continue an existing monitor file.

    Returns
    -------
    stable_baselines3.common.vec_env.VecEnv
        The wrapped env.
    """
    from stable_baselines3.common.monitor import ResultsWriter
    from stable_baselines3.common.vec_env import VecMonitor

    from .vec_env import SharedPolicyVecEnv

    env_kw = {k: cfg[k] for k in _ENV_KEYS if k in cfg and k != "n_copies"}
    n_copies = int(cfg.get("n_copies", 32))
    if cfg.get("teams") is not None:  # a team distribution (scenario/distribution.py)
        from .vec_env import TeamsVecEnv

        venv = TeamsVecEnv(dict(cfg["teams"]), n_copies=n_copies, seed=seed, **env_kw)
    else:
        venv = SharedPolicyVecEnv(scenario, n_copies=n_copies, seed=seed, **env_kw)
    venv = VecMonitor(venv)
    # VecMonitor has no append mode: its writer, made as VecMonitor makes it, but appending
    venv.results_writer = ResultsWriter(
        str(run_dir / "monitor.csv"),
        header={"t_start": venv.t_start, "env_id": "None"},
        override_existing=not append,
    )
    if algo == "residual_ppo":
        from .residual import ResidualVecEnv

        venv = ResidualVecEnv(venv, beta=float(cfg["beta"]))
    if algo == "ppo_lag":
        from .lagrangian import LagrangianVecEnv

        venv = LagrangianVecEnv(venv, **{k: float(cfg[k]) for k in _LAGRANGE_KEYS if k in cfg})
    return venv


def _plan_run(
    algo, scenario, name, seed, total_timesteps, runs_dir, config_dir, resume, overwrite
) -> tuple[dict, Path, bool]:
    """Validate everything before anything is written: ``(config, run folder, append)``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    from ..scenario import load_scenario

    load_scenario(scenario)  # a clear error for an unknown scenario, before any file
    cfg = load_config(algo, scenario, config_dir)
    if total_timesteps is not None:
        if isinstance(total_timesteps, bool) or int(total_timesteps) < 1:
            raise ValueError(f"total_timesteps must be >= 1, got {total_timesteps!r}")
        cfg["total_timesteps"] = int(total_timesteps)
    name = name or f"{algo}_{scenario}_s{seed}"
    run_dir = Path(runs_dir) / name
    append = False
    if resume is not None:
        if not Path(resume).is_file():
            raise FileNotFoundError(f"--resume: no such model file {str(resume)!r}")
        append = run_dir.exists()
    elif run_dir.exists() and any(run_dir.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"run folder {str(run_dir)!r} exists; choose another --name, pass --overwrite to "
                "replace it, or --resume its model.zip to continue it"
            )
        import shutil

        shutil.rmtree(run_dir)
    return cfg, run_dir, append


def _demonstrations(scenario: str, cfg: dict, seed: int):
    """SACfD's demonstrations: PPC on a batched env of its own (seeds away from training's)."""
    from .sacfd import collect_demonstrations
    from .vec_env import SharedPolicyVecEnv

    env_kw = {k: cfg[k] for k in _ENV_KEYS if k in cfg and k != "n_copies"}
    n = int(cfg.get("n_copies", 32))
    venv = SharedPolicyVecEnv(scenario, n_copies=n, seed=seed + 1_000_000, **env_kw)
    return collect_demonstrations(venv, int(cfg["demo_steps"]))


def _policy_kwargs(cfg: dict, net: str) -> dict:
    """The config's ``policy_kwargs``; with ``net="graph"`` the graph extractor added.

    Its options come from the config's ``graph`` key: ``hidden``, ``features_dim``.
    """
    kwargs = dict(cfg.get("policy_kwargs", {}))
    if net == "mlp":
        return kwargs
    from .graph_policy import graph_policy_kwargs

    return graph_policy_kwargs(kwargs, **dict(cfg.get("graph", {})))


def _model(algo: str, env, cfg: dict, seed: int, resume, scenario: str, net: str = "mlp"):
    from stable_baselines3 import PPO, SAC

    from .sacfd import SACfD

    cls = {"sac": SAC, "sacfd": SACfD}.get(algo, PPO)
    extra = {}
    if algo == "sacfd":
        extra = {k: float(cfg[k]) for k in _DEMO_KEYS[1:] if k in cfg}
        extra["demos"] = _demonstrations(scenario, cfg, seed)
    if resume is not None:
        model = cls.load(resume, env=env, device="cpu")
        for k, v in extra.items():
            setattr(model, k, v)
        if algo == "sacfd":
            model._attach()
        return model
    hyper = {} if algo == "dagger" else dict(cfg.get("hyperparameters", {}))
    return cls(
        "MlpPolicy",
        env,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs=_policy_kwargs(cfg, net),
        **hyper,
        **extra,
    )


def _learn(algo, model, env, cfg, remaining, callbacks, curve) -> None:
    """Train ``model`` for ``remaining`` more agent-steps (DAgger: its own loop)."""
    if algo != "dagger":
        fresh = model.num_timesteps == 0
        model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=fresh)
        return
    from .imitation import DaggerSettings, dagger

    for cb in callbacks:  # the SB3 callbacks' hooks, around DAgger's iterations
        cb.init_callback(model)
        cb.on_training_start(locals(), globals())

    def after_iteration(m):  # an iteration is a rollout and its fit: the next one starts
        for cb in callbacks:
            cb.on_step()
            cb.on_rollout_start()

    settings = DaggerSettings.from_dict(dict(cfg.get("hyperparameters", {})))
    dagger(model, env, remaining, settings, on_iteration=after_iteration)
    for cb in callbacks:
        cb.on_training_end()


def train(
    algo: str,
    scenario: str = "default",
    name: str | None = None,
    seed: int = 0,
    total_timesteps: int | None = None,
    runs_dir: str | Path = "runs",
    config_dir: str | Path = "baselines/configs",
    resume: str | Path | None = None,
    progress: bool = True,
    overrides: dict | None = None,
    overwrite: bool = False,
    net: str = "mlp",
) -> Path:
    """Train one baseline; return its run folder (``runs_dir/name``).

    Parameters
    ----------
    algo : str
        One of :data:`~ppc_marl.rl.options.ALGOS`.
    scenario : str
        The training scenario.
    name : str, optional
        The run folder's name (default ``ALGO_SCENARIO_sSEED``).
    seed : int
        The model's and the env's seed.
    total_timesteps : int, optional
        Agent-steps of the run in all (default: the config's ``total_timesteps``); a
        resumed run continues up to it.
    runs_dir : str or Path
        The folder of run folders.
    config_dir : str or Path
        The folder of the ``ALGO.yaml`` configs.
    resume : str or Path, optional
        A ``model.zip`` or checkpoint to continue; its run folder is appended to.
    progress : bool
        Show a progress bar.
    overrides : dict, optional
        Config keys replaced after loading.
    overwrite : bool
        Replace an existing run folder of the same name.
    net : {"mlp", "graph"}
        SB3's ``MlpPolicy`` on the flat observation, or the permutation-invariant
        :mod:`ppc_marl.rl.graph_policy` extractor before it.

    Returns
    -------
    Path
        The run folder, with ``model.zip``, ``config.yaml``, ``monitor.csv``,
        ``learning_curve.csv`` and ``checkpoints/``. A KeyboardInterrupt saves the
        model trained so far and returns normally.

    Raises
    ------
    ValueError
        If ``algo``, ``net``, the scenario or ``total_timesteps`` is invalid, the config
        has no entry, or its ``teams`` are invalid or not trainable by ``algo``.
    FileNotFoundError
        If the config file or the ``resume`` model does not exist.
    FileExistsError
        If the run folder exists and is not empty (without ``overwrite`` or
        ``resume``).
    """
    from .graph_policy import NETS

    if net not in NETS:
        raise ValueError(f"net must be one of {NETS}, got {net!r}")
    cfg, run_dir, append = _plan_run(
        algo, scenario, name, seed, total_timesteps, runs_dir, config_dir, resume, overwrite
    )
    cfg.update(overrides or {})
    if cfg.get("teams") is not None:  # checked before anything is written
        from ..scenario.distribution import TeamDistribution

        if algo not in TEAM_ALGOS:
            raise ValueError(
                f"teams: {algo} cannot train on a team distribution (its PPC expert or "
                f"demonstrations need one scenario); algos that can: {TEAM_ALGOS}"
            )
        TeamDistribution.from_spec(dict(cfg["teams"]))
    import yaml
    from stable_baselines3.common.callbacks import CheckpointCallback

    from ..environments.parallel import FormationParallelEnv
    from ..evaluation.curves import CurveWriter
    from ..evaluation.policy_spec import model_actor
    from .curves import curve_callback

    _set_threads()
    name = run_dir.name
    run_dir.mkdir(parents=True, exist_ok=True)
    previous = {}
    if append and (run_dir / "config.yaml").is_file():
        previous = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
        net = previous.get("net", net)  # a resumed model keeps its network
        if "multiplier" in previous:  # PPO-Lagrangian goes on from its last multiplier
            cfg["lambda_init"] = previous["multiplier"]
    env = make_train_env(algo, scenario, cfg, seed, run_dir, append=append)
    model = _model(algo, env, cfg, seed, resume, scenario, net)
    total = int(cfg["total_timesteps"])
    remaining = max(total - int(model.num_timesteps), 0)
    n_envs = max(getattr(env, "num_envs", 1), 1)
    judge_env = FormationParallelEnv(scenario)
    curve = CurveWriter(run_dir, scenario, int(cfg.get("curve_episodes", 20)), append=append)
    every = int(cfg.get("curve_every", max(total // 20, 1)))
    multiplier = getattr(env, "multiplier", None)
    callbacks = [
        CheckpointCallback(
            save_freq=max(total // 10 // n_envs, 1),
            save_path=str(run_dir / "checkpoints"),
            name_prefix="model",
        ),
        curve_callback(
            curve,
            every,
            lambda m: model_actor(m, judge_env, name, algo, cfg.get("beta")),
            (lambda: env.multiplier) if multiplier is not None else None,
        ),
    ]
    if algo == "ppo_lag":
        from .lagrangian import multiplier_callback

        callbacks.append(multiplier_callback(env))
    if progress:
        callbacks.append(_progress_callback(total))
    t0 = time.perf_counter()
    interrupted = False
    try:
        if remaining > 0:
            _learn(algo, model, env, cfg, remaining, callbacks, curve)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0 - curve.judging
    model.save(run_dir / "model.zip")
    resolved = {
        "name": name,
        "algo": algo,
        "scenario": scenario,
        "seed": seed,
        "net": net,
        **cfg,
        "trained_timesteps": int(model.num_timesteps),
        "wall_seconds": round(wall + float(previous.get("wall_seconds", 0.0)), 1),
        "judging_seconds": round(curve.judging + float(previous.get("judging_seconds", 0.0)), 1),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "interrupted": interrupted,
    }
    if multiplier is not None:
        resolved["multiplier"] = float(env.multiplier)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    if interrupted:
        print(
            f"interrupted after {model.num_timesteps} steps: saved {run_dir}/model.zip "
            f"(resume with --resume {run_dir}/model.zip)"
        )
    return run_dir


def add_net_argument(p) -> None:
    """``--net {mlp,graph}`` on parser ``p`` (unless it has one already).

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser to add to.
    """
    from .graph_policy import NETS

    if any("--net" in a.option_strings for a in p._actions):
        return
    p.add_argument(
        "--net",
        choices=NETS,
        default="mlp",
        help="the policy network: mlp (flat observation) or graph (a shared encoder per "
        "neighbour slot, masked attention/max/sum over the slots; ppc_marl.rl.graph_policy) "
        "(default: %(default)s)",
    )


def run_from_args(args) -> int:
    """Run a training from parsed :func:`~ppc_marl.rl.options.add_train_arguments`.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments (``net`` optional).

    Returns
    -------
    int
        0, after printing the files written.

    Raises
    ------
    ValueError, TypeError, FileNotFoundError, FileExistsError
        As :func:`train`.
    """
    run = train(
        args.algo,
        args.scenario,
        args.name,
        args.seed,
        args.timesteps,
        args.runs,
        args.configs,
        args.resume,
        not args.no_progress,
        overwrite=args.overwrite,
        net=getattr(args, "net", "mlp"),
    )
    print(f"wrote {run}/model.zip, {run}/config.yaml, {run}/monitor.csv")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line of ``baselines/train.py`` (``--help`` lists it).

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after a run; 2 when :func:`train` refuses (the message on stderr).
    """
    import argparse

    p = add_train_arguments(argparse.ArgumentParser(prog="train", description=__doc__))
    add_net_argument(p)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
