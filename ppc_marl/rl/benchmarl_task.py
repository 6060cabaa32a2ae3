"""BenchMARL task of the formation env, on the native TorchRL env.

``FormationTask.FORMATION.get_from_yaml()`` loads the shipped config
(``ppc_marl/rl/conf/formation.yaml``); ``get_task(config={"scenario": ..., ...})`` takes
any scenario and env options. The safety cost is logged by BenchMARL as
``collection/agents/info/cost`` (the mean per agent-step); the team's full state
(``state``: every body's pose, velocities and the time) is what a centralized critic
(MAPPO's) reads.

A BenchMARL run trains on one scenario, so unless the config sets ``n_slots`` the task
gives each agent exactly as many neighbour slots as the tree's largest degree
(:func:`task_options`): the env's default pads every observation to 4 slots (so that
one observation size fits several scenarios), and on ``default`` (a chain) those two
padding slots are 34 entries that are always zero and that the networks would read and
learn from in every gradient step (BenchMARL MAPPO at 60,000 frames per batch, three
batches: 533 frames/s with the tight 50 entries, 491 with the padded 84). An actor
trained so is judged on the env's wider observation by reading only its first slots
(:func:`ppc_marl.evaluation.policy_spec.narrowed_to`), which is exact: slots come in
the agent's incident-edge order and the padding goes last.

The task's env is :class:`FormationTorchRLEnv`, and its one env transform leaves out
the keys no BenchMARL algorithm reads (:data:`UNREAD`: the termination code and the
truncation flag): BenchMARL keeps every key of the collected frames in its buffer and
indexes each one again for every minibatch it trains on.
"""

from __future__ import annotations

from pathlib import Path

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import ExcludeTransform

from .torchrl_env import GROUP, FormationTorchRLEnv

__all__ = ["FormationTask", "FormationTaskClass", "CONFIG", "UNREAD", "task_options"]

#: The shipped task config (``ppc_marl/rl/conf/formation.yaml``).
#:
#: :meta hide-value:
CONFIG = Path(__file__).with_name("conf") / "formation.yaml"

#: Keys of the env that no BenchMARL algorithm reads, left out of the task's env (150
#: minibatches x 45 passes index every stored key per 60,000-frame batch with MAPPO's
#: defaults). An episode's end is still in ``done`` and ``terminated``.
UNREAD = ("reason", "truncated")


def task_options(config: dict) -> tuple[str, dict]:
    """The scenario and the env options of a task config.

    ``n_slots`` defaults to the scenario's largest degree (see the module docstring).

    Parameters
    ----------
    config : dict
        The task's config: ``scenario`` (default ``"default"``) and env options.

    Returns
    -------
    scenario : str
        The scenario's name or path.
    options : dict
        The other keys, ``n_slots`` filled in.
    """
    from ..scenario.loading import load_scenario

    options = dict(config)
    scenario = options.pop("scenario", "default")
    if options.get("n_slots") is None:
        options["n_slots"] = load_scenario(scenario).graph.max_degree
    return scenario, options


class FormationTaskClass(TaskClass):
    """How BenchMARL builds, reads and logs :class:`FormationTorchRLEnv`.

    Parameters
    ----------
    name : str
        The task's name (BenchMARL's).
    config : dict
        The task's config (:func:`task_options` reads it).
    """

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        """BenchMARL TaskClass: a maker of the task's env.

        Parameters
        ----------
        num_envs : int
            Copies of the team in the env.
        continuous_actions : bool
            Always continuous here (not read).
        seed : int
            The env's seed.
        device : torch.device or str
            Where the env's tensors live.

        Returns
        -------
        callable
            ``() -> FormationTorchRLEnv`` with the config's scenario and options.
        """
        scenario, options = task_options(self.config)
        return lambda: FormationTorchRLEnv(
            scenario, n_copies=num_envs, seed=seed, device=device, **options
        )

    def get_env_transforms(self, env) -> list:
        """BenchMARL TaskClass: the env's transforms.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        list of torchrl.envs.Transform
            One ``ExcludeTransform`` of the :data:`UNREAD` keys.
        """
        return [ExcludeTransform(*UNREAD)]

    def supports_continuous_actions(self) -> bool:
        """BenchMARL TaskClass: the actions are continuous.

        Returns
        -------
        bool
            True.
        """
        return True

    def supports_discrete_actions(self) -> bool:
        """BenchMARL TaskClass: the actions are not discrete.

        Returns
        -------
        bool
            False.
        """
        return False

    def max_steps(self, env) -> int:
        """BenchMARL TaskClass: steps of an episode before truncation.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        int
            The env's ``max_cycles``.
        """
        return env.venv.max_cycles

    def has_render(self, env) -> bool:
        """BenchMARL TaskClass: the task does not render in BenchMARL.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        bool
            False.
        """
        return False

    def group_map(self, env) -> dict:
        """BenchMARL TaskClass: one group of every agent.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        dict of str to list of str
            ``{GROUP: ["agent_0", ..., "agent_{N-1}"]}``.
        """
        return {GROUP: list(env.venv.possible_agents)}

    def observation_spec(self, env) -> Composite:
        """BenchMARL TaskClass: the agents' observations.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        torchrl.data.Composite
            ``(GROUP, "observation")`` of the env's unbatched observation spec.
        """
        spec = env.full_observation_spec_unbatched
        return Composite(
            {GROUP: Composite({"observation": spec[GROUP, "observation"]}, shape=spec[GROUP].shape)}
        )

    def info_spec(self, env) -> Composite:
        """BenchMARL TaskClass: the agents' infos (BenchMARL logs them).

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        torchrl.data.Composite
            ``(GROUP, "info")`` of the env's unbatched observation spec (the cost).
        """
        spec = env.full_observation_spec_unbatched
        return Composite({GROUP: Composite({"info": spec[GROUP, "info"]}, shape=spec[GROUP].shape)})

    def state_spec(self, env) -> Composite:
        """BenchMARL TaskClass: the team's global state (a centralized critic's input).

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        torchrl.data.Composite
            ``"state"``: every body's pose, velocities and the time.
        """
        return Composite({"state": env.full_observation_spec_unbatched["state"]})

    def action_mask_spec(self, env):
        """BenchMARL TaskClass: no action mask.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        None
            Every action is allowed.
        """
        return None

    def action_spec(self, env) -> Composite:
        """BenchMARL TaskClass: the agents' actions.

        Parameters
        ----------
        env : FormationTorchRLEnv
            The task's env.

        Returns
        -------
        torchrl.data.Composite
            The env's unbatched action spec.
        """
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        """BenchMARL TaskClass: the environment's name in BenchMARL's logs.

        Returns
        -------
        str
            ``"ppc_marl"``.
        """
        return "ppc_marl"


class FormationTask(Task):
    """The formation task (one member; the scenario is in its config).

    A BenchMARL ``Task`` (an Enum): ``FormationTask.FORMATION`` is the member.
    """

    #: The one task; ``FormationTask.FORMATION.get_from_yaml()`` gives its TaskClass.
    FORMATION = None

    @staticmethod
    def associated_class():
        """BenchMARL Task: the class of the task's instances.

        Returns
        -------
        type
            :class:`FormationTaskClass`.
        """
        return FormationTaskClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with the config at ``path`` (default: the shipped one).

        Parameters
        ----------
        path : str or Path, optional
            A YAML task config (default :data:`CONFIG`).

        Returns
        -------
        FormationTaskClass
            The task, its config loaded.
        """
        return super().get_from_yaml(str(path or CONFIG))
