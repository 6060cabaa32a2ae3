"""ppc_marl: formation control of disturbed 6-DOF rigid bodies, with the decentralized
prescribed performance controller (PPC) of Nikou, Verginis & Dimarogonas (2017) as the
reference analytic policy."""

import gymnasium as _gymnasium

from .batch_env import FormationBatchEnv
from .checker import check_env
from .env import FormationJointEnv, FormationParallelEnv, env, parallel_env, raw_env
from .graph import Graph
from .observation import ObservationLayout
from .policies import GradientPolicy, PPCPolicy, RandomPolicy, ZeroPolicy
from .scenario import InitialState, Scenario, load_scenario, random_tree_scenario, scenario_names
from .simulate import Rollout, simulate

if "ppc_marl/Formation-v0" not in _gymnasium.registry:
    # max_episode_steps is the default scenario's duration / control period (500);
    # pass max_episode_steps=... to gymnasium.make for scenarios of another length
    _gymnasium.register(
        id="ppc_marl/Formation-v0",
        entry_point="ppc_marl.env:FormationJointEnv",
        max_episode_steps=500,
    )

__version__ = "0.1.0"

__all__ = [
    "FormationBatchEnv",
    "FormationJointEnv",
    "SharedPolicyVecEnv",
    "FormationParallelEnv",
    "GradientPolicy",
    "ObservationLayout",
    "PPCPolicy",
    "RandomPolicy",
    "ZeroPolicy",
    "check_env",
    "env",
    "parallel_env",
    "raw_env",
    "Graph",
    "InitialState",
    "Rollout",
    "Scenario",
    "load_scenario",
    "random_tree_scenario",
    "scenario_names",
    "simulate",
]


def __getattr__(name: str):
    # SharedPolicyVecEnv needs stable-baselines3 (the "rl" extra): imported on first use
    if name == "SharedPolicyVecEnv":
        from .vec_env import SharedPolicyVecEnv

        return SharedPolicyVecEnv
    raise AttributeError(f"module 'ppc_marl' has no attribute {name!r}")
