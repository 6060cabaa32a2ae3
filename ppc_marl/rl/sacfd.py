"""SAC from demonstrations: shared-parameter SAC that also learns from PPC's transitions.

Off-policy RL with prior data, in the manner of RLPD (Ball et al., 2023) and TD3+BC
(Fujimoto and Gu, 2021): before training, ``demo_steps`` steps of PPC acting on the
shared batched env fill a second replay buffer (the demonstrations); every SAC batch
then takes ``demo_fraction`` of its transitions from it (so the critics learn what PPC's
actions are worth), and after each SAC gradient step one more actor step minimizes
``bc_weight * |mean action - demonstrated action|^2`` on a demonstration batch (so the
actor stays near the demonstrated behaviour where the critics are not yet right). The
model is an ordinary SB3 ``SAC`` file (its policy is SAC's).
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

__all__ = ["MixedReplayBuffer", "SACfD", "collect_demonstrations"]


class MixedReplayBuffer(ReplayBuffer):
    """A replay buffer whose batches take ``demo_fraction`` of their rows from ``demos``.

    ``demos`` and ``demo_fraction`` are attributes, set by :class:`SACfD` after SB3
    builds the buffer.

    Parameters
    ----------
    buffer_size : int
        Transitions kept.
    observation_space, action_space : gymnasium.spaces.Space
        One entry's spaces.
    device : torch.device or str
        Where batches are returned.
    n_envs : int
        Entries of the env that fills it.
    optimize_memory_usage, handle_timeout_termination : bool
        As SB3's ``ReplayBuffer``.
    """

    demos: ReplayBuffer | None = None
    demo_fraction: float = 0.5

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        """SB3 ReplayBuffer.sample: own transitions, then ``demo_fraction`` from ``demos``.

        Parameters
        ----------
        batch_size : int
            Rows in all; ``round(batch_size * demo_fraction)`` come from ``demos``.
        env : VecNormalize, optional
            As SB3's (normalizes the samples).

        Returns
        -------
        ReplayBufferSamples
            The own rows first, the demonstrations' after them.
        """
        n_demo = int(round(batch_size * self.demo_fraction)) if self.demos is not None else 0
        own = super().sample(batch_size - n_demo, env=env)
        if n_demo == 0:
            return own
        demo = self.demos.sample(n_demo, env=env)
        fields = []
        for a, b in zip(own, demo, strict=True):
            fields.append(None if a is None or b is None else torch.cat([a, b]))
        return ReplayBufferSamples(*fields)


def collect_demonstrations(venv, steps: int, buffer_size: int | None = None) -> ReplayBuffer:
    """``steps`` steps of PPC on ``venv`` (a SharedPolicyVecEnv, autoreset) as a buffer.

    An entry whose episode ended stores its last observation (``terminal_observation``)
    as the next one, and a truncation is not a termination (as SB3's off-policy
    collection stores them).

    Parameters
    ----------
    venv : SharedPolicyVecEnv
        The env PPC acts on (reset here).
    steps : int
        Steps of the env; ``steps * num_envs`` transitions.
    buffer_size : int, optional
        The buffer's size (default: every transition).

    Returns
    -------
    stable_baselines3.common.buffers.ReplayBuffer
        The demonstrations, on the CPU.
    """
    from ..policies import PPCPolicy

    expert = PPCPolicy(venv.unwrapped)
    n = venv.num_envs
    buf = ReplayBuffer(
        buffer_size or int(steps) * n,
        venv.observation_space,
        venv.action_space,
        device="cpu",
        n_envs=n,
        handle_timeout_termination=True,
    )
    obs = venv.reset()
    for _ in range(int(steps)):
        action = np.clip(expert.predict(obs)[0], -1.0, 1.0).astype(np.float32)
        new_obs, reward, done, infos = venv.step(action)
        next_obs = new_obs.copy()
        for i in np.flatnonzero(done):
            next_obs[i] = infos[i]["terminal_observation"]
        buf.add(obs, next_obs, action, reward, done, infos)
        obs = new_obs
    return buf


class SACfD(SAC):
    """SB3 SAC with a demonstration buffer and a behaviour-cloning actor step.

    Parameters
    ----------
    demos : ReplayBuffer
        The demonstrations (:func:`collect_demonstrations`).
    demo_fraction : float in [0, 1)
        Share of every SAC batch drawn from ``demos``.
    bc_weight : float >= 0
        Weight of the behaviour-cloning step (0: none).
    *args, **kwargs
        SB3 ``SAC`` arguments (``replay_buffer_class`` is :class:`MixedReplayBuffer`).

    Raises
    ------
    ValueError
        If ``demo_fraction`` is not in [0, 1) or ``bc_weight`` is negative.
    """

    def __init__(self, *args, demos=None, demo_fraction=0.5, bc_weight=1.0, **kwargs):
        if not 0.0 <= float(demo_fraction) < 1.0:
            raise ValueError(f"demo_fraction must be in [0, 1), got {demo_fraction!r}")
        if not float(bc_weight) >= 0.0:
            raise ValueError(f"bc_weight must be >= 0, got {bc_weight!r}")
        super().__init__(*args, replay_buffer_class=MixedReplayBuffer, **kwargs)
        self.demos = demos
        self.demo_fraction = float(demo_fraction)
        self.bc_weight = float(bc_weight)
        self._attach()

    def _attach(self) -> None:
        # SAC.__init__ builds the buffer (_setup_model) before demos are set
        if getattr(self, "replay_buffer", None) is not None:
            self.replay_buffer.demos = getattr(self, "demos", None)
            self.replay_buffer.demo_fraction = getattr(self, "demo_fraction", 0.5)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._attach()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "demos"]

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's gradient steps, then as many behaviour-cloning steps of the actor.

        Each cloning step minimizes ``bc_weight * mean |mean action - demonstrated
        action|^2`` on a batch of the demonstrations (logged as ``train/bc_loss``).

        Parameters
        ----------
        gradient_steps : int
            SAC gradient steps (and cloning steps).
        batch_size : int
            Rows per batch.
        """
        super().train(gradient_steps, batch_size)
        if self.demos is None or self.bc_weight == 0.0:
            return
        self.policy.set_training_mode(True)
        for _ in range(gradient_steps):
            demo = self.demos.sample(batch_size)
            mean = self.actor(demo.observations, deterministic=True)
            loss = self.bc_weight * torch.mean((mean - demo.actions) ** 2)
            self.actor.optimizer.zero_grad()
            loss.backward()
            self.actor.optimizer.step()
        self.policy.set_training_mode(False)
        self.logger.record("train/bc_loss", loss.item())
