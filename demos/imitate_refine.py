"""Imitate, then refine: an expert demonstrates, behaviour cloning starts a policy, PPO refines it.

    .venv/bin/python demos/imitate_refine.py --out runs/imitate-refine             # LQR expert
    .venv/bin/python demos/imitate_refine.py --out runs/x --budget 10240 --seeds 0 # quick
    .venv/bin/python demos/imitate_refine.py --out runs/p --env Pendulum-v1       # MPC expert

The same as ``mbpg imitate-refine``; writes curves.csv, curves.png (RL from scratch, BC alone, BC then
RL and the expert on one figure), summary.json and the demonstrations, and prints per seed the
steps to the expert's return from scratch and after cloning, and the lowest return after the
hand-over relative to BC's. See :func:`pipelines.imitate_refine.run_imitate_refine`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["imitate-refine", *sys.argv[1:]]))
