"""Shared-policy PPO with RLlib on Ray (new API stack), on one machine or a cluster.

``python baselines/rllib_ppo.py --iterations N --out DIR [--num-env-runners K]
[--address auto|ray://HOST:PORT]`` trains one policy shared by every agent on the
ParallelEnv (through RLlib's ``ParallelPettingZooEnv``) and saves the algorithm's
checkpoint to ``DIR`` (with ``config.yaml``: the command, the iterations, the wall
time). ``ppc-marl evaluate --policy DIR`` (or ``ppc_marl.evaluate(DIR)``) judges it like
the SB3 models: :func:`load_rllib_policy` acts with the mean of its action distribution.

Without ``--address`` a local Ray starts in this process; ``--address auto`` joins the
cluster started with ``ray start --head`` (and ``ray start --address=HEAD:6379`` on the
other machines), whose env runners then sample on every machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

__all__ = [
    "ENV_NAME",
    "POLICY_ID",
    "train_rllib",
    "load_rllib_policy",
    "is_rllib_checkpoint",
    "main",
]

#: The name the env is registered under in Ray's registry.
ENV_NAME = "ppc_marl_formation"
#: The one policy (RLModule) every agent maps to.
POLICY_ID = "shared"


def _register() -> None:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    def make(config):
        import ppc_marl

        options = dict(config)
        scenario = options.pop("scenario", "default")
        return ParallelPettingZooEnv(ppc_marl.parallel_env(scenario, **options))

    register_env(ENV_NAME, make)


def _config(scenario: str, env_runners: int, seed: int):
    from ray.rllib.algorithms.ppo import PPOConfig

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"scenario": scenario})
        .env_runners(num_env_runners=env_runners, num_cpus_per_env_runner=1)
        .multi_agent(policies={POLICY_ID}, policy_mapping_fn=lambda agent_id, *a, **k: POLICY_ID)
        .training(train_batch_size_per_learner=2000, minibatch_size=500, num_epochs=5, lr=3e-4)
        .debugging(seed=seed)
    )


def train_rllib(
    *,
    iterations: int,
    out: str | Path,
    scenario: str = "default",
    num_env_runners: int = 2,
    address: str | None = None,
    seed: int = 0,
    progress=print,
) -> dict:
    """Train for ``iterations`` RLlib iterations and save the checkpoint in ``out``.

    Parameters
    ----------
    iterations : int
        RLlib training iterations, at least 1.
    out : str or Path
        A new (or empty) folder for the checkpoint and its ``config.yaml``.
    scenario : str
        The scenario of the ParallelEnv trained on.
    num_env_runners : int
        Ray env runners sampling (>= 0; 0 samples in the driver).
    address : str, optional
        A Ray cluster (``"auto"`` or ``"ray://HOST:PORT"``); None starts a local Ray.
    seed : int
        RLlib's seed.
    progress : callable
        Called with one line per iteration (default ``print``).

    Returns
    -------
    dict
        What ``config.yaml`` holds: ``algo``, ``scenario``, ``iterations``,
        ``num_env_runners``, ``address``, ``seed``, ``wall_seconds``, ``returns`` (the
        mean episode return of each iteration) and ``command``.

    Raises
    ------
    ValueError
        If ``iterations < 1``, ``num_env_runners < 0`` or ``out`` is not empty.
    """
    import ray

    if iterations < 1:
        raise ValueError(f"--iterations must be >= 1, got {iterations}")
    if num_env_runners < 0:
        raise ValueError(f"--num-env-runners must be >= 0, got {num_env_runners}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out} exists and is not empty (choose a new folder)")
    ray.init(address=address, ignore_reinit_error=True, include_dashboard=False)
    try:
        _register()
        algo = _config(scenario, num_env_runners, seed).build_algo()
        t0, returns = time.perf_counter(), []
        for it in range(1, iterations + 1):
            result = algo.train()
            ret = result.get("env_runners", {}).get("episode_return_mean", float("nan"))
            returns.append(float(ret))
            progress(f"iteration {it}/{iterations}: mean episode return {ret:.2f}")
        seconds = time.perf_counter() - t0
        out.mkdir(parents=True, exist_ok=True)
        algo.save_to_path(str(out.resolve()))
        algo.stop()
    finally:
        ray.shutdown()
    info = {
        "algo": "rllib_ppo",
        "scenario": scenario,
        "iterations": iterations,
        "num_env_runners": num_env_runners,
        "address": address,
        "seed": seed,
        "wall_seconds": round(seconds, 1),
        "returns": returns,
        "command": " ".join(sys.argv),
    }
    _write_config(out / "config.yaml", info)
    return info


def _write_config(path: Path, info: dict) -> None:
    lines = [f"{k}: {v!r}" if isinstance(v, str) else f"{k}: {v}" for k, v in info.items()]
    path.write_text("\n".join(lines) + "\n")


def _module_dir(path: str | Path) -> Path:
    return Path(path) / "learner_group" / "learner" / "rl_module" / POLICY_ID


def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is an RLlib algorithm checkpoint (``Algorithm.save_to_path``).

    Checked without importing Ray.

    Parameters
    ----------
    path : str or Path
        A folder.

    Returns
    -------
    bool
        It holds ``algorithm_state.pkl`` and a ``learner_group`` folder.
    """
    p = Path(path)
    return (p / "algorithm_state.pkl").is_file() and (p / "learner_group").is_dir()


class _RLlibPolicy:
    """An RLlib RLModule as a ``predict``-style batched policy (mean action)."""

    def __init__(self, module, observation_space, action_space):
        self.module = module
        self.observation_space = observation_space
        self.action_space = action_space

    def predict(self, obs, deterministic: bool = True):
        import torch

        with torch.no_grad():
            out = self.module.forward_inference({"obs": torch.as_tensor(np.asarray(obs))})
        inputs = out["action_dist_inputs"].numpy()
        mean = inputs[:, : inputs.shape[1] // 2]  # diagonal Gaussian: mean, then log std
        return np.clip(mean, -1.0, 1.0), None


def load_rllib_policy(path: str | Path):
    """The shared policy of an RLlib checkpoint folder (``train_rllib``'s ``out``).

    Parameters
    ----------
    path : str or Path
        The checkpoint folder.

    Returns
    -------
    object
        ``predict(obs, deterministic=True) -> (actions, None)`` on batched rows: the
        mean of the module's diagonal Gaussian, clipped to [-1, 1]; with the module's
        ``observation_space`` and ``action_space``.

    Raises
    ------
    FileNotFoundError
        If the folder holds no RLlib module of the shared policy.
    """
    import torch
    from ray.rllib.core.rl_module import RLModule

    torch.set_num_threads(2)
    root = Path(path)
    module_dir = _module_dir(root)
    if not (module_dir / "metadata.json").is_file():
        raise FileNotFoundError(f"{root} holds no RLlib module {POLICY_ID!r} ({module_dir})")
    module = RLModule.from_checkpoint(str(module_dir))
    return _RLlibPolicy(module, module.observation_space, module.action_space)


def main(argv=None) -> int:
    """The command line of ``baselines/rllib_ppo.py`` (``--help`` lists it).

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after a run (a bad argument, a missing extra or an invalid setting exits
        with argparse's status 2).
    """
    p = argparse.ArgumentParser(prog="rllib_ppo", description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=20, help="RLlib training iterations")
    p.add_argument("--out", required=True, help="new folder for the checkpoint")
    p.add_argument("--num-env-runners", type=int, default=2)
    p.add_argument(
        "--address", default=None, help="Ray cluster: 'auto' or 'ray://HOST:PORT' (default: local)"
    )
    p.add_argument("--scenario", default="default")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        info = train_rllib(
            iterations=a.iterations,
            out=a.out,
            scenario=a.scenario,
            num_env_runners=a.num_env_runners,
            address=a.address,
            seed=a.seed,
        )
    except ModuleNotFoundError as exc:
        p.error(f"needs the rllib extra ({exc.name} is missing): pip install 'ppc_marl[rllib]'")
    except ValueError as exc:
        p.error(str(exc))
    print(f"saved to {a.out} ({info['iterations']} iterations, {info['wall_seconds']} s)")
    return 0
