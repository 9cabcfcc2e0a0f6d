"""Imitate, then refine: an expert demonstrates, behaviour cloning starts a policy, RL refines it.

    .venv/bin/python demos/imitate_refine.py --out runs/ir                        # InvertedPendulum, LQR
    .venv/bin/python demos/imitate_refine.py --out runs/p --env Pendulum-v1       # a flawed MPC, PPO
    .venv/bin/python demos/imitate_refine.py --out runs/h --env HalfCheetah-v5 --expert mppi \
        --expert-option horizon=10 --refiner td3 --budget 50000
    .venv/bin/python demos/imitate_refine.py --out runs/f --expert my_demos.npz   # your demonstrations

The same as ``mbpg imitate-refine``; writes curves.csv, curves.png (RL from scratch, BC alone, BC then
RL and the expert on one figure), summary.json and the demonstrations, and prints per seed the final
returns, the gain over the expert, and the steps to the expert's and to scratch's final return. See
:func:`pipelines.imitate_refine.run_imitate_refine`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["imitate-refine", *sys.argv[1:]]))
