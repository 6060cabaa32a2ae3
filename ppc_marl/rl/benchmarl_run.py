"""Train MAPPO or IPPO with BenchMARL on the formation task (or, for a side-by-side
comparison, on VMAS ``navigation`` with the same settings).

``python baselines/benchmarl_mappo.py --max-frames N --out DIR [--algorithm mappo|ippo]``
writes BenchMARL's own experiment folder (CSV logs with ``collection/agents/info/cost``,
``config.pkl``, checkpoints) under ``DIR`` and prints the frames per second it reached,
training included. With ``--export FOLDER`` it also writes the trained actor as a
judged policy (:func:`export_actor`: ``actor.npz``, ``config.yaml``) and the run's
``learning_curve.csv`` (judged 20 times over the run, :mod:`ppc_marl.evaluation.curves`);
``ppc-marl evaluate --policy FOLDER`` scores it like the SB3 models.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

__all__ = ["run_benchmarl", "export_actor", "actor_weights", "main"]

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


def actor_weights(policy) -> dict:
    """The shared actor MLP of a BenchMARL MAPPO/IPPO policy as numpy arrays.

    Returns ``{"w0", "b0", "w1", "b1", ...}`` (``w`` of shape (out, in)) of the layers in
    order; the hidden activation is tanh (BenchMARL's MLP default), the last layer's
    first 6 outputs are the TanhNormal's ``loc``, and the deterministic action
    (BenchMARL's ``ExplorationType.DETERMINISTIC``) is ``tanh(loc)`` on ``[-1, 1]``.
    """
    import re

    layers = {}
    for key, value in policy.state_dict().items():
        m = re.search(r"mlp\.params\.(\d+)\.(weight|bias)$", key)
        if m:
            layers.setdefault(int(m.group(1)), {})[m.group(2)] = value.detach().cpu().numpy()
    if not layers:
        raise ValueError("no MLP layers found in the policy (not a BenchMARL MLP actor?)")
    out = {}
    for k, idx in enumerate(sorted(layers)):
        w = layers[idx]["weight"]
        if w.ndim == 3:  # one parameter set per agent: shared ones are identical
            w, b = w[0], layers[idx]["bias"][0]
        else:
            b = layers[idx]["bias"]
        out[f"w{k}"], out[f"b{k}"] = w.astype("float32"), b.astype("float32")
    return out


def export_actor(policy, folder: str | Path, meta: dict) -> Path:
    """Write ``folder/actor.npz`` (:func:`actor_weights`) and ``folder/config.yaml``
    (``meta`` plus ``algo``, ``activation`` and ``head``); returns the folder."""
    import numpy as np
    import yaml

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "actor.npz", **actor_weights(policy))
    cfg = {**meta, "activation": "tanh", "head": "tanh_normal_loc"}
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    return folder


def run_benchmarl(
    *,
    max_frames: int,
    out: str | Path,
    algorithm: str = "mappo",
    task: str = "formation",
    scenario: str | None = None,
    n_slots: int | None = None,
    envs_per_worker: int = ENVS_PER_WORKER,
    frames_per_batch: int = FRAMES_PER_BATCH,
    seed: int = 0,
    export: str | Path | None = None,
    hyper: dict | None = None,
) -> dict:
    """Run one BenchMARL experiment; returns it, its folder, frames and frames per second.

    ``n_slots``: neighbour slots per observation (formation task; default: the tree's
    largest degree, :func:`~ppc_marl.rl.benchmarl_task.task_options`). ``export``: a
    folder for the trained actor and the learning curve (formation task only).
    ``hyper``: overrides of BenchMARL's algorithm config (e.g. ``{"entropy_coef": 0.0}``)
    and of its experiment config (keys ``experiment.NAME``, e.g.
    ``{"experiment.on_policy_n_minibatch_iters": 10}``).
    """
    import torch
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    torch.set_num_threads(2)
    algorithms = {"mappo": MappoConfig, "ippo": IppoConfig}
    if algorithm not in algorithms:
        raise ValueError(f"--algorithm must be one of {sorted(algorithms)}, got {algorithm!r}")
    for flag, given in (("--n-slots", n_slots is not None), ("--export", export is not None)):
        if given and task != "formation":
            raise ValueError(f"{flag} needs the formation task")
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
    algo_config = algorithms[algorithm].get_from_yaml()
    for key, value in (hyper or {}).items():
        target, name = (config, key[11:]) if key.startswith("experiment.") else (algo_config, key)
        if not hasattr(target, name):
            raise ValueError(f"unknown BenchMARL setting {key!r}")
        setattr(target, name, value)
    the_task = _task(task, scenario)
    if n_slots is not None:
        the_task.config["n_slots"] = int(n_slots)
    callbacks = []
    if export is not None:
        from ..scenario.loading import load_scenario
        from .benchmarl_task import task_options

        scn_name, options = task_options(the_task.config)
        n_agents, slots = load_scenario(scn_name).n_agents, options["n_slots"]
        from .benchmarl_curve import LearningCurve

        every = max_frames * n_agents // 20
        callbacks.append(LearningCurve(Path(export), scn_name, n_agents, every))
    experiment = Experiment(
        task=the_task,
        algorithm_config=algo_config,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
        callbacks=callbacks,
    )
    t0 = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - t0
    frames = experiment.total_frames
    result = {
        "experiment": experiment,
        "folder": str(experiment.folder_name),
        "frames": int(frames),
        "seconds": seconds,
        "frames_per_second": frames / seconds,
    }
    if export is not None:
        import sys

        cb = callbacks[0]
        cb.judge(frames * n_agents)
        export_actor(
            experiment.policy,
            export,
            {
                "name": Path(export).name,
                "algo": algorithm,
                "scenario": scn_name,
                "n_slots": int(slots),
                "seed": seed,
                "frames": int(frames),
                "trained_timesteps": int(frames) * n_agents,
                "envs_per_worker": int(envs_per_worker),
                "frames_per_batch": int(frames_per_batch),
                "hyperparameters": dict(hyper or {}),
                "wall_seconds": round(seconds - cb.writer.judging, 1),
                "judging_seconds": round(cb.writer.judging, 1),
                "benchmarl_folder": str(experiment.folder_name),
                "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
            },
        )
    return result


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
    p.add_argument(
        "--n-slots",
        type=int,
        default=None,
        help="neighbour slots per observation (default: the tree's largest degree; "
        "the env's own default pads to 4)",
    )
    p.add_argument("--envs-per-worker", type=int, default=ENVS_PER_WORKER)
    p.add_argument("--frames-per-batch", type=int, default=FRAMES_PER_BATCH)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--export",
        default=None,
        help="folder for the trained actor (actor.npz, config.yaml) and learning_curve.csv, "
        "judged by ppc-marl evaluate --policy FOLDER",
    )
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="BenchMARL settings, e.g. entropy_coef=0 experiment.on_policy_n_minibatch_iters=10",
    )
    a = p.parse_args(argv)
    hyper = {}
    for item in a.set:
        key, sep, text = item.partition("=")
        if not sep:
            p.error(f"--set expects KEY=VALUE, got {item!r}")
        import yaml

        hyper[key] = yaml.safe_load(text)
    try:
        res = run_benchmarl(
            max_frames=a.max_frames,
            out=a.out,
            algorithm=a.algorithm,
            task=a.task,
            scenario=a.scenario,
            n_slots=a.n_slots,
            envs_per_worker=a.envs_per_worker,
            frames_per_batch=a.frames_per_batch,
            seed=a.seed,
            export=a.export,
            hyper=hyper,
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
