"""ppc_marl: formation control of disturbed 6-DOF rigid bodies, with the decentralized
prescribed performance controller (PPC) of Nikou, Verginis & Dimarogonas (2017) as the
reference analytic policy."""

from .graph import Graph
from .scenario import InitialState, Scenario, load_scenario, random_tree_scenario, scenario_names
from .simulate import Rollout, simulate

__version__ = "0.1.0"

__all__ = [
    "Graph",
    "InitialState",
    "Rollout",
    "Scenario",
    "load_scenario",
    "random_tree_scenario",
    "scenario_names",
    "simulate",
]
