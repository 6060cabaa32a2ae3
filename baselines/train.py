"""Train a baseline: ``python baselines/train.py {ppo,residual_ppo,sac} [--scenario default]``.

Thin wrapper of :mod:`ppc_marl.rl.training` (also ``ppc-marl train``).
"""

from ppc_marl.rl.training import main

if __name__ == "__main__":
    raise SystemExit(main())
