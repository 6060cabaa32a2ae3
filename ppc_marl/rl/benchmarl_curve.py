"""The learning curve of a BenchMARL run (a module of its own: BenchMARL pickles its
callbacks, so the class must be importable by name; importing this imports BenchMARL)."""

from __future__ import annotations

from pathlib import Path

from benchmarl.experiment.callback import Callback

from ..evaluation.curves import CurveWriter
from ..evaluation.policy_spec import numpy_actor
from .benchmarl_run import actor_weights

__all__ = ["LearningCurve"]


class LearningCurve(Callback):
    """Judge the actor after every collected batch into ``folder/learning_curve.csv``.

    Agent-steps are frames times ``n_agents`` (a frame is one step of one copy).
    """

    def __init__(self, folder: Path, scenario: str, n_agents: int):
        super().__init__()
        self.writer = CurveWriter(folder, scenario)
        self.n_agents = int(n_agents)
        self.frames = 0

    def on_batch_collected(self, batch) -> None:
        act = numpy_actor(actor_weights(self.experiment.policy))
        self.writer.write(self.frames * self.n_agents, act)
        self.frames += int(batch.batch_size.numel())
