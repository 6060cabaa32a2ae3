"""The learning curve of a BenchMARL run.

A module of its own: BenchMARL pickles its callbacks, so the class must be importable by
name; importing this imports BenchMARL.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from benchmarl.experiment.callback import Callback

from ..evaluation.curves import CurveWriter
from ..evaluation.policy_spec import ACTOR_FILE
from .benchmarl_run import actor_weights

__all__ = ["LearningCurve"]


class LearningCurve(Callback):
    """Judge the actor into ``folder/learning_curve.csv`` every ``every`` agent-steps.

    The actor is judged (and kept as ``folder/actor.npz``) before the first batch, then
    before a batch whenever ``every`` more agent-steps have been collected. Agent-steps
    are frames times ``n_agents`` (a frame is one step of one copy).

    Parameters
    ----------
    folder : Path
        The run's folder.
    scenario : str
        The training scenario, judged with the env's default options.
    n_agents : int
        Agents per team.
    every : int
        Agent-steps between points (at least 1).
    """

    def __init__(self, folder: Path, scenario: str, n_agents: int, every: int):
        super().__init__()
        self.writer = CurveWriter(folder, scenario)
        self.n_agents = int(n_agents)
        self.every = max(int(every), 1)
        self.frames = 0
        self.next = 0

    def on_batch_collected(self, batch) -> None:
        """BenchMARL Callback: judge if a point is due, then count the batch's frames.

        Parameters
        ----------
        batch : tensordict.TensorDict
            The collected batch; its ``batch_size.numel()`` frames are counted.
        """
        steps = self.frames * self.n_agents
        if steps >= self.next:
            self.judge(steps)
            self.next = (steps // self.every + 1) * self.every
        self.frames += int(batch.batch_size.numel())

    def judge(self, steps: int) -> None:
        """Keep the actor as ``folder/actor.npz`` and judge that folder.

        A run stopped early still leaves its last actor. The folder is judged as
        ``ppc-marl evaluate --policy`` would: an actor with fewer neighbour slots than
        the env's default reads its first ones.

        Parameters
        ----------
        steps : int
            Agent-steps collected so far (the row's ``agent_steps``).
        """
        folder = self.writer.path.parent
        np.savez(folder / ACTOR_FILE, **actor_weights(self.experiment.policy))
        self.writer.write(steps, str(folder))
