"""stable-baselines3 baselines: PPO with parameter sharing, residual PPO on top of PPC,
and SAC on the centralized joint view. ``baselines/train.py`` and ``ppc-marl train``.

A run writes ``runs/NAME/``: ``model.zip``, ``config.yaml`` (the resolved config, with
the command that made it), ``monitor.csv`` (SB3 monitor: episode return and length) and
``checkpoints/``. Hyperparameters live in ``baselines/configs/ALGO.yaml``, keyed by
scenario name.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

__all__ = ["train", "load_config", "ALGOS"]

ALGOS = ("ppo", "residual_ppo", "sac")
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
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step",
                            desc="train", mininterval=2.0)  # fmt: skip

        def _on_step(self) -> bool:
            self.bar.n = self.model.num_timesteps
            self.bar.refresh() if self.n_calls % 50 == 0 else None
            return True

        def _on_training_end(self) -> None:
            self.bar.n = self.model.num_timesteps
            self.bar.close()

    return TqdmCallback()


def make_train_env(algo: str, scenario: str, cfg: dict, seed: int, run_dir: Path):
    """The training environment of ``algo`` with a monitor CSV in ``run_dir``."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import VecMonitor

    env_kw = {k: cfg[k] for k in _ENV_KEYS if k in cfg and k != "n_copies"}
    if algo == "sac":
        from .env import FormationJointEnv

        env = FormationJointEnv(scenario, **env_kw)
        return Monitor(env, str(run_dir / "monitor.csv"))
    from .vec_env import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv(scenario, n_copies=int(cfg.get("n_copies", 32)), seed=seed,
                              **env_kw)  # fmt: skip
    venv = VecMonitor(venv, str(run_dir / "monitor.csv"))
    if algo == "residual_ppo":
        from .residual import ResidualVecEnv

        venv = ResidualVecEnv(venv, beta=float(cfg["beta"]))
    return venv


def train(algo: str, scenario: str = "default", name: str | None = None, seed: int = 0,
          total_timesteps: int | None = None, runs_dir: str | Path = "runs",
          config_dir: str | Path = "baselines/configs", resume: str | Path | None = None,
          progress: bool = True, overrides: dict | None = None) -> Path:  # fmt: skip
    """Train one baseline; return its run folder (``runs_dir/name``)."""
    import yaml
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback

    _set_threads()
    cfg = load_config(algo, scenario, config_dir)
    cfg.update(overrides or {})
    if total_timesteps is not None:
        cfg["total_timesteps"] = int(total_timesteps)
    name = name or f"{algo}_{scenario}_s{seed}"
    run_dir = Path(runs_dir) / name
    run_dir.mkdir(parents=True, exist_ok=True)
    env = make_train_env(algo, scenario, cfg, seed, run_dir)
    hyper = dict(cfg.get("hyperparameters", {}))
    policy_kwargs = dict(cfg.get("policy_kwargs", {}))
    cls = SAC if algo == "sac" else PPO
    if resume is not None:
        model = cls.load(resume, env=env, device="cpu")
    else:
        model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    policy_kwargs=policy_kwargs, **hyper)  # fmt: skip
    total = int(cfg["total_timesteps"])
    callbacks = [CheckpointCallback(save_freq=max(total // 10 // max(getattr(env, "num_envs", 1),
                                                                      1), 1),
                                    save_path=str(run_dir / "checkpoints"),
                                    name_prefix="model")]  # fmt: skip
    if progress:
        callbacks.append(_progress_callback(total))
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=callbacks, reset_num_timesteps=resume is None)
    wall = time.perf_counter() - t0
    model.save(run_dir / "model.zip")
    resolved = {
        "name": name, "algo": algo, "scenario": scenario, "seed": seed, **cfg,
        "trained_timesteps": int(model.num_timesteps), "wall_seconds": round(wall, 1),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
    }  # fmt: skip
    (run_dir / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    return run_dir


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="train", description=__doc__)
    p.add_argument("algo", choices=ALGOS)
    p.add_argument("--scenario", default="default")
    p.add_argument("--name", default=None, help="run name (folder under --runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=int, default=None, help="override total_timesteps")
    p.add_argument("--runs", default="runs")
    p.add_argument("--configs", default="baselines/configs")
    p.add_argument("--resume", default=None, help="a checkpoint or model.zip to continue")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    run = train(args.algo, args.scenario, args.name, args.seed, args.timesteps, args.runs,
                args.configs, args.resume, not args.no_progress)  # fmt: skip
    print(f"wrote {run}/model.zip, {run}/config.yaml, {run}/monitor.csv")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
