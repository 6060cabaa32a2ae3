"""Scenarios: validated descriptions of a formation task and where they come from.

The description (:mod:`.model`), TOML files and names (:mod:`.loading`), the sensing
tree (:mod:`.graph`) and the packer to compiled records (:mod:`.packing`).
"""

from .graph import Graph, check_tree, incidence_matrix, sensing_edges
from .loading import apply_overrides, load_scenario, random_tree_scenario, scenario_names
from .model import FIELD_SECTION, SECTIONS, TOPOLOGIES, InitialState, Scenario

__all__ = [
    "Scenario",
    "InitialState",
    "Graph",
    "SECTIONS",
    "FIELD_SECTION",
    "TOPOLOGIES",
    "load_scenario",
    "random_tree_scenario",
    "scenario_names",
    "apply_overrides",
    "check_tree",
    "incidence_matrix",
    "sensing_edges",
]
