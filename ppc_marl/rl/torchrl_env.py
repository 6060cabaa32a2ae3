"""A native batched TorchRL environment on :class:`~ppc_marl.FormationBatchEnv`."""

from __future__ import annotations

import inspect

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..core.records import NX
from ..environments.batch import FormationBatchEnv, validated_actions
from ..environments.step import A_COST, A_REWARD, C_DONE, C_FAILED, C_PERIODS, C_REASON, C_TRUNCATED

__all__ = ["FormationTorchRLEnv", "GROUP"]

#: The one agent group (every agent of the team shares the specs, as in TorchRL's VMAS env).
GROUP = "agents"


class FormationTorchRLEnv(EnvBase):
    """The formation task as a batched TorchRL ``EnvBase``: ``n_copies`` teams in one call.

    The copies are those of :class:`~ppc_marl.FormationBatchEnv`, stepped together by
    one compiled call; nothing here loops over copies or agents. A copy whose episode
    ends starts its next one inside that call (from its own stream, as the batched
    env's autoreset does): ``"next"`` holds the ending episode's last observation and
    state, and the ``"_reset"`` that TorchRL sends for it then only hands out the new
    episode's first ones. The keys follow TorchRL's VMAS env, with one group
    ``"agents"`` of all N agents.

    Parameters
    ----------
    scenario : str, Path or Scenario
        A shipped scenario's name, a TOML file or a :class:`~ppc_marl.Scenario`.
    n_copies : int
        Teams stepped together: the env's ``batch_size`` is ``(n_copies,)``.
    seed : int, optional
        Copy ``b`` draws its first episode from ``seed + b`` (also :meth:`set_seed`,
        applied at the next reset of each copy).
    device : str or torch.device
        Where the tensors are returned (the simulation itself runs on the CPU).
    **env_kwargs
        The options of :func:`ppc_marl.parallel_env` (``max_cycles``, ``reward_weights``,
        ``terminate_on``, ...); unknown names raise ``TypeError``.

    Raises
    ------
    TypeError, ValueError
        As :class:`~ppc_marl.FormationBatchEnv` for an unknown or invalid argument.

    Notes
    -----
    Keys and shapes (B copies, N agents, D the observation size):
    ``("agents", "observation")`` (B, N, D) float32: each agent's local observation
    (:class:`~ppc_marl.ObservationLayout`); ``("agents", "info", "cost")`` (B, N, 1)
    float32: the safety cost of the last step (0 after a reset; under ``info``, where
    BenchMARL logs it); ``"state"`` (B, 13 N + 1) float32: per agent p [m], the unit
    quaternion (scalar first), v [m/s], omega [rad/s], then t [s], for centralized
    critics; ``"reason"`` (B, 1) int64: the termination code
    (:data:`ppc_marl.task.termination.REASONS`, 0 while the episode goes on);
    ``("agents", "action")`` (B, N, 6) float32 in [-1, 1]: force and body torque as
    fractions of their limits; ``("agents", "reward")`` (B, N, 1) float32; ``"done"``,
    ``"terminated"``, ``"truncated"`` (B, 1) bool: a team's episode ends for all its
    agents at once.
    """

    batch_locked = True

    def __init__(
        self, scenario="default", *, n_copies: int = 1, seed=None, device="cpu", **env_kwargs
    ):
        venv = FormationBatchEnv(scenario, n_copies=n_copies, seed=seed, **env_kwargs)
        super().__init__(device=device, batch_size=torch.Size([venv.n_copies]))
        self.venv = venv
        self.n_agents = venv.n_agents
        self.scenario = venv.scenario
        b, n = venv.n_copies, venv.n_agents
        self._obs = np.zeros((b, n, venv.layout.size), np.float32)  # each copy's current
        self._ended = np.zeros(b, bool)  # restarted inside the last step, not yet handed out
        self._running = np.zeros(b, bool)  # no actions before a copy's first reset
        self._none_frozen = np.zeros(b, bool)  # the copies restart themselves: none waits
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b, n, size = self.venv.n_copies, self.n_agents, self.venv.layout.size
        dev = self.device
        agents = (b, n)

        def real(*shape):
            return Unbounded(shape, dtype=torch.float32, device=dev)

        def group(entries):
            return Composite(entries, shape=agents, device=dev)

        def root(entries):
            return Composite(entries, shape=(b,), device=dev)

        self.observation_spec = root(
            {
                GROUP: group(
                    {
                        "observation": real(*agents, size),
                        "info": group({"cost": real(*agents, 1)}),
                    }
                ),
                "state": real(b, NX * n + 1),
                "reason": Unbounded((b, 1), dtype=torch.int64, device=dev),
            }
        )
        bounded = Bounded(-1.0, 1.0, (*agents, 6), dtype=torch.float32, device=dev)
        self.action_spec = root({GROUP: group({"action": bounded})})
        self.reward_spec = root({GROUP: group({"reward": real(*agents, 1)})})
        flag = Categorical(2, (b, 1), dtype=torch.bool, device=dev)
        self.done_spec = root(
            {"done": flag.clone(), "terminated": flag.clone(), "truncated": flag.clone()}
        )

    # ------------------------------------------------------------------ EnvBase
    def _set_seed(self, seed: int | None) -> None:
        self.venv.seed(seed)

    def _state(self, x, periods, ended=None, term_x=None) -> np.ndarray:
        """Return every copy's state ``x`` (B, N, NX) and time, (B, NX N + 1) float32.

        The rows ``ended`` (K,) come from ``term_x`` instead (an ended episode's last state).
        """
        b = self.venv.n_copies
        ph = self.venv.engine.setup.physics
        state = np.empty((b, x.shape[1] * NX + 1), np.float32)
        state[:, :-1] = x.reshape(b, -1)
        if ended is not None and len(ended):
            state[ended, :-1] = term_x[ended].reshape(len(ended), -1)
        state[:, -1] = periods * (ph.substeps * ph.dt)
        return state

    def _td(self, obs, cost, state, reason, flags, reward=None) -> TensorDict:
        """The output TensorDict from numpy arrays (one of each, no loops)."""
        b, n = self.venv.n_copies, self.n_agents
        info = TensorDict({"cost": torch.from_numpy(cost.reshape(b, n, 1))}, batch_size=(b, n))
        group = {"observation": torch.from_numpy(obs), "info": info}
        if reward is not None:
            group["reward"] = torch.from_numpy(reward.reshape(b, n, 1))
        done, terminated, truncated = (torch.from_numpy(f.reshape(b, 1)) for f in flags)
        source = {
            GROUP: TensorDict(group, batch_size=(b, n)),
            "state": torch.from_numpy(state),
            "reason": torch.from_numpy(reason.reshape(b, 1)),
            "done": done,
            "terminated": terminated,
            "truncated": truncated,
        }
        return TensorDict(source, batch_size=(b,), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        venv = self.venv
        b = venv.n_copies
        mask = np.ones(b, bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy().astype(bool)
        if mask.all() or not venv.started:
            self._obs[:] = venv.reset().reshape(self._obs.shape)
            self._ended[:] = False
        else:
            # copies restarted inside the last step are ready unless a seed is waiting
            seeded = venv.seed_pending
            redo = np.flatnonzero(mask & (~self._ended | seeded))
            if len(redo):
                self._obs[redo] = venv.reset_copies(redo)
            self._ended[mask] = False
        self._running |= mask
        zeros = np.zeros(b, bool)
        eng = venv.engine
        cost = np.zeros((b, self.n_agents), np.float32)
        state = self._state(eng.state.x, eng.state.periods)
        reason = np.zeros(b, np.int64)
        return self._td(self._obs.copy(), cost, state, reason, (zeros, zeros, zeros))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        venv = self.venv
        if not self._running.all():
            raise RuntimeError("reset() must be called before step()")
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        actions = validated_actions(action.reshape(venv.num_envs, 6), venv.n_copies, venv.n_agents)
        eng = venv.engine
        out = eng.step(
            self._none_frozen, actions.reshape(self._obs.shape[:2] + (6,)), self._obs.shape[2]
        )
        ended = out.copy[:, C_DONE] > 0
        if (out.copy[:, C_FAILED] > 0).any():
            bad = int(np.flatnonzero(out.copy[:, C_FAILED] > 0)[0])
            raise ValueError(f"could not sample a valid initial formation for copy {bad}")
        idx = np.flatnonzero(ended)
        obs = out.obs  # after an autoreset the new episode's first: kept for the reset
        self._obs[:] = obs
        obs[idx] = out.term_obs[idx]
        self._ended[idx] = True
        state = self._state(eng.state.x, out.copy[:, C_PERIODS], idx, out.term_x)
        reason = out.copy[:, C_REASON]
        truncated = out.copy[:, C_TRUNCATED] > 0
        cost = out.agent[:, :, A_COST].astype(np.float32)
        reward = out.agent[:, :, A_REWARD].astype(np.float32)
        return self._td(obs, cost, state, reason, (ended, reason > 0, truncated), reward)


# TorchRL's metaclass wraps the constructor, so inspect (and the API pages) would read
# ``(*args, **kwargs)``: the signature is __init__'s
_init_signature = inspect.signature(FormationTorchRLEnv.__init__)
FormationTorchRLEnv.__signature__ = _init_signature.replace(
    parameters=list(_init_signature.parameters.values())[1:]
)
