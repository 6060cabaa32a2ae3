"""The learning curve of an SB3 run: :class:`~ppc_marl.evaluation.curves.CurveWriter`
called from a callback (on-policy models at the end of a rollout, off-policy ones on
any step) every ``every`` agent-steps, at the start and at the end."""

from __future__ import annotations

from collections.abc import Callable

from ..evaluation.curves import CurveWriter

__all__ = ["curve_callback"]


def curve_callback(writer: CurveWriter, every: int, actor: Callable, extra=None):
    """An SB3 callback: ``writer.write`` every ``every`` agent-steps, at the start and end.

    ``actor(model)`` returns the model's batched act; ``extra()`` the extra column.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class LearningCurve(BaseCallback):
        # on-policy models change only between rollouts: judged at a rollout's end
        def _point(self) -> None:
            value = extra() if extra is not None else float("nan")
            writer.write(self.model.num_timesteps, actor(self.model), value)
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

        def _on_rollout_end(self) -> None:
            if self.on_policy:
                self._due()

        def _on_training_end(self) -> None:
            if self.model.num_timesteps > self.next - every:
                self._point()

    return LearningCurve()
