"""MAPPO / IPPO with BenchMARL on the formation task:
``python baselines/benchmarl_mappo.py --max-frames N --out DIR [--algorithm mappo|ippo]``.

Thin wrapper of :mod:`ppc_marl.rl.benchmarl_run` (needs the ``torchrl`` extra).
"""

from ppc_marl.rl.benchmarl_run import main

if __name__ == "__main__":
    raise SystemExit(main())
