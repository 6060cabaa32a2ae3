"""Evaluate every policy against PPC's guarantees: ``python baselines/evaluate.py [--out DIR]``.

Thin wrapper of :mod:`ppc_marl.evaluation` (also ``ppc-marl evaluate``).
"""

from ppc_marl.cli import main

if __name__ == "__main__":
    import sys

    raise SystemExit(main(["evaluate", *sys.argv[1:]]))
