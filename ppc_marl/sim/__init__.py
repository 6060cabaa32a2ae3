"""The compiled closed loop of one copy.

Monitor, episode starts, the ZOH / RK4 / adaptive integrators and the controller plug-in
point (:mod:`ppc_marl.sim.laws`).
"""
