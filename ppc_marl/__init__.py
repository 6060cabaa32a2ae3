"""ppc_marl: formation control of disturbed 6-DOF rigid bodies.

The decentralized prescribed performance controller (PPC) of Nikou, Verginis &
Dimarogonas (2017) is the reference analytic policy.

Layers (each imports only those above it): ``core`` (compiled math and records),
``scenario``, ``sim`` (the compiled closed loop), ``task``, ``controllers``,
``environments``, ``policies``, ``rollout``, then ``evaluation``, ``rl`` (stable-baselines3
and torch, imported on use), ``viz`` and the tools (``checker``, ``cli``, ``bench``).
"""

import gymnasium as _gymnasium

#: Where each public name lives: imported on first use (PEP 562), so a command that needs
#: only the simulator (``ppc-marl paper``) does not import the envs, the judge or PettingZoo.
_LAZY = {
    "check_env": "checker",
    "check_scenario": "checker",
    "CONTROLLERS": "controllers",
    "FormationBatchEnv": "environments.batch",
    "FormationJointEnv": "environments.joint",
    "FormationParallelEnv": "environments.parallel",
    "env": "environments.parallel",
    "parallel_env": "environments.parallel",
    "raw_env": "environments.parallel",
    "EvaluationReport": "evaluation",
    "PolicyError": "evaluation",
    "compare": "evaluation",
    "evaluate": "evaluation",
    "ControllerPolicy": "policies",
    "GradientPolicy": "policies",
    "PPCPolicy": "policies",
    "RandomPolicy": "policies",
    "ZeroPolicy": "policies",
    "Shield": "safety",
    "shield": "safety",
    "SamplingBound": "controllers.sampling_period",
    "sampling_bound": "controllers.sampling_period",
    "Rollout": "rollout.simulate",
    "simulate": "rollout.simulate",
    "Graph": "scenario",
    "InitialState": "scenario",
    "Scenario": "scenario",
    "load_scenario": "scenario",
    "random_tree_scenario": "scenario",
    "scenario_names": "scenario",
    "ObservationLayout": "task.observation",
    "REASONS": "task.termination",
}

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
    "SamplingBound",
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
    "sampling_bound",
    "scenario_names",
    "shield",
    "simulate",
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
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


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
