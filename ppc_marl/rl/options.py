"""The command line of training, shared by ``ppc-marl train`` and ``baselines/train.py``.

Importing this module imports neither stable-baselines3 nor torch.
"""

from __future__ import annotations

import argparse

__all__ = ["ALGOS", "add_train_arguments"]

ALGOS = ("ppo", "ppo_lag", "residual_ppo", "sac", "sacfd", "dagger")


def _timesteps(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return v


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The training arguments on parser ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser to add to: the positional ``algo`` (one of :data:`ALGOS`) and
        ``--scenario``, ``--name``, ``--seed``, ``--timesteps``, ``--runs``,
        ``--configs``, ``--resume``, ``--overwrite``, ``--no-progress`` and ``--net``.

    Returns
    -------
    argparse.ArgumentParser
        ``p`` itself.
    """
    p.add_argument("algo", choices=ALGOS, help="the baseline to train")
    p.add_argument(
        "--scenario", default="default", help="scenario name or .toml path (default: %(default)s)"
    )
    p.add_argument(
        "--name",
        default=None,
        help="run name, the folder under --runs (default: ALGO_SCENARIO_sSEED)",
    )
    p.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    p.add_argument(
        "--timesteps",
        type=_timesteps,
        default=None,
        help="total agent-steps of the run; a resumed run continues up to it "
        "(default: the config's total_timesteps)",
    )
    p.add_argument("--runs", default="runs", help="folder of run folders (default: %(default)s)")
    p.add_argument(
        "--configs",
        default="baselines/configs",
        help="folder of ALGO.yaml hyperparameter files (default: %(default)s)",
    )
    p.add_argument(
        "--resume",
        default=None,
        help="a model.zip or checkpoint to continue, its run folder appended to (default: none)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing run folder of the same name (default: refuse)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: show one)")
    p.add_argument(
        "--net",
        choices=("mlp", "graph"),  # ppc_marl.rl.graph_policy.NETS (not imported: no torch here)
        default="mlp",
        help="the policy network: mlp (flat observation) or graph (a shared encoder per "
        "neighbour slot, masked attention/max/sum over the slots; ppc_marl.rl.graph_policy) "
        "(default: %(default)s)",
    )
    return p
