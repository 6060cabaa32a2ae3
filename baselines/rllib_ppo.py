"""Shared-policy PPO with RLlib on Ray: ``python baselines/rllib_ppo.py --iterations N
--out DIR [--num-env-runners K] [--address auto|ray://HOST:PORT]``.

Thin wrapper of :mod:`ppc_marl.rl.rllib_run` (needs the ``rllib`` extra).
"""

from ppc_marl.rl.rllib_run import main

if __name__ == "__main__":
    raise SystemExit(main())
