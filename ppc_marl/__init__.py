"""ppc_marl: formation control of disturbed 6-DOF rigid bodies.

The decentralized prescribed performance controller (PPC) of Nikou, Verginis &
Dimarogonas (2017) is the reference analytic policy.

Layers (each imports only those above it): ``core`` (compiled math and records),
``scenario``, ``sim`` (the compiled closed loop), ``task``, ``controllers``,
``environments``, ``policies``, ``rollout``, then ``evaluation``, ``rl`` (stable-baselines3
and torch, imported on use), ``viz`` and the tools (``checker``, ``cli``, ``bench``).
"""

import gymnasium as _gymnasium

from .checker import check_env, check_scenario
from .controllers import CONTROLLERS
from .environments.batch import FormationBatchEnv
from .environments.joint import FormationJointEnv
from .environments.parallel import FormationParallelEnv, env, parallel_env, raw_env
from .evaluation import EvaluationReport, PolicyError, compare, evaluate
from .policies import ControllerPolicy, GradientPolicy, PPCPolicy, RandomPolicy, ZeroPolicy
from .rollout.simulate import Rollout, simulate
from .safety import Shield, shield
from .scenario import (
    Graph,
    InitialState,
    Scenario,
    load_scenario,
    random_tree_scenario,
    scenario_names,
)
from .task.observation import ObservationLayout
from .task.termination import REASONS

if "ppc_marl/Formation-v2" not in _gymnasium.registry:
    # max_episode_steps is the default scenario's duration / control period (500);
    # pass max_episode_steps=... to gymnasium.make for scenarios of another length
    _gymnasium.register(
        id="ppc_marl/Formation-v2",
        entry_point="ppc_marl.environments.joint:FormationJointEnv",
        max_episode_steps=500,
    )

__version__ = "0.2.0"

__all__ = [
    "CONTROLLERS",
    "ControllerPolicy",
    "EvaluationReport",
    "FormationBatchEnv",
    "FormationJointEnv",
    "FormationParallelEnv",
    "FormationTorchRLEnv",
    "GradientPolicy",
    "Graph",
    "InitialState",
    "ObservationLayout",
    "PPCPolicy",
    "PolicyError",
    "REASONS",
    "RandomPolicy",
    "Rollout",
    "Scenario",
    "Shield",
    "SharedPolicyVecEnv",
    "ZeroPolicy",
    "check_env",
    "check_scenario",
    "compare",
    "env",
    "evaluate",
    "load_scenario",
    "parallel_env",
    "random_tree_scenario",
    "raw_env",
    "scenario_names",
    "shield",
    "simulate",
]


def __getattr__(name: str):
    # SharedPolicyVecEnv needs stable-baselines3 (the "rl" extra): imported on first use
    if name == "SharedPolicyVecEnv":
        try:
            from .rl.vec_env import SharedPolicyVecEnv
        except ModuleNotFoundError as exc:
            raise ModuleNotFoundError(
                f"SharedPolicyVecEnv needs the rl extra ({exc.name} is missing): "
                "pip install 'ppc_marl[rl]'; FormationBatchEnv is the same env without it"
            ) from exc
        return SharedPolicyVecEnv
    # FormationTorchRLEnv needs torchrl (the "torchrl" extra): imported on first use
    if name == "FormationTorchRLEnv":
        try:
            from .rl.torchrl_env import FormationTorchRLEnv
        except ModuleNotFoundError as exc:
            raise ModuleNotFoundError(
                f"FormationTorchRLEnv needs the torchrl extra ({exc.name} is missing): "
                "pip install 'ppc_marl[torchrl]'"
            ) from exc
        return FormationTorchRLEnv
    raise AttributeError(f"module 'ppc_marl' has no attribute {name!r}")
