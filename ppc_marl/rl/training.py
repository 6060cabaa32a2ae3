"""stable-baselines3 baselines: PPO with parameter sharing, residual PPO on top of PPC,
and SAC on the centralized joint view. ``baselines/train.py`` and ``ppc-marl train``.

A run writes ``runs/NAME/``: ``model.zip``, ``config.yaml`` (the resolved config, with
the command that made it), ``monitor.csv`` (SB3 monitor: episode return and length) and
``checkpoints/``. Hyperparameters live in ``baselines/configs/ALGO.yaml``, keyed by
scenario name.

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

__all__ = ["train", "load_config", "ALGOS", "main", "run_from_args"]
_ENV_KEYS = ("n_copies", "max_cycles", "reward_weights", "team_reward", "terminate_on")


def load_config(algo: str, scenario: str, config_dir: str | Path = "baselines/configs") -> dict:
    """The hyperparameters of ``algo`` for ``scenario`` (falls back to the ``default`` key)."""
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
    import torch

    n = max(1, min(2, os.cpu_count() or 1))
    torch.set_num_threads(n)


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
    """The training environment of ``algo`` with a monitor CSV in ``run_dir`` (``append``:
    continue an existing monitor file)."""
    from stable_baselines3.common.monitor import Monitor, ResultsWriter
    from stable_baselines3.common.vec_env import VecMonitor

    env_kw = {k: cfg[k] for k in _ENV_KEYS if k in cfg and k != "n_copies"}
    if algo == "sac":
        from ..environments.joint import FormationJointEnv

        env = FormationJointEnv(scenario, **env_kw)
        return Monitor(env, str(run_dir / "monitor.csv"), override_existing=not append)
    from .vec_env import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv(scenario, n_copies=int(cfg.get("n_copies", 32)), seed=seed, **env_kw)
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
) -> Path:
    """Train one baseline; return its run folder (``runs_dir/name``)."""
    cfg, run_dir, append = _plan_run(
        algo, scenario, name, seed, total_timesteps, runs_dir, config_dir, resume, overwrite
    )
    cfg.update(overrides or {})
    import yaml
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback

    _set_threads()
    name = run_dir.name
    run_dir.mkdir(parents=True, exist_ok=True)
    env = make_train_env(algo, scenario, cfg, seed, run_dir, append=append)
    hyper = dict(cfg.get("hyperparameters", {}))
    policy_kwargs = dict(cfg.get("policy_kwargs", {}))
    cls = SAC if algo == "sac" else PPO
    if resume is not None:
        model = cls.load(resume, env=env, device="cpu")
    else:
        model = cls(
            "MlpPolicy",
            env,
            seed=seed,
            device="cpu",
            verbose=0,
            policy_kwargs=policy_kwargs,
            **hyper,
        )
    total = int(cfg["total_timesteps"])
    remaining = max(total - int(model.num_timesteps), 0)
    n_envs = max(getattr(env, "num_envs", 1), 1)
    callbacks = [
        CheckpointCallback(
            save_freq=max(total // 10 // n_envs, 1),
            save_path=str(run_dir / "checkpoints"),
            name_prefix="model",
        )
    ]
    if progress:
        callbacks.append(_progress_callback(total))
    t0 = time.perf_counter()
    interrupted = False
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining, callback=callbacks, reset_num_timesteps=resume is None
            )
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    model.save(run_dir / "model.zip")
    previous = {}
    if append and (run_dir / "config.yaml").is_file():
        previous = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    resolved = {
        "name": name,
        "algo": algo,
        "scenario": scenario,
        "seed": seed,
        **cfg,
        "trained_timesteps": int(model.num_timesteps),
        "wall_seconds": round(wall + float(previous.get("wall_seconds", 0.0)), 1),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "interrupted": interrupted,
    }
    (run_dir / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    if interrupted:
        print(
            f"interrupted after {model.num_timesteps} steps: saved {run_dir}/model.zip "
            f"(resume with --resume {run_dir}/model.zip)"
        )
    return run_dir


def run_from_args(args) -> int:
    """Run a training from parsed :func:`~ppc_marl.rl.options.add_train_arguments`."""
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
    )
    print(f"wrote {run}/model.zip, {run}/config.yaml, {run}/monitor.csv")
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = add_train_arguments(argparse.ArgumentParser(prog="train", description=__doc__))
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
