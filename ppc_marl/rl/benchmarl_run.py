"""Train MAPPO or IPPO with BenchMARL on the formation task.

Or, for a side-by-side comparison, on VMAS ``navigation`` with the same settings.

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
from typing import NamedTuple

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

    Parameters
    ----------
    policy : torch.nn.Module
        BenchMARL's policy (``experiment.policy``); its ``mlp.params.K.weight/bias``
        entries are read (with one parameter set per agent, the first: shared ones are
        identical).

    Returns
    -------
    dict of str to float32 array
        ``w0, b0, w1, b1, ...`` (:func:`~ppc_marl.evaluation.policy_spec.numpy_actor`
        reads them).

    Raises
    ------
    ValueError
        If the policy has no MLP layers.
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
    """Write ``folder/actor.npz`` (:func:`actor_weights`) and ``folder/config.yaml``.

    Parameters
    ----------
    policy : torch.nn.Module
        BenchMARL's policy.
    folder : str or Path
        Made if missing.
    meta : dict
        Written to ``config.yaml`` with ``activation: tanh`` and
        ``head: tanh_normal_loc`` (the judge reads ``name`` and ``algo``).

    Returns
    -------
    Path
        ``folder``.
    """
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
    frames_per_batch: int | None = None,
    seed: int = 0,
    export: str | Path | None = None,
    hyper: dict | None = None,
) -> dict:
    """Run one BenchMARL experiment; returns it, its folder, frames and frames per second.

    ``frames_per_batch``: frames collected per training iteration (default: the smaller
    of ``max_frames`` and :data:`FRAMES_PER_BATCH`, said on stdout, so that a short first
    run is accepted). ``n_slots``: neighbour slots per observation (formation task;
    default: the tree's largest degree, :func:`~ppc_marl.rl.benchmarl_task.task_options`).
    ``export``: a folder for the trained actor and the learning curve (formation task
    only). ``hyper``: overrides of BenchMARL's algorithm config (e.g.
    ``{"entropy_coef": 0.0}``) and of its experiment config (keys ``experiment.NAME``,
    e.g. ``{"experiment.on_policy_n_minibatch_iters": 10}``).

    Parameters
    ----------
    max_frames : int
        Frames (env steps of one copy) of the run.
    out : str or Path
        Folder for BenchMARL's experiment folder (made if missing).
    algorithm : {"mappo", "ippo"}
        BenchMARL's algorithm.
    task : {"formation", "vmas_navigation"}
        The formation task, or VMAS ``navigation`` with 4 agents.
    scenario : str, optional
        The formation task's scenario (default: the task config's).
    n_slots : int, optional
        Neighbour slots per observation (formation task).
    envs_per_worker : int
        Vectorized copies per collector.
    frames_per_batch : int, optional
        Frames per training iteration.
    seed : int
        BenchMARL's seed.
    export : str or Path, optional
        Folder for the trained actor and the learning curve (formation task).
    hyper : dict, optional
        Overrides of the algorithm and experiment configs.

    Returns
    -------
    dict
        ``experiment`` (BenchMARL's ``Experiment``), ``folder`` (its folder, str),
        ``frames``, ``seconds`` (wall time, training and judging) and
        ``frames_per_second``.

    Raises
    ------
    ValueError
        An unknown algorithm or setting, a formation-only option on another task, or
        ``max_frames`` below an explicit ``frames_per_batch``.
    """
    import torch
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    torch.set_num_threads(2)
    algo_class = _algorithm_class(algorithm)
    _check_task_options(task, n_slots=n_slots, export=export)
    frames_per_batch = _frames_per_batch(max_frames, frames_per_batch)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = _experiment_config(max_frames, envs_per_worker, frames_per_batch, out)
    algo_config = algo_class.get_from_yaml()
    _apply_hyper(config, algo_config, hyper or {})
    the_task = _task(task, scenario)
    if n_slots is not None:
        the_task.config["n_slots"] = int(n_slots)
    curve = None if export is None else _learning_curve(the_task, Path(export), max_frames)
    experiment = Experiment(
        task=the_task,
        algorithm_config=algo_config,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
        callbacks=[] if curve is None else [curve.callback],
    )
    t0 = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - t0
    frames = int(experiment.total_frames)
    if curve is not None:
        run = {"algo": algorithm, "seed": seed, "frames": frames, "seconds": seconds}
        run.update(envs_per_worker=envs_per_worker, frames_per_batch=frames_per_batch)
        _export_run(experiment, curve, Path(export), run, hyper or {})
    return {
        "experiment": experiment,
        "folder": str(experiment.folder_name),
        "frames": frames,
        "seconds": seconds,
        "frames_per_second": frames / seconds,
    }


def _algorithm_class(algorithm: str):
    """BenchMARL's config class of ``algorithm`` (``mappo`` or ``ippo``)."""
    from benchmarl.algorithms import IppoConfig, MappoConfig

    algorithms = {"mappo": MappoConfig, "ippo": IppoConfig}
    if algorithm not in algorithms:
        raise ValueError(f"--algorithm must be one of {sorted(algorithms)}, got {algorithm!r}")
    return algorithms[algorithm]


def _check_task_options(task: str, **given) -> None:
    """Refuse the formation-only options (``n_slots``, ``export``) on another task."""
    for name, value in given.items():
        if value is not None and task != "formation":
            raise ValueError(f"--{name.replace('_', '-')} needs the formation task")


def _frames_per_batch(max_frames: int, frames_per_batch: int | None) -> int:
    """The batch: as given (at most ``max_frames``), else a default said on stdout.

    The default is the smaller of ``max_frames`` and :data:`FRAMES_PER_BATCH`.
    """
    if frames_per_batch is None:
        frames_per_batch = min(int(max_frames), FRAMES_PER_BATCH)
        if frames_per_batch < FRAMES_PER_BATCH:
            print(
                f"frames per batch: {frames_per_batch} (the smaller of --max-frames and the "
                f"default {FRAMES_PER_BATCH}; --frames-per-batch to choose)",
                flush=True,
            )
    if max_frames < frames_per_batch:
        raise ValueError(
            f"--max-frames ({max_frames}) must be at least --frames-per-batch ({frames_per_batch})"
        )
    return int(frames_per_batch)


def _experiment_config(max_frames: int, envs_per_worker: int, frames_per_batch: int, out: Path):
    """BenchMARL's experiment config of this run.

    CSV logs in ``out``, no evaluation or rendering, a checkpoint at the end.
    """
    from benchmarl.experiment import ExperimentConfig

    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = int(max_frames)
    config.on_policy_n_envs_per_worker = int(envs_per_worker)
    config.on_policy_collected_frames_per_batch = int(frames_per_batch)
    config.loggers = ["csv"]
    config.render = False
    config.evaluation = False
    config.save_folder = str(out)
    config.checkpoint_at_end = True
    return config


def _apply_hyper(config, algo_config, hyper: dict) -> None:
    """Set ``hyper``'s settings on the two configs; an unknown name raises ``ValueError``.

    ``experiment.NAME`` goes on ``config``, the rest on ``algo_config``.
    """
    for key, value in hyper.items():
        target, name = (config, key[11:]) if key.startswith("experiment.") else (algo_config, key)
        if not hasattr(target, name):
            raise ValueError(f"unknown BenchMARL setting {key!r}")
        setattr(target, name, value)


class _Export(NamedTuple):
    """What an exported run needs: its learning-curve callback and the task's team."""

    callback: object  # benchmarl_curve.LearningCurve
    scenario: str
    n_agents: int
    n_slots: int


def _learning_curve(the_task, export: Path, max_frames: int) -> _Export:
    """The callback that judges the policy 20 times over the run into ``export``."""
    from ..scenario.loading import load_scenario
    from .benchmarl_curve import LearningCurve
    from .benchmarl_task import task_options

    scn_name, options = task_options(the_task.config)
    n_agents = load_scenario(scn_name).n_agents
    callback = LearningCurve(export, scn_name, n_agents, max_frames * n_agents // 20)
    return _Export(callback, scn_name, n_agents, int(options["n_slots"]))


def _export_run(experiment, curve: _Export, export: Path, run: dict, hyper: dict) -> None:
    """The last point of the learning curve, then the actor and its ``config.yaml``."""
    import sys

    frames, n_agents = run["frames"], curve.n_agents
    curve.callback.judge(frames * n_agents)
    judging = curve.callback.writer.judging
    meta = {
        "name": export.name,
        "algo": run["algo"],
        "scenario": curve.scenario,
        "n_slots": curve.n_slots,
        "seed": run["seed"],
        "frames": frames,
        "trained_timesteps": frames * n_agents,
        "envs_per_worker": int(run["envs_per_worker"]),
        "frames_per_batch": int(run["frames_per_batch"]),
        "hyperparameters": dict(hyper),
        "wall_seconds": round(run["seconds"] - judging, 1),
        "judging_seconds": round(judging, 1),
        "benchmarl_folder": str(experiment.folder_name),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
    }
    export_actor(experiment.policy, export, meta)


def main(argv=None) -> int:
    """The command line of ``baselines/benchmarl_mappo.py`` (``--help`` lists it).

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
    p.add_argument(
        "--frames-per-batch",
        type=int,
        default=None,
        help=f"frames per training iteration (default: the smaller of --max-frames and "
        f"{FRAMES_PER_BATCH})",
    )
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
