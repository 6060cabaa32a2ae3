"""Scenario files shipped with ppc_marl (installed as ``ppc_marl.envs``)."""
