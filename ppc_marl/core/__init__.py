"""Compiled leaf code: the records, the physics and the ``@kernel`` decorator.

Named records and column layouts, kinematics, envelopes, formation geometry, the rigid-body
team and its disturbances, random streams, episode draws, and the ``@kernel`` decorator
(:mod:`ppc_marl.core.jit`).
"""
