"""Train MAPPO or IPPO with BenchMARL on the formation task (or, for a side-by-side
comparison, on VMAS ``navigation`` with the same settings).

``python baselines/benchmarl_mappo.py --max-frames N --out DIR [--algorithm mappo|ippo]``
writes BenchMARL's own experiment folder (CSV logs with ``collection/agents/info/cost``,
``config.pkl``, checkpoints) under ``DIR`` and prints the frames per second it reached,
training included.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

__all__ = ["run_benchmarl", "main"]

#: The comparison's settings (BenchMARL's MAPPO on VMAS, on the CPU).
ENVS_PER_WORKER = 600
FRAMES_PER_BATCH = 60_000


def _task(task: str, scenario: str | None):
    if task == "vmas_navigation":
        from benchmarl.environments import VmasTask

        t = VmasTask.NAVIGATION.get_from_yaml()
        t.config.update(n_agents=4)
        return t
    from .benchmarl_task import FormationTask

    t = FormationTask.FORMATION.get_from_yaml()
    if scenario is not None:
        t.config["scenario"] = scenario
    return t


def run_benchmarl(
    *,
    max_frames: int,
    out: str | Path,
    algorithm: str = "mappo",
    task: str = "formation",
    scenario: str | None = None,
    envs_per_worker: int = ENVS_PER_WORKER,
    frames_per_batch: int = FRAMES_PER_BATCH,
    seed: int = 0,
) -> dict:
    """Run one BenchMARL experiment; returns its folder, frames and frames per second."""
    import torch
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    torch.set_num_threads(2)
    algorithms = {"mappo": MappoConfig, "ippo": IppoConfig}
    if algorithm not in algorithms:
        raise ValueError(f"--algorithm must be one of {sorted(algorithms)}, got {algorithm!r}")
    if max_frames < frames_per_batch:
        raise ValueError(
            f"--max-frames ({max_frames}) must be at least --frames-per-batch ({frames_per_batch})"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = int(max_frames)
    config.on_policy_n_envs_per_worker = int(envs_per_worker)
    config.on_policy_collected_frames_per_batch = int(frames_per_batch)
    config.loggers = ["csv"]
    config.render = False
    config.evaluation = False
    config.save_folder = str(out)
    config.checkpoint_at_end = True
    experiment = Experiment(
        task=_task(task, scenario),
        algorithm_config=algorithms[algorithm].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
    )
    t0 = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - t0
    frames = experiment.total_frames
    return {
        "folder": str(experiment.folder_name),
        "frames": int(frames),
        "seconds": seconds,
        "frames_per_second": frames / seconds,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmarl_mappo", description=__doc__.splitlines()[0])
    p.add_argument("--max-frames", type=int, required=True, help="frames (env steps) in all")
    p.add_argument("--out", required=True, help="folder for BenchMARL's experiment folder")
    p.add_argument("--algorithm", choices=("mappo", "ippo"), default="mappo")
    p.add_argument("--scenario", default=None, help="scenario name or TOML (default: the config's)")
    p.add_argument(
        "--task",
        choices=("formation", "vmas_navigation"),
        default="formation",
        help="vmas_navigation: the peer of the speed comparison (4 agents)",
    )
    p.add_argument("--envs-per-worker", type=int, default=ENVS_PER_WORKER)
    p.add_argument("--frames-per-batch", type=int, default=FRAMES_PER_BATCH)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        res = run_benchmarl(
            max_frames=a.max_frames,
            out=a.out,
            algorithm=a.algorithm,
            task=a.task,
            scenario=a.scenario,
            envs_per_worker=a.envs_per_worker,
            frames_per_batch=a.frames_per_batch,
            seed=a.seed,
        )
    except ModuleNotFoundError as exc:
        p.error(f"needs the torchrl extra ({exc.name} is missing): pip install 'ppc_marl[torchrl]'")
    except ValueError as exc:
        p.error(str(exc))
    print(
        f"{a.algorithm} on {a.task}: {res['frames']} frames in {res['seconds']:.1f} s "
        f"({res['frames_per_second']:.0f} frames/s, training included); logs in {res['folder']}"
    )
    return 0
