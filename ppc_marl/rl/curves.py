"""The learning curve of an SB3 run, written from a callback.

:class:`~ppc_marl.evaluation.curves.CurveWriter` called from a callback every ``every``
agent-steps, at the start and at the end.
"""

from __future__ import annotations

from collections.abc import Callable

from ..evaluation.curves import CurveWriter

__all__ = ["curve_callback"]


def curve_callback(writer: CurveWriter, every: int, actor: Callable, extra=None):
    """An SB3 callback: ``writer.write`` every ``every`` agent-steps, at the start and end.

    ``actor(model)`` returns the model's batched act; ``extra()`` the extra column.
    An on-policy model (one with ``n_steps``) is judged as a rollout starts, an
    off-policy one on any step; both once more at the end if they trained since.

    Parameters
    ----------
    writer : CurveWriter
        Judges and appends the rows.
    every : int
        Agent-steps (the model's ``num_timesteps``) between points.
    actor : callable
        ``actor(model)``: the model's batched ``act(rows) -> actions``.
    extra : callable, optional
        ``extra()``: the algorithm's own scalar for the ``extra`` column (NaN without).

    Returns
    -------
    stable_baselines3.common.callbacks.BaseCallback
        The callback, for ``model.learn(callback=...)``.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class LearningCurve(BaseCallback):
        # a point is the policy trained on num_timesteps agent-steps: an on-policy model
        # is judged as a rollout starts (after the previous update), an off-policy one on
        # any step, and both once more at the end
        last = -1

        def _point(self) -> None:
            value = extra() if extra is not None else float("nan")
            writer.write(self.model.num_timesteps, actor(self.model), value)
            self.last = self.model.num_timesteps
            self.next = (self.model.num_timesteps // every + 1) * every

        def _due(self) -> None:
            if self.model.num_timesteps >= self.next:
                self._point()

        def _on_training_start(self) -> None:
            self.on_policy = hasattr(self.model, "n_steps")
            self._point()

        def _on_step(self) -> bool:
            if not self.on_policy:
                self._due()
            return True

        def _on_rollout_start(self) -> None:
            if self.on_policy:
                self._due()

        def _on_training_end(self) -> None:
            if self.model.num_timesteps > self.last:
                self._point()

    return LearningCurve()
