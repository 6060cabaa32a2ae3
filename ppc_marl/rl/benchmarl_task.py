"""BenchMARL task of the formation env, on the native TorchRL env.

``FormationTask.FORMATION.get_from_yaml()`` loads the shipped config
(``ppc_marl/rl/conf/formation.yaml``); ``get_task(config={"scenario": ..., ...})`` takes
any scenario and env options. The safety cost is logged by BenchMARL as
``collection/agents/info/cost`` (the mean per agent-step); the team's full state
(``state``: every body's pose, velocities and the time) is what a centralized critic
(MAPPO's) reads.
"""

from __future__ import annotations

from pathlib import Path

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite

from .torchrl_env import GROUP, FormationTorchRLEnv

__all__ = ["FormationTask", "FormationTaskClass", "CONFIG"]

#: The shipped task config.
CONFIG = Path(__file__).with_name("conf") / "formation.yaml"


class FormationTaskClass(TaskClass):
    """How BenchMARL builds, reads and logs :class:`FormationTorchRLEnv`."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = dict(self.config)
        scenario = config.pop("scenario", "default")
        return lambda: FormationTorchRLEnv(
            scenario, n_copies=num_envs, seed=seed, device=device, **config
        )

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env) -> int:
        return env.venv.max_cycles

    def has_render(self, env) -> bool:
        return False

    def group_map(self, env) -> dict:
        return {GROUP: list(env.venv.possible_agents)}

    def observation_spec(self, env) -> Composite:
        spec = env.full_observation_spec_unbatched
        return Composite(
            {GROUP: Composite({"observation": spec[GROUP, "observation"]}, shape=spec[GROUP].shape)}
        )

    def info_spec(self, env) -> Composite:
        spec = env.full_observation_spec_unbatched
        return Composite({GROUP: Composite({"info": spec[GROUP, "info"]}, shape=spec[GROUP].shape)})

    def state_spec(self, env) -> Composite:
        return Composite({"state": env.full_observation_spec_unbatched["state"]})

    def action_mask_spec(self, env):
        return None

    def action_spec(self, env) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "ppc_marl"


class FormationTask(Task):
    """The formation task (one member; the scenario is in its config)."""

    FORMATION = None

    @staticmethod
    def associated_class():
        return FormationTaskClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with the config at ``path`` (default: the shipped one)."""
        return super().get_from_yaml(str(path or CONFIG))
